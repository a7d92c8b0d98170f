"""A client of the Robotiq URCap socket protocol (TCP 63352 on the UR controller) for the 2F-85.

Requests are ASCII lines: ``SET <VAR> <int> [<VAR> <int> ...]\\n`` is answered by exactly ``ack`` (3 bytes,
no newline); ``GET <VAR>\\n`` by ``<VAR> <int>\\n``. The sequences follow ur_rtde's ``robotiq_gripper.py``
example: reset (SET ACT 0, SET ATR 0, poll ACT == 0 and STA == 0), activate (SET ACT 1, poll ACT == 1 and
STA == 3), move (SET POS p SPE s FOR f GTO 1, poll PRE == p, then poll OBJ != 0, read POS).

Unlike the example, this client reads replies by length (``ack``) or by line, so TCP fragmentation or
coalescing cannot desynchronise it, pipelines several GETs in one write (:meth:`RobotiqClient.get_many`),
bounds every wait, and raises :class:`~twin.real.errors.GripperConnectionError` when the connection is lost
(then :meth:`RobotiqClient.reconnect`), :class:`~twin.real.errors.GripperProtocolError` on a malformed reply,
:class:`~twin.real.errors.GripperTimeoutError` on no reply, and :class:`~twin.real.errors.GripperFaultError`
when a wait sees FLT != 0.
"""

from __future__ import annotations

import logging
import re
import socket
import threading
import time
from collections.abc import Callable

from controllers import robotiq_units as _units
from twin.backend import GripperState
from twin.errors import brief
from twin.real.errors import (
    GripperConnectionError,
    GripperFaultError,
    GripperProtocolError,
    GripperTimeoutError,
)

__all__ = [
    "FAULT_CODES",
    "ROBOTIQ_PORT",
    "ROBOTIQ_READ_VARIABLES",
    "ROBOTIQ_WRITE_VARIABLES",
    "RobotiqClient",
    "counts_from_width_mm",
    "force_counts_from_n",
    "force_n_from_counts",
    "speed_counts_from_mm_s",
    "speed_mm_s_from_counts",
    "width_mm_from_counts",
]

logger = logging.getLogger(__name__)

ROBOTIQ_PORT = 63352
#: Variables a SET may write (ADR and ARD both name the auto-release direction).
ROBOTIQ_WRITE_VARIABLES = ("ACT", "GTO", "ATR", "ADR", "ARD", "POS", "SPE", "FOR")
#: Variables a GET may read.
ROBOTIQ_READ_VARIABLES = (*ROBOTIQ_WRITE_VARIABLES, "STA", "PRE", "OBJ", "FLT")
_BINARY_VARIABLES = frozenset({"ACT", "GTO", "ATR", "ADR", "ARD"})

#: FLT codes of the 2F-85 (docs/hardware.md).
FAULT_CODES: dict[int, str] = {
    0x00: "no fault",
    0x05: "action delayed: the (re)activation must complete first",
    0x07: "the activation bit must be set prior to performing the action",
    0x08: "maximum operating temperature exceeded",
    0x09: "no communication for at least 1 s",
    0x0A: "under minimum operating voltage",
    0x0B: "automatic release in progress",
    0x0C: "internal fault",
    0x0D: "activation fault",
    0x0E: "overcurrent triggered",
    0x0F: "automatic release completed",
}

# Mappings (docs/hardware.md): 0 = open (85 mm), 255 = closed; real units read about 3 open and 230 closed.
# One definition, in controllers.robotiq_units; these names stay for the protocol layer's callers.
STROKE_MM = _units.STROKE_MM
POS_CLOSED_COUNTS = _units.POS_CLOSED
MM_PER_COUNT = _units.MM_PER_COUNT
SPEED_MIN_MM_S, SPEED_MAX_MM_S = _units.SPEED_RANGE_MM_S
FORCE_MIN_N, FORCE_MAX_N = _units.FORCE_RANGE_N


def width_mm_from_counts(pos: int) -> float:
    """Opening in mm of a POS reading (the drivers' 85 * (230 - n) / 227, clamped to 0-85 mm)."""
    return _units.position_to_width_mm(pos)


def counts_from_width_mm(width_mm: float) -> int:
    """The POS request (0-255) for an opening in mm."""
    return _units.width_mm_to_position(width_mm)


def speed_mm_s_from_counts(spe: int) -> float:
    return _units.speed_from_register(spe)


def speed_counts_from_mm_s(speed_mm_s: float) -> int:
    """SPE (0-255) for a finger speed; clipped to 20-150 mm/s."""
    return _units.speed_to_register(speed_mm_s)


def force_n_from_counts(force: int) -> float:
    """Grip force of a FOR value (FOR 0 is the minimum force, 20 N, not zero)."""
    return _units.force_from_register(force)


def force_counts_from_n(force_n: float) -> int:
    """FOR (0-255) for a grip force; clipped to 20-235 N."""
    return _units.force_to_register(force_n)


_GET_REPLY = re.compile(rb"^([A-Z]{3}) (-?\d+)$")


def _check_value(name: str, value: object) -> int:
    if isinstance(value, bool) or not isinstance(value, int):
        raise ValueError(f"{name} must be an int, got {brief(value)}")
    hi = 1 if name in _BINARY_VARIABLES else 255
    if not 0 <= value <= hi:
        raise ValueError(f"{name} must be in 0..{hi}, got {value}")
    return value


def _check_variable(name: str, known: tuple[str, ...], what: str) -> str:
    if name not in known:
        raise ValueError(f"unknown Robotiq variable {brief(name)} for {what}; valid: {', '.join(known)}")
    return name


class RobotiqClient:
    """One TCP connection to the URCap socket server (or its emulator,
    :class:`~twin.emulators.robotiq_server.RobotiqSocketServer`).

    ``timeout_s`` bounds connecting and every reply. All methods are thread-safe (one request at a time).
    """

    def __init__(
        self,
        host: str,
        port: int = ROBOTIQ_PORT,
        *,
        timeout_s: float = 2.0,
        connect: bool = True,
    ) -> None:
        if not timeout_s > 0:
            raise ValueError(f"timeout_s must be > 0, got {brief(timeout_s)}")
        self.host = host
        self.port = int(port)
        self.timeout_s = float(timeout_s)
        self._sock: socket.socket | None = None
        self._buf = bytearray()
        self._lock = threading.RLock()
        if connect:
            self.connect()

    # ------------------------------------------------------------------------------------ connection

    @property
    def connected(self) -> bool:
        return self._sock is not None

    def connect(self) -> None:
        """Open the connection (no-op if open); :class:`GripperConnectionError` if nothing answers in time."""
        with self._lock:
            if self._sock is not None:
                return
            try:
                sock = socket.create_connection((self.host, self.port), timeout=self.timeout_s)
            except OSError as e:
                raise GripperConnectionError(
                    f"cannot connect to the Robotiq URCap server at {self.host}:{self.port} within "
                    f"{self.timeout_s} s: {e}") from e
            sock.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
            self._sock = sock
            self._buf.clear()
            logger.info("Robotiq: connected to %s:%d", self.host, self.port)

    def close(self) -> None:
        with self._lock:
            if self._sock is not None:
                try:
                    self._sock.close()
                finally:
                    self._sock = None
                    self._buf.clear()

    def reconnect(self) -> None:
        """Close and open the connection again (after a :class:`GripperConnectionError`)."""
        with self._lock:
            self.close()
            self.connect()

    def __enter__(self) -> RobotiqClient:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    # ------------------------------------------------------------------------------------------ wire

    def _lost(self, why: str, cause: BaseException | None = None) -> GripperConnectionError:
        self.close()
        err = GripperConnectionError(f"connection to the Robotiq at {self.host}:{self.port} lost ({why}); "
                                     "call reconnect()")
        err.__cause__ = cause
        return err

    def _send(self, data: bytes) -> None:
        if self._sock is None:
            raise GripperConnectionError(f"not connected to the Robotiq at {self.host}:{self.port}; call "
                                         "connect() or reconnect()")
        try:
            self._sock.settimeout(self.timeout_s)
            self._sock.sendall(data)
        except OSError as e:
            raise self._lost(f"send failed: {e}", e) from e

    def _fill(self, deadline: float, what: str) -> None:
        """Receive at least one more byte into the buffer before ``deadline``."""
        sock = self._sock
        if sock is None:  # pragma: no cover - _send checked it
            raise GripperConnectionError("not connected")
        left = deadline - time.monotonic()
        if left <= 0:
            self.close()  # a late reply would desynchronise the stream
            raise GripperTimeoutError(f"no complete reply to {what} within {self.timeout_s} s (got "
                                      f"{brief(bytes(self._buf))}); connection closed, call reconnect()")
        try:
            sock.settimeout(left)
            data = sock.recv(4096)
        except TimeoutError:
            self.close()
            raise GripperTimeoutError(f"no complete reply to {what} within {self.timeout_s} s (got "
                                      f"{brief(bytes(self._buf))}); connection closed, "
                                      "call reconnect()") from None
        except OSError as e:
            raise self._lost(f"recv failed: {e}", e) from e
        if not data:
            raise self._lost("closed by the server")
        self._buf += data

    def _read_ack(self, what: str) -> None:
        deadline = time.monotonic() + self.timeout_s
        while len(self._buf) < 3:
            self._fill(deadline, what)
        reply = bytes(self._buf[:3])
        del self._buf[:3]
        if reply != b"ack":
            rest = bytes(self._buf)
            self._buf.clear()
            raise GripperProtocolError(f"{what}: expected the reply b'ack', got {brief(reply + rest)}")

    def _read_line(self, deadline: float, what: str) -> bytes:
        while True:
            nl = self._buf.find(b"\n")
            if nl >= 0:
                line = bytes(self._buf[:nl])
                del self._buf[:nl + 1]
                return line.rstrip(b"\r")
            if len(self._buf) > 1024:
                junk = bytes(self._buf[:64])
                self._buf.clear()
                raise GripperProtocolError(f"{what}: reply of more than 1024 bytes without a newline: "
                                           f"{brief(junk)}...")
            self._fill(deadline, what)

    # ------------------------------------------------------------------------------------- registers

    def set(self, **variables: int) -> None:
        """One ``SET`` with the variables in the order given, e.g. ``set(POS=255, SPE=255, FOR=150, GTO=1)``;
        returns when the gripper replied ``ack``."""
        if not variables:
            raise ValueError(f"set() needs a variable; valid: {', '.join(ROBOTIQ_WRITE_VARIABLES)}")
        parts = []
        for name, value in variables.items():
            _check_variable(name, ROBOTIQ_WRITE_VARIABLES, "SET")
            parts.append(f"{name} {_check_value(name, value)}")
        line = "SET " + " ".join(parts)
        with self._lock:
            self._send(line.encode("ascii") + b"\n")
            self._read_ack(line)

    def get(self, variable: str) -> int:
        """``GET <variable>`` -> its integer value."""
        return self.get_many(variable)[variable]

    def get_many(self, *variables: str) -> dict[str, int]:
        """Several GETs pipelined in one write; the replies are read line by line, in order."""
        if not variables:
            raise ValueError(f"get_many() needs a variable; valid: {', '.join(ROBOTIQ_READ_VARIABLES)}")
        for name in variables:
            _check_variable(name, ROBOTIQ_READ_VARIABLES, "GET")
        request = "".join(f"GET {name}\n" for name in variables).encode("ascii")
        out: dict[str, int] = {}
        with self._lock:
            self._send(request)
            deadline = time.monotonic() + self.timeout_s
            for name in variables:
                line = self._read_line(deadline, f"GET {name}")
                m = _GET_REPLY.match(line)
                if m is None or m.group(1).decode() != name:
                    self._buf.clear()
                    raise GripperProtocolError(f"GET {name}: expected b'{name} <int>', got {brief(line)}")
                out[name] = int(m.group(2))
        return out

    def status(self) -> GripperState:
        """POS, PRE, OBJ, STA, FLT in one round trip, and the opening in mm."""
        r = self.get_many("POS", "PRE", "OBJ", "STA", "FLT")
        return GripperState(POS=r["POS"], PRE=r["PRE"], OBJ=r["OBJ"], STA=r["STA"], FLT=r["FLT"],
                            width_mm=width_mm_from_counts(r["POS"]))

    # ------------------------------------------------------------------------------------- sequences

    def _poll(self, what: str, done: Callable[[dict[str, int]], bool], *, timeout_s: float, poll_s: float,
              variables: tuple[str, ...], check_fault: bool) -> dict[str, int]:
        deadline = time.monotonic() + timeout_s
        while True:
            values = self.get_many(*variables, "FLT") if check_fault else self.get_many(*variables)
            if done(values):
                return values
            if check_fault and values["FLT"] != 0:
                code = values["FLT"]
                raise GripperFaultError(code, f"{what}: gripper fault 0x{code:02X} "
                                        f"({FAULT_CODES.get(code, 'unknown code')}); registers {values}")
            if time.monotonic() >= deadline:
                raise GripperTimeoutError(f"{what} not reached within {timeout_s} s; registers {values}")
            time.sleep(poll_s)

    def reset(self, *, timeout_s: float = 5.0, poll_s: float = 0.01) -> None:
        """SET ACT 0, SET ATR 0, then poll until ACT == 0 and STA == 0 (re-sending the SETs, as ur_rtde
        does)."""
        deadline = time.monotonic() + timeout_s
        while True:
            self.set(ACT=0)
            self.set(ATR=0)
            r = self.get_many("ACT", "STA")
            if r["ACT"] == 0 and r["STA"] == 0:
                return
            if time.monotonic() >= deadline:
                raise GripperTimeoutError(f"reset: ACT/STA still {r} after {timeout_s} s")
            time.sleep(poll_s)

    def is_active(self) -> bool:
        return self.get("STA") == 3

    def activate(self, *, timeout_s: float = 10.0, poll_s: float = 0.01, force_reset: bool = False) -> None:
        """Reset, SET ACT 1, poll until ACT == 1 and STA == 3. No-op if already active (unless
        ``force_reset``)."""
        if not force_reset and self.is_active():
            return
        self.reset(timeout_s=timeout_s, poll_s=poll_s)
        self.set(ACT=1)
        self._poll("activation (ACT == 1 and STA == 3)", lambda r: r["ACT"] == 1 and r["STA"] == 3,
                   timeout_s=timeout_s, poll_s=poll_s, variables=("ACT", "STA"), check_fault=True)

    def move(self, pos: int, speed: int, force: int) -> int:
        """``SET POS pos SPE speed FOR force GTO 1`` with values clipped to 0-255; returns the POS sent."""
        pos, speed, force = (int(min(255, max(0, v))) for v in (pos, speed, force))
        self.set(POS=pos, SPE=speed, FOR=force, GTO=1)
        return pos

    def wait_for_pre(self, pos: int, *, timeout_s: float = 2.0, poll_s: float = 0.001) -> None:
        """Poll until PRE (the echo of the request) == ``pos``."""
        self._poll(f"PRE == {pos}", lambda r: r["PRE"] == pos, timeout_s=timeout_s, poll_s=poll_s,
                   variables=("PRE",), check_fault=False)

    def wait_until_stopped(self, *, timeout_s: float = 5.0, poll_s: float = 0.005) -> int:
        """Poll until OBJ != 0 (1/2: stopped on an object opening/closing, 3: at the destination) and return
        it; :class:`GripperFaultError` if FLT != 0 meanwhile (e.g. 0x07: moving without activation)."""
        return self._poll("motion end (OBJ != 0)", lambda r: r["OBJ"] != 0, timeout_s=timeout_s,
                          poll_s=poll_s, variables=("OBJ",), check_fault=True)["OBJ"]

    def move_and_wait(self, pos: int, speed: int, force: int, *, timeout_s: float = 5.0) -> tuple[int, int]:
        """The ur_rtde ``move_and_wait_for_pos`` sequence: move, wait PRE, wait OBJ != 0; returns
        (POS, OBJ)."""
        sent = self.move(pos, speed, force)
        self.wait_for_pre(sent, timeout_s=timeout_s)
        obj = self.wait_until_stopped(timeout_s=timeout_s)
        return self.get("POS"), obj
