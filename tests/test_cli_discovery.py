"""The command line tells its user what it takes: --version, the registered names in --help, and
--set KEY=VALUE overrides checked as the scenario file is (and kept in a recording for its replay)."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from twin.cli import main, version
from twin.scenario import load_scenario


def test_version(capsys) -> None:
    assert main(["--version"]) == 0
    out = capsys.readouterr().out.strip()
    assert out == f"gentle-grasp {version()}" and out.split()[1][0].isdigit()


def test_help_lists_the_registered_names(capsys) -> None:
    from twin.estimators import CONTROLLERS, register_controller, unregister_controller

    register_controller("probe_controller", CONTROLLERS["paper"].factory)
    try:
        assert main(["run", "--help"]) == 0
        text = " ".join(capsys.readouterr().out.split())
    finally:
        unregister_controller("probe_controller")
    for name in ("cup_watering", "shake", "field", "paper", "catch", "probe_controller"):
        assert name in text


def test_set_overrides_are_checked_like_the_file() -> None:
    sc = load_scenario("pick_cup", [("grasp.cf_target", 0.4), ("mu", 0.6), ("steps.0.timeout_s", 9.0)])
    assert sc.grasp_config(0.01).cf_target == 0.4 and sc.mu.values == (0.6,)
    base = load_scenario("pick_cup")
    assert base.grasp_config(0.01).cf_target != 0.4  # the packaged file is not changed


@pytest.mark.parametrize(
    ("arg", "message"),
    [
        ("grasp.cf_target=7", "cf_target must be in (0, 1)"),
        ("steps.99.x=1", "the scenario has no steps.99 to set"),
        ("mu=[1,2", "not valid YAML"),
        ("=3", "expected KEY=VALUE"),
        ("no_such_key=1", "no_such_key"),
    ],
)
def test_a_bad_override_is_one_line_and_exit_2(arg: str, message: str, capsys) -> None:
    rc = main(["run", "--scenario", "pick_cup", "--fast", "--headless", "--set", arg, "-q"])
    err = capsys.readouterr().err.strip()
    assert rc == 2 and message in err and "\n" not in err


def test_a_recording_keeps_its_overrides_for_the_replay(tmp_path: Path) -> None:
    rec, s1, s2 = tmp_path / "r.mcap", tmp_path / "s1.json", tmp_path / "s2.json"
    common = ["--scenario", "pick_cup", "--fast", "--headless", "--duration", "3", "-q"]
    assert (
        main(["run", *common, "--set", "grasp.cf_target=0.4", "--record", str(rec), "--summary", str(s1)])
        == 0
    )
    assert main(["replay", str(rec), "--summary", str(s2), "-q"]) == 0
    r = json.loads(s2.read_text())["replay"]
    # the paper model's cf_target follows the grasp's: mu-hat is bit-exact only with the same override
    assert r["ticks_compared"] > 50 and r["mu_hat_exact_ticks"] == r["ticks_compared"]


def test_replay_on_the_dashboard_stays_bit_exact(tmp_path: Path, capsys) -> None:
    rec, out = tmp_path / "r.mcap", tmp_path / "s.json"
    run = ["run", "--scenario", "pick_cup", "--fast", "--headless", "--duration", "2"]
    assert main([*run, "--record", str(rec), "-q"]) == 0
    replay = ["replay", str(rec), "--dashboard", "--port", "0", "--fast"]
    assert main([*replay, "--summary", str(out), "-q"]) == 0
    assert "dashboard: http://" in capsys.readouterr().err  # banners on stderr, stdout the summary
    r = json.loads(out.read_text())["replay"]
    assert r["ticks_compared"] > 30 and r["mu_hat_exact_ticks"] == r["ticks_compared"]


def test_live_views_wait_for_a_viewer_until_ctrl_c(tmp_path: Path) -> None:
    """`replay --dashboard --loop` replays until Ctrl-C (and --linger keeps the page up afterwards);
    `run --foxglove --linger` keeps the Foxglove view up after the run. Both end cleanly on SIGINT,
    stdout the summary only."""
    import importlib.util
    import signal
    import subprocess
    import sys
    import time

    rec = tmp_path / "r.mcap"
    assert main(["run", "--scenario", "pick_cup", "--fast", "--headless", "--duration", "1", "--record",
                 str(rec), "-q"]) == 0  # fmt: skip
    cmds = [["replay", str(rec), "--dashboard", "--port", "0", "--fast", "--loop"],
            ["replay", str(rec), "--dashboard", "--port", "0", "--fast", "--linger"]]  # fmt: skip
    if importlib.util.find_spec("foxglove") is not None:
        cmds.append(["run", "--scenario", "pick_cup", "--fast", "--headless", "--duration", "1",
                     "--foxglove", "0", "--linger"])  # fmt: skip
    for cmd in cmds:
        p = subprocess.Popen([sys.executable, "-m", "twin", *cmd], stdout=subprocess.PIPE,
                             stderr=subprocess.PIPE, text=True,  # Ctrl-C even when the tests ignore it
                             preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL))  # fmt: skip
        time.sleep(6.0)  # well past the one-second run or replay: it is still up
        assert p.poll() is None, (cmd, p.communicate())
        p.send_signal(signal.SIGINT)
        out, err = p.communicate(timeout=30)
        assert p.returncode == 0, (cmd, err[-1500:])
        summary = json.loads(out)  # stdout: the summary alone
        assert summary["scenario"] == "pick_cup"
        assert "still" in err or "--loop" in cmd, err[-500:]
    assert main(["replay", str(rec), "--loop", "-q"]) == 2  # without the dashboard: nothing to keep up


def test_a_quiet_terminal_and_a_summary_on_stdout_that_equals_the_file(tmp_path: Path) -> None:
    """stdout is the --summary file's JSON, counters and events included, with no float noise; stderr
    has no pybullet banner; list names the suites; --gui without a display is one line."""
    import subprocess
    import sys

    out = tmp_path / "s.json"
    env = {k: v for k, v in __import__("os").environ.items() if k not in ("DISPLAY", "WAYLAND_DISPLAY")}
    r = subprocess.run([sys.executable, "-m", "twin", "run", "--scenario", "shake", "--fast", "--headless",
                        "--duration", "1", "--summary", str(out)], capture_output=True, text=True,
                       timeout=120, env=env)  # fmt: skip
    assert r.returncode == 0 and "pybullet build time" not in r.stderr + r.stdout
    printed, written = json.loads(r.stdout), json.loads(out.read_text())
    assert printed == written and {"counters", "events"} <= set(printed)
    assert printed["control_rate_hz"] == 30.0 and printed["estimator"] == "field"  # the recommended stack
    r = subprocess.run([sys.executable, "-m", "twin", "list"], capture_output=True, text=True, timeout=60)
    assert (
        "suites:      smoke (tuning), standard (tuning), stress (held out), wet_stick (held out)" in r.stdout
    )
    assert r.stderr == ""
    r = subprocess.run([sys.executable, "-m", "twin", "run", "--gui", "--duration", "1"], capture_output=True,
                       text=True, timeout=60, env=env)  # fmt: skip
    assert r.returncode == 2 and r.stderr.strip().count("\n") == 0 and "needs a display" in r.stderr


def test_the_evaluation_table_fits_an_80_column_terminal() -> None:
    from twin.evaluation.report import terminal_table

    tail = {"median": 2.35, "geomean": 2.31, "p90": 6.3, "max": 28.8}
    rows = [{"method": "field/catch grasp.contact_detection=field", "trials": 160, "held_rate": 0.99,
             "drops_beyond_oracle": 2, **{f"grip_ratio_vs_oracle_{k}": v for k, v in tail.items()}},
            {"method": "paper/paper", "trials": 160}]  # fmt: skip
    text = terminal_table(rows)
    assert max(len(line) for line in text.splitlines()) <= 80
    assert "field/catch grasp.contact_~" in text and "2.35  2.31   6.3  28.8" in text


def test_the_paper_stack_is_one_flag_away(tmp_path: Path) -> None:
    out = tmp_path / "s.json"
    rc = main(["run", "--scenario", "pick_cup", "--fast", "--headless", "--duration", "1", "--stack", "paper",
               "--summary", str(out), "-q"])  # fmt: skip
    s = json.loads(out.read_text())
    assert rc == 0 and (s["estimator"], s["controller"]) == ("paper", "paper")
    # an explicit name wins over the preset
    rc = main(["run", "--scenario", "pick_cup", "--fast", "--headless", "--duration", "1", "--stack", "paper",
               "--controller", "catch", "--summary", str(out), "-q"])  # fmt: skip
    s = json.loads(out.read_text())
    assert rc == 0 and (s["estimator"], s["controller"]) == ("paper", "catch")


def test_names_are_refused_before_the_simulator_loads_and_the_rig_offers_no_truth_controller() -> None:
    import subprocess
    import sys

    probe = (
        "import sys\nfrom twin.cli import main\n"
        "try:\n    rc = main(sys.argv[1:])\nexcept SystemExit as e:\n    rc = e.code\n"
        "print(rc, 'pybullet' in sys.modules)\n"
    )
    r = subprocess.run([sys.executable, "-c", probe, "run", "--estimator", "nope"], capture_output=True,
                       text=True, timeout=60)  # fmt: skip
    assert r.stdout.split() == ["2", "False"]
    err = [line for line in r.stderr.splitlines() if line.strip() and not line.startswith("usage")]
    assert len(err) == 1 and "nope" in err[0], r.stderr
    r = subprocess.run([sys.executable, "-m", "twin", "rig", "--help"], capture_output=True, text=True,
                       timeout=60)  # fmt: skip
    text = " ".join(r.stdout.split())
    assert r.returncode == 0 and "catch" in text
    assert "oracle" not in text and "catch_true_mu" not in text
    r = subprocess.run([sys.executable, "-m", "twin", "rig", "--controller", "oracle"], capture_output=True,
                       text=True, timeout=60)  # fmt: skip
    assert r.returncode == 2 and "oracle" in r.stderr


def test_setup_installs_only_when_an_extra_is_new(tmp_path: Path) -> None:
    """scripts/setup.sh against a stand-in interpreter that logs what it is asked: one marker knows the
    extras installed, so a request for fewer installs nothing and a new one installs the union."""
    import shutil
    import subprocess

    root = Path(__file__).resolve().parents[1]
    (tmp_path / "scripts").mkdir()
    for name in ("scripts/setup.sh", "pyproject.toml", "setup.py"):
        shutil.copy(root / name, tmp_path / name)
    log = tmp_path / "calls.log"
    bin_dir = tmp_path / ".venv" / "bin"
    bin_dir.mkdir(parents=True)
    (bin_dir / "python").write_text(f'#!/bin/sh\necho "$*" >> {log}\n')
    (bin_dir / "python").chmod(0o755)

    def setup(*extras: str) -> list[str]:
        log.write_text("")
        subprocess.run(["bash", "scripts/setup.sh", *extras], cwd=tmp_path, check=True, capture_output=True,
                       timeout=60)  # fmt: skip
        return [line for line in log.read_text().splitlines() if line.startswith("-m pip install -q -e")]

    assert setup("hardware", "ray") == ["-m pip install -q -e .[dev,hardware,ray]"]
    assert setup() == [] and setup("ray") == []  # sim.sh after test.sh: nothing to install
    assert setup("foxglove") == ["-m pip install -q -e .[dev,foxglove,hardware,ray]"]
    marker = (tmp_path / ".venv" / ".installed").read_text().split()
    assert marker[1:] == ["dev", "foxglove", "hardware", "ray"]
