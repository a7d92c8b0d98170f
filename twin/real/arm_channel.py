"""The rig's arm channel: the UR5e through ur_rtde (``RTDEControlInterface`` and
``RTDEReceiveInterface``, run in a driver process of their own by :func:`ur_rtde_factory`:
:mod:`twin.real.ur_rtde_driver` says why), or any ``arm_factory(robot_ip, read_only=...) -> (control,
receive)`` with the same method names.

:class:`ArmChannel` reads the TCP pose, speed and joints every tick and reports why the robot
controller halts the arm, if it does (:attr:`ArmChannel.halt_cause`: a safety mode other than normal
or reduced, a robot mode other than running, or the control script no longer running: stopped from
the dashboard or the pendant, or ended by a runtime error) and whether its link is up
(:attr:`ArmChannel.ok`); the backend's interlock (:mod:`twin.real.interlock`) decides what follows.
It reconnects with backoff and writes motions within the rig's limits (:mod:`twin.real.limits`).
``stop()`` is the safety stop the interlock asks for (``speedStop`` / ``servoStop`` after a speedL /
servoL, since ur_rtde's script runs those in threads that a stopL leaves running; stopL otherwise).

In a dry run the channel is **read-only**: the factory builds the receive interface alone (no control
interface, so no control script is uploaded and the robot controller runs no program of ours, and
whatever the operator runs keeps running), and nothing is written.

Both interfaces are watched. When either reports itself disconnected (or a call fails), the pair is
replaced: in a thread of the channel's own, the old pair is disconnected (for the ur_rtde driver,
its process ends) and the factory makes a new one, with backoff, while arm writes are dropped and
counted. ur_rtde's own reconnection is not used: the receive interface does not reconnect by itself
(it keeps returning its last values), and the control interface's does not recover (see
:mod:`twin.real.ur_rtde_driver`). :meth:`ArmChannel.prepare` (at activation) uploads the control
script again if it is not running and waits for it.
"""

from __future__ import annotations

import logging
import math
import threading
import time
from collections.abc import Callable
from typing import Any

from twin.backend import ArmMotion, ArmState
from twin.real.channel import ChannelContext, DeviceChannel
from twin.real.errors import RigConnectionError
from twin.real.limits import limit_arm
from twin.real.rig_config import RigConfig

__all__ = ["ArmChannel", "ArmFactory", "arm_state_of", "ur_rtde_factory", "ur_rtde_installed"]

logger = logging.getLogger(__name__)

#: ``arm_factory(robot_ip, read_only=...) -> (control, receive)``; ``control`` is None when read-only
ArmFactory = Callable[..., tuple[Any, Any]]

_ZERO6 = (0.0, 0.0, 0.0, 0.0, 0.0, 0.0)
#: ur_rtde ``getRobotMode()`` of a powered arm running its program
_ROBOT_MODE_RUNNING = 7
#: ``getSafetyMode()`` values the arm may move in (1 normal, 2 reduced), and the names of the others
_SAFETY_MODES_OK = (1, 2)
_SAFETY_MODE_NAMES = {
    3: "protective stop", 4: "recovery", 5: "safeguard stop", 6: "system emergency stop",
    7: "robot emergency stop", 8: "violation", 9: "fault", 10: "validate joint id",
    11: "undefined safety mode", 12: "automatic mode safeguard stop", 13: "three-position enabling stop",
}  # fmt: skip


def ur_rtde_installed() -> bool:
    """Whether ur_rtde's modules can be imported (without importing them: the driver process does)."""
    import importlib.util

    return all(importlib.util.find_spec(m) is not None for m in ("rtde_control", "rtde_receive"))


def ur_rtde_factory(robot_ip: str, *, frequency_hz: float = -1.0, read_only: bool = False) -> tuple[Any, Any]:
    """ur_rtde's control and receive interfaces for ``robot_ip``, in a driver process; with ``read_only``
    the receive interface alone (control None: no control script is uploaded)."""
    if not ur_rtde_installed():
        raise RigConnectionError(
            "ur_rtde is not installed; install the hardware extra: pip install 'gentle-grasp[hardware]'"
        )
    from twin.real.ur_rtde_driver import start_ur_rtde_driver

    try:
        control, receive = start_ur_rtde_driver(robot_ip, frequency_hz, read_only=read_only)
    except RuntimeError as e:
        raise RigConnectionError(
            f"cannot connect to the UR controller at {robot_ip} over RTDE (port 30004): {e}; is the arm on, "
            "in Remote Control mode, and the IP right?"
        ) from e
    return control, receive


def arm_state_of(control: Any, receive: Any) -> dict[str, Any]:
    """One tick's reading of the arm: TCP pose and speed, joints, timestamp, safety and robot mode,
    whether the control script runs, and whether each interface is connected (None where an
    interface lacks the method). One call of the ur_rtde driver (:mod:`twin.real.ur_rtde_driver`)
    when ``receive`` is its proxy, so a tick costs one round trip; ``RuntimeError`` if a call fails."""
    if callable(getattr(type(receive), "read_state", None)):
        return receive.read_state()

    def ask(iface: Any, method: str) -> Any:
        return getattr(iface, method)() if iface is not None and hasattr(iface, method) else None

    c_conn, r_conn = ask(control, "isConnected"), ask(receive, "isConnected")
    return {
        "control_connected": None if c_conn is None else bool(c_conn),
        "receive_connected": None if r_conn is None else bool(r_conn),
        "pose": tuple(float(x) for x in receive.getActualTCPPose()),
        "speed": tuple(float(x) for x in receive.getActualTCPSpeed()),
        "q": tuple(float(x) for x in receive.getActualQ()),
        "stamp": float(receive.getTimestamp()),
        "safety_mode": None if (v := ask(receive, "getSafetyMode")) is None else int(v),
        "robot_mode": None if (v := ask(receive, "getRobotMode")) is None else int(v),
        "running": None if (v := ask(control, "isProgramRunning")) is None else bool(v),
    }


class ArmChannel(DeviceChannel):
    """The arm of ``rig`` (see the module docstring)."""

    def __init__(self, rig: RigConfig, ctx: ChannelContext, *, arm_factory: ArmFactory | None = None) -> None:
        super().__init__(rig, ctx)
        self._factory = arm_factory
        self.control: Any = None
        self.receive: Any = None
        self.ok = False
        self._retry_s = 0.0
        self._backoff_s = 0.1
        self.arm_state = ArmState(_ZERO6, _ZERO6, _ZERO6, 0.0)
        #: why the robot controller halts the arm now (protective stop, e-stop, not running), or None
        self.halt_cause: str | None = None
        self.safety_mode: int | None = None
        self.robot_mode: int | None = None
        self._last_kind: str | None = None  # the last motion written (which stop ends it)
        self._recovery: threading.Thread | None = None  # replacing the interfaces
        self._replacement: tuple[Any, Any] | None = None

    def connect(self) -> None:
        self.control, self.receive = self._make()
        self.ok = True

    def _make(self) -> tuple[Any, Any]:
        rig = self.rig
        if self._factory is not None:
            try:
                return self._factory(rig.robot_ip, read_only=rig.dry_run)
            except RuntimeError as e:
                raise RigConnectionError(f"cannot connect to the arm at {rig.robot_ip}: {e}") from e
        return ur_rtde_factory(rig.robot_ip, frequency_hz=rig.rtde.frequency_hz, read_only=rig.dry_run)

    def prepare(self, *, timeout_s: float = 5.0) -> None:
        """Before anything moves: if the control interface says its script is not running (stopped from
        the dashboard, or after a protective stop), upload it again and wait up to ``timeout_s``."""
        c = self.control
        if c is None or not self.ok or not hasattr(c, "isProgramRunning") or not hasattr(c, "reuploadScript"):
            return
        try:
            if c.isProgramRunning():
                return
            self._event("arm: the control script is not running; uploading it again", level=logging.WARNING)
            c.reuploadScript()
            deadline = time.monotonic() + timeout_s  # wall time: the script starts on the controller's clock
            while not c.isProgramRunning() and time.monotonic() < deadline:
                time.sleep(0.01)
        except RuntimeError as e:
            self.lost(f"re-uploading the control script failed: {e}")

    def read(self) -> None:
        if self.receive is None:
            return
        if self._recovery is not None and not self._swap_in():
            return
        state: dict[str, Any] | None = None
        down: list[str] = []
        try:
            state = arm_state_of(self.control, self.receive)
            down = [n for n in ("control", "receive") if state[f"{n}_connected"] is False]
        except RuntimeError as e:
            if self.ok:
                self.lost(f"reading the arm failed: {e}")
        if down and self.ok:
            self.lost(f"{' and '.join(down)} interface disconnected")
        if not self.ok or state is None:
            self._start_recovery()
            return
        pose, speed, q = state["pose"], state["speed"], state["q"]
        if len(pose) == 6 and len(speed) == 6 and all(map(math.isfinite, pose + speed)):
            self.arm_state = ArmState(pose, speed, q if len(q) == 6 else _ZERO6, state["stamp"])
        else:
            self.counters["arm_errors"] += 1
        self.check_modes(state)

    def check_modes(self, state: dict[str, Any] | None = None) -> None:
        """Update :attr:`halt_cause` from the safety mode, the robot mode and whether the control script
        runs (``state``: this tick's :func:`arm_state_of`, else read now); a new cause is counted and
        logged. Without a control interface (a dry run) the script's state is not known."""
        if state is None:
            try:
                state = arm_state_of(self.control, self.receive)
            except RuntimeError:
                self.counters["arm_errors"] += 1
                return
        safety, robot, running = state["safety_mode"], state["robot_mode"], state["running"]
        self.safety_mode, self.robot_mode = safety, robot
        why = None
        if safety is not None and safety not in _SAFETY_MODES_OK:
            why = f"safety mode {safety} ({_SAFETY_MODE_NAMES.get(safety, 'unknown')})"
        elif robot is not None and robot != _ROBOT_MODE_RUNNING:
            why = f"robot mode {robot} (not running)"
        elif running is False:
            why = "the control script is not running (stopped on the controller)"
        if why is not None and self.halt_cause is None:
            self.counters["arm_safety_halts"] += 1
            self._event(f"arm: halted by the robot controller, {why}", level=logging.ERROR)
        self.halt_cause = why

    def _swap_in(self) -> bool:
        """When the recovery thread is done: its new pair in place (True), or the next attempt scheduled
        with backoff (False); False while it runs."""
        assert self._recovery is not None
        if self._recovery.is_alive():
            return False
        self._recovery = None
        if self._replacement is None:
            self._backoff_s = min(2.0, self._backoff_s * 2)
            self._retry_s = self._clock() + self._backoff_s
            return False
        self.control, self.receive = self._replacement
        self._replacement = None
        self.ok = True
        self._backoff_s = 0.1
        self.counters["arm_reconnects"] += 1
        self._event("arm: reconnected", level=logging.INFO)
        return True

    def _start_recovery(self) -> None:
        if self._recovery is None and self._clock() >= self._retry_s:
            self._recovery = threading.Thread(
                target=self._replace, args=(self.control, self.receive), name="arm-reconnect", daemon=True
            )
            self._recovery.start()

    def _replace(self, control: Any, receive: Any) -> None:
        """Disconnect the old pair and make a new one (in the recovery thread; the main loop swaps it in)."""
        for iface in (control, receive):
            try:
                if iface is not None and hasattr(iface, "disconnect"):
                    iface.disconnect()
            except RuntimeError:
                pass
        try:
            self._replacement = self._make()
        except (RuntimeError, RigConnectionError) as e:
            logger.warning("arm: reconnecting failed: %s", e)

    def lost(self, why: str) -> None:
        if self.ok:
            self.counters["arm_disconnects"] += 1
            self._event(f"arm: {why}; arm writes stop until it reconnects")
            self._retry_s = self._clock()  # the first attempt at once, then with backoff
        self.ok = False

    def stop(self, why: str) -> None:
        """The safety stop (nothing in a dry run or without a link)."""
        if self.rig.dry_run or self.control is None or not self.ok:
            return
        try:
            self._stop_motion(self.rig.watchdog.stop_acc_m_s2)
            self.counters["safety_stops"] += 1
        except RuntimeError as e:
            self.lost(f"stopL ({why}) failed: {e}")

    def _stop_motion(self, acceleration: float) -> None:
        """Stop whatever the last motion started (see the module docstring)."""
        c = self.control
        if self._last_kind == "speedL" and hasattr(c, "speedStop"):
            c.speedStop(acceleration)
        elif self._last_kind == "servoL" and hasattr(c, "servoStop"):
            c.servoStop(acceleration)
        else:
            c.stopL(acceleration)
        self._last_kind = None

    def refuse(self, why: str) -> None:
        self.counters["arm_refused"] += 1
        self._event(f"arm command refused: {why}")

    def write(self, a: ArmMotion) -> None:
        rig = self.rig
        if not self.ok or self.control is None:
            self.counters["arm_writes_dropped"] += 1
            return
        lim = limit_arm(a, tcp_pose=self.arm_state.tcp_pose, rig=rig)
        if lim.refused is not None:
            self.refuse(lim.refused)
            return
        ok = True
        try:
            if a.kind == "stop":
                self._stop_motion(lim.acceleration)
            elif a.kind == "speedL":
                ok = self.control.speedL(list(lim.target), lim.acceleration, lim.time)
            elif a.kind == "moveL":
                ok = self.control.moveL(list(lim.target), lim.speed, lim.acceleration, True)
            else:
                ok = self.control.servoL(
                    list(lim.target), lim.speed, lim.acceleration, lim.time, a.lookahead_time, a.gain
                )
        except RuntimeError as e:
            self.lost(f"{a.kind} failed: {e}")
            return
        if a.kind != "stop":
            self._last_kind = a.kind
        if ok is False:  # ur_rtde: the controller did not take the command
            self.counters["arm_motion_rejected"] += 1
            self._event(f"arm: the robot controller rejected {a.kind}")
            self.check_modes()
            return
        self.counters["arm_commands"] += 1
        self.counters["arm_clamped"] += int(lim.clamped)

    def close(self) -> None:
        if self._recovery is not None:
            self._recovery.join(timeout=35.0)
            if self._replacement is not None:
                self.control, self.receive = self._replacement
                self._replacement = None
        for iface in (self.control, self.receive):
            if iface is not None and hasattr(iface, "disconnect"):
                try:
                    iface.disconnect()
                except Exception:
                    logger.exception("disconnecting the arm failed")
        self.control = self.receive = None
        self.ok = False
