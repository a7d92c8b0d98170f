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
    from twin.estimators import CONTROLLERS, register_controller

    register_controller("probe_controller", CONTROLLERS["paper"])
    try:
        assert main(["run", "--help"]) == 0
        text = " ".join(capsys.readouterr().out.split())
    finally:
        CONTROLLERS.pop("probe_controller")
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
