"""``python -m twin run``: a scenario in the closed loop on any backend (the twin by default)."""

from __future__ import annotations

import argparse
from typing import Any, Literal

from twin.cli.flags import add_run_flags, scenario_overrides
from twin.cli.session import open_recorder, run_session

__all__ = ["cmd_run", "register_cli"]


def register_cli(sub: Any) -> None:
    r = sub.add_parser("run", help="run a scenario in the closed loop")
    r.add_argument("--backend", default="sim", help="backend name (see `list`); default sim")
    r.add_argument(
        "--backend-config", metavar="YAML", help="extra backend settings (merged over the scenario's)"
    )
    add_run_flags(r)
    pace = r.add_mutually_exclusive_group()
    pace.add_argument("--realtime", action="store_true", help="hold the control rate against the wall clock")
    pace.add_argument("--fast", action="store_true", help="as fast as possible (default)")
    view = r.add_mutually_exclusive_group()
    view.add_argument("--headless", action="store_true", help="no PyBullet window (default)")
    view.add_argument("--gui", action="store_true", help="open PyBullet's own window (needs a display)")
    r.add_argument(
        "--linger",
        action="store_true",
        help="keep the dashboard and the --foxglove view up after the run, until Ctrl-C",
    )
    r.set_defaults(func=cmd_run)


def cmd_run(args: argparse.Namespace) -> int:
    from twin.backend import make_backend
    from twin.scenario import backend_config, load_scenario

    if args.gui:
        _check_display()
    scenario = load_scenario(args.scenario, scenario_overrides(args))
    seed = args.seed if args.seed is not None else scenario.seed
    recorder = open_recorder(args, scenario, seed)
    backend = make_backend(args.backend)
    try:
        cfg = backend_config(scenario, seed=seed, headless=not args.gui)
        if args.backend_config:
            from twin.yamlfiles import read_mapping

            cfg.update(read_mapping(args.backend_config, "--backend-config"))
        backend.configure(cfg)
        pacing: Literal["realtime", "fast"] = "realtime" if args.realtime else "fast"
        run_session(backend, scenario, args, seed, recorder=recorder, pacing=pacing, rerun_config=cfg)
    finally:
        backend.close()
        if recorder is not None and not recorder.closed:
            recorder.close()
    return 0


def _check_display() -> None:
    """``--gui`` opens PyBullet's window: on Linux without a display that ends in a thread's chatter and
    "cannot connect to X server", so say so in one line first."""
    import os
    import sys

    from twin.errors import TwinError

    if sys.platform.startswith("linux") and not (
        os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY")
    ):
        raise TwinError(
            "--gui needs a display (DISPLAY is not set): drop --gui, or use --dashboard in a browser"
        )
