"""A Tac3D sensor-core emulator: sends frames over UDP exactly as the core does and obeys ``$C``.

Each emulated sensor owns one UDP socket (as each core process does): frames go out from it to that sensor's
receiver address, and commands (``$C`` zero, ``$Q`` quit) are read from it, because receivers send commands
back to the source address of the sensor's last frame. At start-up the first ``init_frames`` frames carry
``InitializeProgress`` ramping 0 -> 100 (receivers drop them, as the SDK does); later frames carry 100.

``$C`` is counted per SN, handed to ``on_calibrate(SN)`` if given, and (``zero_on_calibrate``) makes the
emulator subtract the displacement / force / resultant fields of the last frame it sent from every later
frame, like a core re-zeroing its reference. ``$Q`` is counted only.

:func:`synthetic_tac3d_frame` builds a plausible 20x20 domed-pad frame for tests and demos.

Target ports are checked and the sockets bound at construction (:class:`~twin.errors.TwinError`, one line,
on failure). A failed send (a full buffer, an ICMP error reported back) loses that datagram, as on a real
link, and is counted; if the sender thread stops for any other reason, :attr:`Tac3DEmulator.failure` says
why, so whoever runs the emulator can notice instead of serving nothing.
"""

from __future__ import annotations

import logging
import math
import os
import select
import socket
import threading
import time
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray

from twin.errors import TwinError, brief, one_line
from twin.real.tac3d_protocol import (
    INITIALIZE_PROGRESS,
    TAC3D_CALIBRATE_COMMAND,
    TAC3D_QUIT_COMMAND,
    encode_tac3d_frame,
)
from twin.validate import network_port

__all__ = ["ZEROED_FIELDS", "LinkImpairment", "Tac3DEmulator", "check_target_port", "synthetic_tac3d_frame"]

logger = logging.getLogger(__name__)


def check_target_port(port: object, what: str = "Tac3D receiver port") -> int:
    """``port`` as an int if it is one datagrams can be sent to, else a one-line
    :class:`~twin.errors.TwinConfigError` naming ``what`` and the value."""
    return network_port(port, what, listen=False)


FrameSource = Callable[[str], Mapping[str, Any]]
#: The fields a ``$C`` re-zeroes (positions and normals stay as they are).
ZEROED_FIELDS = ("3D_Displacements", "3D_Forces", "3D_ResultantForce", "3D_ResultantMoment")


@dataclass(frozen=True, slots=True)
class LinkImpairment:
    """A lossy link between the emulated core and the receiver, drawn from ``numpy`` with ``seed``:
    each datagram is dropped with ``drop_probability`` or sent twice with ``duplicate_probability``;
    ``shuffle`` sends each frame's datagrams in random order."""

    drop_probability: float = 0.0
    duplicate_probability: float = 0.0
    shuffle: bool = False
    seed: int = 0

    def __post_init__(self) -> None:
        for name in ("drop_probability", "duplicate_probability"):
            p = getattr(self, name)
            if not 0.0 <= p <= 1.0:
                raise ValueError(f"LinkImpairment.{name} must be in [0, 1], got {brief(p)}")


def synthetic_tac3d_frame(
    sn: str,
    *,
    press_n: float = 0.0,
    shear_x_n: float = 0.0,
    grid: int = 20,
    pitch_mm: float = 1.0,
    dome_radius_mm: float = 27.0,
    apex_z_mm: float = 11.4,
    contact_sigma_mm: float = 3.0,
    index: int | None = None,
    timestamp_s: float | None = None,
) -> dict[str, Any]:
    """A frame of a ``grid`` x ``grid`` domed pad (row-major, pitch ``pitch_mm``) pressed at its centre
    with ``press_n`` N (negative z force, Gaussian spread) and ``shear_x_n`` N of x shear; resultants are the
    sum of the point forces and of P x F. Units mm, N, N*mm as the vendor's recordings."""
    half = (grid - 1) / 2.0
    coords = (np.arange(grid) - half) * pitch_mm
    x, y = (a.ravel() for a in np.meshgrid(coords, coords, indexing="xy"))
    r2 = x**2 + y**2
    z = apex_z_mm - (dome_radius_mm - np.sqrt(np.maximum(dome_radius_mm**2 - r2, 0.0)))
    ref = np.column_stack([x, y, z])
    centre = np.array([0.0, 0.0, apex_z_mm - dome_radius_mm])
    normals = ref - centre
    normals /= np.linalg.norm(normals, axis=1, keepdims=True)
    w = np.exp(-r2 / (2.0 * contact_sigma_mm**2))
    w /= w.sum()
    forces = np.zeros_like(ref)
    forces[:, 2] = -press_n * w
    forces[:, 0] = shear_x_n * w
    displacements = np.zeros_like(ref)  # about 0.06 mm per N at the peak
    displacements[:, 2] = -0.06 * press_n * w / w.max()
    displacements[:, 0] = 0.06 * shear_x_n * w / w.max()
    positions = ref + displacements
    frame: dict[str, Any] = {
        "SN": sn,
        "3D_Positions": positions,
        "3D_Displacements": displacements,
        "3D_Normals": normals,
        "3D_Forces": forces,
        "3D_ResultantForce": forces.sum(axis=0, keepdims=True),
        "3D_ResultantMoment": np.cross(positions, forces).sum(axis=0, keepdims=True),
    }
    if index is not None:
        frame["index"] = index
    if timestamp_s is not None:
        frame["timestamp"] = timestamp_s
    return frame


class _Sensor:
    def __init__(self, sn: str, sock: socket.socket, target: tuple[str, int]) -> None:
        self.sn = sn
        self.sock = sock
        self.target = target
        self.sent = 0  # frames sent (including initializing ones)
        self.send_errors = 0  # datagrams whose sendto failed (lost)
        self.source_errors = 0  # frames skipped because the frame source raised
        self.calibrations = 0
        self.quits = 0
        self.unknown_commands = 0
        self.offsets: dict[str, NDArray[np.float64]] = {}
        self.last_raw: dict[str, Any] = {}
        # faults (Tac3DEmulator.set_fault): silent, a lossy link of its own, numbering restarted from,
        # and a timestamp jump on the next frame
        self.muted = False
        self.impairment: LinkImpairment | None = None
        self.index_base = 0
        self.time_jump_s = 0.0


class Tac3DEmulator:
    """Emulates one Tac3D core per SN in ``targets`` (SN -> receiver (ip, port)).

    ``frame_source(SN)`` returns the next frame's fields (the float64 matrices; optionally ``index``,
    ``timestamp``, ``msg``); missing ``index`` / ``timestamp`` are the emulator's frame counter and the
    seconds since it started. Frames go out at ``rate_hz`` from a background thread started at
    construction. Serials count up (wrapping at 2**32) from ``serial_start`` (random if None), shared by all
    sensors. ``impairment`` makes the link lossy (see :class:`LinkImpairment`).

    A target port outside 1..65535 or a socket that cannot be bound on ``bind_ip`` raises
    :class:`~twin.errors.TwinError`. :attr:`running`, :attr:`failure` and :meth:`health` report the sender.
    """

    def __init__(
        self,
        frame_source: FrameSource,
        *,
        targets: Mapping[str, tuple[str, int]],
        rate_hz: float = 30.0,
        init_frames: int = 10,
        bind_ip: str = "127.0.0.1",
        on_calibrate: Callable[[str], None] | None = None,
        zero_on_calibrate: bool = True,
        serial_start: int | None = None,
        first_index: int = 0,
        impairment: LinkImpairment | None = None,
    ) -> None:
        if not targets:
            raise ValueError("targets must map at least one SN to a receiver (ip, port)")
        if not (rate_hz > 0 and math.isfinite(rate_hz)):
            raise ValueError(f"rate_hz must be a positive number, got {brief(rate_hz)}")
        if init_frames < 0:
            raise ValueError(f"init_frames must be >= 0, got {brief(init_frames)}")
        checked = {
            sn: (ip, check_target_port(port, f"Tac3D receiver port of {sn}"))
            for sn, (ip, port) in targets.items()
        }
        self._source = frame_source
        self.rate_hz = float(rate_hz)
        self.init_frames = int(init_frames)
        self._on_calibrate = on_calibrate
        self._zero = zero_on_calibrate
        # receivers key reassembly by serial alone: a random start keeps two emulators (or a restarted one)
        # sending to one port from colliding
        start = int.from_bytes(os.urandom(4), "little") if serial_start is None else int(serial_start)
        self._serial = start & 0xFFFFFFFF
        self._first_index = int(first_index)
        self._impairment = impairment
        self._rng = np.random.default_rng(impairment.seed if impairment is not None else 0)
        self._lock = threading.Lock()
        self._sensors: dict[str, _Sensor] = {}
        self._failure: str | None = None
        sn = ""
        try:
            for sn, target in checked.items():
                sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
                self._sensors[sn] = _Sensor(sn, sock, target)
                sock.bind((bind_ip, 0))
                sock.setblocking(False)
        except (OSError, OverflowError, TypeError) as e:
            for s in self._sensors.values():
                s.sock.close()
            reason = e.strerror if isinstance(e, OSError) and e.strerror else one_line(e)
            raise TwinError(f"Tac3D emulator {sn}: cannot open a UDP socket on {bind_ip}: {reason}") from None
        self._t0 = time.monotonic()
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name="tac3d-emulator", daemon=True)
        self._thread.start()

    # ------------------------------------------------------------------------------------------ queries

    @property
    def sensors(self) -> tuple[str, ...]:
        return tuple(self._sensors)

    def source_address(self, sn: str) -> tuple[str, int]:
        """The (ip, port) sensor ``sn`` sends from and listens on for commands."""
        return self._sensor(sn).sock.getsockname()[:2]

    def _sensor(self, sn: str) -> _Sensor:
        try:
            return self._sensors[sn]
        except KeyError:
            known = ", ".join(self._sensors)
            raise KeyError(f"unknown emulated sensor {brief(sn)}; known: {known}") from None

    def calibrations(self, sn: str) -> int:
        """``$C`` commands received for ``sn``."""
        with self._lock:
            return self._sensor(sn).calibrations

    def quit_requests(self, sn: str) -> int:
        with self._lock:
            return self._sensor(sn).quits

    def unknown_commands(self, sn: str) -> int:
        with self._lock:
            return self._sensor(sn).unknown_commands

    def frames_sent(self, sn: str) -> int:
        with self._lock:
            return self._sensor(sn).sent

    def send_errors(self, sn: str) -> int:
        """Datagrams of ``sn`` whose send failed (each one lost, the stream goes on)."""
        with self._lock:
            return self._sensor(sn).send_errors

    @property
    def running(self) -> bool:
        """True while the sender thread runs (False after :meth:`close` or if it failed)."""
        return self._thread.is_alive() and not self._stop.is_set() and self._failure is None

    @property
    def failure(self) -> str | None:
        """One line saying why the sender thread stopped on its own (kept after :meth:`close`); None while it
        runs or after a clean close."""
        if self._failure is None and not self._stop.is_set() and not self._thread.is_alive():
            return "Tac3D emulator: the sender thread stopped"
        return self._failure

    def health(self) -> dict[str, Any]:
        """The sender's state and per-sensor counters, for summaries."""
        with self._lock:
            per = {
                key: {sn: getattr(s, attr) for sn, s in self._sensors.items()}
                for key, attr in (
                    ("frames_sent", "sent"),
                    ("send_errors", "send_errors"),
                    ("source_errors", "source_errors"),
                    ("calibrations", "calibrations"),
                )
            }
        return {"running": self.running, "failure": self.failure, **per}

    def wait_for_calibrations(self, sn: str, count: int = 1, *, timeout_s: float = 2.0) -> bool:
        """True once ``sn`` has received ``count`` ``$C`` commands, False after ``timeout_s``."""
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            if self.calibrations(sn) >= count:
                return True
            time.sleep(0.005)
        return self.calibrations(sn) >= count

    # -------------------------------------------------------------------------------------------- loop

    def _run(self) -> None:
        try:
            self._loop()
        except Exception as e:
            self._failure = f"Tac3D emulator: the sender thread stopped: {one_line(e)}"
            # one line; the traceback too when verbose
            logger.error("%s", self._failure, exc_info=logger.isEnabledFor(logging.INFO))

    def _loop(self) -> None:
        period = 1.0 / self.rate_hz
        next_t = time.monotonic()
        socks = {s.sock: s for s in self._sensors.values()}
        while not self._stop.is_set():
            timeout = max(0.0, min(next_t - time.monotonic(), 0.05))
            try:
                readable, _, _ = select.select(list(socks), [], [], timeout)
            except (OSError, ValueError):  # sockets closed under us
                if self._stop.is_set():
                    return
                raise
            for sock in readable:
                self._read_commands(socks[sock])
            now = time.monotonic()
            if now >= next_t:
                for sensor in self._sensors.values():
                    self._send_frame(sensor, now)
                next_t += period
                if now - next_t > period:  # fell behind (debugger, loaded machine): do not burst
                    next_t = now + period

    def _read_commands(self, sensor: _Sensor) -> None:
        while True:
            try:
                data, addr = sensor.sock.recvfrom(2048)
            except (BlockingIOError, InterruptedError):
                return
            except OSError:
                return
            with self._lock:
                if data == TAC3D_CALIBRATE_COMMAND:
                    sensor.calibrations += 1
                    if self._zero:
                        sensor.offsets = {
                            k: np.array(sensor.last_raw[k], dtype=np.float64)
                            for k in ZEROED_FIELDS
                            if k in sensor.last_raw
                        }
                elif data == TAC3D_QUIT_COMMAND:
                    sensor.quits += 1
                else:
                    sensor.unknown_commands += 1
            logger.info("Tac3D emulator %s: command %r from %s", sensor.sn, data[:16], addr)
            if data == TAC3D_CALIBRATE_COMMAND and self._on_calibrate is not None:
                try:
                    self._on_calibrate(sensor.sn)
                except Exception:
                    logger.exception("Tac3D emulator: on_calibrate hook raised")

    def _send_frame(self, sensor: _Sensor, now_s: float) -> None:
        try:
            raw = dict(self._source(sensor.sn))
        except Exception:
            with self._lock:
                sensor.source_errors += 1
                first = sensor.source_errors == 1
            if first:
                logger.exception("Tac3D emulator %s: frame source raised; frame skipped", sensor.sn)
            else:
                logger.debug("Tac3D emulator %s: frame source raised again", sensor.sn, exc_info=True)
            return
        with self._lock:
            k = sensor.sent
            if sensor.muted:  # a silent core: the frame is made (the twin steps) but never sent
                sensor.sent += 1
                sensor.last_raw = raw
                return
            frame = dict(raw)
            for name, offset in sensor.offsets.items():
                if name in frame:
                    frame[name] = np.asarray(frame[name], dtype=np.float64) - offset
            sensor.last_raw = raw
            frame["SN"] = sensor.sn
            frame.setdefault("index", self._first_index + sensor.index_base + k)
            if "timestamp" not in frame and "sendTimestamp" not in frame:
                frame["timestamp"] = now_s - self._t0 + sensor.time_jump_s
                sensor.time_jump_s = 0.0
            frame[INITIALIZE_PROGRESS] = 100.0 * k / self.init_frames if k < self.init_frames else 100.0
            serial = self._serial
            self._serial = (self._serial + 1) & 0xFFFFFFFF
            sensor.sent += 1
        try:
            datagrams = encode_tac3d_frame(frame, serial=serial)
        except Exception:
            logger.exception("Tac3D emulator %s: frame cannot be encoded; skipped", sensor.sn)
            return
        impairment = sensor.impairment or self._impairment
        if impairment is not None:
            datagrams = self._impair(datagrams, impairment)
        for d in datagrams:
            try:
                sensor.sock.sendto(d, sensor.target)
            except OSError as e:  # a full send buffer, an ICMP error reported back: lost, as on a busy link
                with self._lock:
                    sensor.send_errors += 1
                    first = sensor.send_errors == 1
                log = logger.warning if first else logger.debug
                log("Tac3D emulator %s: sendto %s failed (datagram lost): %s", sensor.sn, sensor.target, e)

    def _impair(self, datagrams: list[bytes], imp: LinkImpairment) -> list[bytes]:
        out: list[bytes] = []
        for d in datagrams:
            u = self._rng.random()
            if u < imp.drop_probability:
                continue
            out.append(d)
            if u > 1.0 - imp.duplicate_probability:
                out.append(d)
        if imp.shuffle:
            out = [out[i] for i in self._rng.permutation(len(out))]
        return out

    def set_fault(
        self,
        sn: str,
        *,
        muted: bool | None = None,
        impairment: LinkImpairment | bool | None = False,
        restart: bool = False,
        time_jump_s: float = 0.0,
    ) -> None:
        """Fault injection for sensor ``sn``: ``muted`` stops (True) or resumes (False) its frames;
        ``impairment`` gives its link a :class:`LinkImpairment` of its own (None: the emulator's again;
        False leaves it); ``restart`` is a core that restarts: its frame numbering starts again at 0
        and it zeroes itself on the pads as they are now (a new zero); ``time_jump_s`` shifts the next
        frame's timestamp by that much (once)."""
        sensor = self._sensor(sn)
        with self._lock:
            if muted is not None:
                sensor.muted = bool(muted)
            if impairment is not False:
                sensor.impairment = impairment if isinstance(impairment, LinkImpairment) else None
            if restart:
                sensor.index_base = -sensor.sent - self._first_index
                sensor.offsets = {k: np.array(sensor.last_raw[k], dtype=np.float64)
                                  for k in ZEROED_FIELDS if k in sensor.last_raw}  # fmt: skip
            if time_jump_s:
                sensor.time_jump_s = float(time_jump_s)

    def send_raw(self, sn: str, datagram: bytes) -> None:
        """Send any bytes from sensor ``sn``'s socket to its receiver (to test receivers with bad input)."""
        sensor = self._sensor(sn)
        sensor.sock.sendto(datagram, sensor.target)

    def close(self) -> None:
        if self._stop.is_set():
            return
        self._stop.set()
        self._thread.join(timeout=2.0)
        for s in self._sensors.values():
            s.sock.close()

    def __enter__(self) -> Tac3DEmulator:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
