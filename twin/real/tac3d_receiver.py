"""Receiving Tac3D frames: a built-in UDP receiver, and an adapter over the vendor SDK's ``PyTac3D.Sensor``.

Both expose one small interface (:class:`Tac3DSource`): ``get_frame(SN)`` (the newest frame of that sensor,
or None), ``frame_age_s(SN)`` (for a watchdog), ``calibrate(SN)`` (sends ``$C`` to the address the sensor's
last frame came from) and ``close()``.

The built-in :class:`Tac3DReceiver` needs only numpy and PyYAML; it rejects and counts bad datagrams (see
:class:`~twin.real.tac3d_protocol.Tac3DReassembler`). :class:`VendorTac3DReceiver` imports ``PyTac3D`` (the
``hardware`` extra, about 0.7 GB with vtk, vedo and opencv; about 1 s to import) only when constructed.
"""

from __future__ import annotations

import importlib
import logging
import math
import socket
import threading
import time
import warnings
from collections import Counter
from collections.abc import Callable, Iterable
from typing import Any, Protocol, runtime_checkable

from twin.errors import SensorTimeoutError, brief
from twin.real.errors import Tac3DSdkUnavailableError, Tac3DUnknownSensorError
from twin.real.tac3d_protocol import (
    TAC3D_CALIBRATE_COMMAND,
    TAC3D_DEFAULT_PORT,
    TAC3D_REQUIRED_FIELDS,
    Tac3DCounters,
    Tac3DReassembler,
    screen_datagram,
)

__all__ = ["Tac3DReceiver", "Tac3DSource", "VendorTac3DReceiver", "make_tac3d_source"]

logger = logging.getLogger(__name__)

Frame = dict[str, Any]
Address = tuple[str, int]


@runtime_checkable
class Tac3DSource(Protocol):
    """What the real backend needs from a tactile receiver."""

    def get_frame(self, sn: str) -> Frame | None: ...
    def frame_age_s(self, sn: str) -> float: ...
    def calibrate(self, sn: str) -> None: ...
    def close(self) -> None: ...


class _NewestFrames:
    """Newest frame, its arrival (monotonic s) and source address per SN; thread-safe."""

    def __init__(self, sensors: Iterable[str] | None) -> None:
        self.sensors = None if sensors is None else tuple(sensors)
        if self.sensors is not None and (not self.sensors or len(set(self.sensors)) != len(self.sensors)):
            raise ValueError(f"sensors must be distinct SNs (or None for any), got {brief(self.sensors)}")
        self._lock = threading.Lock()
        self._cond = threading.Condition(self._lock)
        self._frames: dict[str, tuple[Frame, float, Address]] = {}

    def check(self, sn: str) -> None:
        if self.sensors is not None and sn not in self.sensors:
            raise Tac3DUnknownSensorError(sn, self.sensors)

    def put(self, frame: Frame, arrival_s: float, addr: Address) -> None:
        with self._cond:
            self._frames[frame["SN"]] = (frame, arrival_s, addr)
            self._cond.notify_all()

    def get(self, sn: str) -> tuple[Frame, float, Address] | None:
        self.check(sn)
        with self._lock:
            return self._frames.get(sn)

    def seen(self) -> list[str]:
        with self._lock:
            return list(self._frames)

    def wait(self, sn: str, *, timeout_s: float, newer_than_index: int | None) -> Frame:
        self.check(sn)
        deadline = time.monotonic() + timeout_s

        def ready() -> bool:
            got = self._frames.get(sn)
            return got is not None and (newer_than_index is None or got[0]["index"] != newer_than_index)

        with self._cond:
            while not ready():
                left = deadline - time.monotonic()
                if left <= 0:
                    raise SensorTimeoutError(
                        f"no {'new ' if newer_than_index is not None else ''}Tac3D frame from {brief(sn)} "
                        f"within {timeout_s} s (frames seen from: "
                        f"{', '.join(sorted(self._frames)) or 'none'})")
                self._cond.wait(left)
            return dict(self._frames[sn][0])

    def age_s(self, sn: str) -> float:
        got = self.get(sn)
        return math.inf if got is None else time.monotonic() - got[1]


class Tac3DReceiver:
    """Built-in receiver: binds ``bind_ip:port`` (port 0 = ephemeral, see :attr:`port`) and reassembles
    frames in a background thread, keeping the newest frame per SN.

    ``sensors``: the expected SNs (frames from others are rejected and counted); None accepts any.
    ``on_frame`` is called in the receive thread with each new frame (exceptions are logged).
    """

    def __init__(
        self,
        *,
        port: int = TAC3D_DEFAULT_PORT,
        bind_ip: str = "0.0.0.0",
        sensors: Iterable[str] | None = None,
        partial_timeout_s: float = 1.0,
        required_fields: Iterable[str] = TAC3D_REQUIRED_FIELDS,
        recv_buffer_bytes: int = 1 << 21,
        on_frame: Callable[[Frame], None] | None = None,
    ) -> None:
        self._frames = _NewestFrames(sensors)
        self._reassembler = Tac3DReassembler(expected_sns=self._frames.sensors,
                                             partial_timeout_s=partial_timeout_s,
                                             required_fields=required_fields)
        self._on_frame = on_frame
        self._lock = threading.Lock()
        self._sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        try:
            self._sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, recv_buffer_bytes)
            self._sock.bind((bind_ip, port))
        except OSError as e:
            self._sock.close()
            raise OSError(e.errno, f"Tac3DReceiver cannot bind UDP {bind_ip}:{port}: {e.strerror}") from e
        self._sock.settimeout(0.05)
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name=f"tac3d-rx-{self.port}", daemon=True)
        self._thread.start()

    @property
    def port(self) -> int:
        """The bound UDP port."""
        return int(self._sock.getsockname()[1])

    @property
    def sensors(self) -> tuple[str, ...] | None:
        return self._frames.sensors

    def _run(self) -> None:
        while not self._stop.is_set():
            try:
                data, addr = self._sock.recvfrom(65535)
            except TimeoutError:
                with self._lock:
                    self._reassembler.expire(time.monotonic())
                continue
            except OSError:
                if self._stop.is_set():
                    return
                logger.exception("Tac3DReceiver: recvfrom failed")
                time.sleep(0.05)
                continue
            now = time.monotonic()
            with self._lock:
                frame = self._reassembler.feed(data, addr, now)
            if frame is None:
                continue
            self._frames.put(frame, now, addr)
            if self._on_frame is not None:
                try:
                    self._on_frame(frame)
                except Exception:
                    logger.exception("Tac3DReceiver: on_frame callback raised")

    def get_frame(self, sn: str) -> Frame | None:
        """The newest frame of ``sn`` (not consumed: the same frame until a newer one arrives), or None.
        The dict is a shallow copy; its arrays are read-only."""
        got = self._frames.get(sn)
        return None if got is None else dict(got[0])

    def wait_for_frame(
        self, sn: str, *, timeout_s: float = 3.0, newer_than_index: int | None = None
    ) -> Frame:
        """Block until a frame of ``sn`` (whose index differs from ``newer_than_index``) is held; raises
        :class:`~twin.errors.SensorTimeoutError` after ``timeout_s``."""
        return self._frames.wait(sn, timeout_s=timeout_s, newer_than_index=newer_than_index)

    def frame_age_s(self, sn: str) -> float:
        """Seconds since the newest frame of ``sn`` arrived (inf if none yet)."""
        return self._frames.age_s(sn)

    def source_address(self, sn: str) -> Address | None:
        """(ip, port) the newest frame of ``sn`` came from."""
        got = self._frames.get(sn)
        return None if got is None else got[2]

    def send_command(self, sn: str, command: bytes) -> None:
        """Send a raw command datagram (``$C``, ``$Q``) to the source address of ``sn``'s last frame."""
        addr = self.source_address(sn)
        if addr is None:
            raise Tac3DUnknownSensorError(sn, self._frames.seen(), what="sensors that sent frames")
        self._sock.sendto(command, addr)
        logger.info("Tac3D: sent %r to %s at %s:%d", command, sn, addr[0], addr[1])

    def calibrate(self, sn: str) -> None:
        """Zero ``sn`` (nothing may touch the elastomer): ``$C`` to its last frame's source address."""
        self.send_command(sn, TAC3D_CALIBRATE_COMMAND)

    def counters(self) -> Tac3DCounters:
        """A snapshot of the datagram / frame / rejection counts."""
        with self._lock:
            return self._reassembler.counters.copy()

    def rejected_sns(self) -> dict[str, int]:
        """Frames rejected per unexpected SN (the first few SNs seen)."""
        with self._lock:
            return dict(self._reassembler.rejected_sns)

    def close(self) -> None:
        if self._stop.is_set():
            return
        self._stop.set()
        self._thread.join(timeout=2.0)
        self._sock.close()

    def __enter__(self) -> Tac3DReceiver:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


_SDK_PATCH_LOCK = threading.Lock()


class VendorTac3DReceiver:
    """The vendor SDK's ``PyTac3D.Sensor`` behind the :class:`Tac3DSource` interface.

    The SDK keeps a FIFO of at most ``max_queue_size`` frames per SN and ``getFrame`` pops the *oldest*;
    this adapter instead registers the SDK's ``recvCallback`` and keeps the newest frame per SN.
    ``bind_ip`` '' binds every interface as the SDK does; another value is forced into the SDK's UDP manager
    (used by tests to stay on 127.0.0.1). ``port`` 0 binds an ephemeral port (see :attr:`port`).
    """

    def __init__(
        self,
        *,
        port: int = TAC3D_DEFAULT_PORT,
        sensors: Iterable[str] | None = None,
        max_queue_size: int = 5,
        bind_ip: str = "",
    ) -> None:
        self._frames = _NewestFrames(sensors)
        self.ignored_frames = 0  #: frames from SNs not in ``sensors``
        try:
            with warnings.catch_warnings():
                warnings.simplefilter("ignore", DeprecationWarning)
                importlib.import_module("PyTac3D")  # its __init__ pulls vtk, vedo, cv2, ruamel.yaml, ...
                sdk = importlib.import_module("PyTac3D.Sensor")  # the module; PyTac3D.Sensor is the class
        except ImportError as e:
            raise Tac3DSdkUnavailableError(
                f"the Tac3D vendor SDK is not importable ({e}); install the hardware extra: "
                "pip install 'gentle-grasp[hardware]' (pytac3d 3.3.0.9, Python < 3.12), or use Tac3DReceiver"
            ) from e
        #: datagrams kept from the SDK by :func:`~twin.real.tac3d_protocol.screen_datagram`, by reason
        self.screened: Counter[str] = Counter()
        base_udp = sdk.UDP_Manager
        screen = self._screen
        with _SDK_PATCH_LOCK, warnings.catch_warnings():
            warnings.simplefilter("ignore", DeprecationWarning)  # the SDK calls Thread.setDaemon

            class _ScreenedUDPManager(base_udp):  # type: ignore[misc, valid-type]
                """The SDK's UDP manager with every datagram screened before the SDK parses it (and, with
                ``bind_ip``, bound to that address)."""

                def __init__(self, callback: Any, isServer: bool = False, ip: str = "", port: int = 8083,
                             frequency: int = 50, inet: int = 4) -> None:
                    super().__init__(screen(callback), isServer=isServer, ip=bind_ip or ip, port=port,
                                     frequency=frequency, inet=inet)

            setattr(sdk, "UDP_Manager", _ScreenedUDPManager)  # noqa: B010
            try:
                self._sensor = sdk.Sensor(recvCallback=self._on_frame, port=port, maxQSize=max_queue_size)
            finally:
                setattr(sdk, "UDP_Manager", base_udp)  # noqa: B010
        self._closed = False

    def _screen(self, sdk_callback: Callable[[bytes, Any], None]) -> Callable[[bytes, Any], None]:
        def screened(data: bytes, addr: Any) -> None:
            reason = screen_datagram(data)
            if reason is None:
                sdk_callback(data, addr)
            else:
                self.screened[reason] += 1

        return screened

    @property
    def rejected(self) -> int:
        """Datagrams kept from the SDK and frames of SNs not in ``sensors``."""
        return sum(self.screened.values()) + self.ignored_frames

    @property
    def port(self) -> int:
        return int(self._sensor._UDP.port)

    @property
    def sensor(self) -> Any:
        """The wrapped ``PyTac3D.Sensor``."""
        return self._sensor

    @property
    def receiving(self) -> bool:
        """Whether the SDK's receive thread still runs: one datagram shorter than 8 bytes, or with an index
        beyond its count, raises inside that thread and stops the SDK receiving for good."""
        thread = getattr(self._sensor._UDP, "thread", None)
        return bool(thread is not None and thread.is_alive() and not self._closed)

    def _on_frame(self, frame: Frame, _param: Any) -> None:
        # Runs in the SDK's receive thread; an exception here would kill that thread.
        try:
            sn = frame["SN"]
            if self._frames.sensors is not None and sn not in self._frames.sensors:
                self.ignored_frames += 1
                return
            sensor = getattr(self, "_sensor", None)  # a frame can arrive before the constructor returns
            addr = sensor._fromAddrMap.get(sn, ("", 0)) if sensor is not None else ("", 0)
            self._frames.put(frame, time.monotonic(), addr)
        except Exception:
            logger.exception("VendorTac3DReceiver: frame callback failed")

    def get_frame(self, sn: str) -> Frame | None:
        got = self._frames.get(sn)
        return None if got is None else dict(got[0])

    def wait_for_frame(
        self, sn: str, *, timeout_s: float = 3.0, newer_than_index: int | None = None
    ) -> Frame:
        return self._frames.wait(sn, timeout_s=timeout_s, newer_than_index=newer_than_index)

    def frame_age_s(self, sn: str) -> float:
        return self._frames.age_s(sn)

    def calibrate(self, sn: str) -> None:
        """``PyTac3D.Sensor.calibrate(SN)``; raises if ``sn`` sent no frame yet (the SDK would only print)."""
        self._frames.check(sn)
        if sn not in self._frames.seen():
            raise Tac3DUnknownSensorError(sn, self._frames.seen(), what="sensors that sent frames")
        self._sensor.calibrate(sn)

    def close(self) -> None:
        """Stop the SDK's receive thread (the SDK has no close: its thread blocks in recvfrom, so wake it with
        an empty datagram) and close its socket."""
        if self._closed:
            return
        self._closed = True
        udp = self._sensor._UDP
        udp.running = False
        try:
            with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
                ip = udp.ip if udp.ip not in ("", "0.0.0.0") else "127.0.0.1"
                s.sendto(b"", (ip, udp.port))
        except OSError:
            logger.debug("VendorTac3DReceiver: wake-up datagram failed", exc_info=True)
        thread = getattr(udp, "thread", None)
        if thread is not None:
            thread.join(timeout=2.0)
        udp.close()

    def __enter__(self) -> VendorTac3DReceiver:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def make_tac3d_source(kind: str = "builtin", **options: Any) -> Tac3DSource:
    """A receiver by name: ``builtin`` (:class:`Tac3DReceiver`) or ``vendor``
    (:class:`VendorTac3DReceiver`)."""
    kinds: dict[str, Callable[..., Tac3DSource]] = {"builtin": Tac3DReceiver, "vendor": VendorTac3DReceiver}
    try:
        factory = kinds[kind]
    except KeyError:
        raise ValueError(f"unknown Tac3D receiver {brief(kind)}; known: {', '.join(kinds)}") from None
    return factory(**options)
