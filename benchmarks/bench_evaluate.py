"""Benchmark of the evaluation suite's parallelism: the same small suite with 1 worker (in this
process) and with a 2-worker process pool (spawned) in the same run, wall times and speedup.

Usage: ``.venv/bin/python benchmarks/bench_evaluate.py [--suite smoke] [--trials 4] [--workers 1 2]
[--ray]``. Prints figures; the last line is JSON. Target: report the 1 -> 2
worker speedup (ideal 2x on two free cores; the pool's spawn and import cost, about 1-2 s per
worker, is included).
"""

from __future__ import annotations

import argparse
import json
import os

from msgspec.structs import replace

from twin.evaluation import load_suite
from twin.evaluation.run import run_suite


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--suite", default="smoke")
    ap.add_argument("--trials", type=int, default=4, help="trials (x the suite's methods); default 4")
    ap.add_argument("--workers", type=int, nargs="+", default=[1, 2])
    ap.add_argument(
        "--ray", action="store_true", help="also time a local Ray instance with the largest count"
    )
    args = ap.parse_args()
    suite = replace(load_suite(args.suite), trials=args.trials)
    walls: dict[str, float] = {}
    runs = 0
    for w in args.workers:
        res = run_suite(suite, out=None, workers=w, figures=False, progress=False)
        runs = res.meta["runs"]
        walls[str(w)] = res.meta["wall_time_s"]
        print(f"workers={w}: {runs} runs in {res.meta['wall_time_s']:.1f} s wall "
              f"({res.meta['task_time_s']:.1f} s of run time, {len(res.meta['errors'])} errors)")  # fmt: skip
    out: dict[str, object] = {"suite": suite.name, "trials": suite.trials, "runs": runs,
                              "cpu_count": os.cpu_count(), "wall_s": walls}  # fmt: skip
    w0, w1 = str(args.workers[0]), str(args.workers[-1])
    out[f"speedup_{w0}_to_{w1}"] = walls[w0] / walls[w1]
    print(f"speedup {w0} -> {w1} workers: {walls[w0] / walls[w1]:.2f}x")
    if args.ray:
        res = run_suite(
            suite, out=None, workers=args.workers[-1], ray_address="local", figures=False, progress=False
        )
        out["wall_s"][f"ray_local_{w1}"] = res.meta["wall_time_s"]  # type: ignore[index]
        print(f"ray local ({w1} CPUs, includes starting the instance): {res.meta['wall_time_s']:.1f} s wall")
    print(json.dumps(out))


if __name__ == "__main__":
    main()
