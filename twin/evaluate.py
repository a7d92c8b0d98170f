"""``python -m twin evaluate``: a suite of randomized trials for each method, in parallel.

    python -m twin evaluate --suite smoke                    # local process pool, os.cpu_count() workers
    python -m twin evaluate --suite standard --workers 2 --out out/eval/standard
    python -m twin evaluate --suite smoke --ray local        # a local Ray instance (pip install '.[ray]')
    python -m twin evaluate --suite smoke --ray ray://head:10001

Writes to --out (default out/eval/<suite>): trials.csv (one row per trial x method),
summary.json (per method, plus the run's metadata), summary.md (the table), fig_<scenario>.png
(the paper's figure per method for each of the suite's ``figures``), outcome_vs_mu.png and
outcome_vs_load.png. The suite schema is in :mod:`twin.evaluation.suite`; the metrics in
:mod:`twin.evaluation.metrics`; docs/evaluation.md explains both.
"""

from __future__ import annotations

import argparse
import os
import sys
import time
from dataclasses import asdict
from pathlib import Path
from typing import Any

from twin.cliargs import int_in, output_dir, seed
from twin.errors import TwinError
from twin.evaluation.execute import Progress, run_local, run_ray
from twin.evaluation.metrics import summarise_method
from twin.evaluation.report import markdown_table, plot_outcomes, plot_paper_figure, write_csv, write_json
from twin.evaluation.suite import MAX_TRIALS, Suite, generate_trials, load_suite

__all__ = ["EvaluationResult", "make_tasks", "register_cli", "run_suite"]


class EvaluationResult:
    def __init__(self, rows: list[dict[str, Any]], summaries: list[dict[str, Any]], meta: dict[str, Any],
                 files: list[Path]) -> None:  # fmt: skip
        self.rows, self.summaries, self.meta, self.files = rows, summaries, meta, files


def make_tasks(suite: Suite, *, figures: bool = True) -> list[dict[str, Any]]:
    """Every (trial, method) pair, trial-major, then one figure run per (figure scenario, method)."""
    trials = generate_trials(suite)
    tasks: list[dict[str, Any]] = []
    for t in trials:
        for j, m in enumerate(suite.methods):
            tasks.append(
                {"kind": "trial", "key": [t.index, j], "suite": suite.name, "trial": asdict(t),
                 "method": {"estimator": m.estimator, "controller": m.controller}}
            )  # fmt: skip
    if figures:
        for f in suite.figures:
            for j, m in enumerate(suite.methods):
                tasks.append(
                    {"kind": "figure", "key": [f, j], "scenario": f, "seed": suite.seed,
                     "method": {"estimator": m.estimator, "controller": m.controller}}
                )  # fmt: skip
    # the slow figure runs first, so that they do not trail at the end of a parallel run
    return sorted(tasks, key=lambda t: t["kind"] != "figure")


def run_suite(
    suite: Suite,
    *,
    out: Path | None,
    workers: int | None = None,
    ray_address: str | None = None,
    figures: bool = True,
    progress: bool = True,
) -> EvaluationResult:
    """Run the suite; write its outputs to ``out`` (nothing is written when out is None)."""
    from twin.evaluation.suite import Trial

    workers = workers or os.cpu_count() or 1
    tasks = make_tasks(suite, figures=figures)
    bar = Progress(suite.name, len(tasks), enabled=progress)
    t0 = time.perf_counter()
    try:
        if ray_address:
            results = run_ray(tasks, address=ray_address, workers=workers, on_result=bar.update)
        else:
            results = run_local(tasks, workers=workers, on_result=bar.update)
    finally:
        bar.close()
    wall = time.perf_counter() - t0
    by_key = {(r["kind"], tuple(r["key"])): r for r in results}
    labels = [m.label for m in suite.methods]
    rows: list[dict[str, Any]] = []
    for t in generate_trials(suite):
        trow = Trial.as_row(t)
        for j, label in enumerate(labels):
            r = by_key[("trial", (t.index, j))]
            m = suite.methods[j]
            row = {"suite": suite.name, "method": label, "estimator": m.estimator, "controller": m.controller,
                   **trow, **r.get("metrics", {}), "error": r["error"],
                   "task_wall_s": r["task_wall_s"]}  # fmt: skip
            rows.append(row)
    summaries = [summarise_method(lab, [r for r in rows if r["method"] == lab]) for lab in labels]
    busy = sum(r["task_wall_s"] for r in results)
    meta = {
        "suite": suite.name,
        "source": suite.source,
        "seed": suite.seed,
        "trials": suite.trials,
        "methods": labels,
        "runs": len(tasks),
        "executor": f"ray:{ray_address}" if ray_address else ("inline" if workers <= 1 else "process_pool"),
        "workers": workers,
        "wall_time_s": wall,
        "task_time_s": busy,
        "errors": [
            {"key": r["key"], "kind": r["kind"], "error": r["error"], "traceback": r.get("traceback", "")}
            for r in results if r["error"]
        ][:20],
    }  # fmt: skip
    files: list[Path] = []
    if out is not None:
        out.mkdir(parents=True, exist_ok=True)
        write_csv(rows, out / "trials.csv")
        write_json({"meta": meta, "methods": summaries}, out / "summary.json")
        md = (
            f"# Suite {suite.name}: {suite.trials} trials x {len(labels)} methods (seed {suite.seed})\n\n"
            + markdown_table(summaries)
            + f"\n{len(tasks)} runs in {wall:.0f} s wall ({meta['executor']}, {workers} workers).\n"
        )
        (out / "summary.md").write_text(md)
        files += [out / "trials.csv", out / "summary.json", out / "summary.md"]
        if figures:
            for f in suite.figures:
                traces = []
                for j, label in enumerate(labels):
                    r = by_key[("figure", (f, j))]
                    if not r["error"]:
                        traces.append((label, r["trace"]))
                if traces:
                    files.append(plot_paper_figure(f, traces, out / f"fig_{f}.png"))
        ok = [r for r in rows if not r["error"]]
        if ok:
            files.append(
                plot_outcomes(
                    ok, labels, "trial_mu", "initial friction coefficient mu", out / "outcome_vs_mu.png"
                )
            )
            files.append(
                plot_outcomes(ok, labels, "trial_mass_final_kg", "object mass after any load step [kg]",
                              out / "outcome_vs_load.png")
            )  # fmt: skip
    return EvaluationResult(rows, summaries, meta, files)


def cmd_evaluate(args: argparse.Namespace) -> int:
    from dataclasses import replace

    suite = load_suite(args.suite)
    if args.trials is not None:
        suite = replace(suite, trials=args.trials)
    if args.seed is not None:
        suite = replace(suite, seed=args.seed)
    if args.out:
        out = args.out
    else:
        try:
            out = output_dir(str(Path("out") / "eval" / suite.name))
        except argparse.ArgumentTypeError as e:
            raise TwinError(f"the default output folder: {e}; pass --out") from None
    res = run_suite(
        suite,
        out=out,
        workers=args.workers,
        ray_address=args.ray,
        figures=not args.no_figures,
        progress=not args.quiet,
    )
    if not args.quiet:
        print((out / "summary.md").read_text(), end="")
        for p in res.files:
            print(f"wrote {p}")
    errors = res.meta["errors"]
    if errors:
        print(f"{len(errors)} run(s) failed; first: {errors[0]['error']}", file=sys.stderr)
    return 1 if errors and args.strict else 0


def register_cli(subparsers: Any) -> None:
    """Add ``evaluate`` to ``python -m twin`` (called by twin.cli)."""
    e = subparsers.add_parser("evaluate", help="run an evaluation suite (randomized trials x methods)")
    e.add_argument(
        "--suite", default="smoke", help="a suite name in twin/suites/ or a YAML path; default smoke"
    )
    e.add_argument(
        "--out", metavar="DIR", type=output_dir, help="output directory (default out/eval/<suite>)"
    )
    e.add_argument(
        "--workers", type=int_in(1, 256), default=None, help="parallel workers (default os.cpu_count())"
    )
    e.add_argument(
        "--ray", metavar="ADDRESS", default=None,
        help="run the trials as Ray tasks on this cluster address, or 'local' to start a local instance",
    )  # fmt: skip
    e.add_argument(
        "--trials", type=int_in(1, MAX_TRIALS), default=None, help="override the suite's trial count"
    )
    e.add_argument("--seed", type=seed, default=None, help="override the suite's master seed")
    e.add_argument("--no-figures", action="store_true", help="skip the paper-figure runs and plots")
    e.add_argument("--strict", action="store_true", help="exit 1 if any run raised")
    e.add_argument("-q", "--quiet", action="store_true", help="no progress line, no table")
    e.set_defaults(func=cmd_evaluate)
