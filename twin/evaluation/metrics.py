"""Per-trial metrics from a run's rows (with ground truth), and their summary per method.

Per trial, beside the runner's summary:

* ``load_step_response_s``: from the onset of the mass step (known from the trial) to the first
  tick whose measured grip force ``fn_n`` reaches the level the new load needs (the ground-truth
  least holding force ``gt_min_normal_force_n`` at the first tick after the step's ramp has
  ended, times ``level``, default 1.0): the first tick at or after the onset that satisfies it,
  so a grip that already sufficed answers within a tick. ``None`` with no load step, or when
  the level is never reached before unload while the object is carried (it fell, or it was
  not carried at the step): a failure.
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
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Sequence
from typing import Any

import numpy as np

__all__ = [
    "SUMMARY_FIELDS",
    "load_step_response_s",
    "summarise_method",
    "trial_metrics",
]

_HOLDING = ("lift", "hold", "replace")
#: a trial whose hold was resolution-limited on more than this fraction of ticks is "limited"
RESOLUTION_LIMITED = 0.5
#: a slip ring whose points carry more than this share of a pad's F_n is "loaded"
LOADED_RING = 0.05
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
        if r["t_s"] >= onset_s + ramp_s - 1e-9:
            v = r.get("gt_min_normal_force_n")
            if v is not None and math.isfinite(v) and v > 0:
                need = level * float(v)
                break
    if need is None:
        return None
    for r in rows:
        t = r["t_s"]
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
    rows: Sequence[dict[str, Any]], summary: dict[str, Any], trial: Any | None = None
) -> dict[str, Any]:
    """One trial's metrics (a flat dict of scalars) from its rows, summary and trial definition."""
    out: dict[str, Any] = {k: summary.get(k) for k in _RUN_KEYS}
    hold = [r for r in rows if r["phase"] == "hold"]
    holding = [r for r in rows if r["phase"] in _HOLDING]
    ratios = []
    for r in hold:
        fmin = r.get("gt_min_normal_force_n")
        fn = r.get("fn_n")
        if fmin and fmin > 0 and fn is not None and math.isfinite(fn):
            ratios.append(fn / fmin)
    out["grip_ratio_iqr"] = _iqr(ratios)
    out["resolution_limited_fraction"] = _resolution_limited_fraction(rows, hold)
    rel = []
    in_band = []
    below_band = []
    rel_ring = []
    rel_loaded_ring = []
    ring_ticks = 0
    contact_ticks = 0
    for r in holding:
        mu, mh = r.get("gt_mu"), r.get("mu_hat")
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
    t_hold = next((r["t_s"] for r in rows if r["phase"] == "hold"), None)
    out["hold_start_s"] = t_hold
    out["load_step_response_s"] = None
    out["load_step_in_hold"] = None
    if trial is not None and getattr(trial, "mass_step", False) and trial.mass_step_onset_s is not None:
        onset = float(trial.mass_step_onset_s)
        phase_at = next((r["phase"] for r in rows if r["t_s"] >= onset - 1e-9), None)
        out["load_step_in_hold"] = phase_at == "hold"
        out["load_step_response_s"] = load_step_response_s(rows, onset, float(trial.mass_step_ramp_s or 0.0))
    return out


#: the per-method summary's fields, in table order
SUMMARY_FIELDS = (
    "method", "trials", "errors", "drop_rate", "held_rate", "max_slip_mm_median", "max_slip_mm_max",
    "grip_ratio_median", "grip_ratio_iqr", "grip_ratio_p90",
    "grip_ratio_median_held", "resolution_limited_trials", "grip_ratio_median_held_unlimited",
    "grip_ratio_floor_median",
    "mu_abs_err_median", "mu_rel_err_median", "mu_in_band_fraction", "mu_below_band_fraction",
    "slip_ring_fraction_median", "mu_rel_err_slip_ring_median", "mu_rel_err_loaded_ring_median",
    "load_steps", "load_steps_outside_hold",
    "load_step_failures",
    "load_step_response_median_s", "load_step_response_p90_s",
)  # fmt: skip


def _limited(r: dict[str, Any]) -> bool:
    f = r.get("resolution_limited_fraction")
    return f is not None and math.isfinite(f) and f > RESOLUTION_LIMITED


def summarise_method(method: str, results: Sequence[dict[str, Any]]) -> dict[str, Any]:
    """Aggregate one method's trial rows (as :func:`trial_metrics` made them, plus ``error``).

    grip_ratio_* are over the trials' medians (``grip_ratio_median_held``: held trials only, the
    figure the gentleness target is about; ``..._held_unlimited``: held trials whose hold was not
    resolution-limited, see :func:`trial_metrics`; ``grip_ratio_floor_median``: the median no
    controller on this gripper could have gone below on these trials, a held limited trial
    counting with its own ratio and any other with 1.0); the load-step figures are over the trials whose
    step fell in the hold, and one whose response is None counts as a load-step failure; the band
    fractions are means over the trials (so that a trial counts by its share of ticks); a trial
    that raised counts only in ``errors``.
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
    return {
        "method": method,
        "trials": n,
        "errors": len(results) - n,
        "drop_rate": (sum(dropped) / n) if n else None,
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
        "load_steps": len(steps),
        "load_steps_outside_hold": len(all_steps) - len(steps),
        "load_step_failures": sum(1 for x in resp if x is None),
        "load_step_response_median_s": _median(resp),
        "load_step_response_p90_s": float(np.percentile(_finite(resp), 90)) if _finite(resp) else None,
    }
