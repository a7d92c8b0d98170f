"""The evaluation on a two-node Ray cluster on this host whose worker node cannot import the project: its
Python is a virtualenv of its own that sees the dependencies (a ``.pth`` line to this environment's
site-packages, whose own ``.pth`` files, the project's editable install among them, are not processed)
but not ``controllers`` or ``twin``. The head has no CPUs, so every task runs on that node: the suite
runs only because the driver ships its code, and the node's check says it imported exactly that code.
Skipped without the ray extra."""

from __future__ import annotations

import json
import os
import signal
import socket
import subprocess
import sys
import sysconfig
import time
from pathlib import Path

import pytest

pytest.importorskip("ray", reason="ray not installed (optional extra: pip install -e '.[ray]')")

SUITE = """\
name: two_nodes
seed: 5
trials: 2
methods:
  - {estimator: paper, controller: paper}
base: [pick_cup]
objects: [cup, kiwifruit]
wet: {probability: 0.0}
mass_step: {probability: 0.0}
shake: {probability: 0.0}
event_time_s: [3.0, 3.5]
hold_s: 2.0
duration_s: 10
figures: []
"""


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def _kill_processes_mentioning(tag: str) -> None:
    """Ray's daemons of this cluster (``ray stop`` would stop every Ray cluster on the host)."""
    for pid in os.listdir("/proc"):
        if not pid.isdigit() or int(pid) == os.getpid():
            continue
        try:
            cmd = Path(f"/proc/{pid}/cmdline").read_bytes()
        except OSError:
            continue
        if tag.encode() in cmd:
            try:
                os.kill(int(pid), signal.SIGKILL)
            except OSError:
                pass


def _env() -> dict[str, str]:
    env = {k: v for k, v in os.environ.items() if k not in ("PYTHONPATH", "RAY_ADDRESS")}
    env["RAY_USAGE_STATS_ENABLED"] = "0"
    return env


@pytest.fixture(scope="module")
def cluster(tmp_path_factory: pytest.TempPathFactory):
    base = tmp_path_factory.mktemp("ray_cluster")
    worker_python = base / "wv" / "bin" / "python"
    subprocess.run([getattr(sys, "_base_executable", sys.executable), "-m", "venv", "--without-pip",
                    str(base / "wv")], check=True)  # fmt: skip
    site = next((base / "wv" / "lib").glob("python3*/site-packages"))
    paths = dict.fromkeys([sysconfig.get_paths()["purelib"], sysconfig.get_paths()["platlib"]])
    (site / "deps.pth").write_text("\n".join(paths) + "\n")
    probe = "import importlib.util as u, ray, numpy; print(u.find_spec('twin'), u.find_spec('controllers'))"
    out = subprocess.run([str(worker_python), "-c", probe], cwd="/tmp", env=_env(), capture_output=True,
                         text=True, check=True).stdout.split()  # fmt: skip
    assert out == ["None", "None"], out  # the node's Python has the dependencies, not the project
    tag = f"/tmp/rc{os.getpid()}"  # short: Ray's socket paths must stay under 107 characters
    port = _free_port()
    common = ["--disable-usage-stats", "--object-store-memory=80000000", "--node-ip-address=127.0.0.1"]
    try:
        subprocess.run([sys.executable, "-m", "ray.scripts.scripts", "start", "--head", f"--port={port}",
                        "--num-cpus=0", "--include-dashboard=false", f"--temp-dir={tag}h", *common],
                       cwd="/tmp", env=_env(), check=True, capture_output=True, timeout=120)  # fmt: skip
        subprocess.run([str(worker_python), "-m", "ray.scripts.scripts", "start",
                        f"--address=127.0.0.1:{port}", "--num-cpus=2", f"--temp-dir={tag}w", *common],
                       cwd="/tmp", env=_env(), check=True, capture_output=True, timeout=120)  # fmt: skip
    except subprocess.CalledProcessError as e:  # pragma: no cover - machine-specific
        _kill_processes_mentioning(tag)
        pytest.skip(f"a two-node Ray cluster cannot start here: {e.stderr.decode()[-300:]}")
    yield f"127.0.0.1:{port}", str(worker_python), base
    _kill_processes_mentioning(tag)
    time.sleep(1.0)


def _evaluate(address: str, base: Path, out: str) -> subprocess.CompletedProcess[str]:
    suite = base / "two_nodes.yaml"
    suite.write_text(SUITE)
    cmd = [sys.executable, "-m", "twin", "evaluate", "--suite", str(suite), "--ray", address, "--no-figures",
           "--out", str(base / out), "-q"]  # fmt: skip
    return subprocess.run(cmd, cwd="/tmp", env=_env(), capture_output=True, text=True, timeout=600)


def test_the_suite_runs_on_a_node_that_has_only_the_shipped_code(cluster) -> None:
    address, worker_python, base = cluster
    r = _evaluate(address, base, "out")
    assert r.returncode == 0, r.stderr[-2000:]
    summary = json.loads((base / "out" / "summary.json").read_text())
    meta = summary["meta"]
    assert meta["errors"] == [] and meta["executor"] == f"ray:{address}"
    nodes = meta["ray_nodes"]
    assert len(nodes) == 1  # the head has no CPUs
    (node,) = nodes
    assert node["python"] == worker_python and node["problems"] == []
    assert "runtime_resources" in node["twin_file"]  # the shipped package, not this checkout
    rows = (base / "out" / "trials.csv").read_text().splitlines()
    assert len(rows) == 1 + 2  # a header and the two trials


def test_a_node_with_other_dependency_versions_is_refused_before_any_trial(cluster, monkeypatch) -> None:
    """The driver's pins against the node's: one that differs stops the evaluation with both versions."""
    import ray

    from twin.errors import TwinError
    from twin.evaluation import execute, ray_env

    address = cluster[0]
    real = ray_env.dependency_pins
    monkeypatch.setattr(ray_env, "dependency_pins", lambda: {**real(), "numpy": "0.0.1"})
    ran: list[dict] = []
    try:
        with pytest.raises(TwinError, match=r"numpy .* \(the driver has 0\.0\.1\)"):
            execute.run_ray([{"kind": "never"}], address=address, on_result=ran.append)
    finally:
        if ray.is_initialized():
            ray.shutdown()
    assert ran == []
