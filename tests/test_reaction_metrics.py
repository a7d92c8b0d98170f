"""Reaction metrics of the evaluation suite on hand-made traces: whether an event (a load step or
a wetting) needed a response, how fast and with how much slip the grip caught it, when it failed;
the Wilson interval of the drop rate; and the per-method summary of those figures."""

from __future__ import annotations

from typing import Any

import pytest

from twin.evaluation.metrics import (
    CATCH_TICKS,
    SETTLE_S,
    SUMMARY_FIELDS,
    event_columns,
    event_reaction,
    summarise_method,
    trial_events,
    trial_metrics,
    wilson_interval,
)
from twin.evaluation.suite import Trial

DT = 1.0 / 30.0  # the control tick
ONSET = 10  # the events below begin on this tick
T_ON = ONSET * DT


def _rows(
    fn: list[float],
    need: float | list[float] = 1.0,
    *,
    phases: list[str] | None = None,
    slip: list[float] | None = None,
    dropped_from: int | None = None,
) -> list[dict[str, Any]]:
    """One row per tick (30 Hz) in the hold, carried unless dropped from ``dropped_from`` on; the
    second pad slips half as much as the first."""
    n = len(fn)
    needs = need if isinstance(need, list) else [need] * n
    slips = slip if slip is not None else [0.0] * n
    rows = []
    for i in range(n):
        down = dropped_from is not None and i >= dropped_from
        rows.append(
            {
                "t_s": i * DT,
                "phase": phases[i] if phases is not None else "hold",
                "fn_n": fn[i],
                "gt_min_normal_force_n": needs[i],
                "gt_held": not down,
                "gt_dropped": down,
                "gt_slip_mm_0": slips[i],
                "gt_slip_mm_1": 0.5 * slips[i],
            }
        )
    return rows


def _grip(short: list[range], n: int = 60, low: float = 0.8, high: float = 1.2) -> list[float]:
    """A grip force trace: ``high`` (sufficient for a need of 1 N) except on the ticks in ``short``."""
    bad = {i for r in short for i in r}
    return [low if i in bad else high for i in range(n)]


def _load_step(rows: list[dict[str, Any]]) -> dict[str, Any]:
    return event_reaction(rows, T_ON, T_ON + 0.1)


# -- one event -----------------------------------------------------------------------------------------
def test_an_event_whose_grip_sufficed_needed_no_response() -> None:
    r = _load_step(_rows(_grip([])))
    assert r == {"carried": True, "needed": False, "catch_s": None, "catch_slip_mm": None, "failed": False}


def test_a_fast_catch_is_timed_from_the_first_insufficient_tick() -> None:
    r = _load_step(_rows(_grip([range(ONSET, ONSET + 2)])))
    assert r["needed"] is True and r["failed"] is False
    assert r["catch_s"] == pytest.approx(2 * DT)  # 66.7 ms
    assert 1000 * r["catch_s"] == pytest.approx(66.7, abs=0.05)


def test_a_slow_catch_is_reported_as_slow() -> None:
    r = _load_step(_rows(_grip([range(ONSET, ONSET + 10)])))
    assert r["needed"] is True and r["failed"] is False
    assert r["catch_s"] == pytest.approx(10 * DT)  # 333 ms
    # an insufficiency that begins late in the settle window still counts, timed from its start
    late = ONSET + round((0.1 + SETTLE_S) / DT)
    r = _load_step(_rows(_grip([range(late, late + 4)])))
    assert r["needed"] is True and r["catch_s"] == pytest.approx(4 * DT)


def test_a_flicker_is_not_a_catch() -> None:
    # short for 2 ticks, one sufficient tick, short for 3 more, then sufficient for good
    grip = _grip([range(ONSET, ONSET + 2), range(ONSET + 3, ONSET + 6)])
    r = _load_step(_rows(grip))
    assert r["catch_s"] == pytest.approx(6 * DT) and r["failed"] is False
    # a run shorter than CATCH_TICKS is a flicker too; a run of CATCH_TICKS is a catch
    run = CATCH_TICKS - 1
    grip = _grip([range(ONSET, ONSET + 2), range(ONSET + 2 + run, ONSET + 8)])
    assert _load_step(_rows(grip))["catch_s"] == pytest.approx(8 * DT)
    grip = _grip([range(ONSET, ONSET + 2), range(ONSET + 2 + CATCH_TICKS, ONSET + 8)])
    assert _load_step(_rows(grip))["catch_s"] == pytest.approx(2 * DT)


def test_a_drop_is_a_failure_without_catch_time() -> None:
    rows = _rows(_grip([range(ONSET, 60)]), dropped_from=ONSET + 4)
    for r in rows[ONSET + 4 :]:
        r["fn_n"] = 0.0
    r = _load_step(rows)
    assert r["needed"] is True and r["failed"] is True
    assert r["catch_s"] is None and r["catch_slip_mm"] is None
    # caught, then dropped within the event's window: a failure as well
    rows = _rows(_grip([range(ONSET, ONSET + 2)]), dropped_from=ONSET + 6)
    r = _load_step(rows)
    assert r["failed"] is True and r["catch_s"] is None
    # dropped in the window with no insufficient tick seen: it needed a response, and failed
    rows = _rows(_grip([]), dropped_from=ONSET + 1)
    r = _load_step(rows)
    assert r["needed"] is True and r["failed"] is True


def test_never_caught_by_the_end_of_the_grasp_is_a_failure() -> None:
    phases = ["hold"] * 40 + ["replace"] * 10 + ["unload"] * 5 + ["release"] * 5
    grip = _grip([range(ONSET, 50)])  # sufficient again only once unloading (and after)
    r = _load_step(_rows(grip, phases=phases))
    assert r["needed"] is True and r["failed"] is True and r["catch_s"] is None
    # caught in the replace phase: counts
    grip = _grip([range(ONSET, 42)])
    r = _load_step(_rows(grip, phases=phases))
    assert r["failed"] is False and r["catch_s"] == pytest.approx(32 * DT)


def test_catch_slip_is_the_slip_increase_over_the_catch() -> None:
    slip = [0.05] * ONSET + [0.05 + 0.1 * k for k in range(60 - ONSET)]  # keeps slipping after the catch
    rows = _rows(_grip([range(ONSET, ONSET + 4)]), slip=slip)
    r = _load_step(rows)
    # from the tick before the grip fell short (0.05 mm) to the catch tick (0.05 + 0.4 mm)
    before, caught = rows[ONSET - 1], rows[ONSET + 4]
    expected = max(caught["gt_slip_mm_0"], caught["gt_slip_mm_1"]) - max(
        before["gt_slip_mm_0"], before["gt_slip_mm_1"]
    )
    assert r["catch_slip_mm"] == pytest.approx(expected) and r["catch_slip_mm"] == pytest.approx(0.4)
    # the larger pad decides: the second pad slips more here
    for row in rows:
        row["gt_slip_mm_1"] = 2 * row["gt_slip_mm_0"]
    assert _load_step(rows)["catch_slip_mm"] == pytest.approx(0.8)


def test_a_wetting_ramp_counts_until_its_end_plus_settle() -> None:
    ramp = 2.0
    mid = ONSET + round(1.5 / DT)  # short 1.5 s into the ramp: needed
    r = event_reaction(_rows(_grip([range(mid, mid + 3)], n=150)), T_ON, T_ON + ramp)
    assert r["needed"] is True and r["catch_s"] == pytest.approx(3 * DT)
    after = ONSET + round((ramp + SETTLE_S) / DT) + 3  # short only after the window: not this event's
    r = event_reaction(_rows(_grip([range(after, after + 3)], n=150)), T_ON, T_ON + ramp)
    assert r["needed"] is False


def test_an_event_on_no_carried_object_is_apart() -> None:
    # dropped before the event
    rows = _rows(_grip([]), dropped_from=ONSET - 3)
    r = _load_step(rows)
    assert r.pop("carried") is False and set(r.values()) == {None}
    # before the grasp: reach and load, the object on the table
    phases = ["reach"] * 30 + ["load"] * 10 + ["lift"] * 20
    rows = _rows(_grip([range(0, 40)]), phases=phases)
    for row in rows[:40]:
        row["gt_held"] = False
    assert _load_step(rows)["carried"] is False


# -- columns of a trial ------------------------------------------------------------------------------
def test_trial_columns_per_kind() -> None:
    trial = Trial(
        index=0, seed=1, base="pick_cup", object="cup", mu=0.5, mass_kg=0.1,
        wet=True, wet_onset_s=T_ON, wet_ramp_s=0.5, wet_factor=0.6,
        mass_step=True, mass_step_onset_s=T_ON, mass_step_ramp_s=0.1, mass_step_increase=1.0,
    )  # fmt: skip
    assert trial_events(trial) == [
        ("load_step", T_ON, pytest.approx(T_ON + 0.1)),
        ("wet", T_ON, pytest.approx(T_ON + 0.5)),
    ]
    rows = _rows(_grip([range(ONSET, ONSET + 2)]))
    m = trial_metrics(rows, {"held": True, "dropped": False}, trial)
    assert m["load_step_needed"] is True and m["load_step_catch_s"] == pytest.approx(2 * DT)
    assert m["wet_needed"] is True and m["wet_failed"] is False and m["wet_carried"] is True
    # the trial's events, or given ones; no event of a kind: Nones
    m = trial_metrics(rows, {}, trial, events=[("wet", 1.5, 1.6)])
    assert m["wet_needed"] is False and m["load_step_needed"] is None and m["load_step_carried"] is None
    m = trial_metrics(rows, {})
    assert all(m[f"{k}_{c}"] is None for k in ("load_step", "wet") for c in ("needed", "catch_s", "failed"))
    with pytest.raises(ValueError, match="more than one"):
        event_columns(rows, [("wet", 0.1, 0.2), ("wet", 1.0, 1.2)])


# -- the drop-rate interval ----------------------------------------------------------------------------
def test_wilson_interval_known_values() -> None:
    lo, hi = wilson_interval(0, 40)
    assert lo == 0.0 and hi == pytest.approx(0.0876, abs=5e-5)
    lo, hi = wilson_interval(2, 40)
    assert lo == pytest.approx(0.0138, abs=5e-5) and hi == pytest.approx(0.1650, abs=5e-5)
    lo, hi = wilson_interval(40, 40)
    assert hi == 1.0 and lo == pytest.approx(1 - 0.0876, abs=5e-5)
    lo, hi = wilson_interval(5, 10)
    assert lo == pytest.approx(1 - hi) and lo == pytest.approx(0.2366, abs=5e-5)
    for k, n in ((1, 0), (-1, 5), (6, 5)):
        with pytest.raises(ValueError):
            wilson_interval(k, n)


# -- the summary per method ----------------------------------------------------------------------------
def _trial_row(
    short: list[range], *, dropped_from: int | None = None, wet: bool = False, **fields: Any
) -> dict[str, Any]:
    rows = _rows(_grip(short), dropped_from=dropped_from)
    kind = "wet" if wet else "load_step"
    dropped = dropped_from is not None
    m = trial_metrics(rows, {"held": not dropped, "dropped": dropped}, events=[(kind, T_ON, T_ON + 0.1)])
    return {**m, "error": "", **fields}


def test_summary_counts_and_medians() -> None:
    results = [
        _trial_row([]),  # load step, no response needed
        _trial_row([range(ONSET, ONSET + 2)]),  # caught in 2 ticks
        _trial_row([range(ONSET, ONSET + 10)]),  # caught in 10 ticks
        _trial_row([range(ONSET, 60)], dropped_from=ONSET + 5),  # failed: dropped
        _trial_row([range(ONSET, ONSET + 4)], wet=True),  # wetting caught in 4 ticks
        _trial_row([], wet=True),  # wetting, no response needed
        _trial_row([], dropped_from=ONSET - 5),  # load step after the drop: not carried
        {"error": "RuntimeError: boom"},
    ]
    s = summarise_method("a/b", results)
    assert tuple(s) == SUMMARY_FIELDS
    assert s["trials"] == 7 and s["errors"] == 1
    assert s["load_step_events_needed"] == 3 and s["load_step_events_not_needed"] == 1
    assert s["load_step_events_failed"] == 1 and s["load_step_events_not_carried"] == 1
    assert s["load_step_catch_median_s"] == pytest.approx(6 * DT)  # of 2 and 10 ticks
    assert s["load_step_catch_p90_s"] == pytest.approx((2 + 0.9 * 8) * DT)
    assert s["wet_events_needed"] == 1 and s["wet_events_not_needed"] == 1 and s["wet_events_failed"] == 0
    assert s["wet_catch_median_s"] == pytest.approx(4 * DT)
    assert s["events_needed"] == 4 and s["events_not_needed"] == 2 and s["events_failed"] == 1
    assert s["events_not_carried"] == 1
    assert s["events_catch_median_s"] == pytest.approx(4 * DT)  # of 2, 4 and 10 ticks
    assert s["events_catch_slip_median_mm"] == pytest.approx(0.0)  # these traces do not slip
    # drops: 2 of 7, with the Wilson interval around it
    assert s["drop_rate"] == pytest.approx(2 / 7)
    lo, hi = wilson_interval(2, 7)
    assert (s["drop_rate_ci_low"], s["drop_rate_ci_high"]) == (pytest.approx(lo), pytest.approx(hi))
    assert s["drops_beyond_oracle"] is None and s["grip_ratio_vs_oracle_median"] is None
    assert s["grip_ratio_vs_oracle_geomean"] is None and s["grip_ratio_vs_oracle_max"] is None
    # the old load-step fields are still there
    assert {"load_steps", "load_step_failures", "load_step_response_median_s"} <= set(s)


def test_summary_against_the_oracle() -> None:
    results = [
        _trial_row([], grip_ratio_vs_oracle=1.5, oracle_dropped=False),
        _trial_row([], grip_ratio_vs_oracle=2.5, oracle_dropped=False),
        _trial_row(
            [range(ONSET, 60)], dropped_from=ONSET + 5, grip_ratio_vs_oracle=9.0, oracle_dropped=False
        ),
        _trial_row(
            [range(ONSET, 60)], dropped_from=ONSET + 5, oracle_dropped=True
        ),  # the oracle dropped it too
        _trial_row(
            [range(ONSET, 60)], dropped_from=ONSET + 5, oracle_dropped=None
        ),  # the oracle's run failed
    ]
    s = summarise_method("a/b", results)
    assert s["drops_beyond_oracle"] == 1
    assert s["grip_ratio_vs_oracle_median"] == pytest.approx(2.0)  # held trials only
    assert s["grip_ratio_vs_oracle_geomean"] == pytest.approx((1.5 * 2.5) ** 0.5)  # its tail, the same trials
    assert s["grip_ratio_vs_oracle_p90"] == pytest.approx(1.5 + 0.9 * 1.0)
    assert s["grip_ratio_vs_oracle_max"] == pytest.approx(2.5)
    assert s["load_step_events_failed"] == 3
    empty = summarise_method("a/b", [])
    assert empty["trials"] == 0 and empty["drop_rate_ci_low"] is None and empty["events_needed"] == 0


def test_events_are_timed_on_the_scenario_clock_not_the_run_clock() -> None:
    """A trial's events are scheduled in the twin's time; the run's ``t_s`` starts after the
    calibration frames. With ``gt_time_s`` in the rows the window follows the twin's clock."""
    fn = [1.2] * 60
    for i in range(20, 24):  # the grip falls short on ticks 20-23 of the run
        fn[i] = 0.8
    rows = _rows(fn)
    lag = 10 * DT  # the twin's clock is 10 ticks ahead of the run's
    for r in rows:
        r["gt_time_s"] = r["t_s"] + lag
    # an event at twin time 30 ticks: run ticks 20.. are inside its window
    got = event_reaction(rows, 30 * DT, 30 * DT, settle_s=0.2)
    assert got["needed"] and got["catch_s"] == pytest.approx(4 * DT)
    for r in rows:
        del r["gt_time_s"]  # on the run's clock the same onset lies after the shortfall
    assert event_reaction(rows, 30 * DT, 30 * DT, settle_s=0.2)["needed"] is False
