"""RealBackend: the UR5e + Robotiq 2F-85 + two Tac3D rig behind the backend interface, registered ``"real"``.

* arm: ur_rtde's ``RTDEControlInterface`` / ``RTDEReceiveInterface`` (imported lazily, inside
  :func:`ur_rtde_factory`); any ``arm_factory(robot_ip) -> (control, receive)`` with the same method names
  can stand in (the HIL passes :func:`twin.real.twin_adapters.twin_arm_factory`);
* gripper: the Robotiq URCap socket protocol through :class:`~twin.real.robotiq_client.RobotiqClient`;
* tactile: two Tac3D sensors by SN and UDP port through the built-in receiver or the vendor SDK
  (:func:`~twin.real.tac3d_receiver.make_tac3d_source`), zeroed with ``$C`` at activation.

The rig config (a rig YAML) is parsed by :class:`~twin.real.rig_config.RigConfig`; the limits
it sets are applied by the pure functions of :mod:`twin.real.limits`.

On a real rig there is no ground truth: ``RealBackend`` has no ``ground_truth``; the HIL's
:class:`HilRealBackend` ("hil") adds it from the emulated twin.

The tactile channel and the limits live in their own modules; the arm, the gripper and the watchdog
stay here because they share one safety state (the watchdog holds the gripper and stops the arm, a
gripper fault stops the arm, a halted arm keeps the grip).
"""

from __future__ import annotations

import logging
import time
from collections.abc import Callable
from typing import Any

from controllers.robotiq_units import position_to_width_mm
from twin.backend import (
    BackendBase,
    Command,
    GripperState,
    LifecycleState,
    Observation,
    register_backend,
)
from twin.errors import TwinConfigError, TwinError
from twin.real.arm_channel import ArmChannel, ArmFactory, ur_rtde_factory
from twin.real.errors import GripperError, RigConnectionError
from twin.real.limits import limit_gripper
from twin.real.rig_config import RigConfig
from twin.real.robotiq_client import FAULT_CODES, RobotiqClient
from twin.real.tactile_channel import TactileChannel

__all__ = ["HilRealBackend", "RealBackend", "ur_rtde_factory"]

logger = logging.getLogger(__name__)

SourceFactory = Callable[..., Any]

# -------------------------------------------------------------------------------------------- backend


class RealBackend(BackendBase):
    """The real rig. ``arm_factory(robot_ip) -> (control, receive)`` defaults to ur_rtde;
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
        self._gripper: RobotiqClient | None = None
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
                "watchdog_holds",
                "watchdog_arm_stops",
                "watchdog_resumes",
                "gripper_moves",
                "gripper_moves_skipped",
                "gripper_force_capped",
                "gripper_step_limited",
                "gripper_held_writes",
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
        self._t0 = self._clock()
        self._last_fresh_s: list[float] = [self._t0, self._t0]
        self._gripper_state = GripperState(
            POS=0, PRE=0, OBJ=0, STA=0, FLT=0, width_mm=position_to_width_mm(0)
        )
        self._last_sent: tuple[int, int, int] | None = None
        self._last_pos: int | None = None
        self._hold = False
        self._fault = 0
        self._gripper_ok = False
        self._gripper_retry_s = 0.0
        self._gripper_backoff_s = 0.1
        self.dry_run_commands = []

    def _event(self, what: str, *, level: int = logging.WARNING) -> None:
        t = self._clock() - self._t0
        self.events.append((t, what))
        del self.events[:-500]
        logger.log(level, "%s: %s", self.name, what)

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
        self._tactile = TactileChannel(
            rig,
            counters=self.counters,
            event=self._event,
            clock=self._clock,
            source_factory=self._source_factory,
            name=self.name,
        )
        try:
            self._tactile.connect()
            self._connect_gripper(rig)
            self._arm = ArmChannel(
                rig,
                counters=self.counters,
                event=self._event,
                clock=self._clock,
                arm_factory=self._arm_factory,
            )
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
    def _arm_channel(self) -> ArmChannel:
        if self._arm is None:
            raise TwinError(f"{self.name}: not configured")
        return self._arm

    @property
    def _sensors(self) -> TactileChannel:
        if self._tactile is None:
            raise TwinError(f"{self.name}: not configured")
        return self._tactile

    def _connect_gripper(self, rig: RigConfig) -> None:
        try:
            self._gripper = RobotiqClient(rig.gripper_host, rig.gripper.port, timeout_s=rig.gripper.timeout_s)
        except GripperError as e:
            raise RigConnectionError(str(e)) from e
        self._gripper_ok = True

    def _on_activate(self) -> None:
        rig = self._cfg
        self._t0 = self._clock()
        # 1. every sensor sends (bounded), 2. zero them while nothing touches, 3. the gripper is active
        self._sensors.start(zero=rig.tactile.zero_on_start and not rig.dry_run)
        if rig.tactile.zero_on_start and rig.dry_run:
            self._event("dry run: tactile zeroing ($C) skipped", level=logging.INFO)
        self._read_gripper()
        if self._gripper_state.STA != 3:
            if rig.dry_run:
                self._event(f"dry run: gripper not active (STA {self._gripper_state.STA}); not activating it")
            else:
                assert self._gripper is not None
                try:
                    self._gripper.activate(timeout_s=rig.gripper.activate_timeout_s)
                except GripperError as e:
                    raise RigConnectionError(f"{self.name}: gripper activation failed: {e}") from e
                self._read_gripper()
        self._last_pos = self._gripper_state.POS
        self._last_sent = None
        arm = self._arm_channel
        arm.halted = None
        arm.read()
        if arm.halted is not None and not rig.dry_run:
            raise RigConnectionError(
                f"{self.name}: the arm is not ready to move: {arm.halted}; clear it on the teach "
                "pendant (or the dashboard server) and activate again"
            )
        now = self._clock()
        self._last_fresh_s = [now, now]
        self._hold = arm.stopped = False

    def _on_deactivate(self) -> None:
        if self._cfg.dry_run:
            return
        self._arm_channel.stop("deactivate")

    def _on_close(self) -> None:
        self._disconnect_all()

    def _disconnect_all(self) -> None:
        if self._tactile is not None:
            self._tactile.close()
        if self._gripper is not None:
            self._gripper.close()
            self._gripper = None
        if self._arm is not None:
            self._arm.close()
        self._gripper_ok = False

    # -- read ----------------------------------------------------------------------------------------
    def _on_read(self) -> Observation:
        self.counters["reads"] += 1
        fresh = self._sensors.read()
        now = self._clock()
        for i, f in enumerate(fresh):
            if f:
                self._last_fresh_s[i] = now
        if self.state is LifecycleState.ACTIVE:
            self._watchdog(now)
        self._read_gripper()
        self._arm_channel.read()
        frames = tuple(f if f is not None else {} for f in self._sensors.frames)
        return Observation(
            time_s=now - self._t0,
            tactile=frames,
            gripper=self._gripper_state,
            arm=self._arm_channel.arm_state,
            tactile_fresh=tuple(fresh),
        )

    def _watchdog(self, now: float) -> None:
        rig = self._cfg
        age = now - min(self._last_fresh_s)
        if age > rig.watchdog.stale_frame_s:
            if not self._hold:
                self._hold = True
                self.counters["watchdog_holds"] += 1
                self._event(f"watchdog: tactile frames stale for {age:.3f} s: holding the gripper")
            if age > rig.watchdog.arm_stop_after_s and not self._arm_channel.stopped:
                self.counters["watchdog_arm_stops"] += 1
                self._event(f"watchdog: tactile frames stale for {age:.3f} s: stopping the arm")
                self._arm_channel.stop("watchdog")
        elif self._hold and not self._fault:
            self._hold = False
            self._arm_channel.stopped = False
            self.counters["watchdog_resumes"] += 1
            self._event("watchdog: tactile frames back: resuming", level=logging.INFO)

    def _read_gripper(self) -> None:
        g = self._gripper
        if g is None:
            return
        if not self._gripper_ok:
            if self._clock() < self._gripper_retry_s:
                return
            try:
                g.reconnect()
            except GripperError as e:
                self._gripper_backoff_s = min(2.0, self._gripper_backoff_s * 2)
                self._gripper_retry_s = self._clock() + self._gripper_backoff_s
                logger.debug("%s: gripper reconnect failed: %s", self.name, e)
                return
            self._gripper_ok = True
            self._gripper_backoff_s = 0.1
            self._last_sent = None  # re-send the current request on the new connection
            self.counters["gripper_reconnects"] += 1
            self._event("gripper: reconnected", level=logging.INFO)
        try:
            st = g.status()
        except GripperError as e:
            self._gripper_lost(e)
            return
        self._gripper_state = GripperState(
            st.POS, st.PRE, st.OBJ, st.STA, st.FLT, position_to_width_mm(st.POS)
        )
        if st.FLT != self._fault:
            if st.FLT != 0:
                self.counters["gripper_faults"] += 1
                self._event(
                    f"gripper fault 0x{st.FLT:02X} ({FAULT_CODES.get(st.FLT, 'unknown code')}): "
                    "holding the gripper and stopping the arm"
                )
                self._hold = True
                if self.state is LifecycleState.ACTIVE:
                    self._arm_channel.stop("gripper fault")
            else:
                self._event("gripper fault cleared", level=logging.INFO)
                self._hold = False
                self._arm_channel.stopped = False
            self._fault = st.FLT

    def _gripper_lost(self, e: Exception) -> None:
        if self._gripper_ok:
            self.counters["gripper_disconnects"] += 1
            self._event(f"gripper connection lost ({e}); reconnecting; arm stopped")
            if self.state is LifecycleState.ACTIVE:
                self._arm_channel.stop("gripper lost")
        else:
            self.counters["gripper_errors"] += 1
        self._gripper_ok = False
        self._gripper_retry_s = self._clock() + self._gripper_backoff_s
        if self._gripper is not None:
            self._gripper.close()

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
            self._write_gripper(rig, command.gripper.POS, command.gripper.SPE, command.gripper.FOR)
        if command.arm is not None:
            self._arm_channel.write(command.arm)

    def _write_gripper(self, rig: RigConfig, pos: int, spe: int, force: int) -> None:
        if self._hold:
            self.counters["gripper_held_writes"] += 1
            return
        if not self._gripper_ok or self._gripper is None:
            self.counters["gripper_held_writes"] += 1
            return
        ref = self._last_pos if self._last_pos is not None else self._gripper_state.POS
        lim = limit_gripper(pos, spe, force, last_pos=ref, rig=rig)
        self.counters["gripper_force_capped"] += int(lim.force_capped)
        self.counters["gripper_step_limited"] += int(lim.step_limited)
        pos, spe, force = lim.pos, lim.spe, lim.force
        req = (int(pos), int(spe), int(force))
        if req == self._last_sent:
            self.counters["gripper_moves_skipped"] += 1
            return
        try:
            self._gripper.move(*req)
        except GripperError as e:
            self._gripper_lost(e)
            return
        self._last_sent = req
        self._last_pos = req[0]
        self.counters["gripper_moves"] += 1

    # -- health --------------------------------------------------------------------------------------
    def health(self) -> dict[str, Any]:
        """Connection flags, watchdog state, the backend's counters and each receiver's counters."""
        rig = self.rig
        out: dict[str, Any] = {
            "state": self.state.value,
            "dry_run": bool(rig and rig.dry_run),
            "gripper_connected": self._gripper_ok,
            "arm_connected": bool(self._arm and self._arm.ok),
            "holding": self._hold,
            "arm_stopped": bool(self._arm and self._arm.stopped),
            "arm_halted": self._arm.halted if self._arm else None,
            "arm_safety_mode": self._arm.safety_mode if self._arm else None,
            "arm_robot_mode": self._arm.robot_mode if self._arm else None,
            "gripper_fault": self._fault,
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
    """RealBackend against the emulators (:func:`twin.real.hil.start_emulators`), registered ``"hil"``:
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
                "HilRealBackend(emulators=twin.real.hil.start_emulators(...)))"
            )
        super()._on_configure(config)

    def ground_truth(self) -> Any:
        return self.emulators.ground_truth()


register_backend("hil")(HilRealBackend)
