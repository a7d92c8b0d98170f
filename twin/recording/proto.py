"""The recording's binary channels: protobuf messages with their schema (a ``FileDescriptorSet``) in the
file, which Foxglove-compatible viewers and any protobuf library decode without a plug-in.

* ``gentle_grasp.TactileFrame`` (``/tactile/left``, ``/tactile/right``): one Tac3D frame, every array as
  its raw little-endian bytes with shape and dtype. A float64 array is stored as ``<f4`` when float32 holds
  its values exactly (the backends hand the loop frames at float32 precision:
  :func:`twin.backend.at_sensor_precision`), else as it is. An array
  equal to the one the same sensor sent in the previous message of the same chunk is written as
  ``unchanged`` without data (the static per-sensor arrays, such as the normals of an undeformed pad); the
  writer starts every chunk afresh, so each chunk decodes on its own.
* ``foxglove.PointCloud`` (``/tactile/*/field``): Foxglove's own schema, from ``foxglove_schemas_protobuf``.

:class:`TactileDecoder` returns the same dict as the JSON encoding of the channel that older recordings
hold (see :mod:`twin.recording.codec`), with arrays as numpy arrays, so a replay reads both alike.
"""

from __future__ import annotations

import json
import math
from collections.abc import Mapping
from typing import Any

import numpy as np
from foxglove_schemas_protobuf.PackedElementField_pb2 import PackedElementField
from foxglove_schemas_protobuf.PointCloud_pb2 import PointCloud
from foxglove_schemas_protobuf.Pose_pb2 import Pose
from foxglove_schemas_protobuf.Quaternion_pb2 import Quaternion
from foxglove_schemas_protobuf.Vector3_pb2 import Vector3
from google.protobuf import descriptor_pb2, descriptor_pool, message_factory
from google.protobuf.descriptor import FileDescriptor
from google.protobuf.timestamp_pb2 import Timestamp

from twin.backend import TACTILE_RESOLUTION
from twin.recording.codec import RecordingError, clean

__all__ = [
    "PROTO_SCHEMAS",
    "TACTILE_SCHEMA",
    "TactileDecoder",
    "TactileEncoder",
    "file_descriptor_set",
    "point_cloud_message",
]

TACTILE_SCHEMA = "gentle_grasp.TactileFrame"
_FRESH = {None: 0, True: 1, False: 2}
_FRESH_BACK = {0: None, 1: True, 2: False}


def _tactile_file() -> descriptor_pb2.FileDescriptorProto:
    f = descriptor_pb2.FileDescriptorProto(name="gentle_grasp/TactileFrame.proto", package="gentle_grasp",
                                           syntax="proto3")  # fmt: skip
    T = descriptor_pb2.FieldDescriptorProto
    scalar = {"u64": T.TYPE_UINT64, "i64": T.TYPE_INT64, "s64": T.TYPE_SINT64, "u32": T.TYPE_UINT32,
              "f64": T.TYPE_DOUBLE, "str": T.TYPE_STRING, "bytes": T.TYPE_BYTES, "bool": T.TYPE_BOOL,
              "enum": T.TYPE_ENUM}  # fmt: skip

    def add(msg: descriptor_pb2.DescriptorProto, name: str, number: int, kind: str, *, repeated: bool = False,
            type_name: str = "") -> None:  # fmt: skip
        fd = msg.field.add(name=name, number=number, type=scalar.get(kind, T.TYPE_MESSAGE),
                           label=T.LABEL_REPEATED if repeated else T.LABEL_OPTIONAL)  # fmt: skip
        if type_name:
            fd.type_name = type_name

    fresh = f.enum_type.add(name="Fresh")
    for i, n in enumerate(("FRESH_UNKNOWN", "FRESH", "STALE")):
        fresh.value.add(name=n, number=i)
    arr = f.message_type.add(name="Array")
    add(arr, "name", 1, "str")
    add(arr, "shape", 2, "u32", repeated=True)
    add(arr, "dtype", 3, "str")  # the array's numpy dtype, little-endian: <f8, <i4, ...
    add(arr, "data", 4, "bytes")  # row-major, in stored_dtype if it is set, else in dtype
    add(arr, "unchanged", 5, "bool")  # the same as this sensor's previous message in the chunk: no data
    add(arr, "stored_dtype", 6, "str")  # <f4 for a <f8 array that float32 holds exactly
    # or the array as integers times scale (packed zigzag varints), each minus the same sensor's previous
    # codes of the array in the chunk if delta
    add(arr, "codes", 7, "s64", repeated=True)
    add(arr, "scale", 8, "f64")
    add(arr, "delta", 9, "bool")
    m = f.message_type.add(name="TactileFrame")
    for number, (name, kind) in enumerate(
        (("tick", "u64"), ("time_s", "f64"), ("wall_s", "f64"), ("obs_time_s", "f64"), ("sensor", "u32"),
         ("SN", "str"), ("index", "i64"), ("sendTimestamp", "f64"), ("recvTimestamp", "f64"),
         ("message", "str")),
        start=1,
    ):  # fmt: skip
        add(m, name, number, kind)
    add(m, "fresh", 11, "enum", type_name=".gentle_grasp.Fresh")
    add(m, "resultant_force_n", 12, "f64", repeated=True)
    add(m, "resultant_moment_nmm", 13, "f64", repeated=True)
    add(m, "arrays", 14, "msg", repeated=True, type_name=".gentle_grasp.Array")
    add(m, "extra_json", 15, "str")  # any other scalar keys of the frame, as a JSON object
    add(m, "keys", 16, "str", repeated=True)  # the frame's keys in order
    return f


_POOL = descriptor_pool.DescriptorPool()
_TACTILE_FILE = _POOL.Add(_tactile_file())
TactileFrame = message_factory.GetMessageClass(_POOL.FindMessageTypeByName(TACTILE_SCHEMA))


def file_descriptor_set(file: FileDescriptor) -> bytes:
    """A ``FileDescriptorSet`` of ``file`` and everything it imports (the MCAP schema data of protobuf)."""
    out = descriptor_pb2.FileDescriptorSet()
    seen: set[str] = set()

    def visit(fd: FileDescriptor) -> None:
        if fd.name in seen:
            return
        seen.add(fd.name)
        for dep in fd.dependencies:
            visit(dep)
        fd.CopyToProto(out.file.add())

    visit(file)
    return out.SerializeToString()


FOXGLOVE_CLASSES = {"foxglove.PointCloud": PointCloud}
#: schema name -> (message class, FileDescriptorSet bytes) of every protobuf channel
PROTO_SCHEMAS: dict[str, tuple[Any, bytes]] = {
    TACTILE_SCHEMA: (TactileFrame, file_descriptor_set(_TACTILE_FILE)),
    **{name: (cls, file_descriptor_set(cls.DESCRIPTOR.file)) for name, cls in FOXGLOVE_CLASSES.items()},
}


def point_cloud_message(body: Mapping[str, Any]) -> bytes:
    """A ``foxglove.PointCloud`` of :func:`twin.recording.foxglove.foxglove_messages`' dict (``data`` as
    bytes), serialized."""
    pose = body["pose"]
    return PointCloud(
        timestamp=Timestamp(seconds=int(body["timestamp"]["sec"]), nanos=int(body["timestamp"]["nsec"])),
        frame_id=body["frame_id"],
        pose=Pose(position=Vector3(**pose["position"]), orientation=Quaternion(**pose["orientation"])),
        point_stride=int(body["point_stride"]),
        fields=[
            PackedElementField(name=f["name"], offset=f["offset"], type=f["type"]) for f in body["fields"]
        ],
        data=bytes(body["data"]),
    ).SerializeToString()


def _nan_for_none(v: Any) -> float:
    return math.nan if v is None else float(v)


class TactileEncoder:
    """Tac3D frames to ``gentle_grasp.TactileFrame`` bytes; with ``dedup``, remembering each sensor's last
    arrays to write unchanged ones without data (:meth:`restart` forgets them, at a chunk's start)."""

    def __init__(self, *, dedup: bool = True) -> None:
        self.dedup = dedup
        self._last: dict[tuple[int, str], np.ndarray] = {}
        self._codes: dict[tuple[int, str], np.ndarray] = {}

    def restart(self) -> None:
        self._last.clear()
        self._codes.clear()

    def encode(self, frame: Mapping[str, Any], *, sensor: int, fresh: bool | None, common: Mapping[str, Any],
               obs_time_s: float) -> bytes:  # fmt: skip
        m = TactileFrame(tick=int(common["tick"]), time_s=float(common["time_s"]),
                         wall_s=float(common["wall_s"]),
                         obs_time_s=float(obs_time_s), sensor=sensor, fresh=_FRESH[fresh],
                         SN=str(frame.get("SN", "")), index=int(frame.get("index", -1)),
                         sendTimestamp=_nan_for_none(clean(frame.get("sendTimestamp"))),
                         recvTimestamp=_nan_for_none(clean(frame.get("recvTimestamp"))),
                         message=str(frame.get("message", "")))  # fmt: skip
        extra: dict[str, Any] = {}
        for k, v in frame.items():
            if isinstance(v, np.ndarray):
                self._array(m.arrays.add(name=k), sensor, k, v)
            elif k not in ("SN", "index", "sendTimestamp", "recvTimestamp", "message"):
                extra[k] = clean(v)
        if extra:
            m.extra_json = json.dumps(extra, allow_nan=False, separators=(",", ":"))
        m.keys.extend(str(k) for k in frame)
        for src, dst in (("3D_ResultantForce", m.resultant_force_n),
                         ("3D_ResultantMoment", m.resultant_moment_nmm)):  # fmt: skip
            if src in frame:
                dst.extend(np.asarray(frame[src], dtype=np.float64).reshape(-1).tolist())
        return m.SerializeToString()

    def _array(self, out: Any, sensor: int, name: str, a: np.ndarray) -> None:
        out.shape.extend(a.shape)
        own = _little_endian(a.dtype)
        out.dtype = own.str
        key = (sensor, name)
        if self.dedup:
            last = self._last.get(key)
            if last is not None and last.dtype == a.dtype and np.array_equal(last, a):  # same shape too
                out.unchanged = True
                return
            self._last[key] = a.copy()
        q = TACTILE_RESOLUTION.get(name)
        if q is not None and own == np.float64 and a.size:
            with np.errstate(invalid="ignore", over="ignore"):
                k = np.rint(a / q)
            # on the grid: the integers give the array back bit for bit (signed zeros and all)
            if np.all(np.abs(k) < 2.0**53) and (k.astype(np.int64).astype(np.float64) * q).tobytes() == (
                np.ascontiguousarray(a).tobytes()
            ):
                codes = k.astype(np.int64)
                prev = self._codes.get(key) if self.dedup else None
                self._codes[key] = codes
                if prev is not None and prev.shape == codes.shape:
                    out.delta = True
                    codes = codes - prev
                out.scale = q
                out.codes.extend(codes.ravel().tolist())
                return
        self._codes.pop(key, None)
        stored = own
        if own == np.float64 and a.size and np.array_equal(a.astype(np.float32).astype(np.float64), a,
                                                           equal_nan=True):  # fmt: skip
            stored = np.dtype("<f4")
            out.stored_dtype = stored.str
        out.data = np.ascontiguousarray(a, dtype=stored).tobytes()


def _little_endian(dt: np.dtype) -> np.dtype:
    return dt.newbyteorder("<") if dt.byteorder in (">", "=") and dt.itemsize > 1 else dt


class TactileDecoder:
    """``gentle_grasp.TactileFrame`` bytes to the JSON channel's dict (arrays as numpy), resolving unchanged
    arrays from the same sensor's previous message; :meth:`restart` at a chunk's start."""

    def __init__(self) -> None:
        self._last: dict[tuple[int, str], np.ndarray] = {}
        self._codes: dict[tuple[int, str], np.ndarray] = {}

    def restart(self) -> None:
        self._last.clear()
        self._codes.clear()

    def decode(self, data: bytes) -> dict[str, Any]:
        m = TactileFrame.FromString(data)
        arrays: dict[str, Any] = {}
        for a in m.arrays:
            key = (m.sensor, a.name)
            shape = tuple(a.shape)
            if a.unchanged:
                last = self._last.get(key)
                if last is None or last.shape != shape:
                    raise RecordingError(f"tactile array {a.name[:40]!r} unchanged with nothing before it")
                arrays[a.name] = last.copy()
                continue
            own = np.dtype(a.dtype)
            if a.scale:
                codes = np.array(a.codes, dtype=np.int64)
                if codes.size != math.prod(shape):
                    raise RecordingError(f"tactile array {a.name[:40]!r}: {codes.size} codes, shape {shape}")
                codes = codes.reshape(shape)
                if a.delta:
                    prev = self._codes.get(key)
                    if prev is None or prev.shape != shape:
                        raise RecordingError(f"tactile array {a.name[:40]!r}: a delta with nothing before it")
                    codes = codes + prev
                self._codes[key] = codes
                arr = (codes.astype(np.float64) * a.scale).astype(own.newbyteorder("="), copy=False)
            else:
                self._codes.pop(key, None)
                stored = np.dtype(a.stored_dtype) if a.stored_dtype else own
                if stored.itemsize == 0 or len(a.data) != stored.itemsize * math.prod(shape):
                    raise RecordingError(f"tactile array {a.name[:40]!r}: {len(a.data)} bytes, shape {shape}")
                arr = np.frombuffer(a.data, dtype=stored).reshape(shape)
                arr = arr.astype(own.newbyteorder("="), copy=True)
            self._last[key] = arr
            arrays[a.name] = arr.copy()
        msg: dict[str, Any] = {
            "tick": m.tick, "time_s": m.time_s, "wall_s": m.wall_s, "obs_time_s": m.obs_time_s,
            "sensor": m.sensor, "fresh": _FRESH_BACK.get(m.fresh), "SN": m.SN, "index": m.index,
            "sendTimestamp": None if math.isnan(m.sendTimestamp) else m.sendTimestamp,
            "recvTimestamp": None if math.isnan(m.recvTimestamp) else m.recvTimestamp,
            "message": m.message, "arrays": arrays,
            "extra": json.loads(m.extra_json) if m.extra_json else {}, "keys": list(m.keys),
        }  # fmt: skip
        if len(m.resultant_force_n):
            msg["resultant_force_n"] = list(m.resultant_force_n)
        if len(m.resultant_moment_nmm):
            msg["resultant_moment_nmm"] = list(m.resultant_moment_nmm)
        return msg
