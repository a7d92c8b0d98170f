"""Break an evaluation's per-trial results down by a trial parameter (default: sensor noise).

    python benchmarks/eval_breakdown.py out/eval/standard/trials.csv
    python benchmarks/eval_breakdown.py out/eval/standard/trials.csv --by trial_mu --edges 0.4 0.8

Prints one markdown table row per method and band (trials, held, drop rate, grip ratio median
over held trials, and the same over held trials that were not resolution-limited, mu relative
error median overall and on slip-ring ticks), each band summarised by the evaluation's own
:func:`~twin.evaluation.metrics.summarise_method`, then the rows as JSON on the last line.
"""

from __future__ import annotations

import argparse
import itertools
import json
import math
import sys
from pathlib import Path
from typing import Any

from twin.evaluation.metrics import summarise_method
from twin.tabular import read_csv


def breakdown(rows: list[dict[str, Any]], by: str, edges: list[float]) -> list[dict[str, Any]]:
    bounds = [-math.inf, *edges, math.inf]
    out = []
    for method in dict.fromkeys(r["method"] for r in rows):
        for lo, hi in itertools.pairwise(bounds):
            band = [r for r in rows if r["method"] == method and lo <= (r[by] or 0.0) < hi]
            if band:
                out.append({"band": f"{by} in [{lo:g}, {hi:g})", **summarise_method(method, band)})
    return out


def _f(v: Any, pct: bool = False) -> str:
    if v is None:
        return "-"
    return f"{100 * v:.0f} %" if pct else f"{v:.3g}"


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("trials_csv", type=Path)
    ap.add_argument("--by", default="trial_sensor_noise_n", help="a trials.csv column (a number)")
    ap.add_argument("--edges", type=float, nargs="+", default=[0.001, 0.002], help="band edges")
    args = ap.parse_args(argv)
    rows = read_csv(args.trials_csv)
    if not rows or args.by not in rows[0]:
        print(f"no column {args.by!r} in {args.trials_csv}", file=sys.stderr)
        return 2
    res = breakdown(rows, args.by, sorted(args.edges))
    print(
        "| method | band | trials | held | drop rate | grip ratio median, held | held, not "
        "resolution-limited (limited trials) | mu rel err median | mu rel err, slip ring | "
        "mu rel err, loaded ring | mu in 90 % band (below it) |"
    )
    print("| --- | --- | --- | --- | --- | --- | --- | --- | --- | --- | --- |")
    for r in res:
        print(
            f"| {r['method']} | {r['band']} | {r['trials']} | {_f(r['held_rate'], True)} | "
            f"{_f(r['drop_rate'], True)} | {_f(r['grip_ratio_median_held'])} | "
            f"{_f(r['grip_ratio_median_held_unlimited'])} ({r['resolution_limited_trials']}) | "
            f"{_f(r['mu_rel_err_median'], True)} | {_f(r['mu_rel_err_slip_ring_median'], True)} | "
            f"{_f(r['mu_rel_err_loaded_ring_median'], True)} | "
            f"{_f(r['mu_in_band_fraction'], True)} ({_f(r['mu_below_band_fraction'], True)}) |"
        )
    print(json.dumps(res))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
