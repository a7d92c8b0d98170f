"""Benchmark of evaluation throughput: the same suite run with 1 worker (in this process) and with a
2-worker process pool in the same run; wall time, CPU time, trials per CPU-second and the 1 -> 2
worker speedup. With ``--reference DIR`` the same measurement is also made on another checkout of
the project (say, an older revision in a git worktree) in the same run, and the throughput ratio
printed.

Usage: ``.venv/bin/python benchmarks/bench_evaluate.py [--suite standard] [--trials 4]
[--workers 1 2] [--reference DIR] [--ray]``. Prints figures; the last line is JSON. Targets:
1 -> 2 workers >= 1.8x; with a reference, trials per CPU-second >= 2x the reference's.

CPU time is this process's plus its finished children's (the pool's workers are joined before it
is read), user + system; it includes the pool's spawn and import cost.
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import subprocess
import sys
import time
from pathlib import Path
from typing import Any


def _cpu_s() -> float:
    total = 0.0
    for who in (resource.RUSAGE_SELF, resource.RUSAGE_CHILDREN):
        ru = resource.getrusage(who)
        total += ru.ru_utime + ru.ru_stime
    return total


def measure(suite_name: str, trials: int, workers: list[int]) -> dict[str, Any]:
    """Run the suite once per worker count; wall and CPU seconds and runs of each."""
    from msgspec.structs import replace

    from twin.evaluation import load_suite
    from twin.evaluation.run import run_suite

    suite = replace(load_suite(suite_name), trials=trials)
    out: dict[str, Any] = {}
    for w in workers:
        c0, t0 = _cpu_s(), time.perf_counter()
        res = run_suite(suite, out=None, workers=w, figures=False, progress=False)
        wall, cpu = time.perf_counter() - t0, _cpu_s() - c0
        runs = int(res.meta["runs"])
        out[str(w)] = {"runs": runs, "wall_s": wall, "cpu_s": cpu, "errors": len(res.meta["errors"]),
                       "trials_per_cpu_s": runs / cpu, "trials_per_wall_s": runs / wall}  # fmt: skip
    return out


def _reference(directory: Path, args: argparse.Namespace) -> dict[str, Any]:
    """The same measurement on another checkout, in a child process that imports it first."""
    env = dict(os.environ, PYTHONPATH=str(directory))
    cmd = [sys.executable, __file__, "--child", "--suite", args.suite, "--trials", str(args.trials),
           "--workers", *map(str, args.workers)]  # fmt: skip
    proc = subprocess.run(cmd, env=env, cwd=directory, capture_output=True, text=True, check=False)
    if proc.returncode != 0:
        raise SystemExit(f"reference run failed: {proc.stderr.strip().splitlines()[-1:]}")
    return json.loads(proc.stdout.strip().splitlines()[-1])


def _commit(directory: Path) -> str:
    proc = subprocess.run(["git", "-C", str(directory), "rev-parse", "--short", "HEAD"], capture_output=True,
                          text=True, check=False)  # fmt: skip
    return proc.stdout.strip() or "unknown"


def _line(label: str, r: dict[str, Any]) -> str:
    return (f"{label}: {r['runs']} runs in {r['wall_s']:.1f} s wall, {r['cpu_s']:.1f} CPU-s "
            f"({r['trials_per_cpu_s']:.3f} trials per CPU-second, {r['errors']} errors)")  # fmt: skip


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--suite", default="standard")
    ap.add_argument("--trials", type=int, default=4, help="trials (x the suite's methods); default 4")
    ap.add_argument("--workers", type=int, nargs="+", default=[1, 2])
    ap.add_argument("--reference", type=Path, help="another checkout of the project to measure alike")
    ap.add_argument("--ray", action="store_true", help="also time a local Ray instance, largest count")
    ap.add_argument("--child", action="store_true", help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args.child:
        print(json.dumps(measure(args.suite, args.trials, args.workers)))
        return
    ours = measure(args.suite, args.trials, args.workers)
    w0, w1 = str(args.workers[0]), str(args.workers[-1])
    for w, r in ours.items():
        print(_line(f"workers={w}", r))
    speedup = ours[w0]["wall_s"] / ours[w1]["wall_s"]
    print(f"speedup {w0} -> {w1} workers (wall): {speedup:.2f}x (target >= 1.8)")
    out: dict[str, Any] = {"suite": args.suite, "trials": args.trials, "cpu_count": os.cpu_count(),
                           "commit": _commit(Path(__file__).parent), "runs": ours,
                           f"speedup_{w0}_to_{w1}": speedup, "speedup_ok": speedup >= 1.8}  # fmt: skip
    if args.reference is not None:
        ref = _reference(args.reference.resolve(), args)
        for w, r in ref.items():
            print(_line(f"reference {args.reference}, workers={w}", r))
        ratio = {w: ours[w]["trials_per_cpu_s"] / ref[w]["trials_per_cpu_s"] for w in ours}
        print("trials per CPU-second, ours / reference: " + ", ".join(f"{v:.2f}x ({w} worker(s))"
                                                                      for w, v in ratio.items()))  # fmt: skip
        out.update(reference=str(args.reference), reference_commit=_commit(args.reference),
                   reference_runs=ref, throughput_ratio=ratio,
                   throughput_ok=min(ratio.values()) >= 2.0)  # fmt: skip
    if args.ray:
        from msgspec.structs import replace

        from twin.evaluation import load_suite
        from twin.evaluation.run import run_suite

        suite = replace(load_suite(args.suite), trials=args.trials)
        res = run_suite(suite, out=None, workers=args.workers[-1], ray_address="local", figures=False,
                        progress=False)  # fmt: skip
        out[f"ray_local_{w1}_wall_s"] = res.meta["wall_time_s"]
        print(f"ray local ({w1} CPUs, includes starting the instance): {res.meta['wall_time_s']:.1f} s wall")
    print(json.dumps(out))


if __name__ == "__main__":
    main()
