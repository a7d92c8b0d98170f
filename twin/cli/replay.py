"""``python -m twin replay`` (the estimator and controller re-run on a recording) and ``plot``."""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path
from typing import Any

from twin.cli.flags import stack_name
from twin.cli.session import report_recording
from twin.cliargs import MAX_OVERRIDES, output_file, port, seed
from twin.errors import TwinError, brief
from twin.recording.writer import replay_metadata
from twin.tabular import jsonable, write_csv

__all__ = ["cmd_plot", "cmd_replay", "register_cli"]


def register_cli(sub: Any) -> None:
    rp = sub.add_parser("replay", help="re-run the estimator and controller on a recording (offline)")
    rp.add_argument("recording", metavar="RUN.mcap", help="a recording made with run --record")
    rp.add_argument("--scenario", default=None, help="override the scenario recorded in the file")
    rp.add_argument(
        "--estimator", type=stack_name("estimator"), default=None,
        help="observation model name (default: the recorded one)",
    )
    rp.add_argument(
        "--controller", type=stack_name("controller"), default=None,
        help="controller name (default: the recorded one)",
    )  # fmt: skip
    rp.add_argument("--seed", type=seed, default=None, help="random seed (default: the recorded one)")
    rp.add_argument(
        "--summary",
        metavar="PATH",
        type=output_file,
        help="write the summary JSON (with the comparison) here",
    )
    rp.add_argument("--trace", metavar="CSV", type=output_file, help="write every replayed tick here")
    rp.add_argument("--record", metavar="MCAP", type=output_file, help="record the replay too")
    rp.add_argument(
        "--dashboard",
        action="store_true",
        help="watch the replay on the dashboard (read-only, at the recorded pace unless --fast)",
    )
    rp.add_argument("--host", default="127.0.0.1", help="dashboard bind address; default 127.0.0.1")
    rp.add_argument("--port", type=port, default=8080, help="dashboard port; default 8080")
    rp.add_argument("--fast", action="store_true", help="with --dashboard: as fast as it computes")
    rp.add_argument(
        "--linger",
        action="store_true",
        help="with --dashboard: keep the page up after the replay, until Ctrl-C",
    )
    rp.add_argument(
        "--loop",
        action="store_true",
        help="with --dashboard: replay again and again until Ctrl-C (the summary is the first pass's)",
    )
    rp.add_argument("-q", "--quiet", action="store_true", help="print nothing but errors")
    rp.set_defaults(func=cmd_replay)

    pl = sub.add_parser("plot", help="the paper's figures from a recording")
    pl.add_argument("recording", metavar="RUN.mcap", help="a recording made with run --record")
    pl.add_argument(
        "--out",
        metavar="PNG",
        type=output_file,
        help="figure 1 here, figure 2 beside it as <stem>_cf.png (default: RUN.png)",
    )
    pl.set_defaults(func=cmd_plot)


def cmd_replay(args: argparse.Namespace) -> int:
    from twin.backend import make_backend
    from twin.replay import compare_replay
    from twin.runner import Runner
    from twin.scenario import load_scenario

    backend = make_backend("replay")
    backend.configure({"path": args.recording})
    rec = backend.recording  # type: ignore[attr-defined]
    run = rec.run
    scenario_arg = args.scenario or run.get("scenario_arg") or run.get("scenario")
    if not scenario_arg:
        raise TwinError(f"{args.recording}: no scenario in its metadata; pass --scenario")
    # the run's own --set overrides, so the replay rebuilds the same scenario
    overrides = [(str(k), v) for k, v in run.get("set", [])][:MAX_OVERRIDES]
    scenario = load_scenario(scenario_arg, overrides)
    seed = args.seed if args.seed is not None else int(run.get("seed", scenario.seed))
    estimator = args.estimator or str(run.get("estimator", "paper"))
    controller = args.controller or str(run.get("controller", "paper"))
    _check_recorded_names(args.recording, estimator, controller)
    n = backend.n_ticks  # type: ignore[attr-defined]
    recorder = None
    if args.record:
        from twin.recording import Recorder

        meta = replay_metadata(
            scenario, scenario_arg=scenario_arg, seed=seed, overrides=overrides, estimator=estimator,
            controller=controller, backend="replay", duration_s=None, pacing="fast",
        )  # fmt: skip
        recorder = Recorder(args.record, metadata={**meta, "replay_of": str(args.recording)})
    sinks: list[Any] = [recorder] if recorder is not None else []
    dashboard = None
    if args.dashboard:
        from twin.dashboard import Dashboard

        # read-only: a control would change the replayed run and its comparison with the recording
        dashboard = Dashboard(host=args.host, port=args.port, read_only=True, estimators=(estimator,))
        sinks.append(dashboard.publish)
        print(f"dashboard: {dashboard.url}", file=sys.stderr, flush=True)
    if (args.loop or args.linger) and not args.dashboard:
        raise TwinError("replay --loop and --linger keep the dashboard up: add --dashboard")

    def replay_once() -> Any:
        return Runner(
            backend,
            scenario,
            estimator=estimator,
            controller=controller,
            seed=seed,
            pacing="realtime" if args.dashboard and not args.fast else "fast",
            duration_s=(n - 0.5) / scenario.control_hz,  # exactly the recorded ticks
            sinks=sinks,
        ).run()

    try:
        result = replay_once()
        if recorder is not None:  # the first pass only
            recorder.close()
            sinks.remove(recorder)
        try:
            while args.loop:
                backend.configure({"path": args.recording})  # from the first tick again
                replay_once()
            if args.linger and dashboard is not None:
                print(f"replay ended; dashboard still at {dashboard.url} (Ctrl-C quits)", file=sys.stderr,
                      flush=True)  # fmt: skip
                while True:
                    time.sleep(0.5)
        except KeyboardInterrupt:
            pass
    finally:
        backend.close()
        if recorder is not None and not recorder.closed:
            recorder.close()
        if dashboard is not None:
            dashboard.close()
    summary = jsonable(result.summary)
    summary["replay"] = jsonable(compare_replay(result.rows, rec))
    recorded = rec.metadata.get("summary")
    if recorded and "mu_hat_final" in recorded:
        summary["replay"]["recorded_mu_hat_final"] = json.loads(recorded["mu_hat_final"])
    if args.summary:
        Path(args.summary).write_text(json.dumps(summary, indent=2) + "\n")
    if args.trace:
        write_csv(result.rows, Path(args.trace))
    if recorder is not None:
        report_recording(recorder, quiet=args.quiet)
    if not args.quiet:  # stdout: the summary as --summary writes it
        print(json.dumps(summary, indent=2), flush=True)
    return 0


def _check_recorded_names(path: str, estimator: str, controller: str) -> None:
    """The stack a recording names must be registered here: a one-line error that says the name came from
    the file, and how to load it or choose another, before anything runs."""
    from twin.estimators import CONTROLLERS, ESTIMATORS

    for kind, name, known in (("estimator", estimator, ESTIMATORS), ("controller", controller, CONTROLLERS)):
        if name not in known:
            raise TwinError(
                f"{path} was recorded with the {kind} {brief(name)}, which is not registered here: load "
                f"the module that registers it with --plugin MODULE, or choose another with --{kind} "
                f"(known: {', '.join(sorted(known))})"
            )


def cmd_plot(args: argparse.Namespace) -> int:
    from twin.plot import plot_recording

    out = Path(args.out) if args.out else Path(args.recording).with_suffix(".png")
    for p in plot_recording(args.recording, out):
        print(f"wrote {p}", flush=True)
    return 0
