"""Running an evaluation suite: its trials for each method, in parallel (a process pool or Ray),
the rows paired with the oracle's, the per-method summaries and the tables and plots.

:func:`run_suite` runs one master seed, :func:`run_seeds` several (each seed's outputs in
``<out>/seed<k>/``, the pooled ones in ``<out>/``): trials.csv (one row per trial x method),
summary.json (per method, plus the run's metadata), summary.md (the table), fig_<scenario>.png
(the paper's figure per method for each of the suite's ``figures``), outcome_vs_mu.png and
outcome_vs_load.png. The suite's own seed is its tuning seed; the tables say whether the seeds
they cover are held out from it. The command line is ``python -m twin evaluate``
(:mod:`twin.cli.evaluate`); the suite schema is in :mod:`twin.evaluation.suite`, the metrics in
:mod:`twin.evaluation.metrics`, and docs/evaluation.md explains both.
"""

from __future__ import annotations

import math
import os
import time
from collections.abc import Sequence
from dataclasses import asdict
from pathlib import Path
from typing import Any

from msgspec.structs import replace

from twin.errors import TwinError
from twin.evaluation.execute import Progress, run_local, run_ray
from twin.evaluation.metrics import summarise_method
from twin.evaluation.report import (
    markdown_table,
    plot_outcomes,
    plot_paper_figure,
    seeds_caption,
    write_csv,
    write_json,
)
from twin.evaluation.suite import ORACLE_CONTROLLER, Suite, generate_trials

__all__ = ["EvaluationResult", "check_seeds", "make_tasks", "pair_with_oracle", "run_seeds", "run_suite"]


class EvaluationResult:
    def __init__(self, rows: list[dict[str, Any]], summaries: list[dict[str, Any]], meta: dict[str, Any],
                 files: list[Path]) -> None:  # fmt: skip
        self.rows, self.summaries, self.meta, self.files = rows, summaries, meta, files


def make_tasks(suite: Suite, *, figures: bool = True, plugins: Sequence[str] = ()) -> list[dict[str, Any]]:
    """Every (trial, method) pair, trial-major, then one figure run per (figure scenario, method); each
    task names the ``plugins`` its worker imports first."""
    trials = generate_trials(suite)
    tasks: list[dict[str, Any]] = []
    for t in trials:
        for j, m in enumerate(suite.methods):
            tasks.append(
                {"kind": "trial", "key": [t.index, j], "suite": suite.name, "trial": asdict(t),
                 "method": {"estimator": m.estimator, "controller": m.controller,
                            "set": [[k, v] for k, v in m.set.items()]}}
            )  # fmt: skip
    if figures:
        for f in suite.figures:
            for j, m in enumerate(suite.methods):
                tasks.append(
                    {"kind": "figure", "key": [f, j], "scenario": f, "seed": suite.seed,
                     "method": {"estimator": m.estimator, "controller": m.controller,
                                "set": [[k, v] for k, v in m.set.items()]}}
                )  # fmt: skip
    for task in tasks:
        task["plugins"] = list(plugins)
    # the slow figure runs first, so that they do not trail at the end of a parallel run
    return sorted(tasks, key=lambda t: t["kind"] != "figure")


def _ratio(a: Any, b: Any) -> float | None:
    if a is None or b is None:
        return None
    a, b = float(a), float(b)
    if not (math.isfinite(a) and math.isfinite(b)) or b <= 0:
        return None
    return a / b


def pair_with_oracle(rows: Sequence[dict[str, Any]], oracle: str | None) -> list[dict[str, Any]]:
    """The rows of one suite run, each with the oracle's result on the same trial beside it.

    ``grip_ratio_vs_oracle`` is the row's ``grip_ratio_median`` over the oracle row's on the same
    ``trial_index`` (1.0 on the oracle's own rows): how much harder than the ground-truth
    reference a method gripped. ``oracle_dropped`` is whether the oracle dropped that trial (then
    no controller at 30 Hz on this gripper could have saved it). Both are None when ``oracle``
    (the oracle method's label) is None or not among the rows, or when the oracle's run on that
    trial raised; the ratio also when either grip ratio is missing.
    """
    ref: dict[Any, dict[str, Any]] = {}
    if oracle is not None:
        ref = {r["trial_index"]: r for r in rows if r["method"] == oracle and not r.get("error")}
    out = []
    for r in rows:
        o = ref.get(r["trial_index"], {})
        ratio = _ratio(r.get("grip_ratio_median"), o.get("grip_ratio_median"))
        out.append({**r, "grip_ratio_vs_oracle": ratio, "oracle_dropped": o.get("dropped")})
    return out


def oracle_label(suite: Suite) -> str | None:
    """The label of the suite's first method with the oracle controller (None without one)."""
    return next((m.label for m in suite.methods if m.controller == ORACLE_CONTROLLER), None)


def _heading(suite: Suite, n_methods: int, tuning_seed: int | None) -> str:
    return (
        f"# Suite {suite.name}: {suite.trials} trials x {n_methods} methods "
        f"({seeds_caption([suite.seed], tuning_seed, held_out_suite=suite.held_out)})\n\n"
    )


def _write_outcome_plots(rows: Sequence[dict[str, Any]], labels: Sequence[str], out: Path) -> list[Path]:
    ok = [r for r in rows if not r["error"]]
    if not ok:
        return []
    return [
        plot_outcomes(ok, labels, "trial_mu", "initial friction coefficient mu", out / "outcome_vs_mu.png"),
        plot_outcomes(ok, labels, "trial_mass_final_kg", "object mass after any load step [kg]",
                      out / "outcome_vs_load.png"),
    ]  # fmt: skip


def run_suite(
    suite: Suite,
    *,
    out: Path | None,
    workers: int | None = None,
    ray_address: str | None = None,
    figures: bool = True,
    progress: bool = True,
    tuning_seed: int | None = None,
    label: str | None = None,
    plugins: Sequence[str] = (),
    ray_pip: bool = False,
) -> EvaluationResult:
    """Run the suite; write its outputs to ``out`` (nothing is written when out is None).

    ``tuning_seed`` (the suite's own seed from its file, when ``suite.seed`` may have been
    overridden) lets the table say whether this run's seed is held out (a suite marked
    ``held_out`` is, at any seed); ``label`` names the run on the progress line; ``plugins`` are the
    modules every worker imports first (:mod:`twin.plugins`). Every method's estimator and controller
    must be known, here and in the workers, before any trial starts. On Ray the code is shipped to the
    workers and each node is checked first (:func:`~twin.evaluation.execute.run_ray`; ``ray_pip``: Ray
    installs the driver's dependency versions on each node); the nodes' reports go to the metadata.
    """
    from twin.evaluation.execute import check_methods, registered_names
    from twin.evaluation.suite import Trial

    workers = workers or os.cpu_count() or 1
    tasks = make_tasks(suite, figures=figures, plugins=plugins)
    check_methods([t["method"] for t in tasks], registered_names(plugins), "this process")
    bar = Progress(label or suite.name, len(tasks), enabled=progress)
    t0 = time.perf_counter()
    ray_nodes: list[dict[str, Any]] = []
    try:
        if ray_address:
            results = run_ray(tasks, address=ray_address, workers=workers, on_result=bar.update, pip=ray_pip,
                              checks=ray_nodes)  # fmt: skip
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
        for j, lab in enumerate(labels):
            r = by_key[("trial", (t.index, j))]
            m = suite.methods[j]
            row = {"suite": suite.name, "suite_seed": suite.seed, "method": lab, "estimator": m.estimator,
                   "controller": m.controller, **trow, **r.get("metrics", {}), "error": r["error"],
                   "task_wall_s": r["task_wall_s"]}  # fmt: skip
            rows.append(row)
    rows = pair_with_oracle(rows, oracle_label(suite))
    summaries = [summarise_method(lab, [r for r in rows if r["method"] == lab]) for lab in labels]
    busy = sum(r["task_wall_s"] for r in results)
    meta = {
        "suite": suite.name,
        "source": suite.source,
        "seed": suite.seed,
        "tuning_seed": tuning_seed,
        "held_out": True if suite.held_out else (None if tuning_seed is None else suite.seed != tuning_seed),
        "trials": suite.trials,
        "methods": labels,
        "runs": len(tasks),
        "executor": f"ray:{ray_address}" if ray_address else ("inline" if workers <= 1 else "process_pool"),
        "ray_nodes": [{k: r.get(k) for k in ("node", "python", "twin_file", "problems")} for r in ray_nodes],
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
        md = (
            _heading(suite, len(labels), tuning_seed)
            + markdown_table(summaries)
            + f"\n{len(tasks)} runs in {wall:.0f} s wall ({meta['executor']}, {workers} workers).\n"
        )
        files += _write_tables(out, rows, meta, summaries, md)
        if figures:
            for f in suite.figures:
                traces = []
                for j, lab in enumerate(labels):
                    r = by_key[("figure", (f, j))]
                    if not r["error"]:
                        traces.append((lab, r["trace"]))
                if traces:
                    files.append(plot_paper_figure(f, traces, out / f"fig_{f}.png"))
            files += _write_outcome_plots(rows, labels, out)
    return EvaluationResult(rows, summaries, meta, files)


def _write_tables(
    out: Path, rows: list[dict[str, Any]], meta: dict[str, Any], summaries: list[dict[str, Any]], md: str
) -> list[Path]:
    """trials.csv, summary.json and summary.md (``md``) in ``out``; the paths written."""
    out.mkdir(parents=True, exist_ok=True)
    write_csv(rows, out / "trials.csv")
    write_json({"meta": meta, "methods": summaries}, out / "summary.json")
    (out / "summary.md").write_text(md)
    return [out / "trials.csv", out / "summary.json", out / "summary.md"]


def check_seeds(seeds: Sequence[int]) -> None:
    if not seeds:
        raise TwinError("--seeds: give at least one seed")
    if len(set(seeds)) != len(seeds):
        raise TwinError(f"--seeds: each seed once, got {' '.join(str(k) for k in seeds)}")


def run_seeds(
    suite: Suite,
    seeds: Sequence[int],
    *,
    out: Path | None,
    workers: int | None = None,
    ray_address: str | None = None,
    figures: bool = True,
    progress: bool = True,
    plugins: Sequence[str] = (),
    ray_pip: bool = False,
) -> EvaluationResult:
    """Run the suite once per master seed and pool the trials of all of them.

    ``suite.seed`` is the tuning seed (the one parameters may be tuned on; a suite marked
    ``held_out`` has none); the seeds run are held out unless it is among them, and the pooled
    table says which. Each seed's run writes its outputs to ``out/seed<k>/``; ``out`` gets the
    pooled trials.csv, summary.json and summary.md (and, with ``figures``, the pooled outcome
    plots). The trials of different seeds differ, so the oracle pairing is done within each
    seed's run, before pooling.
    """
    check_seeds(seeds)
    tuning = suite.tuning_seed
    labels = [m.label for m in suite.methods]
    runs: list[tuple[int, EvaluationResult]] = []
    t0 = time.perf_counter()
    for k in seeds:
        res = run_suite(
            replace(suite, seed=k),
            out=None if out is None else out / f"seed{k}",
            workers=workers,
            ray_address=ray_address,
            figures=figures,
            progress=progress,
            tuning_seed=tuning,
            label=f"{suite.name} seed {k}",
            plugins=plugins,
            ray_pip=ray_pip,
        )
        runs.append((k, res))
    wall = time.perf_counter() - t0
    rows = [r for _k, res in runs for r in res.rows]
    summaries = [summarise_method(lab, [r for r in rows if r["method"] == lab]) for lab in labels]
    first = runs[0][1].meta
    meta = {
        "suite": suite.name,
        "source": suite.source,
        "seeds": list(seeds),
        "tuning_seed": tuning,
        # a held-out suite always; a tuned one unless its tuning seed is among them; else nothing to say
        "held_out": True if suite.held_out else (None if tuning is None else tuning not in seeds),
        "trials_per_seed": suite.trials,
        "trials": suite.trials * len(seeds),
        "methods": labels,
        "runs": sum(res.meta["runs"] for _k, res in runs),
        "executor": first["executor"],
        "workers": first["workers"],
        "wall_time_s": wall,
        "task_time_s": sum(res.meta["task_time_s"] for _k, res in runs),
        "per_seed": [
            {"seed": k, "out": f"seed{k}", "wall_time_s": res.meta["wall_time_s"],
             "errors": len(res.meta["errors"])}
            for k, res in runs
        ],
        "errors": [{**e, "seed": k} for k, res in runs for e in res.meta["errors"]][:20],
    }  # fmt: skip
    files: list[Path] = []
    if out is not None:
        md = (
            f"# Suite {suite.name}: {len(seeds)} x {suite.trials} trials x {len(labels)} methods, pooled\n\n"
            f"{meta['trials']} trials per method over "
            f"{seeds_caption(list(seeds), tuning, held_out_suite=suite.held_out)}.\n\n"
            + markdown_table(summaries)
            + f"\nPer seed: {', '.join(f'seed{k}/' for k in seeds)}. {meta['runs']} runs in "
            f"{wall:.0f} s wall ({meta['executor']}, {meta['workers']} workers).\n"
        )
        files += _write_tables(out, rows, meta, summaries, md)
        if figures:
            files += _write_outcome_plots(rows, labels, out)
        files += [p for _k, res in runs for p in res.files]
    return EvaluationResult(rows, summaries, meta, files)
