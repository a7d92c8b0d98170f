"""Faults on the rig's wires, injected into the emulators on a schedule (hardware in the loop).

A fault is a kind (:data:`FAULTS`) and a trigger: a run time in seconds (``hold@3.5`` is not that:
``left_silent_1@3.5``) or a phase, optionally with an offset (``left_silent_1@hold``,
``gripper_fault_1@lift+0.3``). ``python -m twin hil --fault KIND@WHEN`` takes them (repeatable), as
does :class:`FaultInjector`, which the HIL's run feeds with every tick (it is one of the runner's
sinks: the tick's time and phase fire the triggers) and which then plays each fault's timeline of
actions on the emulators from a thread of its own, so that a fault's end is on time whatever the
loop does. Every action is logged with its time on the monotonic clock (:attr:`FaultInjector.log`),
and the real backend records it with the interlock's reactions (:meth:`take_events`).

The kinds, by wire (a fault that ends, ends after its duration):

* tactile: one sensor silent for 0.1 s, 1 s or for good; both silent for 1 s; 1 s of a lossy link
  (30 % of the datagrams lost, 20 % duplicated, each frame's datagrams reordered); one frame's
  timestamp jumping 100 s; a sensor core restarting (its numbering starts again at 0 and it zeroes
  itself on the loaded pads);
* gripper: the server closing the socket; the server silent (no replies) for 1 s; a fault code
  (FLT 0x08) for 1 s; an object detection flag that contradicts the fingers for 1 s;
* arm: the RTDE connection dropped; a protective stop; the program stopped from the dashboard server;
  the controller's cycles late by 20 ms for 1 s;
* combined: a gripper fault while the tactile stream is stale, the fault clearing while the stream
  is still stale, or the stream returning while the fault lasts.

Two more kinds are not on a wire and are run by the campaign (:mod:`twin.emulators.campaign`): a
gripper fault present at activation (``fault_at_activation``) and the control process killed
(``sigkill``) or interrupted (``sigint``) mid-task.
"""

from __future__ import annotations

import logging
import re
import threading
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any

from twin.emulators.tac3d_emulator import LinkImpairment
from twin.errors import TwinConfigError, TwinError, brief

__all__ = [
    "FAULTS",
    "PROCESS_FAULTS",
    "Fault",
    "FaultInjector",
    "FaultKind",
    "parse_fault",
    "repair",
]

logger = logging.getLogger(__name__)

Action = Callable[[Any], None]  # on the Emulators


@dataclass(frozen=True, slots=True)
class FaultKind:
    """A fault's timeline: ``(delay_s, what, action)`` steps from its onset; ``needs_arm_stop`` says
    whether the rig's promise is an arm stop for it; ``wire`` which wire it is on."""

    name: str
    wire: str
    description: str
    steps: tuple[tuple[float, str, Action], ...]
    needs_arm_stop: bool = False

    @property
    def duration_s(self) -> float:
        return max((d for d, _, _ in self.steps), default=0.0)


def _tactile(side: int | None, **fault: Any) -> Action:
    def act(ems: Any) -> None:
        if ems.tac3d is None:
            raise TwinError("tactile faults need the Tac3D stream served")
        for i, sn in enumerate(ems.sensors):
            if side is None or i == side:
                ems.tac3d.set_fault(sn, **fault)

    return act


def _robotiq(method: str, *args: Any) -> Action:
    def act(ems: Any) -> None:
        if ems.robotiq is None:
            raise TwinError("gripper faults need the Robotiq server")
        getattr(ems.robotiq, method)(*args)

    return act


def _arm(name: str, *args: Any) -> Action:
    return lambda ems: ems.fault(name, *args)


_LOSSY = LinkImpairment(drop_probability=0.3, duplicate_probability=0.2, shuffle=True, seed=29)
_MUTE, _UNMUTE = {"muted": True}, {"muted": False}


def _for(
    seconds: float, on: tuple[str, Action], off: tuple[str, Action]
) -> tuple[tuple[float, str, Action], ...]:
    """A fault that lasts ``seconds``: ``on`` at its onset, ``off`` at its end (each ``(what, action)``)."""
    return ((0.0, *on), (seconds, *off))


def _kinds() -> dict[str, FaultKind]:
    left_off, left_on = (
        ("left sensor silent", _tactile(0, **_MUTE)),
        ("left sensor back", _tactile(0, **_UNMUTE)),
    )
    both_off = ("both sensors silent", _tactile(None, **_MUTE))
    both_on = ("both sensors back", _tactile(None, **_UNMUTE))
    flt, flt_clear = (
        ("gripper fault 0x08", _robotiq("inject_fault", 0x08)),
        ("gripper fault cleared", _robotiq("inject_fault", 0)),
    )
    k = [
        FaultKind("left_silent_0.1", "tactile", "the left sensor silent for 0.1 s",
                  _for(0.1, left_off, left_on)),
        FaultKind("left_silent_1", "tactile", "the left sensor silent for 1 s", _for(1.0, left_off, left_on),
                  needs_arm_stop=True),
        FaultKind("left_dead", "tactile", "the left sensor silent for good", ((0.0, *left_off),),
                  needs_arm_stop=True),
        FaultKind("both_silent_1", "tactile", "both sensors silent for 1 s", _for(1.0, both_off, both_on),
                  needs_arm_stop=True),
        FaultKind("lossy_1", "tactile", "1 s of a lossy link (30 % lost, 20 % duplicated, reordered)",
                  _for(1.0, ("lossy link", _tactile(None, impairment=_LOSSY)),
                       ("link clean", _tactile(None, impairment=None)))),
        FaultKind("time_jump", "tactile", "one frame's timestamp 100 s ahead",
                  ((0.0, "timestamp jump", _tactile(0, time_jump_s=100.0)),)),
        FaultKind("sensor_restart", "tactile", "the left core restarts: numbering from 0, a new zero, loaded",
                  ((0.0, "left core restarted", _tactile(0, restart=True)),)),
        FaultKind("gripper_socket_closed", "gripper", "the Robotiq server closes the socket",
                  ((0.0, "gripper socket closed", _robotiq("drop_connections")),), needs_arm_stop=True),
        FaultKind("gripper_silent_1", "gripper", "the Robotiq server silent (no replies) for 1 s",
                  _for(1.0, ("gripper server silent", _robotiq("set_stalled", True)),
                       ("gripper server answers", _robotiq("set_stalled", False))), needs_arm_stop=True),
        FaultKind("gripper_fault_1", "gripper", "a gripper fault (FLT 0x08) for 1 s",
                  _for(1.0, flt, flt_clear), needs_arm_stop=True),
        FaultKind("gripper_obj_wrong_1", "gripper", "OBJ says the fingers are at rest, no object, for 1 s",
                  _for(1.0, ("OBJ contradicts the fingers", _robotiq("set_object_flag", 3)),
                       ("OBJ right again", _robotiq("set_object_flag", None)))),
        FaultKind("rtde_drop", "arm", "the RTDE connection dropped by the controller",
                  ((0.0, "RTDE dropped", _arm("drop_rtde")),), needs_arm_stop=True),
        FaultKind("protective_stop", "arm", "a protective stop",
                  ((0.0, "protective stop", _arm("protective_stop")),), needs_arm_stop=True),
        FaultKind("program_stopped", "arm", "the program stopped from the dashboard server",
                  ((0.0, "program stopped", _arm("stop_program")),), needs_arm_stop=True),
        FaultKind("cycle_late_1", "arm", "the controller's cycles 20 ms late for 1 s",
                  ((0.0, "controller cycles late", _arm("late_cycles", 1.0, 0.02)),)),
        FaultKind("fault_clears_while_stale", "combined",
                  "both sensors silent; a gripper fault meanwhile, cleared while the stream is still stale",
                  ((0.0, *both_off), (0.2, *flt), (0.6, *flt_clear), (1.2, *both_on)), needs_arm_stop=True),
        FaultKind("stream_returns_while_fault", "combined",
                  "both sensors silent; a gripper fault meanwhile that outlasts the stream's return",
                  ((0.0, *both_off), (0.2, *flt), (0.6, *both_on), (1.2, *flt_clear)), needs_arm_stop=True),
    ]  # fmt: skip
    return {f.name: f for f in k}


#: every fault kind on a wire, by name
FAULTS: dict[str, FaultKind] = _kinds()
#: the kinds that are not on a wire: the campaign runs them itself
PROCESS_FAULTS = {
    "fault_at_activation": "a gripper fault (FLT 0x08) present when the run activates",
    "sigkill": "the process running the loop killed (SIGKILL)",
    "sigint": "the process running the loop interrupted (SIGINT, Ctrl-C)",
}
_PHASES = ("reach", "load", "lift", "hold", "replace", "unload", "release")
_WHEN = re.compile(r"^(?:(?P<phase>[a-z]+)(?P<offset>[+-]\d+(?:\.\d+)?)?|(?P<t>\d+(?:\.\d+)?))$")


@dataclass(frozen=True, slots=True)
class Fault:
    """A fault kind and its trigger: ``at_s`` (run time) or ``phase`` with ``offset_s``."""

    kind: FaultKind
    at_s: float | None = None
    phase: str | None = None
    offset_s: float = 0.0

    @property
    def label(self) -> str:
        if self.phase is not None:
            return f"{self.kind.name}@{self.phase}" + (f"{self.offset_s:+g}" if self.offset_s else "")
        return f"{self.kind.name}@{self.at_s:g}"


def parse_fault(text: str) -> Fault:
    """``KIND@WHEN``: WHEN a run time in seconds, or a phase with an optional offset (``hold+0.5``)."""
    kind, sep, when = str(text).partition("@")
    if kind not in FAULTS:
        raise TwinConfigError(f"--fault: unknown kind {brief(kind)}; known: {', '.join(FAULTS)}")
    m = _WHEN.match(when) if sep else None
    if m is None:
        raise TwinConfigError(f"--fault {brief(text)}: expected KIND@SECONDS or KIND@PHASE[+SECONDS]")
    if m["t"] is not None:
        return Fault(FAULTS[kind], at_s=float(m["t"]))
    if m["phase"] not in _PHASES:
        raise TwinConfigError(f"--fault {brief(text)}: unknown phase; phases: {', '.join(_PHASES)}")
    return Fault(FAULTS[kind], phase=m["phase"], offset_s=float(m["offset"] or 0.0))


def repair(ems: Any) -> None:
    """Every wire fault of :data:`FAULTS` undone on ``ems``, as an operator puts the rig right between two
    runs: the sensors sending on clean links, the gripper answering without a fault and with a truthful
    OBJ. (A fault's own end does this for the kinds that end; a run that ends first, or a sensor dead for
    good, leaves it to this.) The arm's halts are the controller's to clear."""
    if ems.tac3d is not None:
        for sn in ems.sensors:
            ems.tac3d.set_fault(sn, muted=False, impairment=None)
    if ems.robotiq is not None:
        ems.robotiq.inject_fault(0)
        ems.robotiq.set_stalled(False)
        ems.robotiq.set_object_flag(None)


class FaultInjector:
    """Plays ``faults`` on ``emulators`` (see the module docstring). Call it with every tick's
    Snapshot (a runner sink); :meth:`close` ends the timeline thread (actions not yet due are
    dropped)."""

    def __init__(
        self, emulators: Any, faults: Sequence[Fault], *, clock: Callable[[], float] = time.monotonic
    ) -> None:
        self.emulators = emulators
        self.pending = list(faults)
        self.clock = clock
        #: (monotonic time, fault label, what) of every action played, and of each onset
        self.log: list[tuple[float, str, str]] = []
        self.onsets: dict[str, float] = {}
        self._due: list[tuple[float, str, str, Action]] = []
        self._taken = 0
        self._phase_start: dict[str, float] = {}
        self._lock = threading.Condition()
        self._stop = False
        self._thread = threading.Thread(target=self._run, name="fault-injector", daemon=True)
        self._thread.start()

    def __call__(self, snap: Any) -> None:
        t, phase = float(snap.time_s), str(snap.phase)
        self._phase_start.setdefault(phase, t)
        fire = []
        for f in self.pending:
            if f.at_s is not None and t >= f.at_s:
                fire.append(f)
            elif (
                f.phase is not None
                and f.phase in self._phase_start
                and t >= self._phase_start[f.phase] + f.offset_s
            ):
                fire.append(f)
        for f in fire:
            self.pending.remove(f)
            self.start(f)

    def start(self, fault: Fault) -> None:
        """Begin ``fault`` now (whatever its trigger)."""
        now = self.clock()
        with self._lock:
            self.onsets[fault.label] = now
            for delay, what, action in fault.kind.steps:
                self._due.append((now + delay, fault.label, what, action))
            self._due.sort(key=lambda x: x[0])
            self._lock.notify()

    def _run(self) -> None:
        while True:
            with self._lock:
                while not self._stop and (not self._due or self._due[0][0] > self.clock()):
                    timeout = None if not self._due else max(0.0, self._due[0][0] - self.clock())
                    self._lock.wait(timeout)
                if self._stop:
                    return
                _when, label, what, action = self._due.pop(0)
            try:
                action(self.emulators)
                self.log.append((self.clock(), label, what))
            except Exception as e:  # a fault that cannot be played is reported, never raised into the loop
                self.log.append((self.clock(), label, f"{what}: failed ({type(e).__name__}: {e})"))
                logger.warning("fault %s (%s) failed: %s", label, what, e)

    def take_events(self) -> list[str]:
        """The actions played since the last call, as event texts (``fault:<label>:<what>``)."""
        new = self.log[self._taken :]
        self._taken += len(new)
        return [f"fault:{label}:{what}" for _t, label, what in new]

    def close(self) -> None:
        with self._lock:
            self._stop = True
            self._lock.notify()
        self._thread.join(timeout=2.0)
