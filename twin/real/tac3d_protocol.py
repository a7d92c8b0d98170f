"""The Tac3D UDP wire format: encode a frame into datagrams, reassemble and decode datagrams into frames.

What the vendor SDK (``pytac3d`` 3.3.0.9, ``PyTac3D/Sensor.py``) reveals of the closed-source sensor core,
and what this module does:

* every datagram starts with ``struct '=IHH'``: (frame serial uint32, number of data datagrams N uint16,
  datagram index uint16); index 0 carries an ASCII YAML header, 1..N binary chunks whose concatenation in
  index order is the payload. Datagrams are at most 1400 bytes; every data chunk but the last is exactly
  1392 bytes (the vendor C++ receiver places chunk k at (k-1)*1392; the Python SDK just joins them).
* the header maps ``SN``, ``index``, ``timestamp``, ``msg`` and ``data``: a list of
  ``{name, type, dtype, width, height, offset, length}``; ``mat``/``f64`` is a row-major height x width
  float64 matrix, ``f64`` a float64 scalar, ``i32`` an int32 scalar, ``img`` encoded image bytes.
* a field ``InitializeProgress`` present and != 100 makes the SDK drop the frame.
* the SDK delivers ``{index, SN, sendTimestamp, recvTimestamp, message, <field name>: value, ...}``;
  matrices are read-only ``np.frombuffer`` views (so are ours).

:class:`Tac3DReassembler` is stricter than the SDK (which lets one short or out-of-range datagram kill its
receive thread, counts duplicates towards completion and only purges partial frames every 2000
datagrams): it never raises on network input, drops partial frames after ``partial_timeout_s`` and counts
every rejection by reason in :class:`Tac3DCounters`.

One module for the Tac3D wire format, both directions (the encoder the emulator sends with, the
reassembler and screen the receivers use): the two are tested against each other and against the
vendor's layout.
"""

from __future__ import annotations

import json
import logging
import math
import struct
import time
from collections import OrderedDict
from collections.abc import Iterable, Mapping
from dataclasses import dataclass, fields
from typing import Any

import numpy as np

from twin.backend import TACTILE_ARRAY_KEYS, TACTILE_RESULTANT_KEYS
from twin.errors import TwinConfigError, brief
from twin.real.errors import Tac3DDecodeError, Tac3DEncodeError
from twin.yamlfiles import parse_yaml, scan_yaml

__all__ = [
    "REJECTION_REASONS",
    "TAC3D_CALIBRATE_COMMAND",
    "TAC3D_CHUNK_BYTES",
    "TAC3D_DATAGRAM_HEADER",
    "TAC3D_DATAGRAM_HEADER_BYTES",
    "TAC3D_DEFAULT_PORT",
    "TAC3D_MAX_DATAGRAM_BYTES",
    "TAC3D_QUIT_COMMAND",
    "TAC3D_REQUIRED_FIELDS",
    "Tac3DCounters",
    "Tac3DReassembler",
    "decode_tac3d_frame",
    "encode_tac3d_frame",
    "framing_problem",
    "parse_datagram_header",
    "screen_datagram",
]

logger = logging.getLogger(__name__)

#: (frame serial uint32, number of data datagrams N uint16, datagram index uint16), native byte order.
TAC3D_DATAGRAM_HEADER = struct.Struct("=IHH")
TAC3D_DATAGRAM_HEADER_BYTES = TAC3D_DATAGRAM_HEADER.size  # 8
TAC3D_MAX_DATAGRAM_BYTES = 1400
TAC3D_CHUNK_BYTES = TAC3D_MAX_DATAGRAM_BYTES - TAC3D_DATAGRAM_HEADER_BYTES  # 1392
TAC3D_DEFAULT_PORT = 9988
TAC3D_CALIBRATE_COMMAND = b"$C"
TAC3D_QUIT_COMMAND = b"$Q"

_PER_POINT_FIELDS = TACTILE_ARRAY_KEYS  # the frame's keys are the backend interface's
_RESULTANT_FIELDS = TACTILE_RESULTANT_KEYS
#: The float64 matrices every tactile frame carries (per point N x 3, resultants 1 x 3), in wire order.
TAC3D_REQUIRED_FIELDS = _PER_POINT_FIELDS + _RESULTANT_FIELDS
INITIALIZE_PROGRESS = "InitializeProgress"

#: Frame keys that are header entries, not data fields.
_HEADER_KEYS = frozenset({"SN", "index", "timestamp", "sendTimestamp", "recvTimestamp", "msg", "message"})
_F64 = np.dtype("<f8")

#: Bounds on a header's YAML: one datagram's bytes, mapping > data list > item mapping, and a node count
#: far above a real header's (about 10 per field) that still keeps the parse well under a millisecond.
_HEADER_MAX_DEPTH = 4
_HEADER_MAX_NODES = 1000
#: Data datagrams a frame may announce: a 20 x 20 sensor's frame needs about 40; this is 1.4 MB a frame.
TAC3D_MAX_FRAME_DATAGRAMS = 1024


def parse_datagram_header(datagram: bytes) -> tuple[int, int, int]:
    """(serial, number of data datagrams N, datagram index) of one datagram; ValueError if too short."""
    if len(datagram) < TAC3D_DATAGRAM_HEADER_BYTES:
        raise ValueError(f"a Tac3D datagram needs {TAC3D_DATAGRAM_HEADER_BYTES} header bytes, "
                         f"got {len(datagram)}")
    serial, n_data, index = TAC3D_DATAGRAM_HEADER.unpack_from(datagram)
    return serial, n_data, index


# --------------------------------------------------------------------------------------------------- encode


def _yaml_float(x: float) -> str:
    """A float literal that YAML 1.1 (PyYAML) and 1.2 (ruamel, the SDK) both read back bit-exactly."""
    r = repr(float(x))
    mantissa, e, exponent = r.partition("e")
    if e and "." not in mantissa:  # '1e-05' is a string in YAML 1.1
        r = f"{mantissa}.0e{exponent}"
    return r


def _yaml_str(s: str) -> str:
    # A JSON string is a valid YAML double-quoted scalar; ensure_ascii keeps the header ASCII.
    return json.dumps(s, ensure_ascii=True)


def _as_matrix(name: str, value: Any, *, allow_non_finite: bool) -> np.ndarray:
    try:
        a = np.asarray(value, dtype=np.float64)
    except (TypeError, ValueError) as e:
        raise Tac3DEncodeError(f"frame field {brief(name)} is not a float64 matrix: {e}") from None
    if a.ndim != 2:
        raise Tac3DEncodeError(f"frame field {brief(name)} must be 2-D (height x width), got shape {a.shape}")
    if not allow_non_finite and not np.isfinite(a).all():
        raise Tac3DEncodeError(f"frame field {brief(name)} holds NaN or inf")
    return a


def encode_tac3d_frame(
    frame: Mapping[str, Any],
    *,
    serial: int,
    allow_non_finite: bool = False,
) -> list[bytes]:
    """The datagrams (header first, then chunks 1..N) that carry ``frame``, as the sensor core sends them.

    ``frame`` needs ``SN`` (str), ``index`` (int), ``timestamp`` or ``sendTimestamp`` (float s since core
    start), and the float64 matrices of :data:`TAC3D_REQUIRED_FIELDS`; ``msg``/``message`` (str) is optional.
    Other keys become fields too: ``InitializeProgress`` and other floats as ``f64``, ints as ``i32``,
    2-D arrays as ``mat``, bytes as ``img``. ``recvTimestamp`` is ignored. ``allow_non_finite`` lets NaN/inf
    through (to test receivers). Raises :class:`Tac3DEncodeError` on a frame that cannot be encoded.
    """
    if not (isinstance(serial, int) and 0 <= serial <= 0xFFFFFFFF):
        raise Tac3DEncodeError(f"serial must be an int in 0..2**32-1, got {brief(serial)}")
    missing = [k for k in ("SN", "index") if k not in frame]
    if "timestamp" not in frame and "sendTimestamp" not in frame:
        missing.append("timestamp")
    missing += [k for k in TAC3D_REQUIRED_FIELDS if k not in frame]
    if missing:
        raise Tac3DEncodeError(f"frame lacks {', '.join(missing)}; a Tac3D frame needs SN, index, timestamp "
                               f"and {', '.join(TAC3D_REQUIRED_FIELDS)}")
    sn = frame["SN"]
    if not isinstance(sn, str) or not sn:
        raise Tac3DEncodeError(f"frame SN must be a non-empty str, got {brief(sn)}")
    index = frame["index"]
    if isinstance(index, bool) or not isinstance(index, int | np.integer):
        raise Tac3DEncodeError(f"frame index must be an int, got {brief(index)}")
    timestamp = float(frame.get("timestamp", frame.get("sendTimestamp")))
    if not math.isfinite(timestamp):
        raise Tac3DEncodeError(f"frame timestamp must be finite, got {brief(timestamp)}")
    msg = frame.get("msg", frame.get("message", "")) or ""
    if not isinstance(msg, str):
        raise Tac3DEncodeError(f"frame msg must be a str, got {brief(msg)}")

    names = list(TAC3D_REQUIRED_FIELDS) + [k for k in frame if k not in _HEADER_KEYS and k not in
                                           TAC3D_REQUIRED_FIELDS]
    items: list[str] = []
    blobs: list[bytes] = []
    offset = 0
    for name in names:
        value = frame[name]
        if name in TAC3D_REQUIRED_FIELDS or (isinstance(value, np.ndarray) and value.ndim == 2):
            a = _as_matrix(name, value, allow_non_finite=allow_non_finite)
            blob = np.ascontiguousarray(a, dtype=_F64).tobytes()
            spec = f"type: mat, dtype: f64, width: {a.shape[1]}, height: {a.shape[0]}"
        elif isinstance(value, float | np.floating):
            if not allow_non_finite and not math.isfinite(value):
                raise Tac3DEncodeError(f"frame field {brief(name)} is {brief(value)}")
            blob = struct.pack("<d", float(value))
            spec = "type: f64, dtype: f64, width: 1, height: 1"
        elif isinstance(value, int | np.integer) and not isinstance(value, bool):
            blob = struct.pack("<i", int(value))
            spec = "type: i32, dtype: i32, width: 1, height: 1"
        elif isinstance(value, bytes | bytearray):
            blob = bytes(value)
            spec = "type: img, dtype: u8, width: 0, height: 0"
        else:
            raise Tac3DEncodeError(f"frame field {brief(name)} of type {type(value).__name__} "
                                   "cannot be encoded; use a 2-D float array, a float, an int or bytes")
        items.append(f"- {{name: {_yaml_str(name)}, {spec}, offset: {offset}, length: {len(blob)}}}\n")
        blobs.append(blob)
        offset += len(blob)

    header = (f"SN: {_yaml_str(sn)}\nindex: {int(index)}\ntimestamp: {_yaml_float(timestamp)}\n"
              f"msg: {_yaml_str(msg)}\ndata:\n" + "".join(items)).encode("ascii")
    if len(header) > TAC3D_CHUNK_BYTES:
        raise Tac3DEncodeError(f"the YAML header is {len(header)} bytes; one datagram carries at most "
                               f"{TAC3D_CHUNK_BYTES} (too many fields or too long names/msg)")
    payload = b"".join(blobs)
    n_data = -(-len(payload) // TAC3D_CHUNK_BYTES)
    if n_data > 0xFFFF:
        raise Tac3DEncodeError(f"payload of {len(payload)} bytes needs {n_data} datagrams; at most 65535")
    out = [TAC3D_DATAGRAM_HEADER.pack(serial, n_data, 0) + header]
    for k in range(n_data):
        chunk = payload[k * TAC3D_CHUNK_BYTES:(k + 1) * TAC3D_CHUNK_BYTES]
        out.append(TAC3D_DATAGRAM_HEADER.pack(serial, n_data, k + 1) + chunk)
    return out


# --------------------------------------------------------------------------------------------------- decode


def _int_field(item: Mapping[str, Any], key: str) -> int:
    v = item.get(key)
    if isinstance(v, bool) or not isinstance(v, int) or v < 0:
        raise Tac3DDecodeError("bad_fields",
                               f"data item {brief(item.get('name'))}: {key} must be an int >= 0, "
                               f"got {brief(v)}")
    return v


def decode_tac3d_frame(
    header: bytes,
    payload: bytes,
    *,
    recv_timestamp_s: float,
    required_fields: Iterable[str] = TAC3D_REQUIRED_FIELDS,
    expected_sns: frozenset[str] | None = None,
) -> dict[str, Any]:
    """One frame, as ``PyTac3D.Sensor`` delivers it, from its YAML header and concatenated payload.

    Raises :class:`Tac3DDecodeError` whose ``reason`` is a :class:`Tac3DCounters` field name. A frame whose
    ``InitializeProgress`` is not 100 is decoded normally; the reassembler drops it.
    """
    try:
        text = header.decode("ascii")
    except UnicodeDecodeError as e:
        raise Tac3DDecodeError("bad_yaml", f"header is not ASCII (byte {e.start})") from None
    try:  # bounded: no aliases, shallow, few nodes (twin.yamlfiles)
        head = parse_yaml(text, "header", max_bytes=TAC3D_CHUNK_BYTES, max_depth=_HEADER_MAX_DEPTH,
                          max_nodes=_HEADER_MAX_NODES)
    except TwinConfigError as e:
        raise Tac3DDecodeError("bad_yaml", str(e)) from None
    if not isinstance(head, dict):
        raise Tac3DDecodeError("bad_header", f"header is a {type(head).__name__}, not a mapping")
    sn, index, stamp, msg, data = (head.get(k) for k in ("SN", "index", "timestamp", "msg", "data"))
    if not isinstance(sn, str) or not sn:
        raise Tac3DDecodeError("bad_header", f"header SN must be a non-empty string, got {brief(sn)}")
    if expected_sns is not None and sn not in expected_sns:
        raise Tac3DDecodeError("unknown_sn", f"SN {brief(sn)} is not one of "
                               f"{', '.join(sorted(expected_sns))}", sn=sn)
    if isinstance(index, bool) or not isinstance(index, int):
        raise Tac3DDecodeError("bad_header", f"header index must be an int, got {brief(index)}")
    if isinstance(stamp, bool) or not isinstance(stamp, int | float):
        raise Tac3DDecodeError("bad_header", f"header timestamp must be a number, got {brief(stamp)}")
    if not math.isfinite(stamp):
        raise Tac3DDecodeError("non_finite", f"header timestamp is {brief(stamp)}")
    if msg is None:  # cores before 3.3.0 send no msg
        msg = ""
    if not isinstance(msg, str):
        raise Tac3DDecodeError("bad_header", f"header msg must be a string, got {brief(msg)}")
    if not isinstance(data, list) or not all(isinstance(item, dict) for item in data):
        raise Tac3DDecodeError("bad_header", "header data must be a list of mappings")

    frame: dict[str, Any] = {"index": index, "SN": sn, "sendTimestamp": float(stamp),
                             "recvTimestamp": float(recv_timestamp_s), "message": msg}
    for item in data:
        name, kind = item.get("name"), item.get("type")
        if not isinstance(name, str) or not name or name in frame:
            raise Tac3DDecodeError("bad_fields", f"data item name {brief(name)} is missing, not a string or "
                                   "repeated")
        offset, length = _int_field(item, "offset"), _int_field(item, "length")
        if offset + length > len(payload):
            raise Tac3DDecodeError("bad_fields", f"field {brief(name)} spans bytes "
                                   f"{offset}..{offset + length} of a {len(payload)}-byte payload")
        if kind == "mat":
            if item.get("dtype") != "f64":  # the SDK skips matrices of other dtypes
                logger.debug("Tac3D %s: skipping field %r of dtype %r", sn, name, item.get("dtype"))
                continue
            width, height = _int_field(item, "width"), _int_field(item, "height")
            if length != width * height * 8:
                raise Tac3DDecodeError("bad_fields", f"field {brief(name)}: {height}x{width} f64 needs "
                                       f"{width * height * 8} bytes, header says {length}")
            value: Any = np.frombuffer(payload, dtype=_F64, count=width * height, offset=offset)
            value = value.reshape(height, width)
            if not np.isfinite(value).all():
                raise Tac3DDecodeError("non_finite", f"field {brief(name)} holds NaN or inf")
        elif kind == "f64":
            if length != 8:
                raise Tac3DDecodeError("bad_fields", f"f64 field {brief(name)} needs 8 bytes, not {length}")
            value = struct.unpack_from("<d", payload, offset)[0]
            if not math.isfinite(value):
                raise Tac3DDecodeError("non_finite", f"field {brief(name)} is {brief(value)}")
        elif kind == "i32":
            if length != 4:
                raise Tac3DDecodeError("bad_fields", f"i32 field {brief(name)} needs 4 bytes, not {length}")
            value = struct.unpack_from("<i", payload, offset)[0]
        elif kind == "img":  # the SDK decodes it with cv2.imdecode; we hand over the encoded bytes
            value = np.frombuffer(payload, dtype=np.uint8, count=length, offset=offset)
        else:
            logger.debug("Tac3D %s: skipping field %r of unknown type %r", sn, name, kind)
            continue
        frame[name] = value

    n_points = None
    for name in required_fields:
        value = frame.get(name)
        if not isinstance(value, np.ndarray) or value.dtype != _F64 or value.ndim != 2:
            raise Tac3DDecodeError("bad_fields", f"frame lacks the f64 matrix {brief(name)}")
        want_rows = 1 if name in _RESULTANT_FIELDS else n_points
        if value.shape[1] != 3 or (want_rows is not None and value.shape[0] != want_rows):
            raise Tac3DDecodeError("bad_fields", f"field {brief(name)} has shape {value.shape}, expected "
                                   f"({want_rows if want_rows is not None else 'N'}, 3)")
        if name in _PER_POINT_FIELDS:
            n_points = value.shape[0]
    return frame


def framing_problem(
    datagram: bytes, *, max_frame_datagrams: int = TAC3D_MAX_FRAME_DATAGRAMS
) -> tuple[str, str] | None:
    """What is wrong with a datagram's framing, as (:class:`Tac3DCounters` reason, detail), or None:
    shorter than its header, longer than 1400 bytes, an index beyond its count, more data datagrams
    announced than ``max_frame_datagrams``, or a data chunk of the wrong size."""
    size = len(datagram)
    if size < TAC3D_DATAGRAM_HEADER_BYTES:
        return "short", f"{size}-byte datagram"
    if size > TAC3D_MAX_DATAGRAM_BYTES:
        return "oversized", f"{size}-byte datagram (max {TAC3D_MAX_DATAGRAM_BYTES})"
    serial, n_data, index = TAC3D_DATAGRAM_HEADER.unpack_from(datagram)
    if index > n_data:
        return "bad_index", f"serial {serial}: index {index} > N {n_data}"
    if n_data > max_frame_datagrams:
        return "too_large", f"serial {serial}: N {n_data} > {max_frame_datagrams}"
    n_chunk = size - TAC3D_DATAGRAM_HEADER_BYTES
    if not n_chunk or (0 < index < n_data and n_chunk != TAC3D_CHUNK_BYTES):
        return "bad_chunk_size", (f"serial {serial}: chunk {index}/{n_data} has {n_chunk} bytes "
                                  f"(all but the last must be {TAC3D_CHUNK_BYTES})")
    return None


def screen_datagram(datagram: bytes, *, max_frame_datagrams: int = TAC3D_MAX_FRAME_DATAGRAMS) -> str | None:
    """Why ``datagram`` must not reach a less careful parser, as a :class:`Tac3DCounters` reason, or None.

    The vendor SDK's receive thread dies on one short datagram, an index beyond its count or a header
    whose SN is a list or a mapping, and its YAML reader expands aliases; this checks, in bounded time
    (about 0.1 ms for a header), the framing and, on a header datagram, that the YAML is bounded and
    holds a scalar SN and index (the SDK copes with the rest, and our decoder checks it all).
    """
    problem = framing_problem(datagram, max_frame_datagrams=max_frame_datagrams)
    if problem is not None:
        return problem[0]
    if TAC3D_DATAGRAM_HEADER.unpack_from(datagram)[2] == 0:
        chunk = datagram[TAC3D_DATAGRAM_HEADER_BYTES:]
        try:
            kinds = scan_yaml(bytes(chunk).decode("ascii"), "header", max_bytes=TAC3D_CHUNK_BYTES,
                              max_depth=_HEADER_MAX_DEPTH, max_nodes=_HEADER_MAX_NODES)
        except (UnicodeDecodeError, TwinConfigError):
            return "bad_yaml"
        if kinds.get("SN") != "scalar" or kinds.get("index") != "scalar":
            return "bad_header"  # the SDK indexes a dict by SN: a list or mapping there kills it
    return None


# --------------------------------------------------------------------------------------------- reassemble


@dataclass
class Tac3DCounters:
    """What a :class:`Tac3DReassembler` saw. Every field after ``initializing`` is a rejection reason."""

    datagrams: int = 0  #: datagrams fed
    frames: int = 0  #: frames delivered
    initializing: int = 0  #: complete frames dropped because InitializeProgress != 100 (as the SDK does)
    short: int = 0  #: datagram shorter than the 8-byte header
    oversized: int = 0  #: datagram longer than 1400 bytes
    bad_index: int = 0  #: datagram index > N
    bad_chunk_size: int = 0  #: a data chunk other than the last is not 1392 bytes, or a chunk is empty
    inconsistent: int = 0  #: N differs from earlier datagrams of the same serial
    duplicate: int = 0  #: a datagram index already held for this serial
    late: int = 0  #: a datagram of a frame already delivered, rejected or timed out
    timeout: int = 0  #: partial frames dropped after partial_timeout_s
    evicted: int = 0  #: partial frames dropped because max_pending_frames were pending
    bad_yaml: int = 0  #: header not ASCII or not YAML
    bad_header: int = 0  #: YAML but SN/index/timestamp/msg/data missing or mistyped
    bad_fields: int = 0  #: a field outside the payload, of the wrong size or shape, or a required one missing
    unknown_sn: int = 0  #: SN not among the expected ones
    non_finite: int = 0  #: NaN or inf in a field or the timestamp
    stale: int = 0  #: frame index not newer than the last one delivered for that SN (reordered frames)
    too_large: int = 0  #: a datagram announcing more than max_frame_datagrams data datagrams
    foreign_source: int = 0  #: a frame of an SN whose frames come from another address (see source pinning)

    @property
    def rejected(self) -> int:
        """All rejections (datagrams and frames) together."""
        return sum(getattr(self, reason) for reason in REJECTION_REASONS)

    def copy(self) -> Tac3DCounters:
        return Tac3DCounters(**{f.name: getattr(self, f.name) for f in fields(self)})


#: the most distinct unexpected SNs a reassembler names (the first ones seen)
MAX_REJECTED_SNS = 8

#: The :class:`Tac3DCounters` fields that count rejections.
REJECTION_REASONS = tuple(f.name for f in fields(Tac3DCounters))[3:]


@dataclass
class _Partial:
    first_s: float
    n_data: int
    parts: list[bytes | None]
    have: int = 0


class Tac3DReassembler:
    """Turns datagrams into frames. Not thread-safe: feed it from one thread.

    ``feed(datagram, addr, recv_time_s)`` returns the completed frame (the SDK's dict) or None. Times are
    on one clock of your choice (the receiver uses ``time.monotonic()``); ``recvTimestamp`` is
    ``recv_time_s - start_time_s`` as in the SDK (s since the receiver started). Options:

    * ``expected_sns``: frames from other SNs are rejected (``unknown_sn``); None accepts any;
    * ``partial_timeout_s``: partial frames older than this (since their first datagram) are dropped;
    * ``max_pending_frames``: partial frames held at once; the oldest is evicted beyond it;
    * ``stale_window_frames``: a frame whose index is at most this many behind the newest delivered for its
      SN is stale (reordered); a larger step back is taken as a restarted core and accepted;
    * ``required_fields``: matrices a frame must carry;
    * ``max_frame_datagrams``: a frame announcing more data datagrams is refused at its first datagram, so
      a sender cannot make the reassembler hold gigabytes of partial frames;
    * ``source_silence_s``: source pinning. Each SN is pinned to the address its first delivered frame came
      from; frames of that SN from any other address are rejected (``foreign_source``) until the pinned
      source has been silent this long (a restarted sensor core may send from a new port). The default,
      0.5 s, is longer than the real backend's watchdog hold (0.2 s), so a new source can only take over
      a sensor whose silence has already stopped the gripper. None turns pinning off. A frame fed
      without an address is not pinned.
    """

    def __init__(
        self,
        *,
        expected_sns: Iterable[str] | None = None,
        partial_timeout_s: float = 1.0,
        max_pending_frames: int = 32,
        stale_window_frames: int = 64,
        required_fields: Iterable[str] = TAC3D_REQUIRED_FIELDS,
        start_time_s: float | None = None,
        max_frame_datagrams: int = TAC3D_MAX_FRAME_DATAGRAMS,
        source_silence_s: float | None = 0.5,
    ) -> None:
        if not partial_timeout_s > 0:
            raise ValueError(f"partial_timeout_s must be > 0, got {brief(partial_timeout_s)}")
        if max_pending_frames < 1:
            raise ValueError(f"max_pending_frames must be >= 1, got {brief(max_pending_frames)}")
        self.expected_sns = None if expected_sns is None else frozenset(expected_sns)
        self.partial_timeout_s = float(partial_timeout_s)
        self.max_pending_frames = int(max_pending_frames)
        self.stale_window_frames = int(stale_window_frames)
        self.required_fields = tuple(required_fields)
        self.start_time_s = time.monotonic() if start_time_s is None else float(start_time_s)
        self.counters = Tac3DCounters()
        #: frames rejected per unexpected SN (at most MAX_REJECTED_SNS of them, each name bounded), so
        #: that "no frame from AD2-0065L" can say which sensors did send
        self.rejected_sns: dict[str, int] = {}
        self._pending: OrderedDict[int, _Partial] = OrderedDict()
        self._finished: OrderedDict[int, float] = OrderedDict()  # serial -> time it was finished
        self._last_index: OrderedDict[str, int] = OrderedDict()  # SN -> newest index delivered
        self.max_frame_datagrams = int(max_frame_datagrams)
        self.source_silence_s = None if source_silence_s is None else float(source_silence_s)
        self._sources: dict[str, tuple[Any, float]] = {}  # SN -> (pinned address, its last frame's time)

    @property
    def pending_frames(self) -> int:
        """Partial frames held now."""
        return len(self._pending)

    def _reject(self, reason: str, detail: str, addr: Any) -> None:
        n = getattr(self.counters, reason) + 1
        setattr(self.counters, reason, n)
        # log-scale warnings (1st, 10th, 100th, ...): a flood of bad input must not flood the log
        level = logging.WARNING if n == 10 ** int(math.log10(n)) else logging.DEBUG
        logger.log(level, "Tac3D: rejected (%s, #%d) from %s: %s", reason, n, addr, detail)

    def _finish(self, serial: int, now_s: float) -> None:
        self._pending.pop(serial, None)
        self._finished[serial] = now_s
        self._finished.move_to_end(serial)
        while len(self._finished) > 4 * self.max_pending_frames:
            self._finished.popitem(last=False)

    def expire(self, now_s: float) -> None:
        """Drop partial frames older than ``partial_timeout_s``; forget finished serials as old."""
        while self._pending:
            serial, part = next(iter(self._pending.items()))
            if now_s - part.first_s <= self.partial_timeout_s:
                break
            self._pending.popitem(last=False)
            self._reject("timeout", f"serial {serial}: {part.have}/{part.n_data + 1} datagrams after "
                         f"{now_s - part.first_s:.3f} s", None)
            self._finished[serial] = now_s
        while self._finished:
            serial, t = next(iter(self._finished.items()))
            if now_s - t <= self.partial_timeout_s:
                break
            self._finished.popitem(last=False)

    def feed(
        self, datagram: bytes, addr: Any = None, recv_time_s: float | None = None
    ) -> dict[str, Any] | None:
        """Take one datagram; return the frame it completes, or None. Never raises on bad input."""
        now_s = time.monotonic() if recv_time_s is None else float(recv_time_s)
        self.counters.datagrams += 1
        self.expire(now_s)
        problem = framing_problem(datagram, max_frame_datagrams=self.max_frame_datagrams)
        if problem is not None:
            self._reject(*problem, addr)
            return None
        serial, n_data, index = TAC3D_DATAGRAM_HEADER.unpack_from(datagram)
        chunk = bytes(datagram[TAC3D_DATAGRAM_HEADER_BYTES:])
        if serial in self._finished:
            self._reject("late", f"serial {serial} (index {index}) is already finished", addr)
            return None
        part = self._pending.get(serial)
        if part is None:
            if len(self._pending) >= self.max_pending_frames:
                old_serial, old = self._pending.popitem(last=False)
                self._finished[old_serial] = now_s
                self._reject("evicted", f"serial {old_serial}: {old.have}/{old.n_data + 1} datagrams", addr)
            part = _Partial(first_s=now_s, n_data=n_data, parts=[None] * (n_data + 1))
            self._pending[serial] = part
        elif part.n_data != n_data:
            self._reject("inconsistent", f"serial {serial}: N {n_data} != {part.n_data}", addr)
            return None
        if part.parts[index] is not None:
            self._reject("duplicate", f"serial {serial}: index {index} again", addr)
            return None
        part.parts[index] = chunk
        part.have += 1
        if part.have < n_data + 1:
            return None

        self._finish(serial, now_s)
        header = part.parts[0] or b""  # every slot is filled here
        try:
            frame = decode_tac3d_frame(header, b"".join(c for c in part.parts[1:] if c is not None),
                                       recv_timestamp_s=now_s - self.start_time_s,
                                       required_fields=self.required_fields, expected_sns=self.expected_sns)
        except Tac3DDecodeError as e:
            self._reject(e.reason, f"serial {serial}: {e}", addr)
            if e.sn is not None:
                name = brief(e.sn, limit=40, quote=False)
                if name in self.rejected_sns or len(self.rejected_sns) < MAX_REJECTED_SNS:
                    self.rejected_sns[name] = self.rejected_sns.get(name, 0) + 1
            return None
        except Exception as e:  # never let bad network input escape
            self._reject("bad_fields", f"serial {serial}: {type(e).__name__}: {e}", addr)
            return None

        sn, index = frame["SN"], frame["index"]
        if self.source_silence_s is not None and addr is not None:
            pinned = self._sources.get(sn)
            if pinned is not None and pinned[0] != addr and now_s - pinned[1] <= self.source_silence_s:
                self._reject("foreign_source", f"{brief(sn)} frame from {brief(addr)}; its frames come from "
                             f"{brief(pinned[0])}", addr)
                return None
        last = self._last_index.get(sn)
        if last is not None and last - self.stale_window_frames <= index <= last:
            self._reject("stale", f"{sn} frame {index} arrived after frame {last}", addr)
            return None
        progress = frame.get(INITIALIZE_PROGRESS)
        if progress is not None and progress != 100:
            self.counters.initializing += 1
            logger.debug("Tac3D %s initializing: %s %%", sn, progress)
            return None
        if frame["message"]:
            logger.info("[%s] %s", sn, frame["message"])
        self._last_index[sn] = index
        self._last_index.move_to_end(sn)
        if len(self._last_index) > 256:  # bounded even if garbage SNs pour in
            forgotten, _ = self._last_index.popitem(last=False)
            self._sources.pop(forgotten, None)
        if addr is not None:
            self._sources[sn] = (addr, now_s)
        self.counters.frames += 1
        return frame
