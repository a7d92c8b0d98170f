"""An emulator of the Robotiq URCap socket server (TCP, default 63352) in front of a pluggable gripper model.

Protocol as the real server speaks it (docs/hardware.md): ``SET <VAR> <int> ...\\n`` -> ``ack`` (3 bytes, no
newline, one write); ``GET <VAR>\\n`` -> ``<VAR> <int>\\n`` (one write per reply; several requests arriving
in one recv are answered in order). A request the server cannot parse (unknown command or variable, value
not an int or out of range) is answered ``err`` (SET) or ``err\\n`` (GET): the real server's answer to such
requests is not documented, this one is merely never mistaken for a valid reply.

Register semantics:

* ``ACT`` 0 -> 1 starts activation: STA 1 (activating) for ``activation_time_s``, then STA 3; ACT 0 resets
  (STA 0, GTO 0, FLT 0, motion stopped).
* ``SET POS`` updates PRE (the echo) at once, activated or not. With GTO 1 and STA 3, any SET of POS/SPE/FOR/
  GTO commands the model: ``model.command(PRE, SPE, FOR)``; GTO 0 stops it where it is.
* ``GTO 1`` while not activated sets FLT 0x07 (while activating: 0x05) and nothing moves; a valid move or an
  activation clears these. :meth:`RobotiqSocketServer.inject_fault` forces any code.
* ``POS``/``OBJ`` come from ``model.state()``; OBJ is 0 until the gripper is active.

The model is any object with ``command(pos: int, speed: int, force: int)`` and ``state() -> (POS: int,
OBJ: int, moving: bool)``; :class:`KinematicGripperModel` is a simple built-in one, the PyBullet twin's
gripper can stand in its place.

Connections are bounded, as on the real server (a URCap serves a handful of clients): one thread per
connection, at most ``max_connections`` of them; a connection that sends no complete request line for
``idle_timeout_s`` is closed; a request line longer than 1024 bytes is answered ``err\\n`` and dropped. A
connection over the cap takes the slot of the connection idle longest if that one has been idle for
``evict_idle_s`` (a client polling the gripper never is), else it is closed at once without a thread. So
idle or hostile clients cannot exhaust the server, and a client that reconnects (its old connection stale,
e.g. after a timeout on its side) is served again within ``evict_idle_s`` rather than ``idle_timeout_s``.
:meth:`RobotiqSocketServer.health` counts all of it.

One module for the whole URCap server (its socket handling, the protocol and the gripper model it
drives): a request's reply depends on all three, and the tests drive them through the socket
together.
"""

from __future__ import annotations

import logging
import socket
import threading
import time
from collections.abc import Callable
from typing import Any, Protocol, runtime_checkable

from twin.emulators.tcp_service import accept_until
from twin.errors import TwinError, brief, one_line
from twin.real.robotiq_client import (
    MM_PER_COUNT,
    POS_CLOSED_COUNTS,
    ROBOTIQ_PORT,
    ROBOTIQ_READ_VARIABLES,
    ROBOTIQ_WRITE_VARIABLES,
    speed_mm_s_from_counts,
)
from twin.validate import network_port

__all__ = ["GripperModel", "KinematicGripperModel", "RobotiqSocketServer", "check_listen_port"]

logger = logging.getLogger(__name__)


def check_listen_port(port: object, what: str = "Robotiq server port") -> int:
    """``port`` as an int if it is one a TCP server can listen on (0: any free one), else a one-line
    :class:`~twin.errors.TwinConfigError` naming ``what`` and the value."""
    return network_port(port, what, listen=True)


_MAX_LINE_BYTES = 1024
_POLL_S = 0.05  # how often the threads look at the stop flag and the idle clocks


@runtime_checkable
class GripperModel(Protocol):
    """What the server drives: a position request with speed and force (0-255 each) and the state back."""

    def command(self, pos: int, speed: int, force: int) -> None: ...
    def state(self) -> tuple[int, int, bool]: ...  # (POS, OBJ, moving)


class KinematicGripperModel:
    """Fingers that move at the SPE speed (20-150 mm/s mapped on 0-255) toward the request, limited to
    ``open_counts``..``closed_counts`` (the real unit reads about 3 open and 230 closed).

    ``object_counts``: where closing fingers meet an object and stop (OBJ 2); ``outer_object_counts``: where
    opening fingers meet one (OBJ 1). Both can be changed at any time. ``clock`` returns seconds.
    """

    def __init__(
        self,
        *,
        start_counts: int = 3,
        open_counts: int = 3,
        closed_counts: int = POS_CLOSED_COUNTS,
        object_counts: int | None = None,
        outer_object_counts: int | None = None,
        speed_scale: float = 1.0,
        clock: Callable[[], float] = time.monotonic,
    ) -> None:
        if not 0 <= open_counts < closed_counts <= 255:
            raise ValueError(
                f"need 0 <= open_counts < closed_counts <= 255, got {open_counts}, {closed_counts}"
            )
        self.open_counts = open_counts
        self.closed_counts = closed_counts
        self.object_counts = object_counts
        self.outer_object_counts = outer_object_counts
        self.speed_scale = float(speed_scale)
        self._clock = clock
        self._lock = threading.Lock()
        self._pos = float(min(closed_counts, max(open_counts, start_counts)))
        self._target = self._pos
        self._rate = 0.0  # counts/s
        self._t = clock()
        self._obj = 3

    def _advance(self) -> None:
        now = self._clock()
        dt, self._t = now - self._t, now
        if self._pos == self._target:
            return
        step = self._rate * dt
        closing = self._target > self._pos
        new = min(self._target, self._pos + step) if closing else max(self._target, self._pos - step)
        stop = self.object_counts if closing else self.outer_object_counts
        if stop is not None and min(self._pos, new) <= stop <= max(self._pos, new) and stop != self._target:
            self._pos, self._target, self._obj = float(stop), float(stop), 2 if closing else 1
            return
        self._pos = new
        if new == self._target:
            self._obj = 3

    def command(self, pos: int, speed: int, force: int) -> None:
        with self._lock:
            self._advance()
            target = float(min(self.closed_counts, max(self.open_counts, pos)))
            # fingers already resting on an object in the requested direction stay there
            stop = self.object_counts if target > self._pos else self.outer_object_counts
            if stop is not None and self._pos == stop and target != self._pos:
                self._target, self._obj = self._pos, 2 if target > self._pos else 1
                return
            self._target = target
            self._rate = speed_mm_s_from_counts(speed) / MM_PER_COUNT * self.speed_scale
            self._obj = 3 if target == self._pos else 0

    def state(self) -> tuple[int, int, bool]:
        with self._lock:
            self._advance()
            moving = self._pos != self._target
            return round(self._pos), (0 if moving else self._obj), moving


class RobotiqSocketServer:
    """Threaded TCP server on ``host:port`` (port 0 = ephemeral, see :attr:`port`) speaking the URCap
    protocol in front of ``model`` (a :class:`KinematicGripperModel` if None). Starts at construction.

    ``max_connections``: connections served at once; ``idle_timeout_s``: how long a connection may go without
    a complete request line (None: forever); ``evict_idle_s``: how long the longest-idle connection must have
    been idle to give its slot to a new one when the server is full (None: a new one is always turned away).
    A port out of range, or one that cannot be bound (in use, no permission), raises
    :class:`~twin.errors.TwinError` naming the address and the OS's reason.
    """

    def __init__(
        self,
        model: GripperModel | None = None,
        *,
        host: str = "127.0.0.1",
        port: int = ROBOTIQ_PORT,
        activation_time_s: float = 0.3,
        max_connections: int = 8,
        idle_timeout_s: float | None = 30.0,
        evict_idle_s: float | None = 1.0,
    ) -> None:
        port = check_listen_port(port)
        if isinstance(max_connections, bool) or not isinstance(max_connections, int) or max_connections < 1:
            raise ValueError(f"max_connections must be an int >= 1, got {brief(max_connections)}")
        for name, value in (("idle_timeout_s", idle_timeout_s), ("evict_idle_s", evict_idle_s)):
            if value is not None and not value > 0:
                raise ValueError(f"{name} must be > 0 or None, got {brief(value)}")
        self.model: GripperModel = model if model is not None else KinematicGripperModel()
        self.activation_time_s = float(activation_time_s)
        self.max_connections = max_connections
        self.idle_timeout_s = None if idle_timeout_s is None else float(idle_timeout_s)
        self.evict_idle_s = None if evict_idle_s is None else float(evict_idle_s)
        self._lock = threading.RLock()
        self._regs = {"ACT": 0, "GTO": 0, "ATR": 0, "ARD": 0, "POS": 0, "SPE": 255, "FOR": 150, "FLT": 0}
        self._obj_override: int | None = None
        self._activation_started: float | None = None
        self._sta = 0
        self._stalled = threading.Event()
        self.requests = 0  #: request lines handled
        self.bad_requests = 0  #: request lines answered with err
        self.accepted = 0  #: connections served (given a thread)
        self.idle_closed = 0  #: connections closed after idle_timeout_s without a request line
        self.evicted = 0  #: idle connections closed to give their slot to a new one
        self.refused_connections = 0  #: connections closed at once because the server was full
        self.accept_errors = 0  #: transient accept() failures (e.g. out of file descriptors)
        self._failure: str | None = None
        self._stop = threading.Event()
        self._conns: dict[socket.socket, float] = {}  # connection -> monotonic time of its last request line
        self._threads: list[threading.Thread] = []
        try:
            self._listener = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
        except OSError as e:
            raise TwinError(f"Robotiq server: cannot open a TCP socket: {e.strerror or e}") from None
        self._listener.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        try:
            self._listener.bind((host, port))
            self._listener.listen(8)
        except (OSError, OverflowError, TypeError) as e:
            self._listener.close()
            reason = e.strerror if isinstance(e, OSError) and e.strerror else one_line(e)
            raise TwinError(f"Robotiq server: cannot listen on {host}:{port}: {reason}") from None
        self._listener.settimeout(_POLL_S)
        self._address: tuple[str, int] = self._listener.getsockname()[:2]
        self._accept_thread = threading.Thread(
            target=self._accept_loop, name=f"robotiq-srv-{self.port}", daemon=True
        )
        self._accept_thread.start()

    @property
    def port(self) -> int:
        return int(self._address[1])

    @property
    def address(self) -> tuple[str, int]:
        return self._address

    # ---------------------------------------------------------------------------------------- test hooks

    def inject_fault(self, code: int) -> None:
        """Set FLT to ``code`` (0 clears)."""
        with self._lock:
            self._regs["FLT"] = int(code)

    def set_object_flag(self, obj: int | None) -> None:
        """Report ``obj`` (0-3) as OBJ whatever the fingers do (None: the model's own again): an object
        detection flag that contradicts the fingers."""
        with self._lock:
            self._obj_override = None if obj is None else int(obj)

    def set_stalled(self, stalled: bool) -> None:
        """While stalled, requests are read but never answered (to test client timeouts)."""
        if stalled:
            self._stalled.set()
        else:
            self._stalled.clear()

    def drop_connections(self) -> int:
        """Close every client connection at once (the server keeps listening); returns how many."""
        with self._lock:
            conns = list(self._conns)
            self._conns.clear()
        for c in conns:
            self._hang_up(c)
        return len(conns)

    @staticmethod
    def _hang_up(conn: socket.socket) -> None:
        """End a served connection on the wire; its thread sees it at once and closes the socket."""
        try:
            conn.shutdown(socket.SHUT_RDWR)
        except OSError:
            pass

    @property
    def connections(self) -> int:
        with self._lock:
            return len(self._conns)

    @property
    def running(self) -> bool:
        """True while the server accepts connections (False after :meth:`close` or if accepting failed)."""
        return self._accept_thread.is_alive() and not self._stop.is_set() and self._failure is None

    @property
    def failure(self) -> str | None:
        """One line saying why the server stopped accepting on its own (kept after :meth:`close`); None while
        it runs or after a clean close."""
        if self._failure is None and not self._stop.is_set() and not self._accept_thread.is_alive():
            return f"Robotiq server on port {self.port}: the accept thread stopped"
        return self._failure

    def health(self) -> dict[str, Any]:
        """The server's counters and limits, for summaries."""
        with self._lock:
            return {
                "running": self.running,
                "failure": self.failure,
                "requests": self.requests,
                "bad_requests": self.bad_requests,
                "connections": len(self._conns),
                "accepted": self.accepted,
                "idle_closed": self.idle_closed,
                "evicted": self.evicted,
                "refused_connections": self.refused_connections,
                "accept_errors": self.accept_errors,
                "max_connections": self.max_connections,
                "idle_timeout_s": self.idle_timeout_s,
            }

    # ------------------------------------------------------------------------------------------ registers

    def _status(self) -> int:
        if self._sta == 1 and self._activation_started is not None:
            if time.monotonic() - self._activation_started >= self.activation_time_s:
                self._sta = 3
        return self._sta

    def _read(self, name: str) -> int:
        if name == "STA":
            return self._status()
        if name == "PRE":
            return self._regs["POS"]
        if name in ("POS", "OBJ"):
            pos, obj, _moving = self.model.state()
            if name == "POS":
                return int(pos)
            if self._obj_override is not None:
                return self._obj_override
            return int(obj) if self._status() == 3 else 0
        if name == "ADR":
            return self._regs["ARD"]
        if name == "GTO":
            return self._regs["GTO"] if self._status() == 3 else 0
        return self._regs[name]

    def _write(self, pairs: list[tuple[str, int]]) -> None:
        names = {n for n, _ in pairs}
        for name, value in pairs:
            name = "ARD" if name == "ADR" else name
            if name == "ACT":
                if value == 1 and self._regs["ACT"] == 0:
                    self._sta, self._activation_started = 1, time.monotonic()
                    if self._regs["FLT"] in (0x05, 0x07):
                        self._regs["FLT"] = 0
                elif value == 0:
                    self._sta, self._activation_started = 0, None
                    self._regs.update(GTO=0, FLT=0)
                    pos, _, moving = self.model.state()
                    if moving:
                        self.model.command(int(pos), self._regs["SPE"], self._regs["FOR"])
            self._regs[name] = value
        if not names & {"POS", "SPE", "FOR", "GTO"}:
            return
        if self._regs["GTO"] != 1:
            if "GTO" in names:  # GTO 0: stop where the fingers are
                pos, _, moving = self.model.state()
                if moving:
                    self.model.command(int(pos), self._regs["SPE"], self._regs["FOR"])
            return
        sta = self._status()
        if sta != 3:
            if "GTO" in names or "POS" in names:
                self._regs["FLT"] = 0x05 if sta == 1 else 0x07
            return
        if self._regs["FLT"] in (0x05, 0x07):
            self._regs["FLT"] = 0
        self.model.command(self._regs["POS"], self._regs["SPE"], self._regs["FOR"])

    def handle_request(self, line: bytes) -> bytes | None:
        """The reply to one request line (without its newline); None for a blank line. Public for tests."""
        try:
            tokens = line.decode("ascii").split()
        except UnicodeDecodeError:
            tokens = ["?"]
        if not tokens:
            return None
        with self._lock:
            self.requests += 1
            cmd, args = tokens[0], tokens[1:]
            if cmd == "SET":
                pairs = self._parse_set(args)
                if pairs is None:
                    self.bad_requests += 1
                    return b"err"
                self._write(pairs)
                return b"ack"
            if cmd == "GET" and len(args) == 1 and args[0] in ROBOTIQ_READ_VARIABLES:
                return f"{args[0]} {self._read(args[0])}\n".encode("ascii")
            self.bad_requests += 1
            logger.debug("Robotiq emulator: bad request %r", line[:80])
            return b"err" if cmd == "SET" else b"err\n"

    @staticmethod
    def _parse_set(args: list[str]) -> list[tuple[str, int]] | None:
        if not args or len(args) % 2:
            return None
        pairs = []
        for name, raw in zip(args[::2], args[1::2], strict=True):
            if name not in ROBOTIQ_WRITE_VARIABLES:
                return None
            try:
                value = int(raw)
            except ValueError:
                return None
            hi = 255 if name in ("POS", "SPE", "FOR") else 1
            if not 0 <= value <= hi:
                return None
            pairs.append((name, value))
        return pairs

    # ------------------------------------------------------------------------------------------ threads

    def _accept_loop(self) -> None:
        try:
            # through a lambda: the listener may be replaced (the tests wrap it to inject accept() failures)
            accept_until(
                lambda: self._listener.accept(),
                self._stop,
                self._admit,
                on_transient=self._count_accept_error,
            )
        except Exception as e:
            self._failure = f"Robotiq server on port {self.port} stopped accepting: {one_line(e)}"
            # one line; the traceback too when verbose
            logger.error("%s", self._failure, exc_info=logger.isEnabledFor(logging.INFO))

    def _count_accept_error(self, e: OSError) -> None:
        with self._lock:
            self.accept_errors += 1
        logger.warning("Robotiq emulator: accept failed (%s); retrying", e)

    def _admit(self, conn: socket.socket, addr: tuple[str, int]) -> None:
        """Serve ``conn`` in a thread of its own if there is a slot (or an idle one to take), else close it
        at once."""
        victim: socket.socket | None = None
        now = time.monotonic()
        with self._lock:
            if len(self._conns) >= self.max_connections:
                oldest = min(self._conns, key=self._conns.__getitem__, default=None)
                if (
                    oldest is not None
                    and self.evict_idle_s is not None
                    and now - self._conns[oldest] >= self.evict_idle_s
                ):
                    victim = oldest
                    del self._conns[victim]
                    self.evicted += 1
                else:
                    self.refused_connections += 1
                    conn.close()
                    logger.debug("Robotiq emulator: %s refused: %d connections", addr, len(self._conns))
                    return
            self._conns[conn] = now
            self.accepted += 1
        if victim is not None:
            logger.info(
                "Robotiq emulator: idle connection closed to serve %s (%d connections)",
                addr,
                self.max_connections,
            )
            self._hang_up(victim)
        try:
            conn.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
            conn.settimeout(_POLL_S)
        except OSError:  # the client is already gone
            with self._lock:
                self._conns.pop(conn, None)
            conn.close()
            return
        t = threading.Thread(
            target=self._serve, args=(conn, addr), name=f"robotiq-conn-{addr[1]}", daemon=True
        )
        self._threads = [th for th in self._threads if th.is_alive()]
        self._threads.append(t)
        t.start()

    def _idle_expired(self, conn: socket.socket, last_line_s: float) -> bool:
        if self.idle_timeout_s is None or time.monotonic() - last_line_s < self.idle_timeout_s:
            return False
        with self._lock:
            reaped = self._conns.pop(conn, None) is not None
            if reaped:
                self.idle_closed += 1
        if reaped:
            logger.info("Robotiq emulator: connection idle for %.1f s closed", self.idle_timeout_s)
        return True

    def _serve(self, conn: socket.socket, addr: tuple[str, int]) -> None:
        logger.debug("Robotiq emulator: client %s connected", addr)
        buf = bytearray()
        last_line_s = time.monotonic()
        try:
            while not self._stop.is_set() and not self._idle_expired(conn, last_line_s):
                try:
                    data = conn.recv(4096)
                except TimeoutError:
                    continue
                except OSError:
                    break
                if not data:
                    break
                buf += data
                lines = 0
                while (nl := buf.find(b"\n")) >= 0:
                    line = bytes(buf[:nl])
                    del buf[: nl + 1]
                    lines += 1
                    reply = self.handle_request(line)
                    if reply is not None and not self._stalled.is_set():
                        conn.sendall(reply)  # one write per reply
                if lines:
                    last_line_s = time.monotonic()
                    with self._lock:
                        if conn in self._conns:
                            self._conns[conn] = last_line_s
                if len(buf) > _MAX_LINE_BYTES:
                    buf.clear()
                    with self._lock:
                        self.bad_requests += 1
                    conn.sendall(b"err\n")
        except OSError:
            pass
        except Exception:
            logger.exception("Robotiq emulator: serving %s failed; connection closed", addr)
        finally:
            with self._lock:
                self._conns.pop(conn, None)
            conn.close()
            logger.debug("Robotiq emulator: client %s gone", addr)

    def close(self) -> None:
        """Stop accepting, drop every client and join the threads."""
        if self._stop.is_set():
            return
        self._stop.set()
        self._accept_thread.join(timeout=2.0)
        self._listener.close()
        self.drop_connections()
        for t in self._threads:
            t.join(timeout=2.0)

    def __enter__(self) -> RobotiqSocketServer:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
