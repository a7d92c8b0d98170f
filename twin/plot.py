"""The paper's figures from a recording (matplotlib, Agg: no display needed).

Figure 1: the grip (normal) force, and the friction estimate with its 90 % credible band (and
the true mu on the twin), over time, the grasp phases shaded. Figure 2: the contact
coefficient cf with its target band (cf_target +- delta_cf), and the gripper width (measured
and commanded).

    python -m twin plot RUN.mcap [--out RUN.png]    # writes RUN.png and RUN_cf.png
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any

import numpy as np

from twin.recording import Recording, read_recording

__all__ = ["PHASE_COLOURS", "plot_recording"]

PHASE_COLOURS = {
    "reach": "#f0f0f0",
    "load": "#fde0c5",
    "lift": "#d5e8d4",
    "hold": "#dae8fc",
    "replace": "#e1d5e7",
    "unload": "#fff2cc",
    "release": "#f8cecc",
}


def _series(msgs: list[dict[str, Any]], key: str) -> tuple[np.ndarray, np.ndarray]:
    t = np.array([m["time_s"] for m in msgs], dtype=float)
    v = np.array([math.nan if m.get(key) is None else float(m[key]) for m in msgs], dtype=float)
    return t, v


def _phase_spans(ctl: list[dict[str, Any]], period_s: float) -> list[tuple[str, float, float]]:
    spans: list[tuple[str, float, float]] = []
    for m in ctl:
        t, ph = float(m["time_s"]), str(m["phase"])
        if spans and spans[-1][0] == ph:
            spans[-1] = (ph, spans[-1][1], t + period_s)
        else:
            spans.append((ph, t, t + period_s))
    return spans


def _shade(ax: Any, spans: list[tuple[str, float, float]], *, label: bool) -> None:
    seen: set[str] = set()
    for ph, t0, t1 in spans:
        ax.axvspan(
            t0,
            t1,
            color=PHASE_COLOURS.get(ph, "#eeeeee"),
            alpha=0.8,
            lw=0,
            label=ph if label and ph not in seen else None,
            zorder=0,
        )
        seen.add(ph)


def plot_recording(path: str | Path | Recording, out_png: str | Path, *, dpi: int = 120) -> list[Path]:
    """Write figure 1 to ``out_png`` and figure 2 beside it (``<stem>_cf.png``); returns both paths."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    rec = path if isinstance(path, Recording) else read_recording(path)
    out1 = Path(out_png)
    out2 = out1.with_name(f"{out1.stem}_cf{out1.suffix or '.png'}")
    ctl = rec.topic("/controller")
    if not ctl:
        from twin.recording import RecordingError

        raise RecordingError(f"{rec.path}: no /controller messages to plot")
    t_ctl = np.array([m["time_s"] for m in ctl], dtype=float)
    period = float(np.median(np.diff(t_ctl))) if len(t_ctl) > 1 else 1 / 30
    spans = _phase_spans(ctl, period)
    run = rec.run
    title = (
        f"{run.get('scenario', rec.path.stem)}: estimator {run.get('estimator', '?')}, "
        f"controller {run.get('controller', '?')}, seed {run.get('seed', '?')}"
    )
    if not rec.complete:
        title += " (truncated recording)"

    # figure 1: grip force; mu estimate with the 90 % credible band
    fig, (ax_f, ax_mu) = plt.subplots(2, 1, sharex=True, figsize=(9, 6), constrained_layout=True)
    _shade(ax_f, spans, label=True)
    _shade(ax_mu, spans, label=False)
    contact = rec.topic("/contact")
    if contact:
        t, fn = _series(contact, "normal_force_n")
        ax_f.plot(t, fn, color="C0", lw=1.4, label="grip force $F_n$ (measured)")
    truth = rec.topic("/ground_truth")
    if truth:
        tt = np.array([m["time_s"] for m in truth], dtype=float)
        fmin = np.array(
            [math.nan if m.get("min_normal_force_n") is None else m["min_normal_force_n"] for m in truth],
            dtype=float,
        )
        ax_f.plot(tt, fmin, color="k", ls=":", lw=1.0, label="least force that holds (truth)")
    ax_f.set_ylabel("normal force [N]")
    ax_f.legend(loc="upper left", fontsize=7, ncol=3)
    ax_f.set_title(title, fontsize=9)
    est = rec.topic("/estimate")
    if est:
        t, mean = _series(est, "mean")
        _, lo = _series(est, "ci_low")
        _, hi = _series(est, "ci_high")
        ax_mu.fill_between(t, lo, hi, color="C1", alpha=0.3, lw=0, label="90 % credible interval")
        ax_mu.plot(t, mean, color="C1", lw=1.4, label=r"$\hat\mu$ (posterior mean)")
    if truth:
        tt, mu = _series(truth, "mu")
        ax_mu.plot(tt, mu, color="k", ls="--", lw=1.0, label=r"true $\mu$")
    ax_mu.set_ylabel(r"friction coefficient $\mu$")
    ax_mu.set_xlabel("time [s]")
    ax_mu.legend(loc="upper right", fontsize=7)
    fig.savefig(out1, dpi=dpi)
    plt.close(fig)

    # figure 2: cf with the target band; gripper width
    fig, (ax_cf, ax_w) = plt.subplots(2, 1, sharex=True, figsize=(9, 6), constrained_layout=True)
    _shade(ax_cf, spans, label=True)
    _shade(ax_w, spans, label=False)
    t, cf = _series(ctl, "cf")
    _, target = _series(ctl, "cf_target")
    _, band = _series(ctl, "delta_cf")
    ax_cf.fill_between(t, target - band, target + band, color="0.45", alpha=0.3, lw=0, label="target band")
    ax_cf.plot(t, target, color="k", lw=1.0, ls="--", label="cf target")
    ax_cf.plot(t, cf, color="C3", lw=1.2, label="cf")
    ax_cf.set_ylabel("contact coefficient cf")
    finite = np.isfinite(cf)
    lo_cf = float(np.nanmin(cf)) if finite.any() else 0.0
    hi_cf = max(float(np.nanmax(cf)) if finite.any() else 0.0, float(np.nanmax(target + band)))
    ax_cf.set_ylim(max(-1.0, min(0.0, lo_cf) - 0.05), min(1.05, hi_cf + 0.2))
    ax_cf.legend(loc="upper right", fontsize=7, ncol=5)
    ax_cf.set_title(title, fontsize=9)
    grip = rec.topic("/gripper/state")
    if grip:
        tg, w = _series(grip, "width_mm")
        ax_w.plot(tg, w, color="C0", lw=1.4, label="width (measured)")
    cmd = rec.topic("/command")
    if cmd:
        tc = np.array([m["time_s"] for m in cmd], dtype=float)
        wc = np.array([m["gripper"]["width_mm"] for m in cmd], dtype=float)
        ax_w.step(tc, wc, where="post", color="C4", lw=1.0, ls="--", label="width (commanded)")
    ax_w.set_ylabel("gripper width [mm]")
    ax_w.set_xlabel("time [s]")
    ax_w.legend(loc="upper right", fontsize=7)
    fig.savefig(out2, dpi=dpi)
    plt.close(fig)
    return [out1, out2]
