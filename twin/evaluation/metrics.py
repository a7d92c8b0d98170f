"""Per-trial metrics from a run's rows (with ground truth), and their summary per method.

Per trial, beside the runner's summary:

* Reaction to each event of the trial (the load step, kind ``load_step``, and the wetting,
  kind ``wet``; at most one of each), columns prefixed by the kind (see :func:`event_reaction`):

  - ``<kind>_carried``: the object was carried (a lift/hold/replace tick with ``gt_held``, not
    dropped) in the event's window, from its onset to the end of its ramp plus ``SETTLE_S``;
    False leaves the other columns None (the event acted on no grasp).
  - ``<kind>_needed``: the grip became insufficient in that window: a carried tick with
    ``fn_n < gt_min_normal_force_n`` (or the object was dropped in it). An event that needed no
    response enters no response figure; it is counted apart.
  - ``<kind>_catch_s``: from the first insufficient tick to the catch, the first later tick from
    which the grip suffices (``fn_n >= gt_min_normal_force_n``) on ``CATCH_TICKS`` carried ticks
    in a row, so a one-tick flicker is no catch. None when the event needed no response or failed.
  - ``<kind>_catch_slip_mm``: the slip over that interval: the increase of the larger pad slip
    (``gt_slip_mm_*``) from the tick before the grip became insufficient to the catch tick.
  - ``<kind>_failed``: the event needed a response and the object was dropped before the catch
    or within the window, or the grip was not caught before the grasp left lift/hold/replace.

  These are the headline reaction figures because they can fail: a controller whose grip
  already sufficed needed no response, one that let the grip fall short is timed until it
  recovers, and one that never recovers fails.
* ``load_step_response_s`` / ``load_step_in_hold``: from the onset of the mass step to the first
  tick whose ``fn_n`` reaches the least holding force after the step's ramp (see
  :func:`load_step_response_s`), and whether the step fell in the hold. A grip that already
  sufficed answers within a tick and an insufficient one usually lets the object fall, so this
  figure hardly separates controllers; it is kept for the tables that read it.
* ``grip_ratio_median`` / ``grip_ratio_iqr``: fn_n / gt_min_normal_force_n over the hold ticks
  (as the runner's summary forms it).
* ``resolution_limited_fraction``: the fraction of hold ticks on which no gentler position of
  the gripper would have held: the next looser position count (one count looser), as the trial
  visited it, gave a grip force (its median over the trial until unload) below the least
  holding force of that tick.
  On a light object against stiff pads one count of the 2F-85 (about 0.37 mm) spans several
  times the least holding force, so such a trial's grip ratio measures the gripper's
  resolution, not the estimator; the summary reports the grip ratio over the trials that were
  not so limited too.
* ``mu_rel_err_median``: median of |mu_hat - mu| / mu over lift..replace ticks.
* ``mu_in_band_fraction`` / ``mu_below_band_fraction``: the fraction of lift..replace ticks whose
  true mu lies inside the filter's 90 % credible band, and below it (the dangerous side: the
  filter is sure of more friction than there is, and a risk-aware controller trusts it).
* ``slip_ring_fraction``: the fraction of lift..replace ticks in contact whose ground truth shows
  a slip ring (``gt_stick_fraction_i < 1`` on either pad); ``mu_rel_err_slip_ring_median``: the
  relative mu error on those ticks only; ``mu_rel_err_loaded_ring_median``: on the ticks whose
  slipping points carry more than ``LOADED_RING`` of a pad's normal load
  (``gt_slip_load_fraction_i``), a ring big enough to show in the field.
* ``mu_rel_err_slip_ring_reference_median``: the same error, on the same ticks, of a reference
  that knows which points slip: sum |f_t,i| / sum |f_n,i| over the truly slipping points of the
  measured (noisy) field (``gt_slip_points_force_n``), pooled over every tick since the true mu
  last moved by more than ``REFERENCE_MU_STEP``. No estimator reading the field can expect to do
  better than a reader told the slip set and when the surface changed; where this reference
  misses by more than a target, the target is out of reach of the sensor, not of the estimator.

One module for every evaluation metric: they read the same rows with the same conventions (the
clock, the holding phases, what counts as carried), and the summary fields are declared beside them.
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Sequence
from typing import Any

import numpy as np

__all__ = [
    "CATCH_TICKS",
    "EVENT_KINDS",
    "SETTLE_S",
    "SUMMARY_FIELDS",
    "event_columns",
    "event_reaction",
    "load_step_response_s",
    "summarise_method",
    "trial_events",
    "trial_metrics",
    "wilson_interval",
]

_HOLDING = ("lift", "hold", "replace")
#: phases in which the grasp is ending: the search for a catch stops at the first of them
_ENDING = ("unload", "release")
#: the event kinds of a trial, in column and summary order
EVENT_KINDS = ("load_step", "wet")
#: an event's window reaches this far past the end of its ramp (the load settles on the pads)
SETTLE_S = 0.2
#: a catch is a run of this many carried ticks in a row on which the grip suffices
CATCH_TICKS = 3
#: the per-event columns of a trial's row, each prefixed with ``<kind>_``
_EVENT_COLUMNS = ("carried", "needed", "catch_s", "catch_slip_mm", "failed")
_EPS = 1e-9
#: a trial whose hold was resolution-limited on more than this fraction of ticks is "limited"
RESOLUTION_LIMITED = 0.5
#: a slip ring whose points carry more than this share of a pad's F_n is "loaded"
LOADED_RING = 0.05
#: the field reference pools its sums until the true mu moves by more than this share
REFERENCE_MU_STEP = 0.01
#: the runner summary's keys copied into each trial's row
_RUN_KEYS = (
    "held", "dropped", "max_slip_mm", "mu_true_final", "mu_hat_final", "mu_abs_err_median",
    "grip_ratio_median", "peak_normal_force_n", "sim_time_s", "wall_time_s",
)  # fmt: skip


def _finite(xs: Iterable[Any]) -> list[float]:
    return [float(x) for x in xs if x is not None and isinstance(x, int | float) and math.isfinite(x)]


def _mean(xs: Iterable[Any]) -> float | None:
    v = _finite(xs)
    return float(np.mean(v)) if v else None


def _share(flags: Sequence[bool]) -> float | None:
    """The fraction of ``flags`` that are true (None for none)."""
    return (sum(flags) / len(flags)) if flags else None


def _per_pad(r: dict[str, Any], key: str) -> list[Any]:
    """A row's per-pad ground-truth values ``gt_<key>_0``, ``gt_<key>_1`` that are set."""
    return [v for k, v in r.items() if k.startswith(f"gt_{key}") and v is not None]


def _median(xs: Iterable[Any]) -> float | None:
    v = _finite(xs)
    return float(np.median(v)) if v else None


def _iqr(xs: Iterable[Any]) -> float | None:
    v = _finite(xs)
    if not v:
        return None
    q1, q3 = np.percentile(v, [25, 75])
    return float(q3 - q1)


def _carried(r: dict[str, Any]) -> bool:
    """The object is carried on this tick: a holding phase, in both pads, not dropped."""
    return r.get("phase") in _HOLDING and bool(r.get("gt_held", True)) and not r.get("gt_dropped")


def grip_ratios(hold: Iterable[dict[str, Any]]) -> list[float]:
    """The grip ratio's samples: the measured grip over the least holding force, ``fn_n /
    gt_min_normal_force_n``, on each of the ``hold`` rows that has both (the runner's summary takes
    their median, a trial's metrics their IQR)."""
    out = []
    for r in hold:
        need, fn = r.get("gt_min_normal_force_n"), r.get("fn_n")
        if need and need > 0 and fn is not None and math.isfinite(fn):
            out.append(fn / need)
    return out


def _suffices(r: dict[str, Any]) -> bool | None:
    """Whether the grip reaches the least holding force (None when either is unknown). The grip is
    the true normal force of the weaker pad where the row has it (``gt_normal_force_n_*``): the
    measured one counts only the points above the sensor's noise mask, which on a soft, widely
    spread contact (a sponge) is well below the force that holds; else the measured ``fn_n``."""
    pads = _finite(_per_pad(r, "normal_force_n"))
    fn = min(pads) if pads else r.get("fn_n")
    need = r.get("gt_min_normal_force_n")
    if fn is None or need is None or not math.isfinite(fn) or not math.isfinite(need):
        return None
    return float(fn) >= float(need)


def _falls_short(r: dict[str, Any]) -> bool:
    """The grip does not hold on this tick: the object was dropped, or it is carried on too little."""
    return bool(r.get("gt_dropped")) or (_carried(r) and _suffices(r) is False)


def _clock(r: dict[str, Any]) -> float:
    """A tick's time on the scenario's clock, the one a trial's events are scheduled on: the twin's
    own time (``gt_time_s``) where the row has it. The run's ``t_s`` starts later, after the
    tactile calibration frames, so an event's onset in ``t_s`` would be off by them."""
    v = r.get("gt_time_s")
    return float(v) if isinstance(v, int | float) and math.isfinite(v) else float(r["t_s"])


def _slip(r: dict[str, Any]) -> float | None:
    """The larger pad slip of a tick (mm), None without slip truth."""
    v = _finite(_per_pad(r, "slip_mm"))
    return max(abs(x) for x in v) if v else None


def event_reaction(
    rows: Sequence[dict[str, Any]],
    onset_s: float,
    end_s: float,
    *,
    settle_s: float = SETTLE_S,
    catch_ticks: int = CATCH_TICKS,
) -> dict[str, Any]:
    """How the grip met one event (a load step or a wetting) that begins at ``onset_s`` and whose
    ramp ends at ``end_s``; the keys are the per-event columns of the module docstring.

    The window runs from the onset to ``end_s + settle_s``. ``carried`` is False when no tick in
    it carries the object and none drops it (the object was already down, or not yet lifted):
    the other keys are then None. ``needed`` is True when a carried tick in the window has
    ``fn_n < gt_min_normal_force_n`` or the object is dropped in it. For an event that needed a
    response the catch is searched for from the first such tick on, until the grasp leaves
    lift/hold/replace: the first tick of a run of ``catch_ticks`` carried, sufficient ticks (a
    tick whose force or need is unknown neither extends nor breaks a run). ``catch_s`` is the
    time from the first insufficient tick to that tick; ``catch_slip_mm`` the increase of the
    larger pad slip from the tick before the first insufficient one to the catch tick (0 for a
    net decrease). ``failed`` is True when the object was dropped before the catch or within the
    window, or no catch came: ``catch_s`` and ``catch_slip_mm`` are None then.
    """
    if catch_ticks < 1:
        raise ValueError(f"catch_ticks must be >= 1, got {catch_ticks}")
    out: dict[str, Any] = dict.fromkeys(_EVENT_COLUMNS)
    t_end = max(end_s, onset_s) + settle_s
    start = next((i for i, r in enumerate(rows) if _clock(r) >= onset_s - _EPS), len(rows))
    if start > 0 and rows[start - 1].get("gt_dropped"):
        out["carried"] = False  # dropped before the event: it acted on no grasp
        return out
    stop = next((i for i in range(start, len(rows)) if rows[i].get("phase") in _ENDING), len(rows))
    window = [i for i in range(start, stop) if _clock(rows[i]) <= t_end + _EPS]
    first = next((i for i in window if _falls_short(rows[i])), None)
    out["carried"] = first is not None or any(_carried(rows[i]) for i in window)
    if not out["carried"]:
        return out
    out["needed"] = first is not None
    out["failed"] = False
    if first is None:
        return out
    out["failed"] = True
    if rows[first].get("gt_dropped"):
        return out
    caught = None
    run: list[int] = []
    for i in range(first + 1, stop):
        r = rows[i]
        if r.get("gt_dropped"):
            return out
        ok = _suffices(r) if _carried(r) else False
        if ok is None:
            continue
        if not ok:
            run = []
            continue
        run.append(i)
        if len(run) >= catch_ticks:
            caught = run[0]
            break
    if caught is None:
        return out
    if any(rows[i].get("gt_dropped") for i in window if i > caught):
        return out  # caught, then lost within the event's window
    out["failed"] = False
    out["catch_s"] = max(0.0, float(_clock(rows[caught]) - _clock(rows[first])))
    s0 = _slip(rows[first - 1] if first > 0 else rows[first])
    s1 = _slip(rows[caught])
    out["catch_slip_mm"] = max(0.0, s1 - s0) if s0 is not None and s1 is not None else None
    return out


def trial_events(trial: Any) -> list[tuple[str, float, float]]:
    """A trial's events as ``(kind, onset_s, end_s)``: its load step and its wetting, if drawn."""
    events = []
    if getattr(trial, "mass_step", False) and getattr(trial, "mass_step_onset_s", None) is not None:
        on = float(trial.mass_step_onset_s)
        events.append(("load_step", on, on + float(trial.mass_step_ramp_s or 0.0)))
    if getattr(trial, "wet", False) and getattr(trial, "wet_onset_s", None) is not None:
        on = float(trial.wet_onset_s)
        events.append(("wet", on, on + float(trial.wet_ramp_s or 0.0)))
    return events


def event_columns(
    rows: Sequence[dict[str, Any]], events: Iterable[tuple[str, float, float]]
) -> dict[str, Any]:
    """The flat per-event columns ``<kind>_<column>`` for ``events`` (``(kind, onset_s, end_s)``,
    at most one per kind); every kind of :data:`EVENT_KINDS` without an event gets Nones."""
    out: dict[str, Any] = {f"{k}_{c}": None for k in EVENT_KINDS for c in _EVENT_COLUMNS}
    seen: set[str] = set()
    for kind, onset, end in events:
        if kind in seen:
            raise ValueError(f"more than one {kind!r} event: a trial's row holds one per kind")
        seen.add(kind)
        for c, v in event_reaction(rows, float(onset), float(end)).items():
            out[f"{kind}_{c}"] = v
    return out


def wilson_interval(k: int, n: int, z: float = 1.96) -> tuple[float, float]:
    """The Wilson score interval of a rate of ``k`` in ``n`` (95 % for the default z).

    Unlike the normal approximation it stays inside [0, 1] and is not empty at k = 0 or k = n,
    which matters for drop rates of a few in tens of trials.
    """
    if n <= 0 or not 0 <= k <= n:
        raise ValueError(f"need 0 <= k <= n and n >= 1, got k={k}, n={n}")
    p = k / n
    z2 = z * z
    centre = (p + z2 / (2 * n)) / (1 + z2 / n)
    half = z / (1 + z2 / n) * math.sqrt(p * (1 - p) / n + z2 / (4 * n * n))
    lo = 0.0 if k == 0 else max(0.0, centre - half)
    hi = 1.0 if k == n else min(1.0, centre + half)
    return (lo, hi)


def load_step_response_s(
    rows: Sequence[dict[str, Any]],
    onset_s: float,
    ramp_s: float = 0.0,
    *,
    level: float = 1.0,
) -> float | None:
    """Seconds from ``onset_s`` until ``fn_n`` first reaches ``level`` x the least holding force
    the new load needs (``gt_min_normal_force_n`` at the first tick at or after onset + ramp).

    None when no tick after the step has that truth, or the force never gets there while the
    object is carried (a tick with ``gt_dropped`` or without ``gt_held`` ends the search: a load
    step on an object that is not carried is a failure, not a response).
    """
    need = None
    for r in rows:
        if _clock(r) >= onset_s + ramp_s - 1e-9:
            v = r.get("gt_min_normal_force_n")
            if v is not None and math.isfinite(v) and v > 0:
                need = level * float(v)
                break
    if need is None:
        return None
    for r in rows:
        t = _clock(r)
        if t < onset_s - 1e-9:
            continue
        if r.get("gt_dropped") or not r.get("gt_held", True) or r.get("phase") in ("unload", "release"):
            return None  # fell, not (or no longer) carried, or the grasp is ending
        fn = r.get("fn_n")
        if fn is not None and math.isfinite(fn) and fn >= need:
            return max(0.0, float(t - onset_s))
    return None


def _resolution_limited_fraction(
    rows: Sequence[dict[str, Any]], hold: Sequence[dict[str, Any]]
) -> float | None:
    """See the module docstring: hold ticks whose next looser count, as visited, could not hold."""
    seen: dict[int, list[float]] = {}
    for r in rows:
        if r.get("phase") in ("unload", "release"):
            break
        pos, fn = r.get("pos_cmd"), r.get("fn_n")
        if pos is not None and fn is not None and math.isfinite(fn):
            seen.setdefault(int(pos), []).append(float(fn))
    force = {p: float(np.median(v)) for p, v in seen.items()}
    flags = []
    for r in hold:
        pos, need = r.get("pos_cmd"), r.get("gt_min_normal_force_n")
        if pos is None or need is None or not math.isfinite(need):
            continue
        # only the very next count (one count looser), if it was visited, says that no gentler
        # position exists
        flags.append(force.get(int(pos) - 1, math.inf) < need)
    return _share(flags)


def _slip_ring(r: dict[str, Any]) -> bool | None:
    fr = _per_pad(r, "stick_fraction")
    if not fr:
        return None
    return min(fr) < 1.0 - 1e-9


def trial_metrics(
    rows: Sequence[dict[str, Any]],
    summary: dict[str, Any],
    trial: Any | None = None,
    *,
    events: Iterable[tuple[str, float, float]] | None = None,
) -> dict[str, Any]:
    """One trial's metrics (a flat dict of scalars) from its rows, summary and trial definition.

    The reaction columns are for ``events`` (``(kind, onset_s, end_s)``) when given, else for the
    trial's own (:func:`trial_events`).
    """
    out: dict[str, Any] = {k: summary.get(k) for k in _RUN_KEYS}
    hold = [r for r in rows if r["phase"] == "hold"]
    holding = [r for r in rows if r["phase"] in _HOLDING]
    out["grip_ratio_iqr"] = _iqr(grip_ratios(hold))
    out["resolution_limited_fraction"] = _resolution_limited_fraction(rows, hold)
    rel = []
    in_band = []
    below_band = []
    rel_ring = []
    rel_loaded_ring = []
    rel_ref = []
    pool = np.zeros(2)
    pool_mu = None
    ring_ticks = 0
    contact_ticks = 0
    for r in holding:
        mu, mh = r.get("gt_mu"), r.get("mu_hat")
        if mu and (pool_mu is None or abs(mu - pool_mu) > REFERENCE_MU_STEP * pool_mu):
            pool[:] = 0.0
            pool_mu = mu
        sums = _per_pad(r, "slip_points_force_n")
        if len(sums) == 2 and all(math.isfinite(v) for v in sums):
            pool += sums
        e = abs(mh - mu) / mu if mu and mh is not None and math.isfinite(mh) else None
        if e is not None:
            rel.append(e)
        lo, hi = r.get("mu_ci_low"), r.get("mu_ci_high")
        if mu and lo is not None and hi is not None and math.isfinite(lo) and math.isfinite(hi):
            in_band.append(lo <= mu <= hi)
            below_band.append(mu < lo)
        fn = r.get("fn_n")
        if fn is None or not math.isfinite(fn) or fn <= 0:
            continue
        ring = _slip_ring(r)
        if ring is None:
            continue
        contact_ticks += 1
        if ring:
            ring_ticks += 1
            if mu and pool[1] > 0.0:
                rel_ref.append(abs(pool[0] / pool[1] - mu) / mu)
            if e is not None:
                rel_ring.append(e)
                share = _per_pad(r, "slip_load_fraction")
                if share and max(share) > LOADED_RING:
                    rel_loaded_ring.append(e)
    out["mu_rel_err_median"] = _median(rel)
    out["mu_in_band_fraction"] = _share(in_band)
    out["mu_below_band_fraction"] = _share(below_band)
    out["slip_ring_fraction"] = ring_ticks / contact_ticks if contact_ticks else None
    out["mu_rel_err_slip_ring_median"] = _median(rel_ring)
    out["mu_rel_err_loaded_ring_median"] = _median(rel_loaded_ring)
    out["mu_rel_err_slip_ring_reference_median"] = _median(rel_ref)
    if events is None:
        events = trial_events(trial) if trial is not None else []
    out.update(event_columns(rows, events))
    t_hold = next((r["t_s"] for r in rows if r["phase"] == "hold"), None)
    out["hold_start_s"] = t_hold
    out["load_step_response_s"] = None
    out["load_step_in_hold"] = None
    if trial is not None and getattr(trial, "mass_step", False) and trial.mass_step_onset_s is not None:
        onset = float(trial.mass_step_onset_s)
        phase_at = next((r["phase"] for r in rows if _clock(r) >= onset - 1e-9), None)
        out["load_step_in_hold"] = phase_at == "hold"
        out["load_step_response_s"] = load_step_response_s(rows, onset, float(trial.mass_step_ramp_s or 0.0))
    return out


#: the summary's reaction fields per pool: (count prefix, figure prefix, kinds pooled)
_REACTION_POOLS = (
    ("events", "events_", EVENT_KINDS),
    ("load_step_events", "load_step_", ("load_step",)),
    ("wet_events", "wet_", ("wet",)),
)


def _reaction_field_names(counts: str, figures: str) -> tuple[str, ...]:
    return (
        f"{counts}_needed", f"{counts}_not_needed", f"{counts}_not_carried", f"{counts}_failed",
        f"{figures}catch_median_s", f"{figures}catch_p90_s", f"{figures}catch_slip_median_mm",
    )  # fmt: skip


#: the per-method summary's fields, in table order
SUMMARY_FIELDS = (
    "method", "trials", "errors", "drop_rate", "drop_rate_ci_low", "drop_rate_ci_high",
    "drops_beyond_oracle", "grip_ratio_vs_oracle_median", "grip_ratio_vs_oracle_geomean",
    "grip_ratio_vs_oracle_p90", "grip_ratio_vs_oracle_max",
    *(f for counts, figures, _ in _REACTION_POOLS for f in _reaction_field_names(counts, figures)),
    "held_rate", "max_slip_mm_median", "max_slip_mm_max",
    "grip_ratio_median", "grip_ratio_iqr", "grip_ratio_p90",
    "grip_ratio_median_held", "resolution_limited_trials", "grip_ratio_median_held_unlimited",
    "grip_ratio_floor_median",
    "mu_abs_err_median", "mu_rel_err_median", "mu_in_band_fraction", "mu_below_band_fraction",
    "slip_ring_fraction_median", "mu_rel_err_slip_ring_median", "mu_rel_err_loaded_ring_median",
    "mu_rel_err_slip_ring_reference_median",
    "load_steps", "load_steps_outside_hold",
    "load_step_failures",
    "load_step_response_median_s", "load_step_response_p90_s",
)  # fmt: skip


def _p90(xs: Iterable[Any]) -> float | None:
    v = _finite(xs)
    return float(np.percentile(v, 90)) if v else None


def _reaction_summary(
    ok: Sequence[dict[str, Any]], counts: str, figures: str, kinds: Sequence[str]
) -> dict[str, Any]:
    """Counts and catch figures over the events of ``kinds`` in the trial rows ``ok``."""
    ev = [{c: r.get(f"{k}_{c}") for c in _EVENT_COLUMNS} for r in ok for k in kinds]
    needed = [e for e in ev if e["needed"] is True]
    caught = [e for e in needed if not e["failed"]]
    names = _reaction_field_names(counts, figures)
    values = (
        len(needed),
        sum(1 for e in ev if e["needed"] is False),
        sum(1 for e in ev if e["carried"] is False),
        sum(1 for e in needed if e["failed"]),
        _median(e["catch_s"] for e in caught),
        _p90(e["catch_s"] for e in caught),
        _median(e["catch_slip_mm"] for e in caught),
    )
    return dict(zip(names, values, strict=True))


def _limited(r: dict[str, Any]) -> bool:
    f = r.get("resolution_limited_fraction")
    return f is not None and math.isfinite(f) and f > RESOLUTION_LIMITED


def summarise_method(method: str, results: Sequence[dict[str, Any]]) -> dict[str, Any]:
    """Aggregate one method's trial rows (as :func:`trial_metrics` made them, plus ``error``).

    Drops: ``drop_rate`` with its Wilson 95 % interval (``drop_rate_ci_low`` / ``_high``, see
    :func:`wilson_interval`); ``drops_beyond_oracle``: trials this method dropped that the oracle
    did not (the rows' ``oracle_dropped``), None when no row says what the oracle did;
    ``grip_ratio_vs_oracle_median``: the median over held trials of the rows'
    ``grip_ratio_vs_oracle`` (the trial's grip ratio over the oracle's on the same trial), and its
    tail over the same trials: ``..._geomean`` (the geometric mean: a trial squeezing 4x weighs
    as much as one at 1/4x, and a third of the trials at 3-18x cannot hide behind a median of 1),
    ``..._p90`` and ``..._max``.

    Reaction, for all events (``events_*``) and per kind (``load_step_*``, ``wet_*``): how many
    needed a response (``..._events_needed``), needed none (``..._not_needed``), met no carried
    object (``..._not_carried``), and failed among those that needed one (``..._failed``); the
    median and p90 catch time and the median catch slip over the events that needed a response
    and were caught (a failure has no catch time, and an event that needed none no catch).

    grip_ratio_* are over the trials' medians (``grip_ratio_median_held``: held trials only, the
    figure the gentleness target is about; ``..._held_unlimited``: held trials whose hold was not
    resolution-limited, see :func:`trial_metrics`; ``grip_ratio_floor_median``: the median no
    controller on this gripper could have gone below on these trials, a held limited trial
    counting with its own ratio and any other with 1.0); the ``load_step_response_*`` figures
    are over the trials whose step fell in the hold, and one whose response is None counts in
    ``load_step_failures``; the band fractions are means over the trials (so that a trial counts
    by its share of ticks); a trial that raised counts only in ``errors``.
    """
    ok = [r for r in results if not r.get("error")]
    n = len(ok)
    dropped = [bool(r.get("dropped")) for r in ok]
    held = [bool(r.get("held")) for r in ok]
    gr = _finite(r.get("grip_ratio_median") for r in ok)
    gr_held = _finite(r.get("grip_ratio_median") for r in ok if r.get("held"))
    limited = [_limited(r) for r in ok]
    gr_free = _finite(
        r.get("grip_ratio_median") for r, lim in zip(ok, limited, strict=True) if r.get("held") and not lim
    )
    # the least suite median these trials allow: a held, resolution-limited trial cannot go
    # below its own ratio (its next looser count could not hold); any other counts as 1.0
    floor = [
        float(r["grip_ratio_median"]) if lim and r.get("held") and r.get("grip_ratio_median") else 1.0
        for r, lim in zip(ok, limited, strict=True)
    ]
    all_steps = [r for r in ok if r.get("trial_mass_step")]
    steps = [r for r in all_steps if r.get("load_step_in_hold")]
    resp = [r.get("load_step_response_s") for r in steps]
    slips = _finite(r.get("max_slip_mm") for r in ok)
    ci: tuple[float | None, float | None] = wilson_interval(sum(dropped), n) if n else (None, None)
    vs_oracle = [r for r in ok if r.get("oracle_dropped") is not None]
    vs_held = [v for v in _finite(r.get("grip_ratio_vs_oracle") for r in ok if r.get("held")) if v > 0.0]
    out = {
        "method": method,
        "trials": n,
        "errors": len(results) - n,
        "drop_rate": (sum(dropped) / n) if n else None,
        "drop_rate_ci_low": ci[0],
        "drop_rate_ci_high": ci[1],
        "drops_beyond_oracle": (
            sum(1 for r in vs_oracle if r.get("dropped") and not r["oracle_dropped"]) if vs_oracle else None
        ),
        "grip_ratio_vs_oracle_median": _median(vs_held),
        "grip_ratio_vs_oracle_geomean": float(np.exp(np.mean(np.log(vs_held)))) if vs_held else None,
        "grip_ratio_vs_oracle_p90": _p90(vs_held),
        "grip_ratio_vs_oracle_max": max(vs_held) if vs_held else None,
        "held_rate": (sum(held) / n) if n else None,
        "max_slip_mm_median": _median(slips),
        "max_slip_mm_max": max(slips) if slips else None,
        "grip_ratio_median": _median(gr),
        "grip_ratio_iqr": _iqr(gr),
        "grip_ratio_p90": float(np.percentile(gr, 90)) if gr else None,
        "grip_ratio_median_held": _median(gr_held),
        "resolution_limited_trials": sum(limited),
        "grip_ratio_median_held_unlimited": _median(gr_free),
        "grip_ratio_floor_median": _median(floor),
        "mu_abs_err_median": _median(r.get("mu_abs_err_median") for r in ok),
        "mu_rel_err_median": _median(r.get("mu_rel_err_median") for r in ok),
        "mu_in_band_fraction": _mean(r.get("mu_in_band_fraction") for r in ok),
        "mu_below_band_fraction": _mean(r.get("mu_below_band_fraction") for r in ok),
        "slip_ring_fraction_median": _median(r.get("slip_ring_fraction") for r in ok),
        "mu_rel_err_slip_ring_median": _median(r.get("mu_rel_err_slip_ring_median") for r in ok),
        "mu_rel_err_loaded_ring_median": _median(r.get("mu_rel_err_loaded_ring_median") for r in ok),
        "mu_rel_err_slip_ring_reference_median": _median(
            r.get("mu_rel_err_slip_ring_reference_median") for r in ok
        ),
        "load_steps": len(steps),
        "load_steps_outside_hold": len(all_steps) - len(steps),
        "load_step_failures": sum(1 for x in resp if x is None),
        "load_step_response_median_s": _median(resp),
        "load_step_response_p90_s": _p90(resp),
    }
    for counts, figures, kinds in _REACTION_POOLS:
        out.update(_reaction_summary(ok, counts, figures, kinds))
    return {k: out[k] for k in SUMMARY_FIELDS}
