"""The rig's interlock: the one place that decides whether the gripper and the arm may move.

The device channels only report state: when each sensor last sent a fresh, valid frame; the
gripper's fault code and whether its socket is up; why the robot controller halts the arm, if it
does, and whether the RTDE link is up. On every read :meth:`Interlock.update` recomputes the set of
active reasons from that state alone, so a reason is active exactly while its own condition holds
and clears only itself:

========================  ===========================================================  ==========  =======
reason                    active while                                                 gripper     arm
========================  ===========================================================  ==========  =======
``tactile_stale:<side>``  no fresh frame from that sensor for ``stale_frame_s``         frozen      -
``tactile_silent:<side>`` no fresh frame from that sensor for ``arm_stop_after_s``      frozen      stopped
``gripper_fault``         the gripper reports FLT != 0                                  frozen      stopped
``gripper_lost``          the gripper's socket is down (reconnecting)                   frozen      stopped
``arm_halted``            the robot controller halted the arm (protective stop, a       no opening  stopped
                          robot mode other than running, the program stopped); latched
                          until the next activation, since the task's motion is void
``arm_lost``              the RTDE link is down (its driver is being replaced)          no opening  stopped
========================  ===========================================================  ==========  =======

What may move follows from the set:

* the gripper is **frozen** (no request is written: it keeps the last position it was sent) while a
  reason whose data it would act on is untrustworthy is active (stale tactile frames, a faulted or
  unreachable gripper); with only arm reasons active it may **not open** (a closing step, within the
  force cap, still catches a slip: an object is not let go mid-air); it is free only when the set
  is empty. No fault ever opens it.
* the arm is **stopped** (one safety stop when it becomes so, then every motion but a stop refused)
  as soon as a reason that stops it is active, and it stays stopped until the set is empty: a
  gripper fault that clears while the tactile stream is still stale does not let the arm go.

The module is pure (no I/O): the backend (:class:`~twin.real.backend.RealBackend`) feeds it the
channels' state, sends the stop, filters the writes and logs the transitions it returns.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from enum import Enum

__all__ = ["REASON_KINDS", "GripperMode", "Interlock", "InterlockInputs", "Reason", "Transition"]


class GripperMode(Enum):
    """What the gripper may do: anything, close only, or nothing."""

    FREE = "free"
    NO_OPEN = "no_open"
    FROZEN = "frozen"


@dataclass(frozen=True, slots=True)
class Reason:
    """One active reason: its key (``kind`` or ``kind:<side>``), what it does and a one-line detail."""

    key: str
    freezes_gripper: bool
    stops_arm: bool
    detail: str

    @property
    def kind(self) -> str:
        return self.key.split(":", 1)[0]


#: every kind of reason, in the order the table above gives them
REASON_KINDS = ("tactile_stale", "tactile_silent", "gripper_fault", "gripper_lost", "arm_halted", "arm_lost")


@dataclass(frozen=True, slots=True)
class InterlockInputs:
    """The channels' state at one read (``now`` on the backend's clock)."""

    now: float
    last_fresh_s: tuple[float, ...]  #: per sensor, when its last fresh, valid frame arrived
    sides: tuple[str, ...]  #: per sensor, its side (for the reason's key)
    gripper_fault: int = 0  #: the gripper's FLT register
    gripper_fault_name: str = ""
    gripper_connected: bool = True
    arm_halt: str | None = None  #: why the robot controller halts the arm now, or None
    arm_connected: bool = True


@dataclass(frozen=True, slots=True)
class Transition:
    """What one update changed: the reasons raised and cleared, whether the arm has just become stopped,
    and whether the set has just become empty (everything resumes)."""

    raised: tuple[Reason, ...] = ()
    cleared: tuple[Reason, ...] = ()
    arm_stop: bool = False
    resumed: bool = False


@dataclass(slots=True)
class Interlock:
    """The set of active reasons and what it allows (see the module docstring)."""

    stale_frame_s: float
    arm_stop_after_s: float
    active: dict[str, Reason] = field(default_factory=dict)
    arm_stopped: bool = False
    _halt_latched: str | None = None

    def reset(self) -> None:
        """A new activation: nothing is active, a latched halt is forgotten."""
        self.active = {}
        self.arm_stopped = False
        self._halt_latched = None

    @property
    def gripper_mode(self) -> GripperMode:
        if any(r.freezes_gripper for r in self.active.values()):
            return GripperMode.FROZEN
        return GripperMode.NO_OPEN if self.active else GripperMode.FREE

    @property
    def reasons(self) -> tuple[str, ...]:
        """The active reasons' keys, sorted."""
        return tuple(sorted(self.active))

    def _reasons(self, s: InterlockInputs) -> dict[str, Reason]:
        out: dict[str, Reason] = {}

        def add(key: str, freezes: bool, stops: bool, detail: str) -> None:
            out[key] = Reason(key, freezes, stops, detail)

        for side, last in zip(s.sides, s.last_fresh_s, strict=True):
            age = s.now - last
            if age >= self.arm_stop_after_s:
                add(f"tactile_silent:{side}", True, True, f"no fresh {side} tactile frame for {age:.3f} s")
            if age >= self.stale_frame_s:
                add(f"tactile_stale:{side}", True, False, f"no fresh {side} tactile frame for {age:.3f} s")
        if s.gripper_fault != 0:
            name = f" ({s.gripper_fault_name})" if s.gripper_fault_name else ""
            add("gripper_fault", True, True, f"gripper fault 0x{s.gripper_fault:02X}{name}")
        if not s.gripper_connected:
            add("gripper_lost", True, True, "the gripper's socket is down")
        if s.arm_halt is not None and self._halt_latched is None:
            self._halt_latched = s.arm_halt
        if self._halt_latched is not None:
            add("arm_halted", False, True, f"the robot controller halted the arm: {self._halt_latched}")
        if not s.arm_connected:
            add("arm_lost", False, True, "the RTDE link is down")
        return out

    def update(self, inputs: InterlockInputs) -> Transition:
        """Recompute the set from ``inputs``; what changed."""
        was_active = bool(self.active)
        now = self._reasons(inputs)
        raised = tuple(r for k, r in now.items() if k not in self.active)
        cleared = tuple(r for k, r in self.active.items() if k not in now)
        # a reason's detail (its age) refreshes; its key decides whether it is new
        self.active = now
        stop_needed = any(r.stops_arm for r in now.values())
        arm_stop = stop_needed and not self.arm_stopped
        if stop_needed:
            self.arm_stopped = True
        resumed = was_active and not now
        if resumed:
            self.arm_stopped = False
        return Transition(raised, cleared, arm_stop, resumed)

    def next_deadline(self, last_fresh_s: tuple[float, ...], sides: tuple[str, ...]) -> float:
        """The earliest time at which a tactile reason not yet active would be raised if no frame came
        (inf if none would; possibly already past): a read must return by then so that the reaction is
        on time."""
        deadline = math.inf
        for side, last in zip(sides, last_fresh_s, strict=True):
            for kind, limit in (
                ("tactile_stale", self.stale_frame_s),
                ("tactile_silent", self.arm_stop_after_s),
            ):
                if f"{kind}:{side}" not in self.active:
                    deadline = min(deadline, last + limit)
        return deadline
