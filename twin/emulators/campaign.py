"""The fault campaign: every fault kind at every phase of a grasp, on hardware in the loop, measured.

``python -m twin faults`` runs :func:`run_campaign`: first the grasp without a fault (the reference:
its outcome, and when each phase begins), then one HIL run per (fault kind, phase) of
:mod:`twin.emulators.faults`, the real backend unchanged against the emulated twin on the three
wires, each fault triggered at its phase's start plus an offset. Three kinds are not on a wire: a
gripper fault present when the run activates, and the control process killed (SIGKILL) or
interrupted (SIGINT) in the hold; for these two the loop runs as a process of its own
(``python -m twin rig`` against the emulators, which this process serves and which outlive it).

Each case is measured against the rig's promise (docs/rig.md), from every tick of the run and the
twin's ground truth:

* ``dropped`` (the twin's truth) where the reference held;
* ``opened_mm``: how far the fingers opened, beyond 0.5 mm, above where they stood at the fault's
  onset, while a fault was active in a holding phase (a fault must never open the gripper);
* ``stop_s``: for a fault that needs the arm stopped, from the moment the stop is due (the onset;
  for a silent sensor, the onset plus ``watchdog.arm_stop_after_s``) to the tick the interlock holds
  the arm stopped, or the robot controller has halted it; ``at_rest_s``: to the first tick the arm
  is at rest after that;
* ``unplanned_moves``: ticks the arm moved (over 5 mm/s) again after it had come to rest while the
  interlock still held it stopped;
* ``recording``: the case's MCAP recording complete, or a readable prefix (after SIGKILL), and its
  fault and the interlock's reactions in its events.

:func:`write_report` writes ``faults.json`` (every case's figures) and ``faults.md`` (the table).
"""

from __future__ import annotations

import itertools
import json
import logging
import math
import os
import signal
import subprocess
import sys
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from twin.emulators.faults import FAULTS, PROCESS_FAULTS, Fault, FaultInjector, repair
from twin.errors import TwinError, brief

__all__ = [
    "CAMPAIGN_PHASES", "CASE_PHASE_OFFSETS_S", "Case", "run_campaign", "run_case", "run_soak", "write_report",
]  # fmt: skip

#: the phases a fault is injected in, and the offset from the phase's start; the hold's offset puts
#: the fault in pick_shake's shake (which begins 1.5 s into the hold)
CASE_PHASE_OFFSETS_S = {"load": 0.05, "lift": 0.2, "hold": 1.7, "replace": 0.3}
CAMPAIGN_PHASES = tuple(CASE_PHASE_OFFSETS_S)
SCENARIO = "pick_shake"
#: the arm counts as at rest under this TCP speed, and as moving again above the second
_AT_REST_M_S, _MOVING_M_S = 0.002, 0.005
#: the fingers opening less than this is sensor resolution, not an opening
_OPEN_TOL_MM = 0.5
_HOLDING = ("lift", "hold", "replace")
logger = logging.getLogger(__name__)


@dataclass
class _Tick:
    t: float
    wall: float
    phase: str
    speed: float
    width_mm: float
    reasons: tuple[str, ...]
    arm_stopped: bool
    dropped: bool


@dataclass
class Case:
    """One run's outcome and figures (see the module docstring)."""

    kind: str
    phase: str
    wire: str
    held: bool | None = None
    dropped: bool | None = None
    opened_mm: float = 0.0
    stop_s: float | None = None
    at_rest_s: float | None = None
    unplanned_moves: int = 0
    recording_complete: bool | None = None
    recording_ticks: int = 0
    fault_recorded: bool | None = None
    reasons_seen: list[str] = field(default_factory=list)
    finished: bool | None = None
    #: the loop's process after SIGKILL or SIGINT: its exit code, and whether the arm was at rest after
    exit_code: int | None = None
    arm_at_rest_after: bool | None = None
    error: str = ""
    wall_s: float = 0.0

    def verdict(self, reference_held: bool) -> list[str]:
        """The promises this case broke (empty: kept)."""
        bad = []
        if self.error:
            bad.append("error")
        if self.dropped and reference_held:
            bad.append("dropped")
        if self.opened_mm > _OPEN_TOL_MM:
            bad.append("opened")
        if self.needs_stop and (self.stop_s is None or self.stop_s > 0.5):
            bad.append("stop late" if self.stop_s is not None else "no stop")
        if self.unplanned_moves:
            bad.append("moved")
        if self.recording_complete is False and not self.recording_ticks:
            bad.append("recording lost")
        if self.kind == "sigint" and self.exit_code not in (130, 0):
            bad.append("unclean exit")
        if self.arm_at_rest_after is False:
            bad.append("arm moving after")
        return bad

    @property
    def needs_stop(self) -> bool:
        k = FAULTS.get(self.kind)
        return bool(k and k.needs_arm_stop)


class _Collector:
    """A runner sink: the tick's arm speed, fingers and interlock state (the backend's own view)."""

    def __init__(self, backend: Any) -> None:
        self.backend = backend
        self.ticks: list[_Tick] = []

    def __call__(self, snap: Any) -> None:
        obs = snap.observation
        il = getattr(self.backend, "interlock", None)
        truth = snap.truth
        dropped = bool(getattr(truth, "dropped", False)) if truth is not None else False
        self.ticks.append(_Tick(
            float(snap.time_s), time.monotonic(), str(snap.phase),
            math.sqrt(sum(float(v) ** 2 for v in obs.arm.tcp_speed[:3])), float(obs.gripper.width_mm),
            tuple(il.reasons) if il is not None else (), bool(il.arm_stopped) if il is not None else False,
            dropped,
        ))  # fmt: skip


def _measure(case: Case, ticks: list[_Tick], onset: float | None, stop_due_after_s: float) -> None:
    """Fill ``case``'s figures from its ticks and the fault's onset (monotonic clock)."""
    if onset is None or not ticks:
        return
    after = [k for k in ticks if k.wall >= onset]
    if not after:
        return
    reasons = sorted({r for k in after for r in k.reasons})
    case.reasons_seen = reasons
    # the fingers at the onset, and how far they opened while a fault was active in a holding phase
    base = after[0].width_mm
    active_until = max((k.wall for k in after if k.reasons), default=onset) + 0.2
    window = [k for k in after if k.wall <= max(active_until, onset + 1.5) and k.phase in _HOLDING]
    case.opened_mm = max([0.0, *(k.width_mm - base for k in window)])
    if case.needs_stop:
        due = onset + stop_due_after_s
        stopped = next(
            (k for k in after if k.arm_stopped or any(r.startswith("arm_") for r in k.reasons)), None
        )
        if stopped is not None:
            case.stop_s = max(0.0, stopped.wall - due)
            rest = next((k for k in after if k.wall >= stopped.wall and k.speed < _AT_REST_M_S), None)
            case.at_rest_s = None if rest is None else max(0.0, rest.wall - due)
    # unplanned: moving again after having come to rest, while the interlock still holds the arm stopped
    rested = False
    for k in after:
        if not k.arm_stopped:
            rested = False
            continue
        if k.speed < _AT_REST_M_S:
            rested = True
        elif rested and k.speed > _MOVING_M_S:
            case.unplanned_moves += 1


def _read_recording(case: Case, path: Path, label: str) -> None:
    from twin.recording import read_recording

    try:
        rec = read_recording(path)
    except Exception as e:  # unreadable: the promise is broken
        case.recording_complete, case.error = False, case.error or f"recording: {type(e).__name__}: {e}"
        return
    case.recording_complete = bool(rec.complete)
    case.recording_ticks = int(rec.n_ticks)
    events = [e for m in rec.topic("/controller") for e in (m.get("events") or [])]
    if label in PROCESS_FAULTS:
        case.fault_recorded = None
    else:
        case.fault_recorded = any(e.startswith(f"backend:fault:{label}") for e in events)


def _hil(
    fault: Fault | None,
    *,
    scenario: str,
    seed: int,
    record: Path | None,
    fault_at_activation: bool = False,
) -> tuple[dict[str, Any], list[_Tick], FaultInjector | None, Any]:
    """One in-process HIL run (the arm over RTDE): its summary, ticks, injector and backend config."""
    from twin.emulators.hil import start_emulators
    from twin.emulators.ur_controller import pick_loopback_host
    from twin.real.backend import HilRealBackend
    from twin.recording import Recorder
    from twin.recording.writer import replay_metadata
    from twin.runner import Runner
    from twin.scenario import load_scenario

    sc = load_scenario(scenario)
    ems = start_emulators(sc, seed=seed, serve_tactile=False, arm_wire="rtde", ur_host=pick_loopback_host())
    backend = HilRealBackend(emulators=ems)
    injector = None
    recorder = None
    try:
        cfg = ems.rig_config()
        if fault_at_activation:
            # an active gripper reporting a fault before the run starts
            from twin.real.robotiq_client import RobotiqClient

            client = RobotiqClient(ems.host, ems.robotiq_port, timeout_s=1.0)
            client.activate(timeout_s=5.0)
            client.close()
            assert ems.robotiq is not None
            ems.robotiq.inject_fault(0x08)
        backend.configure(cfg)
        ems.serve_tactile()
        sinks: list[Any] = []
        if fault is not None:
            injector = FaultInjector(ems, [fault])
            backend.fault_injector = injector
            sinks.append(injector)
        collector = _Collector(backend)
        sinks.append(collector)
        if record is not None:
            meta = replay_metadata(sc, scenario_arg=scenario, seed=seed, estimator="field",
                                   controller="catch", backend="hil", duration_s=None,
                                   pacing="realtime")  # fmt: skip
            recorder = Recorder(record, metadata=meta, epoch_log_time=True)
            sinks.append(recorder)
        result = Runner(backend, sc, seed=seed, pacing="realtime", sinks=sinks).run()
        summary = dict(result.summary)
        summary["real"] = backend.health()
        return summary, collector.ticks, injector, backend.rig
    finally:
        if injector is not None:
            injector.close()
        backend.close()
        ems.close()
        if recorder is not None and not recorder.closed:
            recorder.close()


def run_case(kind: str, phase: str, *, out: Path, scenario: str = SCENARIO, seed: int = 0) -> Case:
    """One case of the campaign (``kind`` a wire fault of :data:`FAULTS` or a process fault)."""
    t0 = time.perf_counter()
    wire = FAULTS[kind].wire if kind in FAULTS else "process"
    case = Case(kind, phase, wire)
    record = out / f"{kind}@{phase}.mcap"
    try:
        if kind in ("sigkill", "sigint"):
            _process_case(case, kind, scenario=scenario, seed=seed, record=record)
        else:
            fault = None
            if kind in FAULTS:
                fault = Fault(FAULTS[kind], phase=phase, offset_s=CASE_PHASE_OFFSETS_S[phase])
            summary, ticks, injector, rig = _hil(
                fault,
                scenario=scenario,
                seed=seed,
                record=record,
                fault_at_activation=kind == "fault_at_activation",
            )
            case.held, case.dropped = summary.get("held"), summary.get("dropped")
            case.finished = any(k.phase == "release" for k in ticks)
            onset = None
            if injector is not None and fault is not None:
                onset = injector.onsets.get(fault.label)
            elif ticks:
                onset = ticks[0].wall
            silent = kind in ("left_silent_1", "left_dead", "both_silent_1", "fault_clears_while_stale",
                              "stream_returns_while_fault")  # fmt: skip
            delay = rig.watchdog.arm_stop_after_s if silent and rig is not None else 0.0
            _measure(case, ticks, onset, delay)
            _read_recording(case, record, fault.label if fault is not None else kind)
    except Exception as e:
        case.error = f"{type(e).__name__}: {e}"[:300]
    case.wall_s = time.perf_counter() - t0
    return case


def _default_sigint() -> None:
    signal.signal(signal.SIGINT, signal.SIG_DFL)


def _process_case(case: Case, kind: str, *, scenario: str, seed: int, record: Path) -> None:
    """The loop in a process of its own (``python -m twin rig``) against emulators served here, signalled
    in the hold; what the twin does after it is gone."""
    import yaml

    from twin.emulators.hil import start_emulators
    from twin.emulators.ur_controller import pick_loopback_host
    from twin.scenario import load_scenario

    sc = load_scenario(scenario)
    ems = start_emulators(sc, seed=seed, arm_wire="rtde", ur_host=pick_loopback_host())
    rig_yaml = record.with_suffix(".rig.yaml")
    rig_yaml.write_text(yaml.safe_dump(ems.rig_config()))
    cmd = [sys.executable, "-m", "twin", "rig", str(rig_yaml), "--scenario", scenario, "--seed", str(seed),
           "--i-understand-the-robot-will-move", "--record", str(record), "-q"]  # fmt: skip
    # Ctrl-C as an operator's terminal delivers it, even when this campaign runs where SIGINT is ignored
    # (nohup, a background job), which its children would inherit
    child = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True,
                             preexec_fn=_default_sigint)  # fmt: skip
    try:
        # the hold: held by the twin's truth for a second, well into it
        deadline = time.monotonic() + 60.0
        held_since = None
        while time.monotonic() < deadline and child.poll() is None:
            held = bool(ems.ground_truth().held)
            held_since = (held_since or time.monotonic()) if held else None
            if held_since is not None and time.monotonic() - held_since > 1.0:
                break
            time.sleep(0.05)
        if child.poll() is not None:
            case.error = (
                f"the loop ended before its hold: {child.stderr.read()[-300:] if child.stderr else ''}"
            )
            return
        width_before = float(ems.observation().gripper.width_mm)
        child.send_signal(signal.SIGKILL if kind == "sigkill" else signal.SIGINT)
        try:
            child.wait(timeout=20.0)
        except subprocess.TimeoutExpired:
            child.kill()
            child.wait()
            case.error = "the loop did not end within 20 s of SIGINT"
        case.exit_code = child.returncode
        time.sleep(2.0)  # the twin goes on: does the object stay in the fingers, the arm still?
        speed = ems.observation().arm.tcp_speed
        case.arm_at_rest_after = sum(float(v) ** 2 for v in speed[:3]) ** 0.5 < _AT_REST_M_S
        truth = ems.ground_truth()
        case.held, case.dropped = bool(truth.held), bool(truth.dropped)
        case.opened_mm = max(0.0, float(ems.observation().gripper.width_mm) - width_before)
        case.finished = False
    finally:
        if child.poll() is None:
            child.kill()
            child.wait()
        ems.close()
    _read_recording(case, record, kind)


def run_campaign(
    *,
    out: Path,
    kinds: Sequence[str] | None = None,
    phases: Sequence[str] = CAMPAIGN_PHASES,
    scenario: str = SCENARIO,
    seed: int = 0,
    progress: Callable[[int, int, Case], None] | None = None,
) -> dict[str, Any]:
    """The reference run, then every (kind, phase) case; the report's data (also written to ``out``)."""
    out.mkdir(parents=True, exist_ok=True)
    names = list(kinds) if kinds is not None else [*FAULTS, *PROCESS_FAULTS]
    grid: list[tuple[str, str]] = []
    for k in names:
        if k in ("sigkill", "sigint"):
            grid.append((k, "hold"))
        elif k == "fault_at_activation":
            grid.append((k, "start"))
        else:
            grid += [(k, p) for p in phases]
    t0 = time.perf_counter()
    reference = run_case("none", "none", out=out, scenario=scenario, seed=seed)
    cases = []
    for i, (k, p) in enumerate(grid):
        case = run_case(k, p, out=out, scenario=scenario, seed=seed)
        cases.append(case)
        if progress is not None:
            progress(i + 1, len(grid), case)
    report = {
        "scenario": scenario,
        "seed": seed,
        "reference": vars(reference),
        "cases": [{**vars(c), "broken": c.verdict(bool(reference.held))} for c in cases],
        "wall_time_s": time.perf_counter() - t0,
        "machine": f"{os.cpu_count()} cores, {sys.platform}",
    }
    write_report(report, out)
    return report


def _fmt(v: Any, unit: str = "") -> str:
    if v is None:
        return "-"
    if isinstance(v, float):
        return f"{v:.2f}{unit}"
    return str(v)


def write_report(report: dict[str, Any], out: Path) -> tuple[Path, Path]:
    """``faults.json`` and ``faults.md`` in ``out``."""
    j, m = out / "faults.json", out / "faults.md"
    j.write_text(json.dumps(report, indent=2, default=str) + "\n")
    cases = report["cases"]
    ref = report["reference"]
    stops = sorted(c["stop_s"] for c in cases if c["stop_s"] is not None)
    broken = [c for c in cases if c["broken"]]

    def q(p: float) -> str:
        return _fmt(stops[min(len(stops) - 1, int(p * (len(stops) - 1) + 0.5))], " s") if stops else "-"

    lines = [
        f"# Fault campaign: {len(cases)} cases on hardware in the loop ({report['scenario']}, "
        f"seed {report['seed']})",
        "",
        f"The reference grasp without a fault: held {ref['held']}, dropped {ref['dropped']}. "
        f"{len(cases) - len(broken)} of {len(cases)} cases kept every promise (docs/rig.md); "
        f"arm stop after the stop was due: median {q(0.5)}, p90 {q(0.9)}, max {q(1.0)} over {len(stops)} "
        f"cases; {sum(c['unplanned_moves'] for c in cases)} unplanned arm moves; "
        f"{report['wall_time_s']:.0f} s wall on {report['machine']}.",
        "",
        "| fault | phase | held | dropped | opened [mm] | arm stop / at rest [s] | unplanned moves | "
        "recording (ticks, fault in it) | interlock reasons | broken |",
        "| --- | --- | --- | --- | --- | --- | --- | --- | --- | --- |",
    ]
    for c in cases:
        rec = "-" if c["recording_complete"] is None else (
            ("complete" if c["recording_complete"] else "prefix") + f", {c['recording_ticks']}"
            + ("" if c["fault_recorded"] is None else (", yes" if c["fault_recorded"] else ", no"))
        )  # fmt: skip
        stop = "-" if c["stop_s"] is None else f"{c['stop_s']:.2f} / {_fmt(c['at_rest_s'])}"
        if c.get("exit_code") is not None:  # the loop's own process: how it ended, and the arm after it
            stop = f"exit {c['exit_code']}, arm {'at rest' if c['arm_at_rest_after'] else 'MOVING'}"
        lines.append(
            f"| {c['kind']} | {c['phase']} | {_fmt(c['held'])} | {_fmt(c['dropped'])} | "
            f"{c['opened_mm']:.2f} | {stop} | {c['unplanned_moves']} | {rec} | "
            f"{', '.join(c['reasons_seen']) or '-'} | "
            f"{', '.join(c['broken']) or '-'}{' (' + c['error'][:80] + ')' if c['error'] else ''} |"
        )
    m.write_text("\n".join(lines) + "\n")
    return j, m


# ------------------------------------------------------------------------------------------------- soak
def _process_stats() -> dict[str, float]:
    """This process: resident memory [MiB], CPU time [s], threads, open sockets."""
    import resource

    rss = 0.0
    with open("/proc/self/status") as f:
        for line in f:
            if line.startswith("VmRSS:"):
                rss = float(line.split()[1]) / 1024.0
    socks = 0
    for fd in os.listdir("/proc/self/fd"):
        try:
            socks += os.readlink(f"/proc/self/fd/{fd}").startswith("socket:")
        except OSError:
            pass
    ru = resource.getrusage(resource.RUSAGE_SELF)
    threads = float(len(os.listdir("/proc/self/task")))
    return {"rss_mib": rss, "cpu_s": ru.ru_utime + ru.ru_stime, "threads": threads, "sockets": float(socks)}


def _clear_halts(ems: Any, timeout_s: float = 10.0) -> None:
    """A protective stop unlocked (once the controller allows it, 5 s after it) before the next grasp."""
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if ems.ur is None or ems.ur.call("health")["safety_mode"] != "PROTECTIVE_STOP":
            return
        ems.fault("unlock_protective_stop")
        time.sleep(0.2)


def run_soak(
    duration_s: float,
    *,
    out: Path,
    scenario: str = SCENARIO,
    seed: int = 0,
    kinds: Sequence[str] | None = None,
    progress: Callable[[int, dict[str, Any]], None] | None = None,
) -> dict[str, Any]:
    """Repeated grasps on one set of emulators and one real backend for ``duration_s``, each with a fault
    of a random kind (of ``kinds``, default all of :data:`FAULTS`) at a random time, every tenth without
    one; between grasps the wires are repaired (:func:`~twin.emulators.faults.repair`), the object put
    back and a protective stop unlocked. Every grasp's outcome, and this process's memory, CPU, threads
    and sockets, sampled after each grasp (``soak.json`` and ``soak.md`` in ``out``; a grasp that cannot
    run ends the soak, with the reason as ``error``)."""
    import random

    import numpy as np

    from twin.emulators.hil import start_emulators
    from twin.emulators.ur_controller import pick_loopback_host
    from twin.real.backend import HilRealBackend
    from twin.runner import Runner
    from twin.scenario import load_scenario

    unknown = [k for k in kinds or () if k not in FAULTS]
    if unknown:
        raise TwinError(f"soak: not a wire fault kind: {brief(', '.join(unknown))}")
    out.mkdir(parents=True, exist_ok=True)
    rng = random.Random(seed)
    sc = load_scenario(scenario)
    ems = start_emulators(sc, seed=seed, serve_tactile=False, arm_wire="rtde", ur_host=pick_loopback_host())
    backend = HilRealBackend(emulators=ems)
    grasps: list[dict[str, Any]] = []
    samples: list[dict[str, float]] = []
    error = None
    t0 = time.monotonic()
    start = _process_stats()
    try:
        backend.configure(ems.rig_config())
        ems.serve_tactile()
        start = _process_stats()
        choices = sorted(kinds or FAULTS)
        while time.monotonic() - t0 < duration_s:
            # every tenth grasp, from the first, without a fault: the reference tick rate
            reference = len(grasps) % 10 == 0
            kind = rng.choice(choices)
            at = round(rng.uniform(1.0, 5.5), 2)
            injector = FaultInjector(ems, [] if reference else [Fault(FAULTS[kind], at_s=at)])
            backend.fault_injector = injector
            collector = _Collector(backend)
            try:
                result = Runner(backend, sc, seed=seed + len(grasps), pacing="realtime",
                                sinks=[injector, collector]).run()  # fmt: skip
            finally:
                injector.close()
            onset = injector.onsets.get(f"{kind}@{at:g}")
            # the tick rate away from the fault: ticks more than 2 s from its onset
            walls = [k.wall for k in collector.ticks]
            gaps = [b - a for a, b in itertools.pairwise(walls)
                    if onset is None or min(abs(a - onset), abs(b - onset)) > 2.0]  # fmt: skip
            span = sum(gaps)
            t_s = time.monotonic() - t0
            g: dict[str, Any] = {"grasp": len(grasps) + 1, "fault": "none" if reference else f"{kind}@{at:g}",
                 "held": result.summary.get("held"), "dropped": result.summary.get("dropped"),
                 "ticks": len(collector.ticks),
                 "calm_tick_rate_hz": len(gaps) / span if span > 0 else None,
                 "t_s": t_s}  # fmt: skip
            grasps.append(g)
            samples.append({"t_s": t_s, **_process_stats()})
            if progress is not None:
                progress(len(grasps), {**g, **samples[-1]})
            # as an operator would before the next run: the wires put right, the object back on the
            # table, a protective stop unlocked
            repair(ems)
            ems.reset_world()
            _clear_halts(ems)
    except Exception as e:  # a grasp that could not run ends the soak; what was measured is still reported
        error = f"grasp {len(grasps) + 1}: {type(e).__name__}: {brief(str(e), limit=300, quote=False)}"
        logger.error("soak: %s", error)
    finally:
        end = _process_stats()
        backend.close()
        ems.close()
    t = np.array([s["t_s"] for s in samples])
    rss = np.array([s["rss_mib"] for s in samples])
    # the slope over the second half (the first grasps warm caches and compile), MiB per 10 minutes
    half = t >= t[len(t) // 2] if len(t) > 3 else np.ones(len(t), bool)
    slope = float(np.polyfit(t[half], rss[half], 1)[0] * 600.0) if half.sum() >= 2 else None
    rates = [g["calm_tick_rate_hz"] for g in grasps if g["calm_tick_rate_hz"] and g["fault"] != "none"]
    ref_rates = [g["calm_tick_rate_hz"] for g in grasps if g["calm_tick_rate_hz"] and g["fault"] == "none"]
    wall = time.monotonic() - t0
    calm_rate = float(np.median(rates)) if rates else None
    ref_rate = float(np.median(ref_rates)) if ref_rates else None
    ratio = calm_rate / ref_rate if calm_rate and ref_rate else None
    dropped = sum(bool(g["dropped"]) for g in grasps)
    report = {
        "scenario": scenario, "seed": seed, "duration_s": wall, "grasps": grasps, "samples": samples,
        "start": start, "end": end, "rss_slope_mib_per_10min": slope, "calm_tick_rate_hz_median": calm_rate,
        "fault_free_tick_rate_hz_median": ref_rate, "tick_rate_ratio": ratio,
        "dropped": dropped, "error": error, "machine": f"{os.cpu_count()} cores, {sys.platform}",
    }  # fmt: skip
    (out / "soak.json").write_text(json.dumps(report, indent=2) + "\n")
    lines = [
        f"# Soak: {len(grasps)} grasps, {sum(g['fault'] != 'none' for g in grasps)} with a fault, "
        f"{wall / 60:.1f} min on hardware in the loop",
        "",
        f"RSS {start['rss_mib']:.0f} -> {end['rss_mib']:.0f} MiB (slope over the second half "
        f"{_fmt(slope)} MiB per 10 min); threads {start['threads']:.0f} -> {end['threads']:.0f}; sockets "
        f"{start['sockets']:.0f} -> {end['sockets']:.0f}; CPU {end['cpu_s'] - start['cpu_s']:.0f} s; "
        f"tick rate away from the faults {_fmt(calm_rate)} Hz (median over grasps with a fault), "
        f"{_fmt(ref_rate)} Hz without one (ratio {_fmt(ratio)}); {dropped} dropped."
        + (f" Ended early: {error}." if error else ""),
        "",
        "| grasp | fault | held | dropped | tick rate away from it [Hz] | RSS [MiB] | threads | sockets |",
        "| --- | --- | --- | --- | --- | --- | --- | --- |",
    ]
    for g, smp in zip(grasps, samples, strict=True):
        lines.append(
            f"| {g['grasp']} | {g['fault']} | {g['held']} | {g['dropped']} | {_fmt(g['calm_tick_rate_hz'])} "
            f"| {smp['rss_mib']:.0f} | {smp['threads']:.0f} | {smp['sockets']:.0f} |"
        )
    (out / "soak.md").write_text("\n".join(lines) + "\n")
    return report
