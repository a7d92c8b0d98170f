"""The real rig's commands: the emulators, hardware in the loop, and a run on the rig::

    python -m twin emulators --scenario cup_watering     # serve the twin on the rig's wires; Ctrl-C quits
    python -m twin emulators --rig-yaml emulated.yaml    # and write a rig config that points at them
    python -m twin hil --scenario cup_watering --summary s.json [--tactile-source vendor] [--dashboard]
    python -m twin hil --scenario cup_watering --arm-wire adapter   # the arm through Python adapters
    python -m twin rig configs/rig.example.yaml --scenario cup_watering --dry-run
    python -m twin rig RIG.yaml --scenario cup_watering --i-understand-the-robot-will-move

``hil`` runs the scenario in the closed loop through the real backend's own protocol code (Tac3D UDP,
Robotiq socket, and ur_rtde against the UR controller emulator, which runs in a process of its own:
:mod:`twin.emulators.ur_process`) against the emulated twin; ``rig`` runs it on the rig the YAML
points at. Both take
the run flags of ``run`` (``--record``, ``--dashboard``, ``--trace``, ...; :mod:`twin.cli.flags`) and
run in the same session (:func:`twin.cli.session.run_session`).
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path
from typing import Any

from twin.cli.flags import add_run_flags, scenario_overrides
from twin.cli.session import open_recorder, run_session
from twin.cliargs import duration_s, output_dir, output_file, seed
from twin.errors import TwinError

__all__ = ["EXAMPLE_SNS", "cmd_emulators", "cmd_faults", "cmd_hil", "cmd_rig", "register_cli"]

#: the sensors' SNs in configs/rig.example.yaml, which ``emulators`` sends under by default
EXAMPLE_SNS = ("AD2-0065L", "AD2-0066R")


def register_cli(sub: Any) -> None:
    em = sub.add_parser(
        "emulators", help="serve the twin as Tac3D UDP sensors, a Robotiq socket server and a UR controller"
    )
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
    em.add_argument(
        "--ur-host",
        default=None,
        help="address of the UR controller (RTDE 30004, dashboard 29999, script 30002/30003); default --bind",
    )
    em.add_argument("--no-arm", action="store_true", help="do not serve the arm (no UR controller)")
    em.add_argument(
        "--tac3d-sn",
        nargs=2,
        metavar=("LEFT", "RIGHT"),
        default=list(EXAMPLE_SNS),
        help=f"the SNs the sensors send under; default {' '.join(EXAMPLE_SNS)}, those of "
        "configs/rig.example.yaml",
    )
    em.add_argument(
        "--rig-yaml",
        metavar="PATH",
        type=output_file,
        default=None,
        help="write a rig config pointing at these emulators here (for `rig PATH --dry-run`)",
    )
    em.set_defaults(func=cmd_emulators)

    h = sub.add_parser("hil", help="hardware in the loop: the real backend against the emulated twin")
    add_run_flags(h)
    h.add_argument(
        "--tactile-source",
        choices=("builtin", "vendor"),
        default="builtin",
        help="the real backend's Tac3D receiver: built-in or the vendor SDK (pytac3d)",
    )
    h.add_argument(
        "--arm-wire",
        choices=("rtde", "adapter"),
        default="rtde",
        help="the arm over RTDE with ur_rtde (default) or through ur_rtde-shaped Python adapters",
    )
    h.add_argument(
        "--ur-host",
        default=None,
        help="loopback address of the emulated UR controller; default the first of 127.0.0.1, 127.0.0.2, "
        "... with its ports free",
    )
    h.add_argument(
        "--fault",
        metavar="KIND@WHEN",
        action="append",
        default=[],
        help="inject a fault on a wire (repeatable): WHEN a run time in s or a phase with an optional "
        "offset, e.g. gripper_fault_1@hold+0.5, left_silent_1@3.0; `python -m twin faults --list` lists "
        "the kinds",
    )
    h.set_defaults(func=cmd_hil)

    f = sub.add_parser(
        "faults",
        help="the fault campaign: every fault kind at every phase of a grasp, on hardware in the loop",
    )
    f.add_argument("--out", metavar="DIR", type=output_dir, default=None, help="default out/faults")
    f.add_argument("--kinds", nargs="+", metavar="KIND", default=None, help="these kinds only (default all)")
    f.add_argument(
        "--phases",
        nargs="+",
        metavar="PHASE",
        default=None,
        help="these phases only (load lift hold replace)",
    )
    f.add_argument("--seed", type=seed, default=0, help="the twin's seed; default 0")
    f.add_argument("--list", action="store_true", help="list the fault kinds and exit")
    f.add_argument(
        "--soak",
        metavar="SECONDS",
        type=duration_s,
        default=None,
        help="instead of the grid: repeated grasps with a fault each at a random time, this long; memory, "
        "CPU, threads and sockets over time (soak.json, soak.md)",
    )
    f.add_argument("-q", "--quiet", action="store_true", help="no progress lines, no table")
    f.set_defaults(func=cmd_faults)

    r = sub.add_parser("rig", help="run a scenario on the real rig a rig YAML points at")
    r.add_argument(
        "rig_yaml", metavar="RIG.yaml", help="the rig config (configs/rig.example.yaml documents it)"
    )
    add_run_flags(r, truth=False)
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

    sc = load_scenario(args.scenario, scenario_overrides(args))
    return sc, (args.seed if args.seed is not None else sc.seed)


def cmd_emulators(args: argparse.Namespace) -> int:
    """Serve the emulators until Ctrl-C (0); a bad port, a bind failure or a server thread that stops on its
    own ends the command with a one-line error (TwinError, exit 2)."""
    from twin.emulators.hil import check_emulator_ports, start_emulators

    check_emulator_ports(args.tac3d_ports, args.robotiq_port)  # before the scenario and the twin load
    sc, seed = _scenario(args)
    ems = start_emulators(
        sc,
        seed=seed,
        tac3d_ports=args.tac3d_ports,
        robotiq_port=args.robotiq_port,
        host=args.bind,
        arm_wire="adapter" if args.no_arm else "rtde",
        ur_host=args.ur_host,
        tac3d_sns=args.tac3d_sn,
    )
    try:
        if args.rig_yaml:
            import yaml

            cfg = ems.rig_config(confirm_motion=False)
            head = "# a rig config for `python -m twin emulators` (written by its --rig-yaml)\n"
            Path(args.rig_yaml).write_text(head + yaml.safe_dump(cfg, sort_keys=False))
        wires = ems.wires()
        arm = wires["arm"] if not args.no_arm else "not served (--no-arm)"
        print(
            f"emulators: Tac3D {ems.sensors[0]} -> {args.bind}:{ems.tac3d_ports[0]}, {ems.sensors[1]} -> "
            f"{args.bind}:{ems.tac3d_ports[1]}; Robotiq URCap server on {args.bind}:{ems.robotiq_port}; "
            f"arm: {arm}. Ctrl-C quits.",
            flush=True,
        )
        while (failure := ems.failure) is None:
            time.sleep(0.5)
        raise TwinError(f"emulators stopped: {failure}")
    except KeyboardInterrupt:
        return 0
    finally:
        ems.close()


def cmd_hil(args: argparse.Namespace) -> int:
    from twin.real.backend import HilRealBackend

    sc, seed = _scenario(args)
    recorder = open_recorder(args, sc, seed)
    from twin.emulators.hil import start_emulators

    ur_host = None
    if args.arm_wire == "rtde":
        from twin.emulators.ur_controller import pick_loopback_host

        _require_ur_rtde()
        ur_host = args.ur_host or pick_loopback_host()
    from twin.emulators.faults import FaultInjector, parse_fault

    faults = [parse_fault(x) for x in args.fault]  # before anything starts
    ems = start_emulators(sc, seed=seed, serve_tactile=False, arm_wire=args.arm_wire, ur_host=ur_host)
    backend = HilRealBackend(emulators=ems)
    injector = None
    try:
        if faults:
            injector = FaultInjector(ems, faults)
            backend.fault_injector = injector
        backend.configure(ems.rig_config(source=args.tactile_source))  # binds the receivers, connects
        ems.serve_tactile()

        def emulator_stats() -> dict[str, Any]:
            h = ems.health()
            tac3d, robotiq = h["tac3d"] or {}, h["robotiq"] or {}
            return {
                "hil": {
                    "faults": [
                        f"{t - (injector.onsets.get(lab) or t):.3f} {lab}: {what}"
                        for t, lab, what in injector.log
                    ]
                    if injector is not None
                    else [],
                    "tactile_source": args.tactile_source,
                    "wires": h["wires"],
                    "frames_served": h["frames_served"],
                    "calibrations": dict(tac3d.get("calibrations", {})),
                    "robotiq": robotiq,
                    "ur": h["ur"],
                }
            }

        run_session(backend, sc, args, seed, recorder=recorder, extra=emulator_stats,
                    sinks=[injector] if injector is not None else [])  # fmt: skip
    finally:
        if injector is not None:
            injector.close()
        backend.close()  # ur_rtde's interfaces disconnect before their controller goes away
        ems.close()
        if recorder is not None and not recorder.closed:
            recorder.close()
    return 0


def _require_ur_rtde() -> None:
    from twin.real.arm_channel import ur_rtde_installed

    if not ur_rtde_installed():
        raise TwinError(
            "hil: the arm over RTDE needs ur_rtde (pip install 'gentle-grasp[hardware]'); "
            "or run with --arm-wire adapter"
        )


def cmd_rig(args: argparse.Namespace) -> int:
    from twin.real.backend import RealBackend
    from twin.scenario import backend_config
    from twin.yamlfiles import read_mapping

    sc, seed = _scenario(args)
    rig = read_mapping(args.rig_yaml, "rig YAML")
    cfg = backend_config(sc, seed=seed, headless=True)
    cfg.update(rig)
    if args.dry_run:
        cfg["dry_run"] = True
    recorder = open_recorder(args, sc, seed)
    backend = RealBackend(confirm_motion=args.confirm)
    mirror = None
    try:
        backend.configure(cfg)
        if cfg.get("mirror"):
            from twin.dashboard.mirror import TwinMirror

            mirror = TwinMirror({"object": sc.object, "gui": bool(rig.get("gui", False))})
        if not args.quiet:
            mode = "DRY RUN (reads only)" if cfg.get("dry_run") else "LIVE: the robot will move"
            print(f"rig {cfg['robot_ip']}: {mode}", file=sys.stderr, flush=True)
        run_session(backend, sc, args, seed, recorder=recorder, mirror=mirror)
    finally:
        backend.close()
        if mirror is not None:
            mirror.close()
        if recorder is not None and not recorder.closed:
            recorder.close()
    return 0


def cmd_faults(args: argparse.Namespace) -> int:
    """The campaign (:mod:`twin.emulators.campaign`): progress on stderr, the table on stdout."""
    from twin.emulators.campaign import CAMPAIGN_PHASES, run_campaign
    from twin.emulators.faults import FAULTS, PROCESS_FAULTS

    if args.list:
        for k in FAULTS.values():
            print(f"{k.name:28s} {k.wire:9s} {k.description}")
        for name, what in PROCESS_FAULTS.items():
            print(f"{name:28s} {'process':9s} {what}")
        return 0
    _require_ur_rtde()
    known = {*FAULTS, *PROCESS_FAULTS}
    bad = [k for k in args.kinds or () if k not in known]
    if bad:
        raise TwinError(f"faults --kinds: unknown {', '.join(bad)}; --list names them")
    phases = args.phases or CAMPAIGN_PHASES
    if any(p not in CAMPAIGN_PHASES for p in phases):
        raise TwinError(f"faults --phases: each one of {', '.join(CAMPAIGN_PHASES)}")
    out = Path(args.out) if args.out else Path(output_dir(str(Path("out") / "faults")))
    t0 = time.monotonic()
    if args.soak is not None:
        from twin.emulators.campaign import run_soak

        def soak_progress(i: int, g: dict[str, Any]) -> None:
            if not args.quiet:
                print(f"[soak] grasp {i} {g['fault']}: held {g['held']}, RSS {g['rss_mib']:.0f} MiB, threads "
                      f"{g['threads']:.0f}, sockets {g['sockets']:.0f}  {time.monotonic() - t0:5.0f} s",
                      file=sys.stderr, flush=True)  # fmt: skip

        soak = run_soak(args.soak, out=out, seed=args.seed, kinds=args.kinds, progress=soak_progress)
        if not args.quiet:
            print((out / "soak.md").read_text(), end="")
        return 1 if soak["dropped"] or soak["error"] else 0

    def progress(i: int, n: int, case: Any) -> None:
        if not args.quiet:
            state = (
                "error"
                if case.error
                else ("held" if case.held else "DROPPED" if case.dropped else "not held")
            )
            print(f"[faults] {i}/{n} {case.kind}@{case.phase}: {state}  {time.monotonic() - t0:4.0f} s",
                  file=sys.stderr, flush=True)  # fmt: skip

    report = run_campaign(out=out, kinds=args.kinds, phases=phases, seed=args.seed, progress=progress)
    if not args.quiet:
        print((out / "faults.md").read_text(), end="")
        print(f"wrote {out / 'faults.json'} and {out / 'faults.md'}")
    return 1 if any(c["error"] for c in report["cases"]) else 0
