"""The evaluation suite (twin.evaluation): suite validation, deterministic paired
trials, the metrics on hand-made traces, a tiny suite end to end on a process pool, and on a
local Ray instance (skipped without ray)."""

from __future__ import annotations

import csv
import json
import math
from dataclasses import replace
from pathlib import Path

import msgspec
import numpy as np
import pytest

from twin.errors import TwinConfigError
from twin.evaluation import (
    DEFAULT_METHODS,
    Method,
    build_scenario,
    generate_trials,
    list_suites,
    load_step_response_s,
    load_suite,
    parse_suite,
    summarise_method,
    trial_metrics,
)
from twin.evaluation.run import make_tasks, run_suite
from twin.tabular import read_csv, write_csv

BASE = {"name": "t", "trials": 4}


# -- suite validation ------------------------------------------------------------------------------
@pytest.mark.parametrize(
    ("raw", "needle"),
    [
        ({"trials": 3}, "suite name: required"),
        ({"name": "x"}, "suite trials: required"),
        ({**BASE, "trails": 3}, "suite trails: unknown key; known: axes, base"),
        ({**BASE, "mu": [1.2, 0.2]}, "suite mu: must have low <= high"),
        ({**BASE, "mu": [0.2]}, "suite mu: must be a list of length >= 2"),
        ({**BASE, "wet": {"probability": 1.5}}, "suite wet.probability: must be <= 1.0"),
        ({**BASE, "wet": {"factr": [0.5, 0.8]}}, "suite wet.factr: unknown key; known: factor"),
        ({**BASE, "wet": {"factor": [0.5, 1.3]}}, "suite wet.factor[1]: must be <= 1.0"),
        ({**BASE, "mass_step": {"increase": "lots"}}, "suite mass_step.increase: must be float"),
        ({**BASE, "shake": {"repeat": [0, 2]}}, "suite shake.repeat[0]: must be >= 1"),
        ({**BASE, "methods": [{"estimator": "magic"}]}, "methods[0].estimator: must be one of field, paper"),
        ({**BASE, "methods": [{"controller": "pid"}]}, "methods[0].controller: must be one of catch"),
        (
            {**BASE, "methods": [{"estimator": "paper", "contrller": "paper"}]},
            "methods[0].contrller: unknown key; known: controller, estimator",
        ),
        ({**BASE, "methods": [{}, {}]}, "may appear once"),
        ({**BASE, "objects": ["teapot"]}, "objects: 'teapot' is not in the catalogue"),
        ({**BASE, "base": ["no_such_scenario"]}, "base: unknown scenario 'no_such_scenario'"),
        ({**BASE, "trials": 0}, "suite trials: must be >= 1"),
        ({**BASE, "seed": -1}, "suite seed: must be >= 0"),
        ({**BASE, "event_time_s": [30, 31]}, "event_time_s: the events must end before duration_s"),
    ],
)
def test_suite_errors_name_the_key(raw: dict, needle: str) -> None:
    with pytest.raises(TwinConfigError) as e:
        parse_suite(raw)
    assert needle in str(e.value)


def test_packaged_suites_load() -> None:
    assert {"smoke", "standard"} <= set(list_suites())
    s = load_suite("standard")
    # the default methods, the recommended stack without per-object input beside it, and the true-mu
    # reference beside the oracle
    no_input = Method("field", "catch", {"grasp.contact_detection": "field"})
    assert s.trials == 40 and [m for m in s.methods[:-2] if m != no_input] == list(DEFAULT_METHODS[:-1])
    assert s.methods[-1] == DEFAULT_METHODS[-1] and no_input in s.methods
    assert (s.methods[-2].estimator, s.methods[-2].controller) == ("paper", "catch_true_mu")
    for name in ("stress", "wet_stick"):
        held = load_suite(name)
        assert held.held_out and held.tuning_seed is None and no_input in held.methods
    assert s.tuning_seed == 2026 and load_suite("smoke").tuning_seed == 1
    assert load_suite("smoke").trials <= 8
    with pytest.raises(TwinConfigError, match=r"unknown suite 'nope'; known: .*smoke"):
        load_suite("nope")


# -- trials ------------------------------------------------------------------------------------------
def test_trials_are_deterministic_and_paired() -> None:
    s = load_suite("standard")
    a, b = generate_trials(s), generate_trials(s)
    assert a == b
    assert len({t.seed for t in a}) == len(a)  # each trial its own seed
    assert generate_trials(msgspec.structs.replace(s, seed=s.seed + 1)) != a
    # a probability change does not reshuffle the other draws
    c = generate_trials(msgspec.structs.replace(s, wet=msgspec.structs.replace(s.wet, probability=0.0)))
    assert [(t.seed, t.mu, t.object, t.mass_step) for t in c] == [
        (t.seed, t.mu, t.object, t.mass_step) for t in a
    ]
    assert not any(t.wet for t in c)
    # ranges respected, and every kind of trial is there in 40
    assert all(0.2 <= t.mu <= 1.2 for t in a)
    assert any(t.wet for t in a) and any(t.mass_step for t in a) and any(t.shake for t in a)
    assert all(0.5 <= t.wet_factor <= 0.8 for t in a if t.wet)
    # every method gets the same trials
    tasks = [t for t in make_tasks(s, figures=False)]
    assert len(tasks) == s.trials * len(s.methods)
    by_method: dict[str, list] = {}
    for t in tasks:
        label = f"{t['method']['estimator']}/{t['method']['controller']} {t['method']['set']}"
        by_method.setdefault(label, []).append(t["trial"])
    assert len(by_method) == len(s.methods)
    first = next(iter(by_method.values()))
    assert all(v == first for v in by_method.values())


def test_trial_scenario_is_validated_and_has_the_events() -> None:
    s = parse_suite({**BASE, "trials": 30, "wet": {"probability": 1.0}, "mass_step": {"probability": 1.0},
                     "shake": {"probability": 1.0, "repeat": 2}})  # fmt: skip
    t = generate_trials(s)[0]
    sc = build_scenario(t, suite_name="t")
    assert sc.object == t.object and sc.seed == t.seed
    assert sc.mu(0.0) == pytest.approx(t.mu) and sc.mu(30.0) == pytest.approx(t.mu_final)
    assert sc.mass_kg(t.mass_step_onset_s) == pytest.approx(t.mass_kg)
    assert sc.mass_kg(t.mass_step_onset_s + 0.1) == pytest.approx(t.mass_final_kg)
    phases = [st.phase.value for st in sc.steps]
    assert phases[:4] == ["reach", "load", "lift", "hold"] and phases[-1] == "release"
    shake = next(st for st in sc.steps if st.phase.value == "hold" and st.moves)
    assert len(shake.moves) == 4 and shake.moves[0].offset_m[0] == pytest.approx(t.shake_amplitude_m)


# -- metrics on a hand-made trace ------------------------------------------------------------------
def _trace(fn: list[float], need: list[float], dt: float = 0.1, **extra) -> list[dict]:
    return [
        {"t_s": i * dt, "phase": "hold", "fn_n": f, "gt_min_normal_force_n": m, "gt_dropped": False,
         "mu_hat": 0.55, "gt_mu": 0.5, "gt_stick_fraction_0": 1.0, "gt_stick_fraction_1": 1.0, **extra}
        for i, (f, m) in enumerate(zip(fn, need, strict=True))
    ]  # fmt: skip


def test_load_step_response_time() -> None:
    # step at t = 1.0 s (ramp 0.1 s): the need goes 1 -> 2 N; the grip reaches 2 N at t = 1.4 s
    fn = [1.5] * 10 + [1.5, 1.6, 1.8, 1.9, 2.0, 2.1] + [2.1] * 4
    need = [1.0] * 10 + [2.0] * 10
    assert load_step_response_s(_trace(fn, need), 1.0, 0.1) == pytest.approx(0.4)
    # the grip already sufficed: answers at the onset tick
    assert load_step_response_s(_trace([3.0] * 20, need), 1.0, 0.1) == pytest.approx(0.0)
    # never reached: None; dropped before reaching: None; a level factor
    assert load_step_response_s(_trace([1.5] * 20, need), 1.0, 0.1) is None
    rows = _trace(fn, need)
    rows[12]["gt_dropped"] = True
    assert load_step_response_s(rows, 1.0, 0.1) is None
    rows = _trace([3.0] * 20, need, gt_held=False)  # not carried: a failure, not a response
    assert load_step_response_s(rows, 1.0, 0.1) is None
    assert load_step_response_s(_trace(fn, need), 1.0, 0.1, level=0.9) == pytest.approx(0.2)  # 1.8 N at 1.2 s


def test_field_reference_pools_the_true_slip_set_until_the_surface_changes() -> None:
    """The reference reads sum |f_t| / sum |f_n| over the truly slipping points, pooled since the
    true mu last moved: a tick without slipping points adds nothing, a wetting starts a new pool."""
    rows = _trace([2.0] * 20, [1.0] * 20, gt_stick_fraction_1=0.8)
    for i, r in enumerate(rows):
        r["gt_slip_points_force_n_0"], r["gt_slip_points_force_n_1"] = (0.0, 0.0) if i == 0 else (0.45, 1.0)
        if i >= 10:  # wet: mu 0.5 -> 0.3; the slipping points read 0.3 and 0.33 in turn
            r["gt_mu"] = 0.3
            r["gt_slip_points_force_n_0"] = 0.3 if i % 2 == 0 else 0.33
    m = trial_metrics(rows, {"held": True, "dropped": False, "grip_ratio_median": 2.0})
    # dry: 9 ticks at 10 % (the first has nothing to read); wet: the pool of 0.3 and 0.33 gives 0,
    # 5 %, 3.3 %, 5 %, ... (a pool kept across the wetting would stay near 30 % too high)
    wet = [abs(sum(0.3 if j % 2 == 0 else 0.33 for j in range(10, i + 1)) / (i - 9) - 0.3) / 0.3
           for i in range(10, 20)]  # fmt: skip
    assert m["mu_rel_err_slip_ring_reference_median"] == pytest.approx(float(np.median([0.1] * 9 + wet)))
    # the estimate, 0.55 throughout: 10 % dry, 83 % wet
    assert m["mu_rel_err_slip_ring_median"] == pytest.approx(float(np.median([0.1] * 10 + [0.25 / 0.3] * 10)))


def test_trial_metrics_and_summary() -> None:
    fn = [1.5] * 10 + [1.5, 1.6, 1.8, 1.9, 2.0, 2.1] + [2.1] * 4
    need = [1.0] * 10 + [2.0] * 10
    rows = _trace(fn, need)
    for r in rows[:10]:
        r["mu_ci_low"], r["mu_ci_high"] = 0.4, 0.7  # the true 0.5 inside the band
    for r in rows[10:]:
        r["gt_stick_fraction_1"] = 0.8  # a slip ring in the second half
        r["mu_hat"] = 0.5
        r["mu_ci_low"], r["mu_ci_high"] = 0.55, 0.9  # ... and below it
    for r in rows[15:]:
        r["gt_slip_load_fraction_1"] = 0.2  # the ring carries load in the last quarter
        r["mu_hat"] = 0.6
    s = parse_suite({**BASE, "mass_step": {"probability": 1.0, "ramp_s": 0.1}})
    trial = replace(generate_trials(s)[0], mass_step_onset_s=1.0)
    m = trial_metrics(rows, {"held": True, "dropped": False, "grip_ratio_median": 1.2}, trial)
    assert m["load_step_response_s"] == pytest.approx(0.4) and m["load_step_in_hold"] is True
    assert m["slip_ring_fraction"] == pytest.approx(0.5)
    assert m["mu_rel_err_slip_ring_median"] == pytest.approx(0.1)  # 5 ticks at 0, 5 at 0.2
    assert m["mu_rel_err_loaded_ring_median"] == pytest.approx(0.2)
    assert m["mu_rel_err_median"] == pytest.approx(0.1)
    assert m["grip_ratio_iqr"] is not None and m["grip_ratio_iqr"] > 0
    assert m["mu_in_band_fraction"] == pytest.approx(0.5)
    assert m["mu_below_band_fraction"] == pytest.approx(0.5)
    ok = {**m, "trial_mass_step": True, "error": ""}
    fail = {
        **m,
        "trial_mass_step": True,
        "load_step_response_s": None,
        "dropped": True,
        "held": False,
        "error": "",
    }
    err = {"error": "RuntimeError: boom"}
    summ = summarise_method("a/b", [ok, fail, err])
    assert summ["trials"] == 2 and summ["errors"] == 1
    assert summ["drop_rate"] == 0.5 and summ["held_rate"] == 0.5
    assert summ["load_steps"] == 2 and summ["load_step_failures"] == 1
    assert summ["load_step_response_median_s"] == pytest.approx(0.4)
    assert summ["mu_below_band_fraction"] == pytest.approx(0.5)


def test_resolution_limited_holds_are_told_apart() -> None:
    """A hold whose next looser gripper count gave less than the least holding force measures
    the gripper's resolution: such a trial is counted, and left out of the unlimited ratio."""
    rows = _trace([2.0] * 20, [1.0] * 20)
    for i, r in enumerate(rows):
        r["pos_cmd"] = 100 if i < 4 else 101  # count 100 was visited at 2.0 N as well
    for r in rows[:4]:
        r["phase"] = "reach"  # the hold rests on count 101
    rows[0]["pos_cmd"], rows[0]["fn_n"] = 98, 0.0
    rows[1]["pos_cmd"], rows[1]["fn_n"] = 99, 0.4  # 0.4 N < the 1 N needed: count 99 cannot hold
    free = trial_metrics(rows, {"held": True, "dropped": False, "grip_ratio_median": 2.0})
    assert free["resolution_limited_fraction"] == 0.0  # count 100 would have held (2 N > 1 N)
    rows[2]["fn_n"] = rows[3]["fn_n"] = 0.5  # now count 100 holds only 0.5 N
    limited = trial_metrics(rows, {"held": True, "dropped": False, "grip_ratio_median": 8.0})
    assert limited["resolution_limited_fraction"] == 1.0
    rows[2]["pos_cmd"] = rows[3]["pos_cmd"] = 99  # the next count looser (100) was never visited:
    unknown = trial_metrics(rows, {"held": True, "dropped": False, "grip_ratio_median": 8.0})
    assert unknown["resolution_limited_fraction"] == 0.0  # it might have held: not limited
    summ = summarise_method("a/b", [{**limited, "error": ""}, {**free, "error": ""}])
    assert summ["resolution_limited_trials"] == 1
    assert summ["grip_ratio_median_held"] == pytest.approx(5.0)
    assert summ["grip_ratio_median_held_unlimited"] == pytest.approx(2.0)
    assert summ["grip_ratio_floor_median"] == pytest.approx(0.5 * (8.0 + 1.0))  # limited 8.0, free 1.0


def test_trials_csv_reads_back_typed(tmp_path: Path) -> None:
    rows = [
        {"method": "a/b", "held": True, "grip_ratio_median": 1.25, "error": None},
        {"method": "a/b", "held": False, "grip_ratio_median": None, "error": "RuntimeError: x"},
    ]
    write_csv(rows, tmp_path / "t.csv")
    assert read_csv(tmp_path / "t.csv") == rows


# -- end to end ----------------------------------------------------------------------------------------
TINY = {
    "name": "tiny",
    "seed": 3,
    "trials": 2,
    "methods": [
        {"estimator": "paper", "controller": "paper"},
        {"estimator": "paper", "controller": "fixed_force"},
    ],
    "base": ["pick_cup"],
    "objects": ["cup", "kiwifruit"],
    "mass_step": {"probability": 1.0},
    "event_time_s": [6.5, 6.6],
    "hold_s": 3.0,
    "shake": {"probability": 0.0},
    "duration_s": 12,
    "figures": ["cup_watering"],
}


def test_tiny_suite_end_to_end_on_a_process_pool(tmp_path: Path) -> None:
    suite = parse_suite(TINY)
    res = run_suite(suite, out=tmp_path, workers=2, progress=False)
    assert res.meta["executor"] == "process_pool" and res.meta["errors"] == []
    names = {p.name for p in res.files}
    assert names == {"trials.csv", "summary.json", "summary.md", "fig_cup_watering.png",
                     "outcome_vs_mu.png", "outcome_vs_load.png"}  # fmt: skip
    for p in res.files:
        assert p.stat().st_size > 0
    rows = list(csv.DictReader((tmp_path / "trials.csv").open()))
    assert len(rows) == 4
    assert {r["method"] for r in rows} == {"paper/paper", "paper/fixed_force"}
    assert [r["trial_index"] for r in rows] == ["0", "0", "1", "1"]  # paired, trial-major
    for r in rows:
        assert r["held"] in ("True", "False") and r["error"] == ""
    summary = json.loads((tmp_path / "summary.json").read_text())
    assert [m["method"] for m in summary["methods"]] == ["paper/paper", "paper/fixed_force"]
    for m in summary["methods"]:
        assert m["trials"] == 2 and m["load_steps"] + m["load_steps_outside_hold"] == 2
        assert 0.0 <= m["drop_rate"] <= 1.0
    md = (tmp_path / "summary.md").read_text()
    assert "| paper/fixed_force | 2 |" in md


def test_a_warm_worker_gives_the_results_of_a_fresh_one() -> None:
    """A worker keeps its twin between tasks (the object replaced in the same PyBullet world); a
    task run after others of other objects and methods gives what it gives in a fresh process."""
    from twin.evaluation import execute

    tasks = make_tasks(load_suite("standard"), figures=False)
    task = tasks[9]
    execute._WARM.clear()
    fresh = execute.run_task(task)
    world = execute._WARM["sim"].world
    for other in (tasks[3], tasks[20]):
        assert execute.run_task(other)["error"] == ""
    warm = execute.run_task(task)
    assert execute._WARM["sim"].world is world  # one world for all four tasks
    assert fresh["error"] == warm["error"] == ""
    a, b = fresh["metrics"], warm["metrics"]
    a.pop("wall_time_s"), b.pop("wall_time_s")
    assert a.keys() == b.keys()
    for k in a:
        assert a[k] == b[k] or (isinstance(a[k], float) and math.isnan(a[k]) and math.isnan(b[k])), k


def test_cli_registers_evaluate() -> None:
    from twin.cli import build_parser

    args = build_parser().parse_args(["evaluate", "--suite", "smoke", "--workers", "2", "--ray", "local"])
    assert args.workers == 2 and args.ray == "local" and args.func.__name__ == "cmd_evaluate"


def test_cli_bad_suite_is_an_error(capsys: pytest.CaptureFixture[str]) -> None:
    from twin.cli import main

    assert main(["evaluate", "--suite", "no_such_suite", "-q"]) == 2
    assert "unknown suite 'no_such_suite'" in capsys.readouterr().err


def test_tiny_suite_on_a_local_ray_instance(tmp_path: Path) -> None:
    pytest.importorskip("ray", reason="ray not installed (optional extra: pip install -e '.[ray]')")
    suite = msgspec.structs.replace(parse_suite({**TINY, "figures": []}), methods=DEFAULT_METHODS[:1])
    try:
        res = run_suite(suite, out=tmp_path, workers=2, ray_address="local", figures=False, progress=False)
    except Exception as e:  # pragma: no cover - machine-specific
        if "could not start" in str(e):
            pytest.skip(f"a local Ray instance cannot start here: {e}")
        raise
    assert res.meta["executor"] == "ray:local" and res.meta["errors"] == []
    rows = list(csv.DictReader((tmp_path / "trials.csv").open()))
    assert len(rows) == 2 and all(not math.isnan(float(r["sim_time_s"])) for r in rows)


def test_parameter_axes_run_each_value_and_the_table_shows_it(tmp_path: Path) -> None:
    from twin.evaluation.suite import build_scenario, generate_trials

    suite = parse_suite({**TINY, "trials": 1, "figures": [],
                         "methods": [{"estimator": "paper", "controller": "paper"},
                                     {"estimator": "paper", "controller": "oracle"}],
                         "axes": {"grasp.cf_target": [0.2, 0.35]}})  # fmt: skip
    labels = [m.label for m in suite.methods]
    # the truth reference is not expanded: it is the yardstick of every value
    assert labels == ["paper/paper grasp.cf_target=0.2", "paper/paper grasp.cf_target=0.35", "paper/oracle"]
    trial = generate_trials(suite)[0]
    assert build_scenario(trial, overrides=[("grasp.cf_target", 0.35)]).grasp_config(0.01).cf_target == 0.35
    res = run_suite(suite, out=tmp_path, workers=1, progress=False, figures=False)
    assert res.meta["errors"] == []
    md = (tmp_path / "summary.md").read_text()
    for value in ("0.2", "0.35"):
        assert f"| paper/paper grasp.cf_target={value} | 1 |" in md
    rows = {r["method"]: r for r in csv.DictReader((tmp_path / "trials.csv").open())}
    peak = [float(rows[lab]["peak_normal_force_n"]) for lab in labels[:2]]
    assert peak[0] != peak[1]  # the value reached the run
    with pytest.raises(TwinConfigError, match="axes"):
        parse_suite({**TINY, "axes": {"grasp.cf_target": list(range(17))}})
