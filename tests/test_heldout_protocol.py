"""The held-out evaluation protocol: the stress suite, ``--seeds`` (one run per master seed and a
pooled summary), the pairing of every method with the ground-truth oracle on the same trial,
and the summary table's columns."""

from __future__ import annotations

import json
from pathlib import Path

import pytest
import yaml
from test_evaluate import TINY as EVAL_TINY

from twin.errors import TwinConfigError
from twin.evaluation import DEFAULT_METHODS, Method, build_scenario, generate_trials, load_suite, parse_suite
from twin.evaluation.report import MD_COLUMN_TITLES, drop_interval, markdown_table, seeds_caption
from twin.evaluation.run import pair_with_oracle, run_suite

ORACLE = Method("paper", "oracle")


# -- the suites ------------------------------------------------------------------------------------
def test_every_packaged_suite_runs_the_oracle() -> None:
    assert ORACLE in DEFAULT_METHODS
    for name in ("smoke", "standard", "stress"):
        assert ORACLE in load_suite(name).methods, name


def test_stress_suite_is_a_harsher_held_out_distribution() -> None:
    std, st = load_suite("standard"), load_suite("stress")
    assert st.trials == 24 and st.held_out and st.tuning_seed is None
    assert not std.held_out and std.tuning_seed == std.seed
    assert st.seed != std.seed and "held-out" in st.description.lower()
    # the same objects, mu and noise as standard
    assert st.objects == std.objects and st.mu == std.mu and st.sensor_noise_n == std.sensor_noise_n
    assert st.methods == std.methods
    trials = generate_trials(st)
    wet = [t for t in trials if t.wet]
    steps = [t for t in trials if t.mass_step]
    shakes = [t for t in trials if t.shake]
    assert wet and steps
    assert all(0.5 <= t.wet_ramp_s <= 1.5 and 0.4 <= t.wet_factor <= 0.7 for t in wet)
    assert all(1.0 <= t.mass_step_increase <= 2.0 and t.mass_step_ramp_s == 0.05 for t in steps)
    assert 0.3 * len(trials) <= len(shakes) <= 0.7 * len(trials)  # about half
    # harsher than every standard trial: faster and deeper wetting, larger and faster load steps
    std_trials = generate_trials(std)
    assert max(t.wet_ramp_s for t in wet) < min(t.wet_ramp_s for t in std_trials if t.wet)
    assert min(t.wet_factor for t in wet) < min(t.wet_factor for t in std_trials if t.wet)
    assert max(t.mass_step_increase for t in steps) > max(
        t.mass_step_increase for t in std_trials if t.mass_step
    )
    assert st.mass_step.ramp_s < std.mass_step.ramp_s
    assert len(shakes) / len(trials) > std.shake.probability
    # its trials build valid scenarios
    for t in trials[:6]:
        build_scenario(t, suite_name="stress")


def test_held_out_key_is_checked() -> None:
    with pytest.raises(TwinConfigError, match="suite held_out: must be bool, got str"):
        parse_suite({"name": "x", "trials": 1, "held_out": "yes"})
    s = parse_suite({"name": "x", "trials": 1, "seed": 9, "held_out": True, "figures": []})
    assert s.held_out and s.tuning_seed is None


# -- pairing with the oracle -------------------------------------------------------------------------
def _row(i: int, method: str, gr: float | None, dropped: bool = False, error: str = "") -> dict:
    return {"trial_index": i, "method": method, "grip_ratio_median": gr, "dropped": dropped, "error": error}


def test_pairing_with_the_oracle_on_the_same_trial() -> None:
    rows = [
        _row(0, "a/paper", 6.0), _row(0, "b/paper", None, dropped=True), _row(0, "paper/oracle", 1.5),
        _row(1, "a/paper", 4.0), _row(1, "b/paper", 2.0), _row(1, "paper/oracle", 2.0, dropped=True),
        _row(2, "a/paper", 3.0), _row(2, "b/paper", 3.0), _row(2, "paper/oracle", None, error="Boom: x"),
    ]  # fmt: skip
    out = pair_with_oracle(rows, "paper/oracle")
    assert rows[0].get("grip_ratio_vs_oracle") is None  # the input rows are left as they were
    got = [(r["trial_index"], r["method"], r["grip_ratio_vs_oracle"], r["oracle_dropped"]) for r in out]
    assert got == [
        (0, "a/paper", 4.0, False), (0, "b/paper", None, False), (0, "paper/oracle", 1.0, False),
        (1, "a/paper", 2.0, True), (1, "b/paper", 1.0, True), (1, "paper/oracle", 1.0, True),
        (2, "a/paper", None, None), (2, "b/paper", None, None), (2, "paper/oracle", None, None),
    ]  # fmt: skip
    # no oracle among the methods, or a zero reference: nothing to divide by
    for r in pair_with_oracle(rows, None) + pair_with_oracle(rows, "no/such"):
        assert r["grip_ratio_vs_oracle"] is None and r["oracle_dropped"] is None
    zero = pair_with_oracle([_row(0, "a/paper", 2.0), _row(0, "o/oracle", 0.0)], "o/oracle")
    assert zero[0]["grip_ratio_vs_oracle"] is None and zero[0]["oracle_dropped"] is False


# -- the table ---------------------------------------------------------------------------------------
def test_table_columns_intervals_and_absent_figures() -> None:
    vs = "grip / oracle med / geo mean / p90 / max"
    for title in ("drop % [95 % CI]", "lost where the oracle held", vs, "catch med/p90 ms", "catch slip mm",
                  "events needing response (failed)"):  # fmt: skip
        assert title in MD_COLUMN_TITLES
    assert len(MD_COLUMN_TITLES) <= 14
    # without interval fields the Wilson interval comes from drop_rate x trials: 2 of 40
    lo, hi = drop_interval({"drop_rate": 0.05, "trials": 40})
    assert lo == pytest.approx(0.01383, abs=1e-4) and hi == pytest.approx(0.16501, abs=1e-4)
    assert drop_interval({"drop_rate": 0.0, "trials": 10})[0] == 0.0
    assert drop_interval({"drop_rate": 0.5, "trials": 4, "drop_rate_ci_low": 0.1,
                          "drop_rate_ci_high": 0.9}) == (0.1, 0.9)  # fmt: skip
    assert drop_interval({"drop_rate": None, "trials": 0}) is None
    bare = {"method": "a/b", "trials": 40, "drop_rate": 0.05}
    full = {**bare, "method": "c/d", "grip_ratio_vs_oracle_median": 2.5, "grip_ratio_vs_oracle_geomean": 1.8,
            "grip_ratio_vs_oracle_p90": 4.0, "grip_ratio_vs_oracle_max": 12.0, "drops_beyond_oracle": 1,
            "events_needed": 7,
            "events_failed": 1, "events_catch_median_s": 0.033, "events_catch_p90_s": 0.1,
            "events_catch_slip_median_mm": 0.42}  # fmt: skip
    lines = markdown_table([bare, full]).splitlines()
    assert len(lines) == 4
    cells = [dict(zip(MD_COLUMN_TITLES, (c.strip() for c in ln.strip("|").split("|")), strict=True))
             for ln in lines[2:]]  # fmt: skip
    assert cells[0]["drop % [95 % CI]"] == "5 [1-17]"
    for title in (vs, "events needing response (failed)", "catch med/p90 ms", "catch slip mm"):
        assert cells[0][title] == "-"
    assert cells[1][vs] == "2.5 / 1.8 / 4 / 12" and cells[1]["events needing response (failed)"] == "7 (1)"
    assert cells[1]["lost where the oracle held"] == "1"
    assert cells[1]["catch med/p90 ms"] == "33 / 100" and cells[1]["catch slip mm"] == "0.42"


def test_seeds_caption_says_what_is_held_out() -> None:
    assert seeds_caption([2026], 2026) == "seed 2026, the tuning seed"
    assert seeds_caption([11], 2026) == "seed 11, held out (tuning seed 2026)"
    assert (
        seeds_caption([11, 12, 13], 2026)
        == "seeds 11, 12, 13 pooled, held out (tuning seed 2026 not among them)"
    )
    assert "2026 (tuning seed)" in seeds_caption([2026, 11], 2026)
    assert "not held out" in seeds_caption([2026, 11], 2026)
    assert (
        seeds_caption([4711], None, held_out_suite=True)
        == "seed 4711, held out (nothing is tuned on this suite)"
    )


# -- end to end ----------------------------------------------------------------------------------------
# the evaluation tests' tiny suite, shorter and without the figure runs
TINY = {**EVAL_TINY, "hold_s": 2.0, "duration_s": 11, "figures": []}


def test_seeds_write_one_folder_per_seed_and_a_pooled_summary(tmp_path: Path) -> None:
    from twin.cli import main

    path = tmp_path / "tiny.yaml"
    path.write_text(yaml.safe_dump({**TINY, "tuned": True}))
    out = tmp_path / "out"
    args = ["evaluate", "--suite", str(path), "--seeds", "5", "6", "--workers", "2", "-q", "--out", str(out),
            "--no-figures"]  # fmt: skip
    assert main(args) == 0
    assert not list(out.rglob("*.png"))  # --no-figures: no figure at all, the outcome plots included
    per_seed = {}
    for k in (5, 6):
        d = out / f"seed{k}"
        assert {p.name for p in d.iterdir()} >= {"trials.csv", "summary.json", "summary.md"}
        per_seed[k] = json.loads((d / "summary.json").read_text())
        assert per_seed[k]["meta"]["seed"] == k and per_seed[k]["meta"]["held_out"] is True
        assert f"(seed {k}, held out (tuning seed 3))" in (d / "summary.md").read_text()
    pooled = json.loads((out / "summary.json").read_text())
    assert pooled["meta"]["seeds"] == [5, 6] and pooled["meta"]["tuning_seed"] == 3
    assert pooled["meta"]["held_out"] is True and pooled["meta"]["trials"] == 4
    for m in pooled["methods"]:
        assert m["trials"] == sum(
            next(x["trials"] for x in per_seed[k]["methods"] if x["method"] == m["method"]) for k in (5, 6)
        ) == 4  # fmt: skip
    md = (out / "summary.md").read_text()
    assert "seeds 5, 6 pooled, held out (tuning seed 3 not among them)" in md
    assert "| paper/fixed_force | 4 |" in md
    pooled_rows = (out / "trials.csv").read_text().splitlines()
    assert len(pooled_rows) == 1 + 2 * 2 * 2  # header, 2 seeds x 2 trials x 2 methods


def test_a_suite_nobody_tuned_on_claims_no_tuning_seed(tmp_path: Path) -> None:
    """A user's suite (not marked tuned) at its own seed is "seed 3", not "the tuning seed", and another
    seed is not "held out" from anything."""
    suite = parse_suite({**TINY, "trials": 1, "methods": [{"estimator": "paper", "controller": "paper"}]})
    assert suite.tuning_seed is None
    res = run_suite(suite, out=tmp_path / "o", workers=1, figures=False, progress=False)
    assert res.meta["held_out"] is None and res.meta["tuning_seed"] is None
    md = (tmp_path / "o" / "summary.md").read_text()
    assert "(seed 3)" in md and "tuning seed" not in md and "held out" not in md
    assert parse_suite({**TINY, "tuned": True}).tuning_seed == 3
    with pytest.raises(TwinConfigError, match="tuned"):
        parse_suite({**TINY, "tuned": True, "held_out": True})


def test_seeds_arguments_are_checked(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    from twin.cli import main

    out = str(tmp_path / "o")
    assert main(["evaluate", "--suite", "smoke", "--seed", "1", "--seeds", "2", "3", "-q", "--out", out]) == 2
    assert "not allowed with argument" in capsys.readouterr().err
    assert main(["evaluate", "--suite", "smoke", "--seeds", "2", "2", "-q", "--out", out]) == 2
    assert "--seeds: each seed once" in capsys.readouterr().err


def test_rows_carry_the_oracle_pairing(tmp_path: Path) -> None:
    """In this process (workers=1), so that a stand-in oracle registered here is the one run."""
    methods = [{"estimator": "paper", "controller": "paper"}, {"estimator": "paper", "controller": "oracle"}]
    suite = parse_suite({**TINY, "trials": 1, "methods": methods})
    res = run_suite(suite, out=None, workers=1, figures=False, progress=False)
    assert res.meta["errors"] == []
    paper, oracle = res.rows
    assert oracle["grip_ratio_vs_oracle"] == 1.0 and oracle["oracle_dropped"] == oracle["dropped"]
    assert paper["oracle_dropped"] == oracle["dropped"]
    assert paper["grip_ratio_vs_oracle"] == pytest.approx(
        paper["grip_ratio_median"] / oracle["grip_ratio_median"]
    )
