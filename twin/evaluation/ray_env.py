"""What a Ray cluster's workers need to run the suite's tasks, shipped from the driver: the project's code
as Ray ``py_modules`` (``controllers/`` and ``twin/``, with the URDFs inside ``twin/`` as a wheel carries
them), and a check on every node, before any trial, that its workers import exactly that code and the
driver's versions of the project's dependencies.

A node's workers need Python, Ray and the project's dependencies (numpy, pybullet, ...) at the driver's
versions; they do not need the project. With ``pip=True`` the runtime environment also asks Ray to
install the pinned dependencies on each node (Ray builds a virtualenv per node and session; a node whose
Ray runs from a virtualenv gets a copy of that whole environment first, which is why it is not the
default). Without it, a node with other versions fails the check, with the versions side by side.
"""

from __future__ import annotations

import hashlib
import importlib.metadata
import re
import shutil
import sys
from collections.abc import Iterable, Mapping
from pathlib import Path
from typing import Any

__all__ = ["code_fingerprint", "dependency_pins", "runtime_env", "stage_code", "worker_report"]

PACKAGES = ("controllers", "twin")
DIST = "gentle-grasp"
_SKIP_DIRS = {"__pycache__"}


def _files(root: Path) -> Iterable[Path]:
    for p in sorted(root.rglob("*")):
        if p.is_file() and not _SKIP_DIRS.intersection(p.relative_to(root).parts) and p.suffix != ".pyc":
            yield p


def code_fingerprint(dirs: Iterable[Path]) -> str:
    """sha256 over every file of the package directories (relative path and bytes; caches, and the URDF
    copy a wheel keeps in ``twin/urdf/``, left out), then over the URDFs this interpreter loads (from the
    checkout or from the package): the same code and robot description give the same fingerprint,
    wherever they were imported from."""
    from twin.resources import URDF_NAMES, urdf_path

    h = hashlib.sha256()
    for d in dirs:
        for p in _files(d):
            rel = p.relative_to(d).as_posix()
            if d.name == "twin" and rel.startswith("urdf/"):
                continue
            h.update(f"{d.name}/{rel}\0".encode())
            h.update(p.read_bytes())
            h.update(b"\0")
    for name in URDF_NAMES:
        h.update(f"urdf/{name}\0".encode() + urdf_path(name).read_bytes() + b"\0")
    return h.hexdigest()


def stage_code(dest: Path) -> list[Path]:
    """Copies of the imported ``controllers`` and ``twin`` packages in ``dest``, laid out as a wheel
    installs them (``twin/urdf/`` holding the robot description, from the checkout's top-level
    ``urdf/`` where the code runs from a checkout); their directories."""
    import controllers
    import twin
    from twin.resources import URDF_NAMES, urdf_path

    out = []
    for mod in (controllers, twin):
        src = Path(str(mod.__file__)).resolve().parent
        dst = dest / src.name
        shutil.copytree(src, dst, ignore=shutil.ignore_patterns("__pycache__", "*.pyc"))
        out.append(dst)
    urdf = dest / "twin" / "urdf"
    urdf.mkdir(exist_ok=True)
    for name in URDF_NAMES:
        if not (urdf / name).is_file():
            shutil.copy2(urdf_path(name), urdf / name)
    return out


def _requirement_names() -> list[str]:
    """The project's own dependencies (no extras), from its installed metadata."""
    try:
        reqs = importlib.metadata.requires(DIST) or []
    except importlib.metadata.PackageNotFoundError:
        return []
    names = []
    for r in reqs:
        if "extra ==" in r:
            continue
        m = re.match(r"\s*([A-Za-z0-9][A-Za-z0-9._-]*)", r)
        if m:
            names.append(m.group(1))
    return sorted(set(names))


def dependency_pins() -> dict[str, str]:
    """Each of the project's dependencies at the version this interpreter has (missing ones left out)."""
    pins = {}
    for name in _requirement_names():
        try:
            pins[name] = importlib.metadata.version(name)
        except importlib.metadata.PackageNotFoundError:
            pass
    return pins


def runtime_env(dirs: list[Path], pins: Mapping[str, str], *, pip: bool = False) -> dict[str, Any]:
    """The Ray runtime environment that ships ``dirs`` (and, with ``pip``, installs ``pins``)."""
    env: dict[str, Any] = {"py_modules": [str(d) for d in dirs], "excludes": ["__pycache__/", "*.pyc"]}
    if pip:
        env["pip"] = {"packages": [f"{n}=={v}" for n, v in sorted(pins.items())], "pip_check": False}
    return env


def worker_report(pins: Mapping[str, str]) -> dict[str, Any]:
    """On a worker: where its ``controllers`` and ``twin`` come from, their fingerprint, its versions of
    ``pins`` (None: missing) and its interpreter. Imports nothing of the project before it is asked to,
    so a worker without the shipped code reports the import error instead of failing."""
    report: dict[str, Any] = {"python": sys.executable, "version": sys.version.split()[0]}
    try:
        import ray

        report["node"] = ray.get_runtime_context().get_node_id()
    except Exception:  # outside Ray (tests)
        report["node"] = None
    try:
        import controllers
        import twin

        dirs = [Path(str(m.__file__)).resolve().parent for m in (controllers, twin)]
        report["twin_file"] = str(Path(twin.__file__).resolve())
        report["fingerprint"] = code_fingerprint(dirs)
    except Exception as e:
        report["import_error"] = f"{type(e).__name__}: {e}"[:300]
    versions: dict[str, str | None] = {}
    for name in pins:
        try:
            versions[name] = importlib.metadata.version(name)
        except importlib.metadata.PackageNotFoundError:
            versions[name] = None
    report["versions"] = versions
    return report


def mismatches(report: Mapping[str, Any], fingerprint: str, pins: Mapping[str, str]) -> list[str]:
    """What a worker's report says differs from the driver, one short line each."""
    out = []
    if report.get("import_error"):
        out.append(f"cannot import the shipped code: {report['import_error']}")
    elif report.get("fingerprint") != fingerprint:
        out.append(f"runs other code than the driver ({report.get('twin_file')})")
    for name, want in pins.items():
        got = report.get("versions", {}).get(name)
        if got != want:
            out.append(f"{name} {got or 'missing'} (the driver has {want})")
    return out
