"""A UR e-Series controller emulator in front of the twin's arm, on the real wires, for the unmodified
ur_rtde library (``RTDEControlInterface``, ``RTDEReceiveInterface``, ``DashboardClient``):

* **RTDE** (TCP 30004, :mod:`twin.emulators.rtde_wire`): protocol version 2, URControl version 5.15,
  output and input recipes (``NOT_FOUND`` for a variable the controller does not have, ``IN_USE`` for an
  input another client writes), start / pause, data packages at each output recipe's frequency (up to
  500 Hz, the controller cycle), text messages. The outputs come from the twin: TCP pose and speed
  (actual = target: the twin's arm is driven kinematically), joint positions and speeds, robot mode,
  safety mode and status bits, runtime state, robot status bits, the controller timestamp (2 ms per
  cycle) and the registers. Quantities the twin does not model (currents, temperatures, voltages, I/O)
  are constant, plausible values.
* **The script ports** (30002, 30003): a program sent there replaces the running one. ur_rtde's
  control script is recognised and run by :class:`~twin.emulators.ur_script.ControlScript`, one loop
  pass per controller cycle; any other program stops the running one and is logged as not emulated.
  ur_rtde sends its script on 30003 and waits (up to 5 s) for the runtime state to read PLAYING; the
  real port's 500 Hz state stream is not sent (ur_rtde does not read it).
* **The dashboard server** (TCP 29999): the replies of PolyScope 5 to robotmode, safetymode,
  safetystatus, programState, running, is in remote control, PolyscopeVersion, get serial number, get
  robot model, play, stop, pause, power on / off, brake release, unlock protective stop (not within
  ``unlock_delay_s`` of the stop, as on the controller), close safety popup, close popup, quit;
  anything else is answered ``could not understand: '...'``.

Faults, as the controller shows them on these wires: :meth:`URControllerEmulator.protective_stop`
(safety mode 3, the program stops, the arm halts), :meth:`~URControllerEmulator.drop_rtde` (every RTDE
connection reset), :meth:`~URControllerEmulator.stop_program` (what the dashboard's ``stop`` does), and
the RTDE watchdog the script sets up (the program stops when ``input_int_register_0`` is not written
at the set frequency).

The controller starts powered with its brakes released (robot mode RUNNING), in remote control.

Every input is bounded: RTDE messages by their 16-bit size and the recipe limits of
:mod:`~twin.emulators.rtde_wire` (a broken message is answered with an exception text message and the
connection closed), dashboard lines to 1 KiB, programs to 1 MiB; peers are checked
(:class:`~twin.emulators.tcp_service.TcpService`). A client that does not read its data packages
loses them (counted) and is disconnected once 256 KiB are pending, so it cannot stall the controller
cycle.

Run the emulator in a process of its own when ur_rtde is the client (:mod:`twin.emulators.ur_process`):
ur_rtde's interface constructors hold the GIL while they wait for the controller's replies, so a
controller in the same process would never answer.

One module for the controller: the three servers share its state (modes, registers, the running
script) and each reply depends on it.
"""

from __future__ import annotations

import logging
import re
import select
import socket
import struct
import threading
import time
from collections import Counter, deque
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any, Protocol

from twin.emulators import rtde_wire as wire
from twin.emulators.tcp_service import LOOPBACK, TcpService
from twin.emulators.ur_script import (
    ArmDrive,
    ControlScript,
    Registers,
    ScriptError,
    is_control_script,
    parse_move_path,
    register_offsets,
)
from twin.errors import TwinError, brief

__all__ = [
    "RTDE_PORT",
    "ArmSnapshot",
    "ControllerArm",
    "SnapshotArm",
    "URControllerEmulator",
]

logger = logging.getLogger(__name__)

RTDE_PORT = 30004
DASHBOARD_PORT = 29999
SCRIPT_PORTS = (30002, 30003)
CYCLE_HZ = 500.0
_MAX_PENDING_BYTES = 256 * 1024
_MAX_DASHBOARD_LINE = 1024
_MAX_PROGRAM_BYTES = 1 << 20
_CAPTURE_CHUNKS = 2000
_QUICKACK: int | None = getattr(socket, "TCP_QUICKACK", None)
#: how fast the arm halts on a protective stop and on a program stop [m/s^2]
PROTECTIVE_STOP_DECEL = 10.0
PROGRAM_STOP_DECEL = 4.0

ROBOT_MODES = {
    -1: "NO_CONTROLLER",
    0: "DISCONNECTED",
    1: "CONFIRM_SAFETY",
    2: "BOOTING",
    3: "POWER_OFF",
    4: "POWER_ON",
    5: "IDLE",
    6: "BACKDRIVE",
    7: "RUNNING",
    8: "UPDATING_FIRMWARE",
}
SAFETY_MODES = {
    1: "NORMAL",
    2: "REDUCED",
    3: "PROTECTIVE_STOP",
    4: "RECOVERY",
    5: "SAFEGUARD_STOP",
    6: "SYSTEM_EMERGENCY_STOP",
    7: "ROBOT_EMERGENCY_STOP",
    8: "VIOLATION",
    9: "FAULT",
    10: "VALIDATE_JOINT_ID",
    11: "UNDEFINED_SAFETY_MODE",
    12: "AUTOMATIC_MODE_SAFEGUARD_STOP",
    13: "SYSTEM_THREE_POSITION_ENABLING_STOP",
}
RUNTIME_STATES = {0: "STOPPING", 1: "STOPPED", 2: "PLAYING", 3: "PAUSING", 4: "PAUSED", 5: "RESUMING"}
ROBOT_RUNNING, ROBOT_POWER_OFF, ROBOT_IDLE = 7, 3, 5
SAFETY_NORMAL, SAFETY_REDUCED, SAFETY_PROTECTIVE = 1, 2, 3
STOPPED, PLAYING = 1, 2


@dataclass(frozen=True, slots=True)
class ArmSnapshot:
    """The arm's state the controller reports (base frame; m, rad, m/s, rad/s), and the gripper's
    clearance to the table or the object while a contact is watched (inf otherwise)."""

    tcp_pose: tuple[float, ...]
    tcp_speed: tuple[float, ...]
    q: tuple[float, ...]
    qd: tuple[float, ...]
    moving: bool
    clearance_m: float = float("inf")


class ControllerArm(ArmDrive, Protocol):
    """The arm the controller serves: the script's motions plus a snapshot read without waiting."""

    def snapshot(self) -> ArmSnapshot: ...


class SnapshotArm:
    """The state queries of :class:`~twin.emulators.ur_script.ArmDrive` answered from :meth:`snapshot`
    (a mixin for arms whose state is a snapshot)."""

    def snapshot(self) -> ArmSnapshot:
        raise NotImplementedError

    def pose(self) -> tuple[float, ...]:
        return self.snapshot().tcp_pose

    def joints(self) -> tuple[float, ...]:
        return self.snapshot().q

    def clearance_m(self) -> float:
        return self.snapshot().clearance_m


_INT_REG = re.compile(r"(input|output)_int_register_(\d+)$")
_DOUBLE_REG = re.compile(r"(input|output)_double_register_(\d+)$")


class _RtdeClient:
    """One RTDE connection: its recipes, whether it is started, and its outgoing bytes."""

    def __init__(self, conn: socket.socket, peer: tuple[str, int]) -> None:
        self.conn = conn
        self.peer = peer
        self.protocol = 0
        self.outputs: list[tuple[wire.Recipe, int]] = []  # (recipe, cycles per package)
        self.inputs: dict[int, wire.Recipe] = {}
        self.started = False
        self.closed = False
        self.reading = False  # bytes taken off the socket and not yet applied
        self.pending = bytearray()
        self.send_lock = threading.Lock()
        self.log: list[tuple[str, bytes]] | None = None  # the captured bytes, if capturing

    def record(self, direction: str, data: bytes) -> None:
        if self.log is not None and len(self.log) < _CAPTURE_CHUNKS:
            self.log.append((direction, data))

    def send(self, data: bytes) -> bool:
        """Queue ``data`` and write what the socket takes now; False when the client is too far behind."""
        with self.send_lock:
            if self.closed:
                return False
            self.record("out", data)  # in the order the bytes go out
            self.pending += data
            try:
                while self.pending:
                    n = self.conn.send(self.pending)
                    del self.pending[:n]
            except BlockingIOError:
                pass
            except OSError:
                self.closed = True
                return False
            return len(self.pending) <= _MAX_PENDING_BYTES


class URControllerEmulator:
    """The controller over ``arm`` (see the module docstring). Starts at construction; ports 0 pick free
    ones (:attr:`ports`), but ur_rtde only connects to the standard ports 30004, 29999 and 30003, so
    several emulators on one machine need several loopback addresses (``host``, e.g. 127.0.0.2).

    ``capture``: keep the first 2000 reads and writes of RTDE bytes on each connection (``captured``: per
    connection, a list of ``("in" | "out", bytes)`` in order), for tests of the layout.
    """

    def __init__(
        self,
        arm: ControllerArm,
        *,
        host: str = "127.0.0.1",
        rtde_port: int = RTDE_PORT,
        dashboard_port: int = DASHBOARD_PORT,
        script_ports: Sequence[int] = SCRIPT_PORTS,
        allowed: Sequence[str] = LOOPBACK,
        max_connections: int = 8,
        unlock_delay_s: float = 5.0,
        serial_number: str = "20235500001",
        capture: bool = False,
        clock: Callable[[], float] = time.monotonic,
    ) -> None:
        self.arm = arm
        self.host = host
        self.unlock_delay_s = float(unlock_delay_s)
        self.serial_number = serial_number
        self._clock = clock
        self._lock = threading.RLock()
        self.regs = Registers()
        self.inputs_other: dict[str, Any] = {}
        self.robot_mode = ROBOT_RUNNING
        self.safety_mode = SAFETY_NORMAL
        self.runtime_state = STOPPED
        self.script: ControlScript | None = None
        self.program: str | None = None  # the last program's text (``play`` runs it again)
        self.program_name = "<unnamed>"
        self._protective_stop_at = -1e9
        self._watchdog_hz = 0.0
        self._watchdog_last = 0.0
        self._input_owner: dict[str, _RtdeClient] = {}
        self._clients: list[_RtdeClient] = []
        self.capture = capture
        self.captured: list[list[tuple[str, bytes]]] = []
        self.counters = dict.fromkeys(
            (
                "cycles",
                "late_cycles",
                "skipped_cycles",
                "packages_sent",
                "packages_dropped",
                "slow_clients",
                "rtde_protocol_errors",
                "rtde_connections",
                "rtde_drops",
                "programs_started",
                "programs_refused",
                "programs_stopped",
                "unsettled_program_starts",
                "script_errors",
                "protective_stops",
                "watchdog_stops",
                "dashboard_commands",
                "dashboard_unknown",
            ),
            0,
        )
        self.max_lateness_s = 0.0
        self._late_until = 0.0  # late_cycles: until when, and by how much
        self._late_by_s = 0.0
        self.lateness_s: deque[float] = deque(maxlen=20_000)  #: the latest cycles' lateness
        self.text_log: list[str] = []
        #: the commands programs asked for that the emulator does not honour, by name (over all programs)
        self.not_emulated: Counter[str] = Counter()
        self._stop = threading.Event()
        self._services: list[TcpService] = []

        def serve(name: str, handler: Any, port: int) -> TcpService:
            service = TcpService(name, handler, host=host, port=port, max_connections=max_connections,
                                 allowed=allowed)  # fmt: skip
            self._services.append(service)
            return service

        try:
            self.rtde = serve("RTDE server", self._serve_rtde, rtde_port)
            self.dashboard = serve("dashboard server", self._serve_dashboard, dashboard_port)
            self.script_servers = [serve(f"script port {p}", self._serve_script, p) for p in script_ports]
        except BaseException:
            self.close()
            raise
        self._values = self._static_outputs()
        self._register_outputs: list[tuple[str, list[Any], int]] = []
        self._thread = threading.Thread(target=self._run, name="ur-controller", daemon=True)
        self._thread.start()

    @property
    def ports(self) -> dict[str, Any]:
        return {
            "rtde": self.rtde.port,
            "dashboard": self.dashboard.port,
            "script": [s.port for s in self.script_servers],
        }

    # ---------------------------------------------------------------------------------- the controller
    def _run(self) -> None:
        period = 1.0 / CYCLE_HZ
        k = 0
        t0 = self._clock()
        try:
            while not self._stop.is_set():
                deadline = t0 + k * period
                now = self._clock()
                if now < deadline:
                    time.sleep(deadline - now)
                    now = self._clock()
                if now < self._late_until:  # an injected fault: this cycle runs late
                    time.sleep(self._late_by_s)
                    now = self._clock()
                late = now - deadline
                if late > 5 * period:  # far behind (the machine stalled): skip, do not burst
                    missed = int(late / period)
                    k += missed
                    self.counters["skipped_cycles"] += missed
                    late -= missed * period
                self.max_lateness_s = max(self.max_lateness_s, late)
                self.lateness_s.append(late)
                if late > period / 2:
                    self.counters["late_cycles"] += 1
                self._cycle(k)
                self.counters["cycles"] += 1
                k += 1
        except Exception:
            logger.exception("UR controller emulator: the controller loop stopped")
            raise

    def _cycle(self, k: int) -> None:
        with self._lock:
            if self.script is not None:
                if self._watchdog_hz > 0 and self._clock() - self._watchdog_last > 1.0 / self._watchdog_hz:
                    self.counters["watchdog_stops"] += 1
                    self._text(
                        "RTDE watchdog: input_int_register not written in time; program stopped", "ERROR"
                    )
                    self._end_program()
                else:
                    try:
                        if not self.script.cycle():
                            self._end_program(decelerate=False)
                    except ScriptError as e:
                        self.counters["script_errors"] += 1
                        self._text(f"runtime error: {e}", "ERROR")
                        self._end_program()
            clients = [c for c in self._clients if c.started and c.outputs]
            if not clients:
                return
            values = self._dynamic_outputs(k)
        for c in clients:
            for recipe, every in c.outputs:
                if k % every:
                    continue
                if c.send(recipe.pack(values)):
                    self.counters["packages_sent"] += 1
                else:
                    self.counters["packages_dropped"] += 1
                    if not c.closed and len(c.pending) > _MAX_PENDING_BYTES:
                        self.counters["slow_clients"] += 1
                        logger.warning("RTDE: client %s does not read its data; disconnected", c.peer)
                        self._hang_up(c)

    def _static_outputs(self) -> dict[str, Any]:
        v: dict[str, Any] = {}
        for name, kind in wire.OUTPUTS.items():
            fmt = wire.TYPE_FORMATS[kind]
            n = int(fmt[:-1] or 1)
            zero: Any = 0.0 if fmt[-1] == "d" else (False if fmt == "?" else 0)
            v[name] = zero if n == 1 else (zero,) * n
        v.update(
            {
                "joint_temperatures": (30.0,) * 6,
                "actual_main_voltage": 48.0,
                "actual_robot_voltage": 48.0,
                "actual_robot_current": 0.6,
                "actual_joint_voltage": (47.5,) * 6,
                "speed_scaling": 1.0,
                "target_speed_fraction": 1.0,
                "actual_execution_time": 0.3,
                "tool_temperature": 30.0,
                "actual_tool_accelerometer": (0.0, 0.0, -9.81),
                "time_scale_source": 0,
            }
        )
        return v

    def _dynamic_outputs(self, k: int) -> dict[str, Any]:
        s = self.arm.snapshot()
        v = self._values
        v["timestamp"] = k / CYCLE_HZ
        v["actual_TCP_pose"] = v["target_TCP_pose"] = s.tcp_pose
        v["actual_TCP_speed"] = v["target_TCP_speed"] = s.tcp_speed
        v["actual_q"] = v["target_q"] = s.q
        v["actual_qd"] = v["target_qd"] = s.qd
        v["robot_mode"] = self.robot_mode
        v["safety_mode"] = v["safety_status"] = self.safety_mode
        v["safety_status_bits"] = self._safety_bits()
        v["runtime_state"] = self.runtime_state
        powered = self.robot_mode >= 4
        v["robot_status_bits"] = int(powered) | (int(self.runtime_state == PLAYING) << 1)
        v["joint_mode"] = (253 if self.robot_mode == ROBOT_RUNNING else 255 if powered else 239,) * 6
        for name, bank, i in self._register_outputs:  # only the registers some recipe asked for
            v[name] = bank[i]
        return v

    def _safety_bits(self) -> int:
        m = self.safety_mode
        bits = 1 << (m - 1) if 1 <= m <= 10 else 0
        if m in (6, 7):
            bits |= 1 << 7  # is_emergency_stopped
        if m not in (SAFETY_NORMAL, SAFETY_REDUCED):
            bits |= 1 << 10  # is_stopped_due_to_safety
        return bits

    def _text(self, text: str, level: str = "INFO") -> None:
        """Log ``text`` and send it to every RTDE client as a text message."""
        line = brief(text, limit=200, quote=False)
        self.text_log = [*self.text_log[-199:], line]
        (logger.error if level in ("ERROR", "EXCEPTION") else logger.info)("UR controller: %s", line)
        msg = wire.text_message(line, level=level)
        for c in list(self._clients):
            if c.protocol:
                c.send(msg)

    # ------------------------------------------------------------------------------------- programs
    def start_program(self, text: str) -> bool:
        """Run ``text`` as the controller's program (it replaces the running one); True if it runs."""
        with self._lock:
            if self.script is not None:
                self._end_program()
            m = re.search(r"^def\s+(\w+)\s*\(", text, re.M)
            self.program_name = m.group(1) if m else "<unnamed>"
            if self.robot_mode != ROBOT_RUNNING or self.safety_mode not in (SAFETY_NORMAL, SAFETY_REDUCED):
                self.counters["programs_refused"] += 1
                self._text(
                    f"program {self.program_name} not started: robot mode "
                    f"{ROBOT_MODES.get(self.robot_mode)}, safety mode {SAFETY_MODES.get(self.safety_mode)}",
                    "ERROR",
                )
                return False
            if not is_control_script(text):
                self.counters["programs_refused"] += 1
                self._text(
                    f"program {self.program_name} not run: the emulator interprets ur_rtde's control "
                    "script only",
                    "ERROR",
                )
                return False
            try:
                offsets = register_offsets(text)
                path = parse_move_path(text)
            except ScriptError as e:
                self.counters["programs_refused"] += 1
                self._text(f"program {self.program_name} not run: {e}", "ERROR")
                return False
            self.program = text
            self._watchdog_hz = 0.0
            self.script = ControlScript(
                self.regs,
                self.arm,
                offsets=offsets,
                path=path,
                on_protective_stop=self.protective_stop,
                on_watchdog=self._set_watchdog,
                on_text=lambda t: self._text(t, "WARNING"),
            )
            self.runtime_state = PLAYING
            self.counters["programs_started"] += 1
            self._text("RTDE Control Script Loaded")
            return True

    def _set_watchdog(self, min_hz: float) -> None:
        self._watchdog_hz = max(0.0, float(min_hz))
        self._watchdog_last = self._clock()

    def _end_program(self, *, decelerate: bool = True) -> None:
        if self.script is None:
            return
        self.not_emulated.update(self.script.not_emulated)
        self.script = None
        self.runtime_state = STOPPED
        self._watchdog_hz = 0.0
        self.counters["programs_stopped"] += 1
        if decelerate and self.arm.moving():
            self.arm.stop(PROGRAM_STOP_DECEL)

    def late_cycles(self, duration_s: float, late_by_s: float) -> None:
        """A fault: for ``duration_s`` every cycle starts ``late_by_s`` late (a controller under load)."""
        self._late_by_s = max(0.0, min(float(late_by_s), 0.1))
        self._late_until = self._clock() + max(0.0, min(float(duration_s), 10.0))

    def stop_program(self) -> bool:
        """Stop the running program (the dashboard's ``stop``); False if none ran."""
        with self._lock:
            running = self.script is not None
            self._end_program()
            return running

    def protective_stop(self) -> None:
        """A protective stop: safety mode 3, the program stops and the arm halts."""
        with self._lock:
            self.counters["protective_stops"] += 1
            self.safety_mode = SAFETY_PROTECTIVE
            self._protective_stop_at = self._clock()
            self.script = None
            self.runtime_state = STOPPED
            self.arm.stop(PROTECTIVE_STOP_DECEL)
            self._text("protective stop", "ERROR")

    def unlock_protective_stop(self) -> str:
        """The dashboard's ``unlock protective stop``, its reply."""
        with self._lock:
            if (
                self.safety_mode == SAFETY_PROTECTIVE
                and self._clock() - self._protective_stop_at < self.unlock_delay_s
            ):
                return (
                    "Cannot unlock protective stop until 5s after occurrence. Always inspect cause of "
                    "protective stop before unlocking"
                )
            if self.safety_mode == SAFETY_PROTECTIVE:
                self.safety_mode = SAFETY_NORMAL
            return "Protective stop releasing"

    def drop_rtde(self) -> int:
        """Reset every RTDE connection (a cable pulled and put back); the number dropped."""
        self.counters["rtde_drops"] += 1
        return self.rtde.drop_connections()

    # ------------------------------------------------------------------------------------------ RTDE
    def _serve_rtde(self, conn: socket.socket, peer: tuple[str, int], stop: threading.Event) -> None:
        conn.setblocking(False)
        conn.setsockopt(socket.SOL_SOCKET, socket.SO_SNDBUF, 64 * 1024)  # a lagging client shows in seconds
        c = _RtdeClient(conn, peer)
        if self.capture:
            c.log = []
            self.captured.append(c.log)
        with self._lock:
            self._clients.append(c)
            self.counters["rtde_connections"] += 1
        buf = bytearray()
        try:
            while not stop.is_set() and not c.closed:
                ready, _, _ = select.select([conn], [], [], 0.05)
                if not ready:
                    continue
                c.reading = True
                data = conn.recv(65536)
                if not data:
                    break
                # acknowledge at once (Linux clears the flag, so after every read): a delayed ACK held
                # the next data package of a client that sends two in a row (RTDEIOInterface) for 40 ms
                if _QUICKACK is not None:
                    conn.setsockopt(socket.IPPROTO_TCP, _QUICKACK, 1)
                c.record("in", data)
                buf += data
                while len(buf) >= wire.HEADER.size:
                    size, kind = wire.HEADER.unpack_from(buf)
                    if size < wire.HEADER.size:
                        raise wire.RtdeProtocolError(f"a message size of {size} bytes")
                    if len(buf) < size:
                        break
                    payload = bytes(buf[wire.HEADER.size : size])
                    del buf[:size]
                    reply = self._rtde_message(c, kind, payload)
                    if reply is not None:
                        c.send(reply)
                c.reading = False
        except wire.RtdeProtocolError as e:
            self.counters["rtde_protocol_errors"] += 1
            logger.warning("RTDE: client %s broke the protocol (%s); connection closed", peer, e)
            c.send(wire.text_message(f"protocol error: {e}", level="EXCEPTION"))
        except (ConnectionError, OSError):
            pass
        finally:
            with self._lock:
                self._release(c)

    def _release(self, c: _RtdeClient) -> None:
        c.closed = True
        c.started = False
        if c in self._clients:
            self._clients.remove(c)
        for name in [n for n, owner in self._input_owner.items() if owner is c]:
            del self._input_owner[name]

    def _hang_up(self, c: _RtdeClient) -> None:
        try:
            c.conn.shutdown(socket.SHUT_RDWR)
        except OSError:
            pass
        with self._lock:
            self._release(c)

    def _rtde_message(self, c: _RtdeClient, kind: int, payload: bytes) -> bytes | None:
        if kind not in wire.MESSAGE_TYPES:
            raise wire.RtdeProtocolError(f"an unknown message type {kind}")
        if kind == wire.REQUEST_PROTOCOL_VERSION:
            if len(payload) != 2:
                raise wire.RtdeProtocolError("a protocol version request that is not 2 bytes")
            (version,) = struct.unpack(">H", payload)
            ok = version == wire.PROTOCOL_VERSION
            c.protocol = version if ok else 0
            return wire.message(kind, bytes([int(ok)]))
        if kind == wire.GET_URCONTROL_VERSION:
            return wire.message(kind, struct.pack(">IIII", *wire.CONTROLLER_VERSION))
        if c.protocol != wire.PROTOCOL_VERSION and kind != wire.TEXT_MESSAGE:
            raise wire.RtdeProtocolError("a request before protocol version 2 was agreed")
        if kind == wire.SETUP_OUTPUTS:
            return wire.message(kind, self._setup_outputs(c, payload))
        if kind == wire.SETUP_INPUTS:
            return wire.message(kind, self._setup_inputs(c, payload))
        if kind == wire.START:
            c.started = bool(c.outputs or c.inputs)
            return wire.message(kind, bytes([int(c.started)]))
        if kind == wire.PAUSE:
            c.started = False
            return wire.message(kind, b"\x01")
        if kind == wire.DATA_PACKAGE:
            self._data_package(c, payload)
            return None
        return None  # a client's text message

    def _setup_outputs(self, c: _RtdeClient, payload: bytes) -> bytes:
        if len(payload) < 8:
            raise wire.RtdeProtocolError("an output setup without its frequency")
        (freq,) = struct.unpack(">d", payload[:8])
        names = wire.parse_names(payload[8:])
        types = [wire.OUTPUTS.get(n, "NOT_FOUND") for n in names]
        recipe = wire.Recipe(len(c.outputs) + 1, names, types)
        if c.started or not 0 < freq <= CYCLE_HZ or len(c.outputs) >= 255:
            why = "while started" if c.started else f"at {brief(freq)} Hz (0 < f <= 500)"
            c.send(wire.text_message(f"output setup refused {why}", level="ERROR"))
            return bytes([0]) + ",".join(types).encode("ascii")
        if recipe.struct is not None:
            c.outputs.append((recipe, max(1, round(CYCLE_HZ / freq))))
            self._watch_registers(names)
        return recipe.reply()

    def _watch_registers(self, names: Sequence[str]) -> None:
        """Refresh the registers among ``names`` in every cycle's outputs from now on."""
        banks: dict[tuple[str, str], list[Any]] = {
            ("input", "int"): self.regs.input_int,
            ("input", "double"): self.regs.input_double,
            ("output", "int"): self.regs.output_int,
            ("output", "double"): self.regs.output_double,
        }
        with self._lock:
            known = {name for name, _, _ in self._register_outputs}
            for name in names:
                for kind, pattern in (("int", _INT_REG), ("double", _DOUBLE_REG)):
                    if name not in known and (m := pattern.match(name)):
                        self._register_outputs.append((name, banks[(m.group(1), kind)], int(m.group(2))))
                        known.add(name)

    def _setup_inputs(self, c: _RtdeClient, payload: bytes) -> bytes:
        names = wire.parse_names(payload)
        with self._lock:
            types = []
            for n in names:
                owner = self._input_owner.get(n)
                types.append(
                    "NOT_FOUND"
                    if n not in wire.INPUTS
                    else "IN_USE"
                    if owner not in (None, c)
                    else wire.INPUTS[n]
                )
            recipe = wire.Recipe(len(c.inputs) + 1, names, types)
            if c.started or len(c.inputs) >= 255:
                return bytes([0]) + ",".join(types).encode("ascii")
            if recipe.struct is not None:
                c.inputs[recipe.id] = recipe
                for n in names:
                    self._input_owner[n] = c
        return recipe.reply()

    def _data_package(self, c: _RtdeClient, payload: bytes) -> None:
        if not payload:
            raise wire.RtdeProtocolError("an empty data package")
        recipe = c.inputs.get(payload[0])
        if recipe is None:
            raise wire.RtdeProtocolError(
                f"a data package for input recipe {payload[0]}, which it did not set up"
            )
        # inputs count whether or not the client has started its outputs (ur_rtde's RTDEIOInterface never
        # sends a start: the RTDE guide's start concerns the output packages)
        values = recipe.unpack(payload)
        with self._lock:
            regs = self.regs
            off = self.script.off_int if self.script is not None else 0
            for name, v in values.items():
                if m := _INT_REG.match(name):
                    i = int(m.group(2))
                    regs.input_int[i] = int(v)
                    if i == off:
                        self._watchdog_last = self._clock()
                elif m := _DOUBLE_REG.match(name):
                    regs.input_double[int(m.group(2))] = float(v)
                else:
                    self.inputs_other[name] = v
            self._set_digital_outputs(values)

    def _set_digital_outputs(self, values: dict[str, Any]) -> None:
        """The controller's digital outputs as a client sets them (RTDEIOInterface): each mask says which
        bits its value sets; standard outputs are bits 0-7, configurable ones 8-15, the tool's 16-17."""
        bits = int(self._values["actual_digital_output_bits"])
        for name, shift, width in (
            ("standard_digital_output", 0, 8),
            ("configurable_digital_output", 8, 8),
            ("tool_digital_output", 16, 2),
        ):
            mask = int(values.get(f"{name}_mask", 0)) & ((1 << width) - 1)
            if mask:
                value = int(values.get(name, 0))
                bits = (bits & ~(mask << shift)) | ((value & mask) << shift)
        self._values["actual_digital_output_bits"] = bits

    # ------------------------------------------------------------------------------------- dashboard
    def _serve_dashboard(self, conn: socket.socket, peer: tuple[str, int], stop: threading.Event) -> None:
        conn.settimeout(0.05)
        conn.sendall(b"Connected: Universal Robots Dashboard Server\n")
        buf = bytearray()
        too_long = False  # inside a request line over the limit: its bytes are dropped up to its newline
        while not stop.is_set():
            try:
                data = conn.recv(4096)
            except TimeoutError:
                continue
            if not data:
                return
            buf += data
            while (nl := buf.find(b"\n")) >= 0:
                line = bytes(buf[:nl]).decode("utf-8", "replace").strip()
                del buf[: nl + 1]
                if too_long:
                    too_long = False
                    self.counters["dashboard_unknown"] += 1
                    conn.sendall(b"could not understand: a line over 1024 bytes\n")
                    continue
                reply, close = self.dashboard_reply(line)
                conn.sendall(reply.encode("utf-8", "replace") + b"\n")
                if close:
                    return
            if len(buf) > _MAX_DASHBOARD_LINE:
                buf.clear()
                too_long = True

    def dashboard_reply(self, line: str) -> tuple[str, bool]:
        """The dashboard server's reply to one request line, and whether it closes the connection."""
        self.counters["dashboard_commands"] += 1
        cmd = " ".join(line.split())
        low = cmd.lower()
        with self._lock:
            running = self.runtime_state == PLAYING
            if low == "robotmode":
                return f"Robotmode: {ROBOT_MODES.get(self.robot_mode, 'UNKNOWN')}", False
            if low == "safetymode":
                return f"Safetymode: {SAFETY_MODES.get(self.safety_mode, 'UNKNOWN')}", False
            if low == "safetystatus":
                return f"Safetystatus: {SAFETY_MODES.get(self.safety_mode, 'UNKNOWN')}", False
            if low == "programstate":
                return f"{RUNTIME_STATES.get(self.runtime_state, 'STOPPED')} {self.program_name}", False
            if low == "running":
                return f"Program running: {str(running).lower()}", False
            if low == "is in remote control":
                return "true", False
            if low == "polyscopeversion":
                major, minor, bugfix, build = wire.CONTROLLER_VERSION
                return f"URSoftware {major}.{minor}.{bugfix}.{build} (emulated)", False
            if low == "get serial number":
                return self.serial_number, False
            if low == "get robot model":
                return "UR5", False
            if low == "get loaded program":
                return (
                    "No program loaded" if self.program is None else f"Loaded program: {self.program_name}"
                ), False
            if low == "play":
                if self.program is None or running or not self.start_program(self.program):
                    return "Failed to execute: play", False
                return "Starting program", False
            if low == "stop":
                self.stop_program()  # stopping a stopped program succeeds (ur_rtde stops twice on reconnect)
                return "Stopped", False
            if low == "pause":
                return "Failed to execute: pause", False
            if low == "power on":
                if self.robot_mode == ROBOT_POWER_OFF:
                    self.robot_mode = ROBOT_IDLE
                return "Powering on", False
            if low == "power off":
                self._end_program()
                self.robot_mode = ROBOT_POWER_OFF
                return "Powering off", False
            if low == "brake release":
                if self.robot_mode in (ROBOT_IDLE, 4):
                    self.robot_mode = ROBOT_RUNNING
                return "Brake releasing", False
            if low == "unlock protective stop":
                return self.unlock_protective_stop(), False
            if low == "close safety popup":
                return "closing safety popup", False
            if low == "close popup":
                return "closing popup", False
            if low == "quit":
                return "Disconnected", True
        self.counters["dashboard_unknown"] += 1
        return f"could not understand: '{brief(cmd, limit=80, quote=False)}'", False

    # ---------------------------------------------------------------------------------- script ports
    def _serve_script(self, conn: socket.socket, peer: tuple[str, int], stop: threading.Event) -> None:
        conn.settimeout(0.05)
        buf = bytearray()
        while not stop.is_set():
            try:
                data = conn.recv(65536)
            except TimeoutError:
                continue
            if not data:
                return
            buf += data
            if len(buf) > _MAX_PROGRAM_BYTES:
                self.counters["programs_refused"] += 1
                self._text("a program over 1 MiB refused; connection closed", "ERROR")
                return
            while (program := _take_program(buf)) is not None:
                self._settle_inputs()
                self.start_program(program)

    def _settle_inputs(self, timeout_s: float = 0.5) -> None:
        """Wait (bounded) until the RTDE inputs that reached the controller before a program are applied.
        ur_rtde stops its script, clears the command register on the RTDE socket and then uploads the next
        script on the script socket; read in the other order, the new script's first cycle finds the stop
        command and ends, and the client waits for it to run forever. A UR controller compiles a program
        for far longer than it takes to read an RTDE package; here two threads serve the two sockets."""
        end = time.monotonic() + timeout_s
        while time.monotonic() < end:
            with self._lock:
                clients = [c for c in self._clients if not c.closed]
            try:
                pending = [c for c in clients if c.reading or select.select([c.conn], [], [], 0)[0]]
            except (OSError, ValueError):  # a connection closed meanwhile
                pending = clients
            if not pending:
                return
            time.sleep(0.001)
        self.counters["unsettled_program_starts"] += 1

    # ---------------------------------------------------------------------------------------- health
    @property
    def failure(self) -> str | None:
        for s in self._services:
            if s.failure is not None:
                return s.failure
        if not self._stop.is_set() and hasattr(self, "_thread") and not self._thread.is_alive():
            return "the UR controller loop stopped"
        return None

    def lateness(self) -> dict[str, float]:
        """The controller cycles' lateness over the latest 20 000 cycles (40 s): median and 99th percentile
        [ms], and the fraction of cycles late by more than half a cycle (1 ms)."""
        lat = sorted(self.lateness_s)
        if not lat:
            return {"p50_ms": 0.0, "p99_ms": 0.0, "late_fraction": 0.0, "cycles": 0}
        late = sum(1 for x in lat if x > 0.5 / CYCLE_HZ)
        return {
            "p50_ms": round(lat[len(lat) // 2] * 1e3, 3),
            "p99_ms": round(lat[min(len(lat) - 1, int(0.99 * len(lat)))] * 1e3, 3),
            "late_fraction": round(late / len(lat), 5),
            "cycles": len(lat),
        }

    def reset_lateness(self) -> None:
        self.lateness_s.clear()

    def health(self) -> dict[str, Any]:
        with self._lock:
            refused = self.not_emulated + self.script.not_emulated if self.script else self.not_emulated
            return {
                **self.counters,
                "lateness": self.lateness(),
                "max_lateness_ms": round(self.max_lateness_s * 1e3, 3),
                "robot_mode": ROBOT_MODES.get(self.robot_mode),
                "safety_mode": SAFETY_MODES.get(self.safety_mode),
                "runtime_state": RUNTIME_STATES.get(self.runtime_state),
                "program": self.program_name,
                "not_emulated": dict(refused),
                "servers": {s.name: s.health() for s in self._services},
                "failure": self.failure,
            }

    def close(self) -> None:
        self._stop.set()
        if hasattr(self, "_thread"):
            self._thread.join(timeout=2.0)
        for s in self._services:
            s.close()


def _take_program(buf: bytearray) -> str | None:
    """The first complete program in ``buf`` (removed from it), or None: a ``def name():`` block up to its
    ``end`` at column 0, or a single statement line."""
    start = 0
    while True:  # skip blank lines
        nl = buf.find(b"\n", start)
        if nl < 0:
            del buf[:start]
            return None
        if buf[start:nl].strip():
            break
        start = nl + 1
    if re.match(rb"def\s+\w+\s*\(", buf[start:nl]):
        pos = nl + 1
        while (end := buf.find(b"\n", pos)) >= 0:
            if buf[pos:end].rstrip(b"\r") == b"end":
                program = bytes(buf[start : end + 1])
                del buf[: end + 1]
                return program.decode("utf-8", "replace")
            pos = end + 1
        return None
    program = bytes(buf[start : nl + 1])
    del buf[: nl + 1]
    return program.decode("utf-8", "replace")


def pick_loopback_host(ports: Sequence[int] = (RTDE_PORT, DASHBOARD_PORT, *SCRIPT_PORTS)) -> str:
    """A loopback address (127.0.0.1, then 127.0.0.2, ...) where all ``ports`` are free to listen on."""
    for last in range(1, 255):
        host = f"127.0.0.{last}"
        socks = []
        try:
            for p in ports:
                s = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
                socks.append(s)
                s.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
                s.bind((host, p))
            return host
        except OSError:
            continue
        finally:
            for s in socks:
                s.close()
    raise TwinError("no loopback address has the UR controller's ports free")
