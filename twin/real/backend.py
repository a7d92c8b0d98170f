"""RealBackend: the UR5e + Robotiq 2F-85 + two Tac3D rig behind the backend interface, registered ``"real"``.

* arm: ur_rtde's ``RTDEControlInterface`` / ``RTDEReceiveInterface`` (imported lazily, inside
  :func:`ur_rtde_factory`); any ``arm_factory(robot_ip, read_only=...) -> (control, receive)`` with the
  same method names can stand in (the HIL passes :func:`twin.emulators.twin_adapters.twin_arm_factory`);
* gripper: the Robotiq URCap socket protocol through :class:`~twin.real.robotiq_client.RobotiqClient`;
* tactile: two Tac3D sensors by SN and UDP port through the built-in receiver or the vendor SDK
  (:func:`~twin.real.tac3d_receiver.make_tac3d_source`), zeroed with ``$C`` at activation.

The rig config (a rig YAML) is parsed by :class:`~twin.real.rig_config.RigConfig`; the limits
it sets are applied by the pure functions of :mod:`twin.real.limits`.

On a real rig there is no ground truth: ``RealBackend`` has no ``ground_truth``; the HIL's
:class:`HilRealBackend` ("hil") adds it from the emulated twin.

By device: the rig config (:mod:`twin.real.rig_config`), the limits (:mod:`twin.real.limits`, pure
functions), the tactile, arm and gripper channels (:mod:`~twin.real.tactile_channel`,
:mod:`~twin.real.arm_channel`, :mod:`~twin.real.gripper_channel`), which report their devices'
state, and the interlock (:mod:`twin.real.interlock`, pure), which alone decides from that state,
on every read, whether the gripper may move and whether the arm must stop. ``RealBackend``
composes them: the lifecycle, the interlock's inputs, its stop and its filter on every write.
"""

from __future__ import annotations

import logging
import math
import time
from collections.abc import Callable
from typing import Any

from twin.backend import (
    BackendBase,
    Command,
    LifecycleState,
    Observation,
    register_backend,
)
from twin.errors import TwinConfigError, TwinError
from twin.real.arm_channel import ArmChannel, ArmFactory, ur_rtde_factory
from twin.real.channel import ChannelContext
from twin.real.errors import RigConnectionError
from twin.real.gripper_channel import GripperChannel
from twin.real.interlock import REASON_KINDS, GripperMode, Interlock, InterlockInputs, Transition
from twin.real.rig_config import RigConfig
from twin.real.tactile_channel import TactileChannel

__all__ = ["HilRealBackend", "RealBackend", "ur_rtde_factory"]

logger = logging.getLogger(__name__)

SourceFactory = Callable[..., Any]

# -------------------------------------------------------------------------------------------- backend


class RealBackend(BackendBase):
    """The real rig. ``arm_factory(robot_ip, read_only=...) -> (control, receive)`` defaults to ur_rtde;
    ``source_factory(kind, **options)`` to :func:`~twin.real.tac3d_receiver.make_tac3d_source`;
    ``confirm_motion`` (the CLI's ``--i-understand-the-robot-will-move``) overrides the YAML's when True."""

    def __init__(
        self,
        name: str = "real",
        *,
        arm_factory: ArmFactory | None = None,
        source_factory: SourceFactory | None = None,
        confirm_motion: bool = False,
        clock: Callable[[], float] = time.monotonic,
    ) -> None:
        super().__init__(name=name, state=LifecycleState.UNCONFIGURED)
        self._arm_factory = arm_factory
        self._source_factory = source_factory
        self._confirm_override = bool(confirm_motion)
        self._clock = clock
        self.rig: RigConfig | None = None
        self._tactile: TactileChannel | None = None
        self._grip: GripperChannel | None = None
        self._arm: ArmChannel | None = None
        self.dry_run_commands: list[Command] = []  #: what write() would have sent, in dry-run mode
        self._reset_state()

    # -- bookkeeping ---------------------------------------------------------------------------------
    def _reset_state(self) -> None:
        self.counters: dict[str, int] = dict.fromkeys(
            (
                "reads",
                "writes",
                "tactile_frames",
                "tactile_read_timeouts",
                "tactile_invalid_frames",
                "tactile_zeroed",
                *(f"interlock_{kind}" for kind in REASON_KINDS),
                "interlock_holds",
                "interlock_arm_stops",
                "interlock_resumes",
                "gripper_moves",
                "gripper_moves_skipped",
                "gripper_force_capped",
                "gripper_step_limited",
                "gripper_held_writes",
                "gripper_opening_refused",
                "gripper_disconnects",
                "gripper_reconnects",
                "gripper_errors",
                "gripper_faults",
                "arm_commands",
                "arm_clamped",
                "arm_refused",
                "arm_disconnects",
                "arm_reconnects",
                "arm_errors",
                "arm_writes_dropped",
                "safety_stops",
                "arm_safety_halts",
                "arm_motion_rejected",
                "dry_run_commands",
            ),
            0,
        )
        self.events: list[tuple[float, str]] = []
        self._untaken: list[str] = []  # the events take_events has not handed out yet (bounded)
        self._t0 = self._clock()
        self._last_fresh_s: list[float] = [self._t0, self._t0]
        watchdog = self.rig.watchdog if self.rig is not None else None
        self.interlock = Interlock(
            watchdog.stale_frame_s if watchdog else 0.2, watchdog.arm_stop_after_s if watchdog else 0.5
        )
        self.dry_run_commands = []

    def _event(self, what: str, *, level: int = logging.WARNING) -> None:
        t = self._clock() - self._t0
        self.events.append((t, what))
        del self.events[:-500]
        self._untaken.append(what)
        del self._untaken[:-200]
        logger.log(level, "%s: %s", self.name, what)

    def take_events(self) -> list[str]:
        """The events logged since the last call: the runner records them with its tick (the interlock's
        reasons raised and cleared, a lost link, a refused command), so that a recording shows them."""
        out, self._untaken = self._untaken, []
        return out

    @property
    def _cfg(self) -> RigConfig:
        if self.rig is None:
            raise TwinError(f"{self.name}: not configured")
        return self.rig

    # -- lifecycle -----------------------------------------------------------------------------------
    def _on_configure(self, config: dict[str, Any]) -> None:
        rig = RigConfig.parse(config)
        if not (rig.confirm_motion or self._confirm_override or rig.dry_run):
            raise TwinConfigError(
                "rig config confirm_motion is false: the real robot will move. Set confirm_motion: true in "
                "the rig YAML or pass --i-understand-the-robot-will-move (or dry_run: true to only read)"
            )
        self._disconnect_all()
        self.rig = rig
        self._reset_state()
        ctx = ChannelContext(self.counters, self._event, self._clock, self.name)
        self._tactile = TactileChannel(rig, ctx, source_factory=self._source_factory)
        self._grip = GripperChannel(rig, ctx)
        self._arm = ArmChannel(rig, ctx, arm_factory=self._arm_factory)
        try:
            self._tactile.connect()
            self._grip.connect()
            self._arm.connect()
        except BaseException:
            self._disconnect_all()
            raise
        logger.info(
            "%s: connected (arm %s, gripper %s:%d, tactile %s on %s)%s",
            self.name,
            rig.robot_ip,
            rig.gripper_host,
            rig.gripper.port,
            rig.tactile.source,
            ", ".join(f"{s.sn}@{s.port}" for s in rig.sensors),
            " [dry run]" if rig.dry_run else "",
        )

    @property
    def _gripper(self) -> GripperChannel:
        if self._grip is None:
            raise TwinError(f"{self.name}: not configured")
        return self._grip

    @property
    def _arm_channel(self) -> ArmChannel:
        if self._arm is None:
            raise TwinError(f"{self.name}: not configured")
        return self._arm

    @property
    def _sensors(self) -> TactileChannel:
        if self._tactile is None:
            raise TwinError(f"{self.name}: not configured")
        return self._tactile

    def _on_activate(self) -> None:
        rig = self._cfg
        self._t0 = self._clock()
        # 1. every sensor sends (bounded), 2. zero them while nothing touches, 3. the gripper is active and
        # without a fault, 4. the arm runs the control script and the robot controller does not halt it
        self._sensors.start(zero=rig.tactile.zero_on_start and not rig.dry_run)
        if rig.tactile.zero_on_start and rig.dry_run:
            self._event("dry run: tactile zeroing ($C) skipped", level=logging.INFO)
        self._gripper.start()
        arm = self._arm_channel
        if not rig.dry_run:
            arm.prepare()
        arm.read()
        if arm.halt_cause is not None and not rig.dry_run:
            raise RigConnectionError(
                f"{self.name}: the arm is not ready to move: {arm.halt_cause}; clear it on the teach "
                "pendant (or the dashboard server) and activate again"
            )
        now = self._clock()
        self._last_fresh_s = [now, now]
        self.interlock.reset()
        self._decide(now)

    def _on_deactivate(self) -> None:
        if self._cfg.dry_run:
            return
        self._arm_channel.stop("deactivate")

    def _on_close(self) -> None:
        self._disconnect_all()

    def _disconnect_all(self) -> None:
        if self._tactile is not None:
            self._tactile.close()
        if self._grip is not None:
            self._grip.close()
        if self._arm is not None:
            self._arm.close()

    # -- read ----------------------------------------------------------------------------------------
    def _on_read(self) -> Observation:
        self.counters["reads"] += 1
        active = self.state is LifecycleState.ACTIVE
        # the wait for a frame ends by the interlock's next deadline, so its reaction comes on time
        sides = tuple(s.side for s in self._cfg.sensors)
        until = self.interlock.next_deadline(tuple(self._last_fresh_s), sides) if active else math.inf
        fresh = self._sensors.read(until=until)
        now = self._clock()
        for i, f in enumerate(fresh):
            if f:
                self._last_fresh_s[i] = now
        self._gripper.read()
        self._arm_channel.read()
        if active:
            self._decide(now)
        frames = tuple(f if f is not None else {} for f in self._sensors.frames)
        return Observation(
            time_s=now - self._t0,
            tactile=frames,
            gripper=self._gripper.gripper_state,
            arm=self._arm_channel.arm_state,
            tactile_fresh=tuple(fresh),
        )

    def _decide(self, now: float) -> None:
        """The interlock recomputed from the channels' state; its stop sent and its changes logged."""
        grip, arm = self._gripper, self._arm_channel
        before = self.interlock.gripper_mode
        t = self.interlock.update(
            InterlockInputs(
                now=now,
                last_fresh_s=tuple(self._last_fresh_s),
                sides=tuple(s.side for s in self._cfg.sensors),
                gripper_fault=grip.fault,
                gripper_fault_name=grip.fault_name,
                gripper_connected=grip.ok,
                arm_halt=arm.halt_cause,
                arm_connected=arm.ok,
            )
        )
        self._log_transition(t, before)
        if t.arm_stop:
            self.counters["interlock_arm_stops"] += 1
            arm.stop(", ".join(r.key for r in self.interlock.active.values() if r.stops_arm))

    def _log_transition(self, t: Transition, before: GripperMode) -> None:
        il = self.interlock
        for r in t.raised:
            self.counters[f"interlock_{r.kind}"] += 1
            effect = ("gripper frozen" if r.freezes_gripper else "gripper may not open") + (
                ", arm stopped" if r.stops_arm else ""
            )
            self._event(f"interlock: {r.key} ({r.detail}): {effect}")
        for r in t.cleared:
            left = ", ".join(il.reasons)
            self._event(
                f"interlock: {r.key} cleared" + (f"; still active: {left}" if left else ""),
                level=logging.INFO,
            )
        if before is GripperMode.FREE and il.gripper_mode is not GripperMode.FREE:
            self.counters["interlock_holds"] += 1
        if t.resumed:
            self.counters["interlock_resumes"] += 1
            self._event("interlock: no reason active: the gripper and the arm resume", level=logging.INFO)

    # -- write ---------------------------------------------------------------------------------------
    def _on_write(self, command: Command) -> None:
        rig = self._cfg
        self.counters["writes"] += 1
        if rig.dry_run:
            self.dry_run_commands.append(command)
            del self.dry_run_commands[:-1000]
            self.counters["dry_run_commands"] += 1
            return
        if command.gripper is not None:
            g = command.gripper
            self._gripper.write(g.POS, g.SPE, g.FOR, mode=self.interlock.gripper_mode)
        if command.arm is not None:
            arm = self._arm_channel
            if self.interlock.arm_stopped and command.arm.kind != "stop":
                why = ", ".join(self.interlock.reasons)
                arm.refuse(f"{command.arm.kind} while the interlock stops the arm ({why})")
            else:
                arm.write(command.arm)
                if arm.halt_cause is not None or not arm.ok:  # the controller rejected it, or the link failed
                    self._decide(self._clock())

    # -- health --------------------------------------------------------------------------------------
    def health(self) -> dict[str, Any]:
        """Connection flags, watchdog state, the backend's counters and each receiver's counters."""
        rig = self.rig
        out: dict[str, Any] = {
            "state": self.state.value,
            "dry_run": bool(rig and rig.dry_run),
            "gripper_connected": bool(self._grip and self._grip.ok),
            "arm_connected": bool(self._arm and self._arm.ok),
            "interlock": list(self.interlock.reasons),
            "gripper_mode": self.interlock.gripper_mode.value,
            "holding": self.interlock.gripper_mode is not GripperMode.FREE,
            "arm_stopped": self.interlock.arm_stopped,
            "arm_halted": self.interlock.active["arm_halted"].detail
            if "arm_halted" in self.interlock.active
            else None,
            "arm_safety_mode": self._arm.safety_mode if self._arm else None,
            "arm_robot_mode": self._arm.robot_mode if self._arm else None,
            "gripper_fault": self._grip.fault if self._grip else 0,
            "counters": dict(self.counters),
            "tactile": {},
        }
        rejected = 0
        if self._tactile is not None:
            out["tactile"], rejected = self._tactile.health()
        out["tactile_rejected"] = rejected
        out["events"] = [f"{t:.3f} {e}" for t, e in self.events[-50:]]
        return out


register_backend("real")(RealBackend)


class HilRealBackend(RealBackend):
    """RealBackend against the emulators (:func:`twin.emulators.hil.start_emulators`), registered ``"hil"``:
    the same code on the wire, plus ``ground_truth()`` from the emulated twin for scoring (a subclass, so a
    plain RealBackend never satisfies :class:`~twin.backend.GroundTruthSource`)."""

    def __init__(
        self,
        name: str = "hil",
        *,
        emulators: Any = None,
        source_factory: SourceFactory | None = None,
        clock: Callable[[], float] = time.monotonic,
    ) -> None:
        super().__init__(
            name,
            arm_factory=emulators.arm_factory if emulators is not None else None,
            source_factory=source_factory,
            confirm_motion=True,  # it moves the twin only
            clock=clock,
        )
        self.emulators = emulators

    def _on_configure(self, config: dict[str, Any]) -> None:
        if self.emulators is None:
            raise TwinConfigError(
                "the hil backend runs against emulators it is given: use `python -m twin hil` (or "
                "HilRealBackend(emulators=twin.emulators.hil.start_emulators(...)))"
            )
        super()._on_configure(config)

    def ground_truth(self) -> Any:
        return self.emulators.ground_truth()

    #: a :class:`~twin.emulators.faults.FaultInjector` playing faults on the emulators, if any: its actions
    #: are recorded with the backend's own events
    fault_injector: Any = None

    def take_events(self) -> list[str]:
        faults = self.fault_injector.take_events() if self.fault_injector is not None else []
        return faults + super().take_events()


register_backend("hil")(HilRealBackend)
