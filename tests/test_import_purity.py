"""controllers/ is pure: importing it pulls in no simulator, GUI or twin code."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]

BLOCKER = r"""
import importlib.abc, sys
BLOCKED = ("pybullet", "pybullet_data", "viser", "twin", "playwright", "rtde_control", "rtde_receive",
           "PyTac3D")
class Block(importlib.abc.MetaPathFinder):
    def find_spec(self, name, path=None, target=None):
        if name.split(".")[0] in BLOCKED:
            raise ImportError(f"controllers imported {name}")
        return None
sys.meta_path.insert(0, Block())
import pkgutil, importlib, controllers
for m in pkgutil.walk_packages(controllers.__path__, "controllers."):
    importlib.import_module(m.name)
leaked = sorted(n for n in sys.modules if n.split(".")[0] in BLOCKED)
assert not leaked, leaked
print("ok", len([n for n in sys.modules if n.startswith("controllers")]))
"""


def test_controllers_imports_without_pybullet_viser_or_twin():
    r = subprocess.run([sys.executable, "-c", BLOCKER], cwd=ROOT, capture_output=True, text=True, timeout=60)
    assert r.returncode == 0, r.stderr
    assert r.stdout.startswith("ok")


def test_controllers_source_never_names_twin():
    for path in (ROOT / "controllers").rglob("*.py"):
        text = path.read_text()
        assert "import twin" not in text and "from twin" not in text, path
        assert "pybullet" not in text.replace("no pybullet", ""), path


CORE = ("twin.backend", "twin.runner", "twin.sequencer", "twin.scenario", "twin.estimators", "twin.objects",
        "twin.recording", "twin.backend_check")  # fmt: skip
CORE_BLOCKER = r"""
import importlib.abc, sys
BLOCKED = ("viser", "pybullet", "pybullet_data", "playwright", "matplotlib", "ray", "twin.cli",
           "twin.cliargs", "twin.dashboard", "twin.evaluation.run", "twin.sim", "twin.real")
class Block(importlib.abc.MetaPathFinder):
    def find_spec(self, name, path=None, target=None):
        if any(name == b or name.startswith(b + ".") for b in BLOCKED):
            raise ImportError(f"the core imported {name}")
        return None
sys.meta_path.insert(0, Block())
import importlib
for m in sys.argv[1:]:
    importlib.import_module(m)
print("ok")
"""


def test_the_core_imports_without_the_cli_the_dashboard_the_tools_or_a_backend():
    """Backend interface, runner, sequencer, scenarios, estimators, recording: no viser, plotting,
    Ray, CLI (argparse: scipy imports it for its own tests, so the core's sources are checked) or
    backend implementation (those import the core, never the reverse)."""
    r = subprocess.run(
        [sys.executable, "-c", CORE_BLOCKER, *CORE], cwd=ROOT, capture_output=True, text=True, timeout=60
    )
    assert r.returncode == 0, r.stderr
    assert r.stdout.startswith("ok")
    for name in CORE:
        path = ROOT / (name.replace(".", "/") + ".py")
        files = [path] if path.exists() else sorted((ROOT / name.replace(".", "/")).glob("*.py"))
        for f in files:
            assert "import argparse" not in f.read_text(), f


def test_the_helper_processes_import_no_simulator_and_the_driver_no_emulator():
    """The UR controller's process and the ur_rtde driver's start fast and small: no pybullet, viser or
    twin.sim; the driver (part of the rig) no emulator either."""
    code = (
        "import sys, twin.emulators.ur_process, twin.real.ur_rtde_driver\n"
        "bad = sorted(n for n in sys.modules\n"
        "             if n.split('.')[0] in ('pybullet', 'viser') or n.startswith('twin.sim'))\n"
        "assert not bad, bad\n"
    )
    r = subprocess.run([sys.executable, "-c", code], cwd=ROOT, capture_output=True, text=True, timeout=60)
    assert r.returncode == 0, r.stderr
    code = (
        "import sys, twin.real.ur_rtde_driver, twin.real.arm_channel\n"
        "bad = sorted(n for n in sys.modules\n"
        "             if n.startswith('twin.emulators') or n.split('.')[0] == 'pybullet')\n"
        "assert not bad, bad\n"
    )
    r = subprocess.run([sys.executable, "-c", code], cwd=ROOT, capture_output=True, text=True, timeout=60)
    assert r.returncode == 0, r.stderr
