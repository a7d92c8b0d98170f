"""The one run session every closed-loop command uses (run, hil, rig): recording, dashboard, the
runner, and the summary, trace and report that follow, with the flags of :mod:`twin.cli.flags`."""

from __future__ import annotations

import argparse
import json
import sys
import time
from collections.abc import Callable, Mapping, Sequence
from pathlib import Path
from typing import Any, Literal

from twin.errors import TwinError
from twin.tabular import jsonable, write_csv

__all__ = ["Progress", "dashboard_read_only", "report_recording", "run_metadata", "run_session"]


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


def run_metadata(args: argparse.Namespace, scenario: Any, seed: int) -> dict[str, Any]:
    """:func:`~twin.recording.replay_metadata` of a parsed command line."""
    from twin.recording.writer import replay_metadata

    return replay_metadata(
        scenario,
        scenario_arg=args.scenario,
        seed=seed,
        overrides=getattr(args, "set", None) or [],
        estimator=args.estimator,
        controller=args.controller,
        backend=str(getattr(args, "backend", None) or getattr(args, "command", "replay")),
        duration_s=args.duration,
        pacing="realtime" if getattr(args, "realtime", False) else "fast",
    )


def report_recording(recorder: Any, *, quiet: bool) -> None:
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
            file=sys.stderr,
            flush=True,
        )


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


def _linger(where: str) -> None:
    """Keep a live view up after the run, until Ctrl-C."""
    print(f"run ended; {where} still up (Ctrl-C quits)", file=sys.stderr, flush=True)
    try:
        while True:
            time.sleep(0.5)
    except KeyboardInterrupt:
        pass


def open_recorder(args: argparse.Namespace, scenario: Any, seed: int) -> Any:
    """The ``--record`` file, opened before anything connects (a bad path fails first), or None."""
    if not getattr(args, "record", None):
        return None
    import atexit

    from twin.recording import Recorder

    # on hardware (rig, hil) log times are epoch times, so the file lines up with the lab's other logs
    epoch = getattr(args, "command", None) in ("rig", "hil")
    recorder = Recorder(args.record, metadata=run_metadata(args, scenario, seed), epoch_log_time=epoch)
    atexit.register(recorder.close)  # a valid file even if the backend fails to start (idempotent)
    return recorder


def run_session(
    backend: Any,
    scenario: Any,
    args: argparse.Namespace,
    seed: int,
    *,
    recorder: Any = None,
    pacing: Literal["realtime", "fast"] = "fast",
    rerun_config: Mapping[str, Any] | None = None,
    mirror: Any = None,
    extra: Callable[[], dict[str, Any]] | None = None,
    sinks: Sequence[Callable[[Any], None]] = (),
) -> dict[str, Any]:
    """Run ``scenario`` on the configured ``backend`` with the run flags in ``args``; the summary.

    ``recorder`` (from :func:`open_recorder`) records the first run. With ``--dashboard`` and
    ``rerun_config`` the dashboard's start and reset run again on a backend reconfigured with it
    (``--linger`` keeps the page up after a run); without, the session is one run. ``mirror``
    (:class:`~twin.dashboard.mirror.TwinMirror`) sees every snapshot and shows the rig on the dashboard.
    A backend with ``health()`` (the real rig) adds it to the summary as ``real``; ``extra()``
    adds more once the run is over; ``sinks`` see every tick too (the HIL's fault injector). The summary
    is written (``--summary``), the rows (``--trace``), and printed unless ``--quiet``.
    """
    from twin.runner import Runner

    extra_sinks = list(sinks)
    sinks = [mirror] if mirror is not None else []
    sinks += extra_sinks
    if recorder is not None:
        sinks.append(recorder)
    live = None
    if getattr(args, "foxglove", None) is not None:
        from twin.recording.live import FoxgloveLive

        live = FoxgloveLive(host=args.host, port=args.foxglove)
        sinks.append(live)
        print(f"foxglove: ws://{args.host}:{live.port}", file=sys.stderr, flush=True)
    commands = None
    dashboard = None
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
        if mirror is not None:
            mirror.forward = dashboard.publish  # the dashboard shows the rig through the mirror
        else:
            sinks.append(dashboard.publish)
        commands = dashboard.commands
        print(f"dashboard: {dashboard.url}", file=sys.stderr, flush=True)
    progress = Progress(
        scenario.name, enabled=not args.quiet and (pacing == "realtime" or sys.stderr.isatty())
    )
    estimator = args.estimator
    summary: dict[str, Any] = {}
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
            summary = dict(result.summary)
            if hasattr(backend, "health"):
                summary["real"] = backend.health()
            if extra is not None:
                summary.update(extra())
            summary = jsonable(summary)
            if args.summary:
                Path(args.summary).write_text(json.dumps(summary, indent=2) + "\n")
            if args.trace:
                write_csv(result.rows, Path(args.trace))
            if recorder is not None and not recorder.closed:  # the first run only
                recorder.add_metadata("summary", summary)
                recorder.close()
                sinks.remove(recorder)
                report_recording(recorder, quiet=args.quiet)
            if not args.quiet:  # stdout: the summary as --summary writes it, and nothing else
                print(json.dumps(summary, indent=2), flush=True)
            if dashboard is None or rerun_config is None:
                if live is not None and getattr(args, "linger", False):
                    _linger(f"foxglove: ws://{args.host}:{live.port}")
                break
            if not runner.reset_requested:
                if not getattr(args, "linger", False):
                    break
                print(
                    f"run ended; dashboard still at {dashboard.url}: press start or reset (Ctrl-C quits)",
                    file=sys.stderr,
                    flush=True,
                )
                chosen = _wait_for_start(dashboard, estimator)
                if chosen is None:
                    break
                estimator = chosen
            backend.configure(dict(rerun_config))  # a fresh twin for the next run
    finally:
        progress.close()
        if dashboard is not None:
            dashboard.close()
        if live is not None:
            live.close()
        if recorder is not None and not recorder.closed:  # interrupted
            recorder.close()
            report_recording(recorder, quiet=args.quiet)
    return summary
