"""ur_rtde-shaped adapters over the twin's arm, so :class:`~twin.real.backend.RealBackend` runs the same code
against the PyBullet twin (hardware-in-the-loop) as against a UR5e.

:class:`TwinArmControl` and :class:`TwinArmReceive` have the method names, argument orders and defaults of
ur_rtde 1.6.x's ``RTDEControlInterface`` / ``RTDEReceiveInterface`` (the subset the real backend uses plus
a few neighbours). They do not speak RTDE: the backend calls them directly, in one process, for tests of
the backend's logic and for machines without ur_rtde (``python -m twin hil --arm-wire adapter``). On the
wire, the arm is served by the UR controller emulator (:mod:`twin.emulators.ur_controller`).

The twin is anything with a ``tcp`` trajectory (``move_l``, ``servo_l``, ``speed_l``, ``stop``, ``pose``,
``twist``, ``mode``) and a ``time_s`` clock, i.e. a :class:`twin.sim.backend.SimBackend` (duck-typed: this
module does not import ``twin.sim``), stepped by another thread that holds ``lock`` while it steps.
"""

from __future__ import annotations

import threading
import time
from collections.abc import Callable, Sequence
from typing import Any

from twin.rig_geometry import HOME_Q

__all__ = [
    "ROBOT_MODE_RUNNING",
    "SAFETY_MODE_NORMAL",
    "SAFETY_MODE_PROTECTIVE_STOP",
    "SAFETY_MODE_REDUCED",
    "TwinArmControl",
    "TwinArmReceive",
    "twin_arm_factory",
]

#: ``getRobotMode()`` of a powered, running arm (ur_rtde / URScript robot modes).
ROBOT_MODE_RUNNING = 7
#: ``getSafetyMode()`` values (UR safety modes: 1 normal, 2 reduced, 3 protective stop, ...)
SAFETY_MODE_NORMAL = 1
SAFETY_MODE_REDUCED = 2
SAFETY_MODE_PROTECTIVE_STOP = 3


def _pose(values: Sequence[float], what: str) -> tuple[float, ...]:
    v = tuple(float(x) for x in values)
    if len(v) != 6:
        raise ValueError(f"{what} needs 6 values [x, y, z, rx, ry, rz], got {len(v)}")
    return v


class _Link:
    """The connection state both adapters share (so a test can cut it: ``disconnect`` / ``drop``)."""

    def __init__(self) -> None:
        self.connected = True
        self.reconnect_allowed = True
        self.reconnects = 0
        self.safety_mode = SAFETY_MODE_NORMAL


class TwinArmControl:
    """``rtde_control.RTDEControlInterface`` over the twin's TCP trajectory."""

    def __init__(
        self, sim: Any, lock: threading.RLock, *, link: _Link | None = None, blocking_timeout_s: float = 30.0
    ) -> None:
        self._sim = sim
        self._lock = lock
        self._link = link if link is not None else _Link()
        self._blocking_timeout_s = float(blocking_timeout_s)
        self.calls: list[tuple[str, tuple[Any, ...]]] = []  #: every motion call, for tests

    # -- connection ------------------------------------------------------------------------------------
    def isConnected(self) -> bool:
        return self._link.connected

    def reconnect(self) -> bool:
        if self._link.reconnect_allowed:
            self._link.connected = True
            self._link.reconnects += 1
        return self._link.connected

    def disconnect(self) -> None:
        self._link.connected = False

    def isProgramRunning(self) -> bool:
        return self._link.connected

    def _check(self) -> None:
        if not self._link.connected:
            # ur_rtde raises RuntimeError from a motion call when the control script is not running
            raise RuntimeError("RTDE control interface is not connected (twin adapter)")

    def _halted(self) -> bool:
        """A protective stop holds the arm: motion calls do nothing and return False."""
        return self._link.safety_mode not in (SAFETY_MODE_NORMAL, SAFETY_MODE_REDUCED)

    # -- safety ----------------------------------------------------------------------------------------
    def triggerProtectiveStop(self) -> bool:
        """ur_rtde: put the robot in a protective stop (here: halt the twin's TCP at once)."""
        self._check()
        self._link.safety_mode = SAFETY_MODE_PROTECTIVE_STOP
        with self._lock:
            self._sim.tcp.stop(100.0)
        return True

    def isProtectiveStopped(self) -> bool:
        return self._link.safety_mode == SAFETY_MODE_PROTECTIVE_STOP

    def unlockProtectiveStop(self) -> None:
        """What the dashboard server's ``unlock protective stop`` does (a test helper here)."""
        self._link.safety_mode = SAFETY_MODE_NORMAL

    def _record(self, name: str, *args: Any) -> None:
        self.calls.append((name, args))

    # -- motion ----------------------------------------------------------------------------------------
    def moveL(
        self,
        pose: Sequence[float],
        speed: float = 0.25,
        acceleration: float = 1.2,
        asynchronous: bool = False,
    ) -> bool:
        self._check()
        target = _pose(pose, "moveL pose")
        self._record("moveL", target, speed, acceleration, asynchronous)
        if self._halted():
            return False
        with self._lock:
            self._sim.tcp.move_l(target, float(speed), float(acceleration))
        if not asynchronous:  # ur_rtde blocks until the move is done
            deadline = time.monotonic() + self._blocking_timeout_s
            while time.monotonic() < deadline:
                with self._lock:
                    if self._sim.tcp.mode == "idle":
                        return True
                time.sleep(0.005)
            return False
        return True

    def servoL(
        self,
        pose: Sequence[float],
        speed: float,
        acceleration: float,
        time: float,
        lookahead_time: float,
        gain: float,
    ) -> bool:
        self._check()
        target = _pose(pose, "servoL pose")
        self._record("servoL", target, speed, acceleration, time, lookahead_time, gain)
        if self._halted():
            return False
        with self._lock:
            self._sim.tcp.servo_l(target, float(speed), float(acceleration), float(lookahead_time))
        return True

    def speedL(self, xd: Sequence[float], acceleration: float = 0.25, time: float = 0.0) -> bool:
        self._check()
        twist = _pose(xd, "speedL xd")
        self._record("speedL", twist, acceleration, time)
        if self._halted():
            return False
        with self._lock:
            self._sim.tcp.speed_l(twist, float(acceleration), float(time))
        return True

    def stopL(self, a: float = 10.0, asynchronous: bool = False) -> None:
        self._check()
        self._record("stopL", a, asynchronous)
        with self._lock:
            self._sim.tcp.stop(float(a))

    def speedStop(self, a: float = 10.0) -> bool:
        self._check()
        self._record("speedStop", a)
        with self._lock:
            self._sim.tcp.stop(float(a))
        return True

    def servoStop(self, a: float = 10.0) -> bool:
        return self.speedStop(a)

    def getAsyncOperationProgress(self) -> int:
        """ur_rtde: >= 0 while an asynchronous move runs, < 0 when none does."""
        with self._lock:
            return 0 if self._sim.tcp.mode == "moveL" else -1

    def zeroFtSensor(self) -> bool:
        return True

    def stopScript(self) -> None:
        self._link.connected = False


class TwinArmReceive:
    """``rtde_receive.RTDEReceiveInterface`` over the twin. ``observe()`` (optional) returns the twin's latest
    :class:`~twin.backend.Observation` for the joint angles (the twin computes them by IK when it is read)."""

    def __init__(
        self,
        sim: Any,
        lock: threading.RLock,
        *,
        link: _Link | None = None,
        observe: Callable[[], Any] | None = None,
    ) -> None:
        self._sim = sim
        self._lock = lock
        self._link = link if link is not None else _Link()
        self._observe = observe

    def isConnected(self) -> bool:
        return self._link.connected

    def reconnect(self) -> bool:
        return TwinArmControl.reconnect(self)  # type: ignore[arg-type]

    def disconnect(self) -> None:
        self._link.connected = False

    def getActualTCPPose(self) -> list[float]:
        with self._lock:
            return list(self._sim.tcp.pose())

    def getActualTCPSpeed(self) -> list[float]:
        with self._lock:
            return list(self._sim.tcp.twist())

    def getActualQ(self) -> list[float]:
        obs = self._observe() if self._observe is not None else None
        if obs is None:
            return list(HOME_Q)
        return [float(x) for x in obs.arm.q]

    def getActualQd(self) -> list[float]:
        return [0.0] * 6

    def getActualTCPForce(self) -> list[float]:
        return [0.0] * 6

    def getTimestamp(self) -> float:
        with self._lock:
            return float(self._sim.time_s)

    def getRobotMode(self) -> int:
        return ROBOT_MODE_RUNNING if self._link.connected else 3  # 3 = power off

    def getSafetyMode(self) -> int:
        return self._link.safety_mode

    def getSpeedScaling(self) -> float:
        return 1.0


def twin_arm_factory(
    sim: Any, lock: threading.RLock, *, observe: Callable[[], Any] | None = None
) -> Callable[..., tuple[TwinArmControl | None, TwinArmReceive]]:
    """An ``arm_factory(robot_ip, read_only=False) -> (control, receive)`` for
    :class:`~twin.real.backend.RealBackend` that returns adapters over ``sim`` (the robot IP is ignored;
    control is None when ``read_only``). Both adapters share one link state."""

    def factory(robot_ip: str, *, read_only: bool = False) -> tuple[TwinArmControl | None, TwinArmReceive]:
        link = _Link()
        control = None if read_only else TwinArmControl(sim, lock, link=link)
        return control, TwinArmReceive(sim, lock, link=link, observe=observe)

    return factory
