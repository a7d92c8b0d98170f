"""Your own controller by name (twin.plugins): --plugin on every command and in the evaluation's workers,
an installed package's entry point, twin.api.evaluate, and clear one-line refusals where a name cannot
reach a worker or a replay."""

from __future__ import annotations

import json
import os
import subprocess
import sys
import textwrap
from pathlib import Path

import pytest
import yaml

from twin.cli import main

ROOT = Path(__file__).resolve().parents[1]

PLUGIN = '''
from controllers import GraspController
from twin.estimators import register_controller


class Floor(GraspController):
    """The paper's controller that never opens below the grip it loaded with."""


register_controller("{name}", lambda scenario, cfg: Floor(cfg))
'''

TINY_SUITE = {
    "name": "tiny_plugin", "trials": 1, "seed": 3, "base": ["pick_cup"], "objects": ["cup"],
    "mu": [0.6, 0.6], "wet": {"probability": 0.0}, "mass_step": {"probability": 0.0},
    "shake": {"probability": 0.0}, "hold_s": 1.0, "event_time_s": [3.0, 3.0], "duration_s": 8, "figures": [],
}  # fmt: skip


def _plugin(tmp_path: Path, module: str, name: str) -> None:
    (tmp_path / f"{module}.py").write_text(PLUGIN.format(name=name))


def _env(tmp_path: Path) -> dict[str, str]:
    return {**os.environ, "PYTHONPATH": os.pathsep.join([str(tmp_path), str(ROOT)])}


def test_a_plugin_module_gives_every_command_its_controller(tmp_path: Path, monkeypatch) -> None:
    _plugin(tmp_path, "floor_plugin", "floor")
    monkeypatch.chdir(tmp_path)  # a module beside the user is found
    out, rec = tmp_path / "s.json", tmp_path / "r.mcap"
    common = ["--scenario", "pick_cup", "--fast", "--headless", "--duration", "2", "-q"]
    assert main(["run", "--plugin", "floor_plugin", "--controller", "floor", *common, "--summary", str(out),
                 "--record", str(rec)]) == 0  # fmt: skip
    s = json.loads(out.read_text())
    assert s["controller"] == "floor" and s["estimator"] == "field"  # the recommended stack's estimator
    assert main(["--plugin", "floor_plugin", "replay", str(rec), "-q"]) == 0  # before the command, too
    path = tmp_path / "suite.yaml"
    path.write_text(
        yaml.safe_dump({**TINY_SUITE, "methods": [{"estimator": "paper", "controller": "floor"}]})
    )
    assert main(["evaluate", "--suite", str(path), "--plugin", "floor_plugin", "--workers", "2", "-q",
                 "--out", str(tmp_path / "eval")]) == 0  # fmt: skip
    rows = (tmp_path / "eval" / "trials.csv").read_text()
    assert "paper/floor" in rows and "not registered" not in rows


def test_unknown_names_and_missing_plugins_are_one_line_errors(tmp_path: Path, capsys) -> None:
    assert main(["run", "--controller", "no_such_controller", "-q"]) == 2
    err = capsys.readouterr().err
    assert "unknown controller 'no_such_controller'" in err and "--plugin" in err and err.count("\n") == 1
    assert main(["run", "--plugin", "no_such_module_here", "-q"]) == 2
    assert "cannot import it" in capsys.readouterr().err


def test_replay_names_the_recorded_controller_it_cannot_find(tmp_path: Path) -> None:
    _plugin(tmp_path, "floor_plugin2", "floor2")
    rec = tmp_path / "r.mcap"
    env = _env(tmp_path)
    run = [sys.executable, "-m", "twin", "run", "--plugin", "floor_plugin2", "--controller", "floor2",
           "--scenario", "pick_cup", "--fast", "--headless", "--duration", "1", "-q",
           "--record", str(rec)]  # fmt: skip
    assert subprocess.run(run, env=env, capture_output=True, timeout=120).returncode == 0
    r = subprocess.run([sys.executable, "-m", "twin", "replay", str(rec), "-q"], env=env, capture_output=True,
                       text=True, timeout=120)  # fmt: skip
    assert r.returncode == 2
    assert "was recorded with the controller 'floor2'" in r.stderr and "--plugin MODULE" in r.stderr


def test_an_installed_packages_entry_point_is_loaded_by_every_command(tmp_path: Path) -> None:
    _plugin(tmp_path, "lab_grippers", "lab_floor")
    dist = tmp_path / "lab_grippers-1.0.dist-info"
    dist.mkdir()
    (dist / "METADATA").write_text("Metadata-Version: 2.1\nName: lab-grippers\nVersion: 1.0\n")
    (dist / "entry_points.txt").write_text("[gentle_grasp.plugins]\nfloor = lab_grippers\n")
    r = subprocess.run([sys.executable, "-m", "twin", "list"], env=_env(tmp_path), capture_output=True,
                       text=True, timeout=120)  # fmt: skip
    assert r.returncode == 0 and "lab_floor" in r.stdout


def test_evaluate_refuses_a_controller_its_workers_cannot_see(tmp_path: Path) -> None:
    from msgspec.structs import replace

    from twin.api import evaluate, register_controller
    from twin.errors import TwinError
    from twin.evaluation.suite import Method, parse_suite

    register_controller("only_in_this_process", lambda scenario, cfg: None)  # type: ignore[arg-type,return-value]
    suite = replace(parse_suite(TINY_SUITE), methods=(Method("paper", "only_in_this_process"),))
    with pytest.raises(TwinError, match=r"only_in_this_process.*not registered in the evaluation's worker"):
        evaluate(suite, workers=2)


def test_a_script_without_its_main_guard_gets_one_line_not_a_pool_traceback(tmp_path: Path) -> None:
    script = tmp_path / "unguarded.py"
    script.write_text(
        textwrap.dedent("""
        from twin.api import evaluate
        from twin.errors import TwinError
        try:
            evaluate("smoke", trials=1, workers=2)
        except TwinError as e:
            print(f"error: {e}")
            raise SystemExit(2)
    """)
    )
    r = subprocess.run([sys.executable, str(script)], env=_env(tmp_path), cwd=tmp_path, capture_output=True,
                       text=True, timeout=300)  # fmt: skip
    assert r.returncode == 2, r.stderr[-2000:]
    assert "needs its `if __name__ == '__main__':` guard" in r.stdout
