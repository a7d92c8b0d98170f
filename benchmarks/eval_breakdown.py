"""Break an evaluation's per-trial results down by a trial parameter (default: sensor noise).

    python benchmarks/eval_breakdown.py out/eval/standard/trials.csv
    python benchmarks/eval_breakdown.py out/eval/standard/trials.csv --by trial_mu --edges 0.4 0.8

Prints one markdown table row per method and band (trials, held, drop rate, grip ratio median
over held trials, and the same over held trials that were not resolution-limited, mu relative
error median overall and on slip-ring ticks), then the rows as JSON on the last line.
"""

from __future__ import annotations

import argparse
import csv
import itertools
import json
import math
import sys
from pathlib import Path
from typing import Any

import numpy as np

from twin.evaluation.metrics import RESOLUTION_LIMITED


def _num(v: str) -> float | None:
    try:
        x = float(v)
    except (TypeError, ValueError):
        return None
    return x if math.isfinite(x) else None


def _median(xs: list[float | None]) -> float | None:
    v = [x for x in xs if x is not None]
    return float(np.median(v)) if v else None


def breakdown(rows: list[dict[str, str]], by: str, edges: list[float]) -> list[dict[str, Any]]:
    bounds = [-math.inf, *edges, math.inf]
    out = []
    for method in dict.fromkeys(r["method"] for r in rows):
        for lo, hi in itertools.pairwise(bounds):
            band = [r for r in rows if r["method"] == method and lo <= (_num(r[by]) or 0.0) < hi]
            if not band:
                continue
            held = [r for r in band if r["held"] == "True"]
            free = [r for r in held if (_num(r["resolution_limited_fraction"]) or 0.0) <= RESOLUTION_LIMITED]
            ring = [_num(r["mu_rel_err_slip_ring_median"]) for r in band]
            out.append({
                "method": method,
                "band": f"{by} in [{lo:g}, {hi:g})",
                "trials": len(band),
                "held_rate": len(held) / len(band),
                "drop_rate": sum(r["dropped"] == "True" for r in band) / len(band),
                "grip_ratio_median_held": _median([_num(r["grip_ratio_median"]) for r in held]),
                "grip_ratio_median_held_unlimited": _median([_num(r["grip_ratio_median"]) for r in free]),
                "unlimited_held_trials": len(free),
                "mu_rel_err_median": _median([_num(r["mu_rel_err_median"]) for r in band]),
                "mu_rel_err_slip_ring_median": _median(ring),
            })  # fmt: skip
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
    with args.trials_csv.open() as f:
        rows = list(csv.DictReader(f))
    if not rows or args.by not in rows[0]:
        print(f"no column {args.by!r} in {args.trials_csv}", file=sys.stderr)
        return 2
    res = breakdown(rows, args.by, sorted(args.edges))
    print(
        "| method | band | trials | held | drop rate | grip ratio median, held | held, not "
        "resolution-limited (trials) | mu rel err median | mu rel err, slip ring |"
    )
    print("| --- | --- | --- | --- | --- | --- | --- | --- | --- |")
    for r in res:
        print(
            f"| {r['method']} | {r['band']} | {r['trials']} | {_f(r['held_rate'], True)} | "
            f"{_f(r['drop_rate'], True)} | {_f(r['grip_ratio_median_held'])} | "
            f"{_f(r['grip_ratio_median_held_unlimited'])} ({r['unlimited_held_trials']}) | "
            f"{_f(r['mu_rel_err_median'], True)} | {_f(r['mu_rel_err_slip_ring_median'], True)} |"
        )
    print(json.dumps(res))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
