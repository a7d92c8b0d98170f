"""The emulators in a process of their own, as the rig is another machine: :class:`EmulatorProcess`.

ur_rtde's ``RTDEControlInterface`` and ``RTDEReceiveInterface`` constructors hold the GIL while they wait
for the controller's replies (their bindings release it in the methods, not in the constructors), so a UR
controller emulator in the backend's process would never answer. The child (``python -m
twin.emulators.process``, a fresh interpreter: it shares no threads, locks or sockets with the parent, and
does not re-import the parent's main script as ``multiprocessing``'s spawn would) connects back over a Unix
socket that only it can use (a random key, handed over in its environment), builds
:class:`~twin.emulators.hil.Emulators` and answers requests over that connection: the rig config to
connect with, the twin's ground truth (for scoring: it never reaches the backend's estimator or
controller), health, the start of the Tac3D stream, faults, close. Every request has a timeout; a child
that dies or stops answering is a one-line :class:`~twin.errors.TwinError`, and the child exits when the
parent's end of the connection closes.
"""

from __future__ import annotations

import logging
import os
import subprocess
import sys
import threading
import time
from multiprocessing.connection import Client, Connection, Listener
from typing import Any

from twin.errors import TwinError, brief, one_line

__all__ = ["EmulatorProcess"]

logger = logging.getLogger(__name__)

_START_TIMEOUT_S = 120.0
_CALL_TIMEOUT_S = 15.0
_AUTHKEY_ENV = "TWIN_EMULATOR_AUTHKEY"


def _child_main(address: str) -> None:
    logging.basicConfig(level=int(os.environ.get("TWIN_EMULATOR_LOG_LEVEL", logging.WARNING)),
                        format="%(levelname)s emulators: %(message)s")
    conn = Client(address, family="AF_UNIX", authkey=bytes.fromhex(os.environ.pop(_AUTHKEY_ENV)))
    kwargs = conn.recv()
    from twin.emulators.hil import start_emulators

    try:
        ems = start_emulators(**kwargs)
    except Exception as e:
        conn.send(("error", one_line(e)))
        return
    conn.send(("ok", {
        "sensors": ems.sensors, "tac3d_ports": ems.tac3d_ports, "robotiq_port": ems.robotiq_port,
        "host": ems.host, "ur_host": ems.ur_host, "wires": ems.wires(), "arm_wire": ems.arm_wire,
    }))  # fmt: skip
    ops = {
        "rig_config": ems.rig_config,
        "ground_truth": ems.ground_truth,
        "health": ems.health,
        "failure": lambda: ems.failure,
        "serve_tactile": lambda: (ems.serve_tactile(), None)[1],
        "fault": ems.fault,
        "frames_served": lambda: ems.frames_served,
        "arm_snapshot": ems.arm_drive.snapshot,
        "rtde_captured": lambda: list(ems.ur.captured) if ems.ur is not None else [],
    }
    try:
        while True:
            try:
                op, args, kw = conn.recv()
            except (EOFError, OSError):
                return  # the parent is gone
            if op == "close":
                conn.send(("ok", None))
                return
            try:
                conn.send(("ok", ops[op](*args, **kw)))
            except Exception as e:
                conn.send(("error", one_line(e)))
    finally:
        ems.close()


class EmulatorProcess:
    """:func:`~twin.emulators.hil.start_emulators` (same keyword arguments) run in a child process; the
    methods the HIL needs of :class:`~twin.emulators.hil.Emulators` forward to it."""

    def __init__(self, **kwargs: Any) -> None:
        authkey = os.urandom(16)
        listener = Listener(family="AF_UNIX", authkey=authkey)
        self._lock = threading.Lock()
        self._closed = False
        env = {**os.environ, _AUTHKEY_ENV: authkey.hex(),
               "TWIN_EMULATOR_LOG_LEVEL": str(logging.getLogger().getEffectiveLevel())}
        self._proc = subprocess.Popen(
            [sys.executable, "-m", "twin.emulators.process", str(listener.address)], env=env
        )
        accepted: list[Connection] = []
        acceptor = threading.Thread(target=lambda: accepted.append(listener.accept()), daemon=True)
        acceptor.start()
        deadline = time.monotonic() + _START_TIMEOUT_S
        while acceptor.is_alive() and self._proc.poll() is None and time.monotonic() < deadline:
            acceptor.join(0.1)
        listener.close()
        if not accepted:
            self._proc.kill()
            self._proc.wait()
            raise TwinError(f"emulator process: did not connect back (exit code {self._proc.returncode})")
        self._conn = accepted[0]
        try:
            self._conn.send(kwargs)
            self.info: dict[str, Any] = self._receive(_START_TIMEOUT_S, "start")
        except BaseException:
            self.close()
            raise
        self.sensors: tuple[str, ...] = tuple(self.info["sensors"])
        self.tac3d_ports: tuple[int, ...] = tuple(self.info["tac3d_ports"])
        self.host: str = self.info["host"]
        self.ur_host: str = self.info["ur_host"]
        self.arm_wire: str = self.info["arm_wire"]
        #: the arm over its wire: the real backend uses ur_rtde itself
        self.arm_factory = None
        if self.arm_wire != "rtde":
            self.close()
            raise TwinError("an emulator process serves the arm over RTDE only (arm_wire='rtde')")

    def _receive(self, timeout_s: float, what: str) -> Any:
        if not self._conn.poll(timeout_s):
            code = self._proc.poll()
            raise TwinError(f"emulator process: no answer to {what} within {timeout_s:.0f} s"
                            f"{'' if code is None else f' (it exited with code {code})'}")
        try:
            status, value = self._conn.recv()
        except (EOFError, OSError):
            raise TwinError(f"emulator process: gone during {what} (exit code {self._proc.poll()})") from None
        if status != "ok":
            raise TwinError(f"emulator process: {what} failed: {brief(value, limit=300, quote=False)}")
        return value

    def call(self, op: str, *args: Any, timeout_s: float = _CALL_TIMEOUT_S, **kw: Any) -> Any:
        with self._lock:
            if self._closed:
                raise TwinError(f"emulator process: {op} after close")
            try:
                self._conn.send((op, args, kw))
            except (BrokenPipeError, OSError):
                raise TwinError(f"emulator process: gone (exit code {self._proc.poll()})") from None
            return self._receive(timeout_s, op)

    @property
    def robotiq_port(self) -> int:
        return int(self.info["robotiq_port"])

    def wires(self) -> dict[str, str]:
        return dict(self.info["wires"])

    def rig_config(self, **overrides: Any) -> dict[str, Any]:
        return dict(self.call("rig_config", **overrides))

    def ground_truth(self) -> Any:
        return self.call("ground_truth")

    def health(self) -> dict[str, Any]:
        return dict(self.call("health"))

    @property
    def failure(self) -> str | None:
        if (code := self._proc.poll()) is not None:
            return f"the emulator process exited (code {code})"
        return self.call("failure")  # type: ignore[no-any-return]

    @property
    def frames_served(self) -> int:
        return int(self.call("frames_served"))

    def serve_tactile(self) -> None:
        self.call("serve_tactile")

    def fault(self, name: str) -> Any:
        return self.call("fault", name)

    def close(self) -> None:
        if self._closed:
            return
        try:
            with self._lock:
                self._conn.send(("close", (), {}))
                self._conn.poll(10.0)
        except (BrokenPipeError, OSError):
            pass
        self._closed = True
        self._conn.close()
        try:
            self._proc.wait(timeout=10.0)
        except subprocess.TimeoutExpired:
            logger.warning("emulator process did not exit; terminating it")
            self._proc.terminate()
            self._proc.wait(timeout=5.0)

    def __enter__(self) -> EmulatorProcess:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def __repr__(self) -> str:
        return f"EmulatorProcess({self.wires()})"


if __name__ == "__main__":
    _child_main(sys.argv[1])
