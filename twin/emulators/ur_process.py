"""The UR controller emulator in a process of its own, driving the twin's arm in the emulators' process:
:class:`ControllerProcess` (the emulators' side) and the child it starts.

Two reasons for the second process. ur_rtde's ``RTDEControlInterface`` and ``RTDEReceiveInterface``
constructors hold the GIL while they wait for the controller's replies (the bindings release it in the
methods, not in the constructors), so a controller in the client's process would never answer. And the
controller cycle is 2 ms: beside the twin's stepping thread, which holds the GIL for most of each
33 ms frame, a controller thread misses its cycle often; in a process of its own it keeps it (see
``benchmarks/bench_rtde.py``).

The child is ``python -m twin.emulators.ur_process``, started by :func:`twin.child_process.start_child`
(a fresh interpreter that does not import pybullet, on a private connection back to this process). It
builds :class:`~twin.emulators.ur_controller.URControllerEmulator` over a
:class:`RemoteArm`. Over that one connection:

* emulators -> controller: ``("snap", ack, snapshot)``, the arm's state after each twin step and each
  command (``ack``: the last command applied), and ``("req", id, op, args)``, requests (health, faults,
  the captured RTDE bytes, close);
* controller -> emulators: ``("arm", seq, method, args)``, the script's motions, and ``("rep", id, status,
  value)``, the replies.

:class:`RemoteArm` reports the arm moving from the moment it sends a motion until a snapshot
acknowledges it, so a blocking moveL never ends on a state from before its command. A child that dies
or stops answering is a one-line :class:`~twin.errors.TwinError`; the child exits when its connection
closes.
"""

from __future__ import annotations

import itertools
import logging
import os
import threading
import time
from collections.abc import Callable
from multiprocessing.connection import Connection
from typing import Any

from twin.child_process import connect_to_parent, end_child, start_child
from twin.emulators.ur_controller import SnapshotArm
from twin.errors import TwinError, brief, one_line

__all__ = ["ControllerProcess", "RemoteArm"]

logger = logging.getLogger(__name__)

_START_TIMEOUT_S = 30.0
_CALL_TIMEOUT_S = 10.0
_LOG_ENV = "TWIN_UR_CONTROLLER_LOG_LEVEL"
_ARM_METHODS = frozenset(
    {"move_l", "speed_l", "stop", "move_j", "speed_j", "servo_j", "stop_j", "watch_contact"}
)


class RemoteArm(SnapshotArm):
    """The controller's arm (:class:`~twin.emulators.ur_controller.ControllerArm`) in the child: motions go
    to the emulators' process, snapshots come back."""

    def __init__(self, conn: Connection, send_lock: threading.Lock, snapshot: Any) -> None:
        self._conn = conn
        self._send_lock = send_lock
        self._snap = snapshot
        self._seq = 0
        self._ack = 0

    def update(self, ack: int, snapshot: Any) -> None:
        self._snap, self._ack = snapshot, max(self._ack, int(ack))

    def snapshot(self) -> Any:
        return self._snap

    def moving(self) -> bool:
        return self._ack < self._seq or bool(self._snap.moving)

    def _send(self, method: str, *args: Any) -> None:
        with self._send_lock:
            self._seq += 1
            self._conn.send(("arm", self._seq, method, args))

    def move_l(self, pose: Any, speed: float, acceleration: float) -> None:
        self._send("move_l", tuple(pose), float(speed), float(acceleration))

    def speed_l(self, xd: Any, acceleration: float) -> None:
        self._send("speed_l", tuple(xd), float(acceleration))

    def stop(self, deceleration: float) -> None:
        self._send("stop", float(deceleration))

    def move_j(self, q: Any, speed: float, acceleration: float) -> None:
        self._send("move_j", tuple(q), float(speed), float(acceleration))

    def speed_j(self, qd: Any, acceleration: float) -> None:
        self._send("speed_j", tuple(qd), float(acceleration))

    def servo_j(self, q: Any, gain: float) -> None:
        self._send("servo_j", tuple(q), float(gain))

    def stop_j(self, deceleration: float) -> None:
        self._send("stop_j", float(deceleration))

    def watch_contact(self, on: bool) -> None:
        self._send("watch_contact", bool(on))


def _child_main() -> None:
    logging.basicConfig(
        level=int(os.environ.get(_LOG_ENV, logging.WARNING)),
        format="%(levelname)s UR controller: %(message)s",
    )
    conn = connect_to_parent()
    kwargs, snapshot = conn.recv()
    from twin.emulators.ur_controller import URControllerEmulator

    send_lock = threading.Lock()
    arm = RemoteArm(conn, send_lock, snapshot)
    try:
        ur = URControllerEmulator(arm, **kwargs)
    except Exception as e:
        conn.send(("error", one_line(e)))
        return
    conn.send(("ready", {"ports": ur.ports, "host": ur.host}))
    ops: dict[str, Callable[..., Any]] = {
        "health": ur.health,
        "failure": lambda: ur.failure,
        "captured": lambda: list(ur.captured),
        "protective_stop": ur.protective_stop,
        "drop_rtde": ur.drop_rtde,
        "stop_program": ur.stop_program,
        "late_cycles": ur.late_cycles,
        "unlock_protective_stop": ur.unlock_protective_stop,
        "reset_lateness": ur.reset_lateness,
    }
    try:
        while True:
            try:
                msg = conn.recv()
            except (EOFError, OSError):
                return  # the emulators are gone
            if msg[0] == "snap":
                arm.update(msg[1], msg[2])
                continue
            _, req_id, op, args = msg
            if op == "close":
                with send_lock:
                    conn.send(("rep", req_id, "ok", None))
                return
            try:
                reply = ("rep", req_id, "ok", ops[op](*args))
            except Exception as e:
                reply = ("rep", req_id, "error", one_line(e))
            with send_lock:
                conn.send(reply)
    finally:
        ur.close()


class ControllerProcess:
    """Start the controller child over ``drive`` (a :class:`~twin.emulators.hil.TwinArmDrive`, whose
    ``lock`` is the twin's) with ``kwargs`` for :class:`~twin.emulators.ur_controller.URControllerEmulator`
    (``host``, ports, ``unlock_delay_s``, ``capture``, ...). Call :meth:`publish` with every new snapshot."""

    def __init__(self, drive: Any, lock: threading.RLock, **kwargs: Any) -> None:
        self._drive = drive
        self._lock = lock
        self._send_lock = threading.Lock()
        self._ack = 0
        self._ids = itertools.count(1)
        self._replies: dict[int, tuple[str, Any]] = {}
        self._cond = threading.Condition()
        self._closed = False
        self.arm_commands = 0  #: motions the controller sent and the twin's arm applied
        self.failure_reason: str | None = None
        try:
            self._proc, self._conn = start_child(
                "twin.emulators.ur_process",
                timeout_s=_START_TIMEOUT_S,
                env={_LOG_ENV: str(logging.getLogger().getEffectiveLevel())},
            )
        except RuntimeError as e:
            raise TwinError(f"UR controller process: {e}") from None
        self._conn.send((kwargs, drive.snapshot()))
        if not self._conn.poll(_START_TIMEOUT_S):
            end_child(self._proc)
            raise TwinError("UR controller process: no answer at start")
        status, info = self._conn.recv()
        if status != "ready":
            end_child(self._proc)
            raise TwinError(f"UR controller: {brief(info, limit=300, quote=False)}")
        self.ports: dict[str, Any] = info["ports"]
        self.host: str = info["host"]
        self._reader = threading.Thread(target=self._read, name="ur-controller-link", daemon=True)
        self._reader.start()

    def publish(self, snapshot: Any) -> None:
        """Send the arm's new state to the controller (called with the twin's lock held)."""
        if self._closed:
            return
        try:
            with self._send_lock:
                self._conn.send(("snap", self._ack, snapshot))
        except (OSError, ValueError):
            self.failure_reason = self.failure_reason or "the UR controller process is gone"

    def _read(self) -> None:
        try:
            while True:
                msg = self._conn.recv()
                if msg[0] == "arm":
                    _, seq, method, args = msg
                    if method not in _ARM_METHODS:
                        continue
                    with self._lock:  # apply and acknowledge in one step of the twin's clock
                        try:
                            getattr(self._drive, method)(*args)
                        except (TypeError, ValueError) as e:
                            logger.error("UR controller: arm %s refused: %s", method, one_line(e))
                        self._ack = int(seq)
                        self.arm_commands += 1
                        self.publish(self._drive.snapshot())
                elif msg[0] == "rep":
                    with self._cond:
                        self._replies[int(msg[1])] = (msg[2], msg[3])
                        self._cond.notify_all()
        except (EOFError, OSError):
            if not self._closed:
                self.failure_reason = f"the UR controller process exited (code {self._proc.poll()})"
            with self._cond:
                self._cond.notify_all()

    def call(self, op: str, *args: Any, timeout_s: float = _CALL_TIMEOUT_S) -> Any:
        """Run ``op`` in the controller (health, failure, captured, protective_stop, drop_rtde,
        stop_program, reset_lateness) and return its value."""
        if self._closed:
            raise TwinError(f"UR controller process: {op} after close")
        req_id = next(self._ids)
        try:
            with self._send_lock:
                self._conn.send(("req", req_id, op, args))
        except (OSError, ValueError):
            raise TwinError(f"UR controller process: gone ({op})") from None
        deadline = time.monotonic() + timeout_s
        with self._cond:
            while req_id not in self._replies:
                left = deadline - time.monotonic()
                if left <= 0 or self.failure_reason is not None:
                    raise TwinError(
                        f"UR controller process: no answer to {op}"
                        f"{'' if self.failure_reason is None else f' ({self.failure_reason})'}"
                    )
                self._cond.wait(left)
            status, value = self._replies.pop(req_id)
        if status != "ok":
            raise TwinError(f"UR controller: {op} failed: {brief(value, limit=300, quote=False)}")
        return value

    def health(self) -> dict[str, Any]:
        return {**self.call("health"), "arm_commands_applied": self.arm_commands}

    @property
    def failure(self) -> str | None:
        if self.failure_reason is not None:
            return self.failure_reason
        if (code := self._proc.poll()) is not None:
            return f"the UR controller process exited (code {code})"
        return None

    def close(self) -> None:
        if self._closed:
            return
        try:
            self.call("close", timeout_s=5.0)
        except TwinError:
            pass
        self._closed = True
        self._conn.close()
        end_child(self._proc, timeout_s=5.0, what="the UR controller process")


if __name__ == "__main__":
    _child_main()
