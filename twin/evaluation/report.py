"""The suite's outputs: trials.csv, summary.json, summary.md and the figures (matplotlib, Agg)."""

from __future__ import annotations

import json
import math
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from twin.evaluation.metrics import wilson_interval
from twin.tabular import jsonable, write_csv

__all__ = [
    "MD_COLUMN_TITLES",
    "drop_interval",
    "markdown_table",
    "plot_outcomes",
    "plot_paper_figure",
    "seeds_caption",
    "terminal_table",
    "write_csv",
    "write_json",
]


def write_json(obj: Any, path: Path) -> None:
    path.write_text(json.dumps(jsonable(obj), indent=2) + "\n")


def _fmt(v: Any, kind: str = "") -> str:
    if v is None:
        return "-"
    if kind == "pct":
        return f"{100 * v:.0f} %"
    if kind == "ms":
        return f"{1000 * v:.0f}"
    if isinstance(v, float):
        return f"{v:.3g}" if abs(v) < 1000 else f"{v:.0f}"
    return str(v)


def drop_interval(s: dict[str, Any]) -> tuple[float, float] | None:
    """A summary's 95 % interval on its drop rate: its own ``drop_rate_ci_low/high`` when it has
    them, else the Wilson interval of ``drop_rate`` x ``trials`` drops (None without a rate)."""
    lo, hi = s.get("drop_rate_ci_low"), s.get("drop_rate_ci_high")
    if lo is not None and hi is not None:
        return (float(lo), float(hi))
    rate, n = s.get("drop_rate"), s.get("trials")
    if rate is None or not n:
        return None
    return wilson_interval(round(rate * n), int(n))


def _drop_cell(s: dict[str, Any]) -> str:
    rate = s.get("drop_rate")
    if rate is None:
        return "-"
    ci = drop_interval(s)
    if ci is None:
        return f"{100 * rate:.0f}"
    return f"{100 * rate:.0f} [{100 * ci[0]:.0f}-{100 * ci[1]:.0f}]"


def _two(s: dict[str, Any], a: str, b: str, kind: str = "", *, paren: bool = False) -> str:
    """Two summary fields in one cell, ``a / b`` (or ``a (b)``); '-' when the summary has neither."""
    va, vb = s.get(a), s.get(b)
    if va is None and vb is None:
        return "-"
    return f"{_fmt(va, kind)} ({_fmt(vb, kind)})" if paren else f"{_fmt(va, kind)} / {_fmt(vb, kind)}"


def _vs_oracle_cell(s: dict[str, Any]) -> str:
    """The per-trial grip over the oracle's: its median and its tail."""
    keys = ("median", "geomean", "p90", "max")
    if all(s.get(f"grip_ratio_vs_oracle_{k}") is None for k in keys):
        return "-"
    return " / ".join(_fmt(s.get(f"grip_ratio_vs_oracle_{k}")) for k in keys)


def _method_cell(s: dict[str, Any]) -> str:
    return str(s["method"]) + (f" ({s['errors']} errors)" if s.get("errors") else "")


# (title, how the cell is formed from one method's summary); the reaction columns read fields
# that the metrics may not carry yet, and show '-' until they do
_MD_COLUMNS: tuple[tuple[str, Callable[[dict[str, Any]], str]], ...] = (
    ("method", _method_cell),
    ("trials", lambda s: _fmt(s.get("trials"))),
    ("held", lambda s: _fmt(s.get("held_rate"), "pct")),
    ("drop % [95 % CI]", _drop_cell),
    ("lost where the oracle held", lambda s: _fmt(s.get("drops_beyond_oracle"))),
    ("max slip med / max [mm]", lambda s: _two(s, "max_slip_mm_median", "max_slip_mm_max")),
    ("grip ratio med (IQR)", lambda s: _two(s, "grip_ratio_median", "grip_ratio_iqr", paren=True)),
    ("grip / oracle med / geo mean / p90 / max", _vs_oracle_cell),
    ("grip ratio, held, not resolution-limited (limited)",
     lambda s: _two(s, "grip_ratio_median_held_unlimited", "resolution_limited_trials", paren=True)),
    ("mu rel err, slip ring (field reference)",
     lambda s: _two(s, "mu_rel_err_slip_ring_median", "mu_rel_err_slip_ring_reference_median", "pct",
                    paren=True)),
    ("mu in 90 % band (below)",
     lambda s: _two(s, "mu_in_band_fraction", "mu_below_band_fraction", "pct", paren=True)),
    ("events needing response (failed)", lambda s: _two(s, "events_needed", "events_failed", paren=True)),
    ("catch med/p90 ms", lambda s: _two(s, "events_catch_median_s", "events_catch_p90_s", "ms")),
    ("catch slip mm", lambda s: _fmt(s.get("events_catch_slip_median_mm"))),
)  # fmt: skip

#: the table's column titles, in order
MD_COLUMN_TITLES = tuple(c[0] for c in _MD_COLUMNS)


def markdown_table(summaries: Sequence[dict[str, Any]]) -> str:
    """One row per method (the numbers of summary.json, rounded; '-' for a figure a summary
    does not carry)."""
    head = "| " + " | ".join(MD_COLUMN_TITLES) + " |"
    sep = "| " + " | ".join("---" for _ in _MD_COLUMNS) + " |"
    lines = [head, sep]
    for s in summaries:
        lines.append("| " + " | ".join(cell(s) for _title, cell in _MD_COLUMNS) + " |")
    return "\n".join(lines) + "\n"


def terminal_table(summaries: Sequence[dict[str, Any]], width: int = 80) -> str:
    """The table's key figures in ``width`` columns, for a terminal (summary.md has every column):
    method, trials, held, lost where the oracle held, and the grip over the oracle's per trial (median,
    geometric mean, p90, max)."""
    head = ("trials", "held", "lost", "grip/oracle med", "geo", "p90", "max")
    widths = (6, 5, 4, 15, 5, 5, 5)
    name_w = max(12, width - sum(widths) - len(widths) - 1)

    def cell(v: Any, kind: str = "") -> str:
        return _fmt(v, kind) if v is not None else "-"

    lines = [f"{'method':<{name_w}} " + " ".join(f"{h:>{w}}" for h, w in zip(head, widths, strict=True))]
    for s in summaries:
        name = str(s["method"])
        name = name if len(name) <= name_w else name[: name_w - 1] + "~"
        vals = (
            cell(s.get("trials")), cell(s.get("held_rate"), "pct"), cell(s.get("drops_beyond_oracle")),
            *(cell(s.get(f"grip_ratio_vs_oracle_{k}")) for k in ("median", "geomean", "p90", "max")),
        )  # fmt: skip
        lines.append(f"{name:<{name_w}} " + " ".join(f"{v:>{w}}" for v, w in zip(vals, widths, strict=True)))
    return "\n".join(lines) + "\n"


def seeds_caption(seeds: Sequence[int], tuning_seed: int | None, *, held_out_suite: bool = False) -> str:
    """Which master seeds a table covers, and whether they are held out: from the tuning seed (the
    suite's own seed, the one parameters may be tuned on), or all of them for a suite nothing is
    tuned on (``held_out_suite``). With neither, the seeds only."""
    many = len(seeds) != 1
    listed = ", ".join(f"{k} (tuning seed)" if many and k == tuning_seed else str(k) for k in seeds)
    head = f"seeds {listed} pooled" if many else f"seed {listed}"
    if held_out_suite:
        return f"{head}, held out (nothing is tuned on this suite)"
    if tuning_seed is None:
        return head
    if not many and seeds[0] == tuning_seed:
        return f"{head}, the tuning seed"
    if not many:
        return f"{head}, held out (tuning seed {tuning_seed})"
    if tuning_seed in seeds:
        return f"{head}: includes the tuning seed, not held out"
    return f"{head}, held out (tuning seed {tuning_seed} not among them)"


def _plt() -> Any:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def _arr(xs: Sequence[Any]) -> np.ndarray:
    return np.array([math.nan if x is None else float(x) for x in xs], dtype=float)


def plot_paper_figure(
    scenario: str, traces: Sequence[tuple[str, dict[str, list[Any]]]], out: Path, *, dpi: int = 110
) -> Path:
    """The paper's figure per method (columns): grip force with the least holding force (top),
    mu estimate with its 90 % credible band and the true mu (bottom), phases shaded."""
    from twin.plot import PHASE_COLOURS

    plt = _plt()
    n = max(1, len(traces))
    fig, axes = plt.subplots(
        2, n, sharex="col", figsize=(4.2 * n, 5.5), squeeze=False, constrained_layout=True
    )
    for j, (label, tr) in enumerate(traces):
        t = _arr(tr["t_s"])
        period = float(np.median(np.diff(t))) if len(t) > 1 else 1 / 30
        spans: list[tuple[str, float, float]] = []
        for ti, ph in zip(t, tr["phase"], strict=True):
            if spans and spans[-1][0] == ph:
                spans[-1] = (ph, spans[-1][1], ti + period)
            else:
                spans.append((str(ph), ti, ti + period))
        ax_f, ax_mu = axes[0][j], axes[1][j]
        for ax in (ax_f, ax_mu):
            seen: set[str] = set()
            for ph, t0, t1 in spans:
                ax.axvspan(t0, t1, color=PHASE_COLOURS.get(ph, "#eee"), alpha=0.8, lw=0, zorder=0,
                           label=ph if ax is ax_f and j == 0 and ph not in seen else None)  # fmt: skip
                seen.add(ph)
        ax_f.plot(t, _arr(tr["fn_n"]), color="C0", lw=1.2, label="grip force $F_n$" if j == 0 else None)
        ax_f.plot(t, _arr(tr["gt_min_normal_force_n"]), color="k", ls=":", lw=1.0,
                  label="least force that holds (truth)" if j == 0 else None)  # fmt: skip
        ax_f.set_title(label, fontsize=9)
        lo, hi = _arr(tr["mu_ci_low"]), _arr(tr["mu_ci_high"])
        ax_mu.fill_between(t, lo, hi, color="C1", alpha=0.3, lw=0, label="90 % credible band")
        ax_mu.plot(t, _arr(tr["mu_hat"]), color="C1", lw=1.2, label=r"$\hat\mu$")
        ax_mu.plot(t, _arr(tr["gt_mu"]), color="k", ls="--", lw=1.0, label=r"true $\mu$")
        ax_mu.set_xlabel("time [s]")
        if j == 0:
            ax_f.set_ylabel("normal force [N]")
            ax_mu.set_ylabel(r"$\mu$")
            ax_f.legend(loc="upper right", fontsize=6, ncol=2)
            ax_mu.legend(loc="upper right", fontsize=6)
    fig.suptitle(f"{scenario}: grip force and friction estimate per method", fontsize=10)
    fig.savefig(out, dpi=dpi)
    plt.close(fig)
    return out


def plot_outcomes(
    rows: Sequence[dict[str, Any]], methods: Sequence[str], x_key: str, x_label: str, out: Path,
    *, bins: int = 5, dpi: int = 110,
) -> Path:  # fmt: skip
    """Per method: grip ratio median per trial against x (trials not held marked x, top), and the
    failure rate (not held: dropped, or never carried) in equal-width bins of x (bottom)."""
    plt = _plt()
    fig, (ax_g, ax_d) = plt.subplots(2, 1, sharex=True, figsize=(8, 6.5), constrained_layout=True)
    xs_all = _arr([r.get(x_key) for r in rows])
    finite = xs_all[np.isfinite(xs_all)]
    edges = np.linspace(finite.min(), finite.max(), bins + 1) if finite.size else np.array([0.0, 1.0])
    if edges[0] == edges[-1]:
        edges = np.array([edges[0] - 0.5, edges[0] + 0.5])
    centres = 0.5 * (edges[1:] + edges[:-1])
    width = (edges[1] - edges[0]) / (len(methods) + 1)
    for k, m in enumerate(methods):
        mr = [r for r in rows if r["method"] == m and not r.get("error")]
        x = _arr([r.get(x_key) for r in mr])
        g = _arr([r.get("grip_ratio_median") for r in mr])
        d = np.array([not r.get("held") for r in mr], dtype=bool)
        c = f"C{k}"
        ax_g.scatter(x[~d], g[~d], s=18, color=c, alpha=0.8, label=m)
        if d.any():
            gd = np.where(np.isfinite(g[d]), g[d], 1.0)
            ax_g.scatter(x[d], gd, s=40, marker="x", color=c, label=f"{m} not held")
        idx = np.clip(np.digitize(x, edges[1:-1]), 0, len(centres) - 1)
        rate = [d[idx == b].mean() if (idx == b).any() else math.nan for b in range(len(centres))]
        ax_d.bar(centres + (k - (len(methods) - 1) / 2) * width, rate, width=width, color=c, label=m)
    ax_g.axhline(1.0, color="k", lw=0.8, ls=":")
    ax_g.axhline(1 / 0.75, color="0.4", lw=0.8, ls="--", label="target 1.33")
    ax_g.set_yscale("log")
    ax_g.set_ylabel("grip ratio median (F_n / least)")
    ax_g.legend(fontsize=6, ncol=2)
    ax_d.set_ylabel("not held (dropped or never carried)")
    ax_d.set_ylim(0, 1.05)
    ax_d.set_xlabel(x_label)
    ax_d.legend(fontsize=6)
    fig.savefig(out, dpi=dpi)
    plt.close(fig)
    return out
