"""Numpy arrays and Tac3D frames to JSON-ready values and back, bit-exact."""

from __future__ import annotations

import base64
import math
from collections.abc import Mapping
from dataclasses import asdict, is_dataclass
from typing import Any

import numpy as np

from twin.errors import TwinError

__all__ = ["RecordingError", "clean", "decode_array", "decode_frame", "encode_array", "frame_message"]


class RecordingError(TwinError):
    """A recording that cannot be written (bad path, no space) or read (not MCAP, unreadable)."""


def encode_array(a: Any) -> dict[str, Any]:
    """A numpy array as ``{shape, dtype, data}`` with base64 of its little-endian bytes."""
    arr = np.asarray(a)
    dt = arr.dtype.newbyteorder("<") if arr.dtype.byteorder not in ("<", "|", "=") else arr.dtype
    if dt.byteorder == "=":
        dt = dt.newbyteorder("<")
    data = np.ascontiguousarray(arr, dtype=dt).tobytes()
    return {"shape": list(arr.shape), "dtype": dt.str, "data": base64.b64encode(data).decode("ascii")}


def decode_array(d: Mapping[str, Any]) -> np.ndarray:
    """Inverse of :func:`encode_array` (a writable native-order copy)."""
    raw = base64.b64decode(d["data"])
    arr = np.frombuffer(raw, dtype=np.dtype(d["dtype"])).reshape(tuple(d["shape"]))
    return arr.astype(arr.dtype.newbyteorder("="), copy=True)


def clean(x: Any) -> Any:
    """JSON-ready: numpy scalars to Python, tuples to lists, NaN and inf to None (JSON has neither), bytes
    to base64."""
    if isinstance(x, bool) or x is None or isinstance(x, str | int):
        return x
    if isinstance(x, float):
        return x if math.isfinite(x) else None
    if isinstance(x, Mapping):
        return {str(k): clean(v) for k, v in x.items()}
    if isinstance(x, list | tuple):
        if all(type(v) is float for v in x):  # the common case, without a call per element
            return [v if math.isfinite(v) else None for v in x]
        return [clean(v) for v in x]
    if isinstance(x, bytes | bytearray):
        return base64.b64encode(x).decode("ascii")  # as JSON schemas' contentEncoding base64
    if isinstance(x, np.ndarray):
        if x.dtype.kind == "f":
            a = x.astype(np.float64, copy=False)
            return a.tolist() if np.isfinite(a).all() else clean(a.tolist())
        return clean(x.tolist())
    if isinstance(x, np.generic):
        return clean(x.item())
    if hasattr(x, "value") and isinstance(getattr(x, "value", None), str):  # an Enum
        return x.value
    if is_dataclass(x) and not isinstance(x, type):
        return clean(asdict(x))
    return str(x)


def frame_message(frame: Mapping[str, Any], sensor: int, fresh: bool | None) -> dict[str, Any]:
    arrays: dict[str, Any] = {}
    extra: dict[str, Any] = {}
    for k, v in frame.items():
        if isinstance(v, np.ndarray):
            arrays[k] = encode_array(v)
        elif k not in ("SN", "index", "sendTimestamp", "recvTimestamp", "message"):
            extra[k] = clean(v)
    msg: dict[str, Any] = {
        "sensor": sensor,
        "fresh": fresh,
        "SN": str(frame.get("SN", "")),
        "index": int(frame.get("index", -1)),
        "sendTimestamp": clean(frame.get("sendTimestamp")),
        "recvTimestamp": clean(frame.get("recvTimestamp")),
        "message": str(frame.get("message", "")),
        "arrays": arrays,
        "extra": extra,
        "keys": list(frame.keys()),
    }
    for src, dst in (
        ("3D_ResultantForce", "resultant_force_n"),
        ("3D_ResultantMoment", "resultant_moment_nmm"),
    ):
        if src in frame:
            msg[dst] = clean(np.asarray(frame[src], dtype=np.float64).reshape(-1))
    return msg


def decode_frame(msg: Mapping[str, Any]) -> dict[str, Any]:
    """The Tac3D frame dict of a /tactile/* message, arrays bit-exact, keys in the recorded order."""
    values: dict[str, Any] = {
        "SN": msg["SN"],
        "index": msg["index"],
        "sendTimestamp": msg.get("sendTimestamp"),
        "recvTimestamp": msg.get("recvTimestamp"),
        "message": msg.get("message", ""),
    }
    values.update(msg.get("extra", {}))
    for k, v in msg.get("arrays", {}).items():
        values[k] = v.copy() if isinstance(v, np.ndarray) else decode_array(v)
    keys = msg.get("keys") or list(values)
    return {k: values[k] for k in keys if k in values}

