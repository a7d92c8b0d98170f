"""Command line: ``python -m twin run ...`` (also installed as ``gentle-grasp``).

python -m twin run --scenario cup_watering --fast --headless --summary s.json
python -m twin run --scenario shake --realtime --dashboard
python -m twin list
python -m twin run --scenario cup_watering --record run.mcap   # record, replay, plot
python -m twin replay run.mcap --estimator paper --summary replay.json
python -m twin plot run.mcap --out run.png
"""

from __future__ import annotations

import argparse
import json
import logging
import sys
import time
from pathlib import Path
from typing import Any, Literal

from controllers import ControllerError
from twin.cliargs import OneLineParser, duration_s, output_file, port, seed
from twin.errors import TwinError
from twin.tabular import jsonable, write_csv

__all__ = ["backend_config", "dashboard_read_only", "main"]

log = logging.getLogger("twin")


def backend_config(scenario: Any, *, seed: int, headless: bool) -> dict[str, Any]:
    """The backend configuration a scenario implies (the object and its schedules for the twin)."""
    cfg: dict[str, Any] = {
        "object": scenario.object,
        "seed": seed,
        "frame_hz": scenario.control_hz,
        "gui": not headless,
        "gripper_start_width_mm": scenario.gripper_width_mm,
    }
    if scenario.mu is not None:
        cfg["mu"] = scenario.mu
    if scenario.mass_kg is not None:
        cfg["mass_kg"] = scenario.mass_kg
    if scenario.sensor_noise_n is not None:
        cfg["sensor_noise_n"] = scenario.sensor_noise_n
    return cfg


def dashboard_read_only(backend: Any, *, read_only: bool, control: bool) -> bool:
    """Whether the dashboard gets no controls: when asked, and on a backend without ground truth
    (one that drives hardware) unless ``control`` (``--dashboard-control``) says otherwise."""
    from twin.backend import GroundTruthSource

    return read_only or (not isinstance(backend, GroundTruthSource) and not control)


class Progress:
    """One status line on stderr, refreshed at most twice a second."""

    def __init__(self, label: str, enabled: bool) -> None:
        self.label = label
        self.enabled = enabled
        self._last = 0.0
        self._tty = sys.stderr.isatty()

    def __call__(self, t_s: float, total_s: float) -> None:
        if not self.enabled:
            return
        now = time.monotonic()
        if now - self._last < 0.5:
            return
        self._last = now
        frac = min(1.0, t_s / total_s) if total_s > 0 else 1.0
        bar = "#" * int(frac * 30)
        msg = f"[{self.label}] [{bar:<30}] {t_s:6.1f}/{total_s:.1f} s"
        if self._tty:
            sys.stderr.write("\r" + msg)
        else:
            sys.stderr.write(msg + "\n")
        sys.stderr.flush()

    def close(self) -> None:
        if self.enabled and self._tty:
            sys.stderr.write("\n")


def cmd_run(args: argparse.Namespace) -> int:
    from twin.backend import make_backend
    from twin.runner import Runner
    from twin.scenario import load_scenario

    scenario = load_scenario(args.scenario)
    seed = args.seed if args.seed is not None else scenario.seed
    # --- recording: open the file first, so a bad path fails before the run starts
    recorder = None
    if args.record:
        import atexit

        from twin.recording import Recorder

        recorder = Recorder(args.record, metadata=_run_metadata(args, scenario, seed))
        atexit.register(recorder.close)  # a valid file even if the backend fails to start (idempotent)
    # --- end recording
    backend = make_backend(args.backend)
    cfg = backend_config(scenario, seed=seed, headless=not args.gui)
    if args.backend_config:
        from twin.yamlfiles import read_mapping

        cfg.update(read_mapping(args.backend_config, "--backend-config"))
    backend.configure(cfg)
    sinks: list[Any] = []
    commands = None
    dashboard = None
    if recorder is not None:  # recording
        sinks.append(recorder)
    if args.dashboard:
        try:
            from twin.dashboard import Dashboard
        except ModuleNotFoundError as e:
            raise TwinError(f"--dashboard: the dashboard is not available ({e})") from None
        from twin.estimators import ESTIMATORS

        choices = (args.estimator, *sorted(set(ESTIMATORS) - {args.estimator}))
        read_only = dashboard_read_only(backend, read_only=args.read_only, control=args.dashboard_control)
        if read_only and not args.read_only:
            print(
                f"dashboard: read-only on the {backend.name} backend "
                "(--dashboard-control enables its controls)",
                file=sys.stderr,
            )
        dashboard = Dashboard(host=args.host, port=args.port, read_only=read_only, estimators=choices)
        sinks.append(dashboard.publish)
        commands = dashboard.commands
        print(f"dashboard: {dashboard.url}", flush=True)
    pacing: Literal["realtime", "fast"] = "realtime" if args.realtime else "fast"
    progress = Progress(
        scenario.name, enabled=not args.quiet and (pacing == "realtime" or sys.stderr.isatty())
    )
    estimator = args.estimator
    try:
        while True:
            runner = Runner(
                backend,
                scenario,
                estimator=estimator,
                controller=args.controller,
                seed=seed,
                pacing=pacing,
                duration_s=args.duration,
                sinks=sinks,
                commands=commands,
                progress=progress,
            )
            result = runner.run()
            progress.close()
            estimator = runner.estimator_name
            summary = jsonable(result.summary)
            if args.summary:
                Path(args.summary).write_text(json.dumps(summary, indent=2) + "\n")
            if args.trace:
                write_csv(result.rows, Path(args.trace))
            if recorder is not None and not recorder.closed:  # recording: the first run only
                recorder.add_metadata("summary", summary)
                recorder.close()
                sinks.remove(recorder)
                _report_recording(recorder, quiet=args.quiet)
            if not args.quiet:
                brief = {k: v for k, v in summary.items() if k not in ("events", "counters")}
                print(json.dumps(brief, indent=2), flush=True)
            if dashboard is None:
                break
            if not runner.reset_requested:
                if not args.linger:
                    break
                print(
                    f"run ended; dashboard still at {dashboard.url}: press start or reset (Ctrl-C quits)",
                    flush=True,
                )
                chosen = _wait_for_start(dashboard, estimator)
                if chosen is None:
                    break
                estimator = chosen
            backend.configure(cfg)  # a fresh twin for the next run
    finally:
        progress.close()
        backend.close()
        if dashboard is not None:
            dashboard.close()
        if recorder is not None and not recorder.closed:  # recording: interrupted
            recorder.close()
            _report_recording(recorder, quiet=args.quiet)
    return 0


# --- recording, replay and plot -------------------------------------------------------------------------
def _run_metadata(args: argparse.Namespace, scenario: Any, seed: int) -> dict[str, Any]:
    """What a replay needs to rebuild the run: scenario (name and the --scenario given), seed, ..."""
    return {
        "scenario": scenario.name,
        "scenario_arg": (
            str(Path(args.scenario).resolve()) if Path(args.scenario).is_file() else args.scenario
        ),
        "seed": seed,
        "estimator": args.estimator,
        "controller": args.controller,
        "backend": getattr(args, "backend", "replay"),
        "duration_s": args.duration,
        "control_hz": scenario.control_hz,
        "object": scenario.object,
        "pacing": "realtime" if getattr(args, "realtime", False) else "fast",
        "argv": sys.argv[1:],
    }


def _report_recording(recorder: Any, *, quiet: bool) -> None:
    if recorder.errors:
        print(
            f"recording {recorder.path}: {recorder.errors} error(s), first: {recorder.error}; "
            f"{recorder.ticks_written} ticks kept",
            file=sys.stderr,
        )
    elif not quiet:
        print(
            f"recorded {recorder.ticks_written} ticks to {recorder.path} "
            f"({recorder.bytes_written / 2**20:.1f} MiB)",
            flush=True,
        )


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
    scenario = load_scenario(scenario_arg)
    seed = args.seed if args.seed is not None else int(run.get("seed", scenario.seed))
    estimator = args.estimator or run.get("estimator", "paper")
    controller = args.controller or run.get("controller", "paper")
    n = backend.n_ticks  # type: ignore[attr-defined]
    recorder = None
    if args.record:
        from twin.recording import Recorder

        meta_args = argparse.Namespace(
            scenario=scenario_arg, estimator=estimator, controller=controller, duration=None
        )
        recorder = Recorder(
            args.record,
            metadata={**_run_metadata(meta_args, scenario, seed), "replay_of": str(args.recording)},
        )
    runner = Runner(
        backend,
        scenario,
        estimator=estimator,
        controller=controller,
        seed=seed,
        pacing="fast",
        duration_s=(n - 0.5) / scenario.control_hz,  # exactly the recorded ticks
        sinks=[recorder] if recorder is not None else [],
    )
    try:
        result = runner.run()
    finally:
        backend.close()
        if recorder is not None:
            recorder.close()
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
        _report_recording(recorder, quiet=args.quiet)
    if not args.quiet:
        brief = {k: v for k, v in summary.items() if k not in ("events", "counters")}
        print(json.dumps(brief, indent=2), flush=True)
    return 0


def cmd_plot(args: argparse.Namespace) -> int:
    from twin.plot import plot_recording

    out = Path(args.out) if args.out else Path(args.recording).with_suffix(".png")
    for p in plot_recording(args.recording, out):
        print(f"wrote {p}", flush=True)
    return 0


# --- end recording, replay and plot


def _wait_for_start(dashboard: Any, estimator: str) -> str | None:
    """Block until the operator presses start or reset; the estimator to use, or None on Ctrl-C."""
    import queue as _queue

    from twin.estimators import ESTIMATORS

    try:
        while True:
            try:
                name, value = dashboard.commands.get(timeout=0.5)
            except _queue.Empty:
                continue
            if name in ("start", "reset"):
                return estimator
            if name == "estimator" and value in ESTIMATORS:
                estimator = str(value)
    except KeyboardInterrupt:
        return None


def cmd_list(args: argparse.Namespace) -> int:
    from twin.backend import registered_backends
    from twin.estimators import CONTROLLERS, ESTIMATORS, RECOMMENDED_STACK, TRUTH_CONTROLLERS
    from twin.objects import load_catalogue
    from twin.scenario import list_scenarios

    est, ctl = RECOMMENDED_STACK

    def mark(name: str, recommended: str) -> str:
        if name in TRUTH_CONTROLLERS:
            return f"{name} (evaluation only: reads ground truth)"
        return f"{name} (recommended)" if name == recommended else name

    print("backends:   ", ", ".join(registered_backends()))
    print("scenarios:  ", ", ".join(list_scenarios()))
    print("estimators: ", ", ".join(mark(n, est) for n in sorted(ESTIMATORS)))
    print("controllers:", ", ".join(mark(n, ctl) for n in sorted(CONTROLLERS)))
    print("objects:    ", ", ".join(sorted(load_catalogue())))
    print(f"recommended: --estimator {est} --controller {ctl} (docs/results.md)")
    return 0


def build_parser() -> argparse.ArgumentParser:
    p = OneLineParser(prog="python -m twin", description="Gentle grasp: twin, real rig, tools.")
    p.add_argument("-v", "--verbose", action="store_true", help="log at INFO level")
    sub = p.add_subparsers(dest="command", required=True)

    r = sub.add_parser("run", help="run a scenario in the closed loop")
    r.add_argument("--backend", default="sim", help="backend name (see `list`); default sim")
    r.add_argument(
        "--backend-config", metavar="YAML", help="extra backend settings (merged over the scenario's)"
    )
    r.add_argument("--scenario", default="cup_watering", help="a packaged scenario name or a YAML path")
    r.add_argument("--estimator", default="paper", help="observation model name; default paper")
    r.add_argument("--controller", default="paper", help="controller name; default paper")
    r.add_argument("--seed", type=seed, default=None, help="random seed (default: the scenario's)")
    pace = r.add_mutually_exclusive_group()
    pace.add_argument("--realtime", action="store_true", help="hold the control rate against the wall clock")
    pace.add_argument("--fast", action="store_true", help="as fast as possible (default)")
    view = r.add_mutually_exclusive_group()
    view.add_argument("--headless", action="store_true", help="no PyBullet window (default)")
    view.add_argument("--gui", action="store_true", help="open PyBullet's own window (needs a display)")
    r.add_argument("--dashboard", action="store_true", help="serve the live dashboard (viser)")
    r.add_argument("--host", default="127.0.0.1", help="dashboard bind address; default 127.0.0.1")
    r.add_argument("--port", type=port, default=8080, help="dashboard port; default 8080")
    r.add_argument("--read-only", action="store_true", help="dashboard without controls")
    r.add_argument(
        "--dashboard-control",
        action="store_true",
        help="give the dashboard its controls on a backend that drives hardware (read-only by default)",
    )
    r.add_argument("--linger", action="store_true", help="keep the dashboard up after the run")
    r.add_argument("--summary", metavar="PATH", type=output_file, help="write the summary JSON here")
    r.add_argument(
        "--trace",
        metavar="CSV",
        type=output_file,
        help="write every tick (measurements, estimate, command, truth) here",
    )
    r.add_argument(
        "--duration", type=duration_s, default=None, help="stop after this many seconds of run time"
    )
    r.add_argument(
        "--record",
        metavar="MCAP",
        type=output_file,
        help="record every tick to this MCAP file (docs/recording.md)",
    )
    r.add_argument("-q", "--quiet", action="store_true", help="print nothing but errors")
    r.set_defaults(func=cmd_run)

    # recording, replay and plot
    rp = sub.add_parser("replay", help="re-run the estimator and controller on a recording (offline)")
    rp.add_argument("recording", metavar="RUN.mcap", help="a recording made with run --record")
    rp.add_argument("--scenario", default=None, help="override the scenario recorded in the file")
    rp.add_argument("--estimator", default=None, help="observation model name (default: the recorded one)")
    rp.add_argument("--controller", default=None, help="controller name (default: the recorded one)")
    rp.add_argument("--seed", type=seed, default=None, help="random seed (default: the recorded one)")
    rp.add_argument(
        "--summary",
        metavar="PATH",
        type=output_file,
        help="write the summary JSON (with the comparison) here",
    )
    rp.add_argument("--trace", metavar="CSV", type=output_file, help="write every replayed tick here")
    rp.add_argument("--record", metavar="MCAP", type=output_file, help="record the replay too")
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

    ls = sub.add_parser("list", help="list backends, scenarios, estimators, controllers, objects")
    ls.set_defaults(func=cmd_list)
    # subcommands that live in their own modules register themselves here
    import importlib

    for mod_name in _PLUGIN_COMMANDS:
        try:
            mod = importlib.import_module(mod_name)
        except ModuleNotFoundError as e:
            if e.name and mod_name.startswith(e.name):
                continue  # that part is not installed / not there yet
            raise
        mod.register_cli(sub)
    return p


#: modules with a ``register_cli(subparsers)`` function adding their own subcommands
_PLUGIN_COMMANDS = ("twin.evaluate", "twin.real.cli")


def main(argv: list[str] | None = None) -> int:
    try:
        args = build_parser().parse_args(argv)
    except SystemExit as e:  # --help (0) or a bad argument (2, one line already on stderr)
        return e.code if isinstance(e.code, int) else 2
    logging.basicConfig(
        level=logging.INFO if args.verbose else logging.WARNING, format="%(levelname)s %(name)s: %(message)s"
    )
    try:
        return int(args.func(args))
    except (TwinError, ControllerError) as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
