"""ur_rtde in a process of its own: the arm's driver, which the rig's arm channel reaches through proxies
with the method names of ``RTDEControlInterface`` and ``RTDEReceiveInterface``.

Why not in the backend's process:

* the interfaces' constructors hold the GIL while they wait for the controller (up to seconds, uploading
  the control script), which would freeze the backend's loop, its gripper regulation and its tactile
  receivers, on every connect and reconnect;
* ur_rtde 1.6.5 cannot recover from a dropped RTDE connection: its control interface's receive thread
  never clears its reconnect flag, so it reconnects over and over (stopping and uploading its script each
  time, with one more thread each time), and the process dies of a segmentation fault, 0.1 to 1.5 s
  after the drop, whether or not ``disconnect()`` is called meanwhile (seen against the UR controller
  emulator, ``tests/test_ur_rtde_wire.py``).

So the driver is ``python -m twin.real.ur_rtde_driver``, started by :func:`twin.child_process.start_child`
(a private connection back to the backend's process): it builds both interfaces and runs each call it is
sent. The channel's recovery (:mod:`twin.real.arm_channel`) ends a driver whose link failed
(``disconnect``: a clean disconnect if it answers within 2.5 s, else the process is killed, and the robot
controller sees the connections close) and starts a new one. A call that does not come back within its
timeout, or a driver that died, raises ``RuntimeError``, which the channel counts as a lost link.
"""

from __future__ import annotations

import os
import threading
from typing import Any

from twin.child_process import connect_to_parent, end_child, start_child
from twin.errors import one_line

__all__ = ["UrRtdeDriver", "start_ur_rtde_driver"]

_START_TIMEOUT_S = 30.0
#: the RTDE outputs the receive interface asks for: what the arm channel reads (``arm_state_of``), not
#: every output ur_rtde knows (about 50 by default, parsed 500 times a second in its receive thread)
RECEIVED_VARIABLES = (
    "timestamp", "actual_TCP_pose", "actual_TCP_speed", "actual_q", "robot_mode", "safety_mode",
    "safety_status_bits", "runtime_state",
)  # fmt: skip
#: a call's timeout: long enough for a blocking stopL or a script upload, short enough to notice a hang
CALL_TIMEOUT_S = 10.0


def _child_main() -> None:
    conn = connect_to_parent()
    robot_ip, frequency_hz, read_only = conn.recv()
    try:
        import rtde_receive

        ifaces: dict[str, Any] = {
            "receive": rtde_receive.RTDEReceiveInterface(robot_ip, frequency_hz, list(RECEIVED_VARIABLES)),
        }
        if not read_only:  # the control interface uploads ur_rtde's control script: a program runs
            import rtde_control

            ifaces["control"] = rtde_control.RTDEControlInterface(robot_ip, frequency_hz)
    except (ImportError, RuntimeError) as e:
        conn.send(("error", one_line(e)))
        return
    from twin.real.arm_channel import arm_state_of

    conn.send(("ok", None))
    while True:
        try:
            iface, method, args = conn.recv()
        except (EOFError, OSError):
            break
        if method == "__exit__":
            break
        try:
            if method == "__state__":
                conn.send(("ok", arm_state_of(ifaces.get("control"), ifaces["receive"])))
                continue
            conn.send(("ok", getattr(ifaces[iface], method)(*args)))
        except (RuntimeError, ValueError, TypeError, AttributeError, KeyError) as e:
            conn.send(("error", one_line(e)))
    for obj in ifaces.values():
        try:
            obj.disconnect()
        except RuntimeError:
            pass
    conn.send(("ok", None))
    conn.close()
    # out at once: the interfaces' destructors would disconnect again at interpreter exit (0.5 s each),
    # past the parent's wait, which then kills the process
    os._exit(0)


class UrRtdeDriver:
    """One driver process for the arm at ``robot_ip`` (see the module docstring); with ``read_only`` it
    builds the receive interface alone. Raises ``RuntimeError`` if ur_rtde cannot connect (its message)
    or the process does not start."""

    def __init__(self, robot_ip: str, frequency_hz: float = -1.0, *, read_only: bool = False) -> None:
        self._lock = threading.Lock()
        self._closed = False
        self._proc, self._conn = start_child("twin.real.ur_rtde_driver", timeout_s=_START_TIMEOUT_S)
        self._conn.send((robot_ip, float(frequency_hz), bool(read_only)))
        status, value = self._receive(_START_TIMEOUT_S, "connect")
        if status != "ok":
            end_child(self._proc)
            raise RuntimeError(value)

    def _receive(self, timeout_s: float, what: str) -> tuple[str, Any]:
        try:
            if not self._conn.poll(timeout_s):
                raise RuntimeError(f"the ur_rtde driver did not answer {what} within {timeout_s:.0f} s")
            return self._conn.recv()
        except (EOFError, OSError):
            raise RuntimeError(f"the ur_rtde driver process died (exit code {self._proc.poll()})") from None

    @property
    def alive(self) -> bool:
        return not self._closed and self._proc.poll() is None

    def call(self, iface: str, method: str, *args: Any, timeout_s: float = CALL_TIMEOUT_S) -> Any:
        with self._lock:
            if not self.alive:
                raise RuntimeError(f"the ur_rtde driver is not running ({method})")
            try:
                self._conn.send((iface, method, args))
            except (OSError, ValueError):
                raise RuntimeError(f"the ur_rtde driver process died ({method})") from None
            status, value = self._receive(timeout_s, method)
        if status != "ok":
            raise RuntimeError(value)
        return value

    def close(self) -> None:
        """Disconnect cleanly if the driver answers within 2.5 s (ur_rtde waits 0.5 s per interface), else
        kill it."""
        if self._closed:
            return
        try:
            with self._lock:
                if self._proc.poll() is None:
                    self._conn.send(("", "__exit__", ()))
                    self._receive(2.5, "disconnect")
        except (RuntimeError, OSError, ValueError):
            pass
        self._closed = True
        end_child(self._proc, timeout_s=1.0, what="the ur_rtde driver")
        self._conn.close()


class _Interface:
    """``RTDEControlInterface`` or ``RTDEReceiveInterface`` of a driver: any method, run in the driver."""

    def __init__(self, driver: UrRtdeDriver, name: str) -> None:
        self._driver = driver
        self._name = name

    def __getattr__(self, method: str) -> Any:
        if method.startswith("_"):
            raise AttributeError(method)
        return lambda *args: self._driver.call(self._name, method, *args)

    def isConnected(self) -> bool:
        if not self._driver.alive:
            return False
        return bool(self._driver.call(self._name, "isConnected"))

    def disconnect(self) -> None:
        self._driver.close()

    def read_state(self) -> dict[str, Any]:
        """:func:`twin.real.arm_channel.arm_state_of` of the driver's interfaces, in one round trip."""
        if not self._driver.alive:
            raise RuntimeError("the ur_rtde driver is not running")
        return self._driver.call("", "__state__")


def start_ur_rtde_driver(
    robot_ip: str, frequency_hz: float = -1.0, *, read_only: bool = False
) -> tuple[Any, Any]:
    """(control, receive) proxies over a new driver process for ``robot_ip``; control is None with
    ``read_only`` (the driver has no control interface)."""
    driver = UrRtdeDriver(robot_ip, frequency_hz, read_only=read_only)
    return (None if read_only else _Interface(driver, "control")), _Interface(driver, "receive")


if __name__ == "__main__":
    _child_main()
