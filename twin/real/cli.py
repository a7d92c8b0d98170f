"""Subcommands of the real rig (plugged into ``python -m twin`` through ``twin.cli._PLUGIN_COMMANDS``)::

    python -m twin emulators --scenario cup_watering          # serve the twin on the rig's wire; Ctrl-C quits
    python -m twin hil --scenario cup_watering --summary s.json [--tactile-source vendor] [--dashboard]
    python -m twin rig configs/rig.example.yaml --scenario cup_watering --dry-run
    python -m twin rig RIG.yaml --scenario cup_watering --i-understand-the-robot-will-move

``hil`` runs the scenario in the closed loop through the real backend's own protocol code (Tac3D UDP,
Robotiq socket) against the emulated twin; ``rig`` runs it on the rig the YAML points at.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path
from typing import Any

from twin.cliargs import duration_s, output_file, port, seed
from twin.errors import TwinError

__all__ = ["register_cli", "run_closed_loop"]


def _add_loop_flags(p: argparse.ArgumentParser) -> None:
    p.add_argument("--scenario", default="cup_watering", help="a packaged scenario name or a YAML path")
    p.add_argument("--estimator", default="paper", help="observation model name; default paper")
    p.add_argument("--controller", default="paper", help="controller name; default paper")
    p.add_argument("--seed", type=seed, default=None, help="random seed (default: the scenario's)")
    p.add_argument("--duration", type=duration_s, default=None, help="stop after this many seconds")
    p.add_argument(
        "--summary",
        metavar="PATH",
        type=output_file,
        help="write the summary JSON (with the rig's health) here",
    )
    p.add_argument("--trace", metavar="CSV", type=output_file, help="write every tick here")
    p.add_argument("--dashboard", action="store_true", help="serve the live dashboard (viser)")
    p.add_argument("--host", default="127.0.0.1", help="dashboard bind address; default 127.0.0.1")
    p.add_argument("--port", type=port, default=8080, help="dashboard port; default 8080")
    p.add_argument("-q", "--quiet", action="store_true", help="print nothing but errors")


def register_cli(sub: Any) -> None:
    em = sub.add_parser("emulators", help="serve the twin as Tac3D UDP sensors and a Robotiq socket server")
    em.add_argument("--scenario", default="cup_watering", help="the scenario whose object the twin holds")
    em.add_argument("--seed", type=seed, default=None, help="random seed (default: the scenario's)")
    em.add_argument(
        "--tac3d-ports",
        type=int,
        nargs=2,
        default=[9988, 9989],
        metavar=("LEFT", "RIGHT"),
        help="the receivers' UDP ports (where the frames go), 1-65535; default 9988 9989",
    )
    em.add_argument(
        "--robotiq-port", type=int, default=63352, help="Robotiq server TCP port (0: any free); default 63352"
    )
    em.add_argument("--bind", default="127.0.0.1", help="address to serve and send on; default 127.0.0.1")
    em.set_defaults(func=cmd_emulators)

    h = sub.add_parser("hil", help="hardware in the loop: the real backend against the emulated twin")
    _add_loop_flags(h)
    h.add_argument(
        "--tactile-source",
        choices=("builtin", "vendor"),
        default="builtin",
        help="the real backend's Tac3D receiver: built-in or the vendor SDK (pytac3d)",
    )
    h.set_defaults(func=cmd_hil)

    r = sub.add_parser("rig", help="run a scenario on the real rig a rig YAML points at")
    r.add_argument(
        "rig_yaml", metavar="RIG.yaml", help="the rig config (configs/rig.example.yaml documents it)"
    )
    _add_loop_flags(r)
    r.add_argument("--dry-run", action="store_true", help="connect and read, never write")
    r.add_argument(
        "--i-understand-the-robot-will-move",
        dest="confirm",
        action="store_true",
        help="confirm that the arm and gripper will move (or confirm_motion: true in the YAML)",
    )
    r.set_defaults(func=cmd_rig)


def _scenario(args: argparse.Namespace) -> tuple[Any, int]:
    from twin.scenario import load_scenario

    sc = load_scenario(args.scenario)
    return sc, (args.seed if args.seed is not None else sc.seed)


def cmd_emulators(args: argparse.Namespace) -> int:
    """Serve the emulators until Ctrl-C (0); a bad port, a bind failure or a server thread that stops on its
    own ends the command with a one-line error (TwinError, exit 2)."""
    from twin.real.hil import check_emulator_ports, start_emulators

    check_emulator_ports(args.tac3d_ports, args.robotiq_port)  # before the scenario and the twin load
    sc, seed = _scenario(args)
    ems = start_emulators(
        sc, seed=seed, tac3d_ports=args.tac3d_ports, robotiq_port=args.robotiq_port, host=args.bind
    )
    try:
        print(
            f"emulators: Tac3D {ems.sensors[0]} -> {args.bind}:{ems.tac3d_ports[0]}, {ems.sensors[1]} -> "
            f"{args.bind}:{ems.tac3d_ports[1]}; Robotiq URCap server on {args.bind}:{ems.robotiq_port}; "
            "the arm is not served (RTDE is not emulated). Ctrl-C quits.",
            flush=True,
        )
        while (failure := ems.failure) is None:
            time.sleep(0.5)
        raise TwinError(f"emulators stopped: {failure}")
    except KeyboardInterrupt:
        return 0
    finally:
        ems.close()


def run_closed_loop(
    backend: Any,
    scenario: Any,
    args: argparse.Namespace,
    seed: int,
    *,
    mirror: Any = None,
    extra: dict[str, Any] | None = None,
) -> dict[str, Any]:
    """A configured ``backend`` through the runner (paced by the sensor: read() waits for each frame);
    the summary, with the backend's health, is printed / written as the flags say. ``mirror`` (a
    :class:`~twin.real.mirror.TwinMirror`) sees every snapshot before the dashboard."""
    from twin.runner import Runner
    from twin.tabular import jsonable, write_csv

    sinks: list[Any] = [mirror] if mirror is not None else []
    dashboard = None
    if args.dashboard:
        try:
            from twin.dashboard import Dashboard
        except ModuleNotFoundError as e:
            raise TwinError(f"--dashboard: the dashboard is not available ({e})") from None
        dashboard = Dashboard(host=args.host, port=args.port, read_only=True)
        if mirror is not None:
            mirror.forward = dashboard.publish  # the dashboard shows the rig through the mirror
        else:
            sinks.append(dashboard.publish)
        print(f"dashboard: {dashboard.url}", flush=True)
    try:
        runner = Runner(
            backend,
            scenario,
            estimator=args.estimator,
            controller=args.controller,
            seed=seed,
            pacing="fast",
            duration_s=args.duration,
            sinks=sinks,
        )
        result = runner.run()
    finally:
        if dashboard is not None:
            dashboard.close()
    summary = dict(result.summary)
    summary["real"] = backend.health()
    summary.update(extra or {})
    summary = jsonable(summary)
    if args.summary:
        Path(args.summary).write_text(json.dumps(summary, indent=2) + "\n")
    if args.trace:
        write_csv(result.rows, Path(args.trace))
    if not args.quiet:
        brief = {k: v for k, v in summary.items() if k not in ("events", "counters", "real")}
        brief["real_counters"] = {k: v for k, v in summary["real"]["counters"].items() if v}
        brief["tactile_rejected"] = summary["real"]["tactile_rejected"]
        print(json.dumps(brief, indent=2), flush=True)
    return summary


def cmd_hil(args: argparse.Namespace) -> int:
    from twin.real.backend import HilRealBackend
    from twin.real.hil import start_emulators

    sc, seed = _scenario(args)
    ems = start_emulators(sc, seed=seed, serve_tactile=False)
    backend = HilRealBackend(emulators=ems)
    try:
        backend.configure(ems.rig_config(source=args.tactile_source))  # binds the receivers
        tac3d, robotiq = ems.serve_tactile(), ems.robotiq
        if robotiq is None:  # pragma: no cover - Emulators raises instead
            raise TwinError("hil: the emulators did not start")

        def emulator_stats() -> dict[str, Any]:
            return {
                "tactile_source": args.tactile_source,
                "frames_served": ems.frames_served,
                "calibrations": {sn: tac3d.calibrations(sn) for sn in ems.sensors},
                "robotiq_requests": robotiq.requests,
                "robotiq_bad_requests": robotiq.bad_requests,
                "robotiq_idle_closed": robotiq.idle_closed,
                "robotiq_evicted": robotiq.evicted,
                "robotiq_refused_connections": robotiq.refused_connections,
            }

        summary = run_closed_loop(backend, sc, args, seed)
        summary["hil"] = emulator_stats()
        if args.summary:
            Path(args.summary).write_text(json.dumps(summary, indent=2) + "\n")
    finally:
        backend.close()
        ems.close()
    return 0


def cmd_rig(args: argparse.Namespace) -> int:

    from twin.cli import backend_config
    from twin.real.backend import RealBackend

    sc, seed = _scenario(args)
    from twin.yamlfiles import read_mapping

    rig = read_mapping(args.rig_yaml, "rig YAML")
    cfg = backend_config(sc, seed=seed, headless=True)
    cfg.update(rig)
    if args.dry_run:
        cfg["dry_run"] = True
    backend = RealBackend(confirm_motion=args.confirm)
    mirror = None
    try:
        backend.configure(cfg)
        if cfg.get("mirror"):
            from twin.real.mirror import TwinMirror

            mirror = TwinMirror({"object": sc.object, "gui": bool(rig.get("gui", False))})
        if not args.quiet:
            mode = "DRY RUN (reads only)" if cfg.get("dry_run") else "LIVE: the robot will move"
            print(f"rig {cfg['robot_ip']}: {mode}", file=sys.stderr, flush=True)
        run_closed_loop(backend, sc, args, seed, mirror=mirror)
    finally:
        backend.close()
        if mirror is not None:
            mirror.close()
    return 0
