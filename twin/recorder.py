"""Recording the loop to MCAP: one runner sink that writes every tick, and a reader that also
reads a file whose writer was killed.

``Recorder(path)`` is a :class:`~twin.runner.Snapshot` sink. Every tick it writes the tactile
frames, the gripper and arm state, the contact metrics, the estimate (with its histogram), the
gripper command, the controller's state and, on the twin, the ground truth, each on its own
channel with a declared JSON schema (message encoding ``json``, schema encoding
``jsonschema``: what Foxglove reads without plug-ins). Log and publish times are the run's time
in ns (``Snapshot.time_s``); each message also carries ``tick`` and ``wall_s``. The channels and
schemas are listed in :data:`SCHEMAS` and in docs/recording.md.

The tactile arrays (``3D_Positions`` ... ``3D_ResultantMoment``, float64) are stored as
base64 of their little-endian bytes with ``shape`` and ``dtype`` beside them, so a replay
returns them bit for bit and a 400 x 3 array costs 12.8 kB (and 10 us) instead of 15-29 kB
(and 0.7 ms) of decimal text; the resultant force and moment are also written as plain numbers for plotting.

Durability: the recorder cuts a chunk (compressed, CRC'd) at a tick boundary once
``chunk_size`` bytes are pending or ``flush_interval_s`` of wall time has passed, and flushes
the file; a process killed mid-run leaves a file that :func:`iter_messages` reads up to the
last complete chunk (whole ticks only). An unwritable path or too little free space is a
:class:`RecordingError` at construction; a write that fails mid-run (disk full) is counted and
logged, recording stops, and the control loop goes on.
"""

from __future__ import annotations

import base64
import contextlib
import json
import logging
import math
import os
import time
from collections.abc import Iterator, Mapping
from dataclasses import asdict, dataclass, field, is_dataclass
from pathlib import Path
from typing import Any, BinaryIO

import numpy as np

from twin.errors import TwinError, brief

__all__ = [
    "SCHEMAS",
    "TACTILE_TOPICS",
    "Recorder",
    "Recording",
    "RecordingError",
    "decode_array",
    "decode_frame",
    "encode_array",
    "iter_messages",
    "read_recording",
]

log = logging.getLogger(__name__)

#: Topics of the tactile sensors, in the backend's sensor order (more sensors: /tactile/2, ...).
TACTILE_TOPICS = ("/tactile/left", "/tactile/right")
PROFILE = ""  # no ROS profile: plain JSON messages
LIBRARY = "gentle-grasp twin.recorder"
_DEFAULT_CHUNK = 1 << 20  # 1 MiB, about 4 ticks of two full Tac3D frames
_NEVER = 1 << 62  # the mcap writer's own chunk limit; we cut chunks at tick boundaries ourselves


class RecordingError(TwinError):
    """A recording that cannot be written (bad path, no space) or read (not MCAP, unreadable)."""


# -- schemas ------------------------------------------------------------------------------------------------
_NUM = {"type": "number"}
_NUM_OR_NULL = {"type": ["number", "null"]}
_INT = {"type": "integer"}
_BOOL = {"type": "boolean"}
_STR = {"type": "string"}


def _vec(n: int | None = None) -> dict[str, Any]:
    d: dict[str, Any] = {"type": "array", "items": _NUM}
    if n is not None:
        d["minItems"] = d["maxItems"] = n
    return d


_COMMON = {
    "tick": {**_INT, "description": "control tick, from 0"},
    "time_s": {**_NUM, "description": "run time [s] (the log time)"},
    "wall_s": {**_NUM, "description": "wall time since the run started [s]"},
}
_ARRAY = {
    "type": "object",
    "description": "a numpy array: base64 of its bytes in dtype (little-endian float64), row-major",
    "properties": {
        "shape": {"type": "array", "items": _INT},
        "dtype": _STR,
        "data": {"type": "string", "contentEncoding": "base64"},
    },
    "required": ["shape", "dtype", "data"],
}


def _obj(title: str, description: str, props: Mapping[str, Any], required: list[str]) -> dict[str, Any]:
    return {
        "$schema": "https://json-schema.org/draft/2020-12/schema",
        "title": title,
        "description": description,
        "type": "object",
        "properties": {**_COMMON, **props},
        "required": ["tick", "time_s", *required],
    }


_TACTILE = _obj(
    "gentle_grasp.TactileFrame",
    "One Tac3D frame as PyTac3D.Sensor.getFrame() returns it (units mm, N, N*mm; see docs/hardware.md).",
    {
        "sensor": {**_INT, "description": "sensor index in the backend's order (0 = left pad)"},
        "obs_time_s": {**_NUM, "description": "Observation.time_s (the backend's clock) [s]"},
        "fresh": {
            "type": ["boolean", "null"],
            "description": "Observation.tactile_fresh (null: not reported)",
        },
        "SN": _STR,
        "index": _INT,
        "sendTimestamp": _NUM,
        "recvTimestamp": _NUM,
        "message": _STR,
        "resultant_force_n": {**_vec(3), "description": "3D_ResultantForce as numbers, for plotting"},
        "resultant_moment_nmm": {**_vec(3), "description": "3D_ResultantMoment as numbers, for plotting"},
        "arrays": {
            "type": "object",
            "additionalProperties": _ARRAY,
            "description": "every array of the frame by its vendor key, bit-exact",
        },
        "extra": {"type": "object", "description": "any other scalar keys of the frame"},
        "keys": {"type": "array", "items": _STR, "description": "the frame's keys in order"},
    },
    ["sensor", "obs_time_s", "SN", "index", "arrays"],
)
_GRIPPER = _obj(
    "gentle_grasp.GripperState",
    "Robotiq 2F-85 status registers (0-255 / codes) and the opening [mm].",
    {"obs_time_s": _NUM, "POS": _INT, "PRE": _INT, "OBJ": _INT, "STA": _INT, "FLT": _INT, "width_mm": _NUM},
    ["obs_time_s", "POS", "PRE", "OBJ", "STA", "FLT", "width_mm"],
)
_ARM = _obj(
    "gentle_grasp.ArmState",
    "ur_rtde receive: TCP pose [m, rotation vector], TCP speed [m/s, rad/s], joints [rad].",
    {"obs_time_s": _NUM, "tcp_pose": _vec(6), "tcp_speed": _vec(6), "q": _vec(6), "timestamp_s": _NUM},
    ["obs_time_s", "tcp_pose", "tcp_speed", "q"],
)
_CONTACT = _obj(
    "gentle_grasp.GraspContact",
    "Contact metrics of a fresh frame pair (controllers.grasp_contact); absent on stale ticks.",
    {
        "in_contact": _BOOL,
        "normal_force_n": {**_NUM, "description": "grip force: mean F_n of the pads in contact [N]"},
        "max_normal_force_n": _NUM,
        "tangential_force_n": {**_NUM, "description": "F_t of the pad closest to slip [N]"},
        "sensors": {
            "type": "array",
            "items": {
                "type": "object",
                "properties": {"normal_force_n": _NUM, "tangential_force_n": _NUM, "in_contact": _BOOL},
            },
        },
    },
    ["in_contact", "normal_force_n", "tangential_force_n"],
)
_ESTIMATE = _obj(
    "gentle_grasp.Estimate",
    "The friction estimate after the tick (controllers.Estimate); from the first contact on.",
    {
        "mean": _NUM,
        "std": _NUM,
        "ci_low": {**_NUM, "description": "5 % quantile (90 % credible interval)"},
        "ci_high": {**_NUM, "description": "95 % quantile"},
        "ess": _NUM,
        "resampled": _BOOL,
        "updated": _BOOL,
        "histogram": {**_vec(), "description": "posterior mass per bin (sums to 1)"},
        "bin_edges": _vec(),
        "mu_control": {**_NUM, "description": "the mu the controller used this tick"},
    },
    ["mean", "std", "ci_low", "ci_high", "ess"],
)
_COMMAND = _obj(
    "gentle_grasp.Command",
    "What the runner wrote: the Robotiq request (and its width in mm), and the arm request if known.",
    {
        "gripper": {
            "type": "object",
            "properties": {"POS": _INT, "SPE": _INT, "FOR": _INT, "width_mm": _NUM},
        },
        "arm": {
            "type": ["object", "null"],
            "properties": {
                "kind": _STR,
                "target": _vec(),
                "speed": _NUM,
                "acceleration": _NUM,
                "time": _NUM,
                "lookahead_time": _NUM,
                "gain": _NUM,
            },
        },
    },
    ["gripper"],
)
_CONTROLLER = _obj(
    "gentle_grasp.Controller",
    "The grasp controller and sequencer state after the tick.",
    {
        "phase": _STR,
        "step_index": _INT,
        "cf": _NUM_OR_NULL,
        "cf_target": _NUM,
        "delta_cf": _NUM,
        "mu_used": _NUM,
        "mu_control": _NUM,
        "acting_sensor": {"type": ["integer", "null"]},
        "dx_mm": _NUM,
        "load_done": _BOOL,
        "events": {"type": "array", "items": _STR},
        "tick_compute_s": _NUM,
        "object_name": {"type": ["string", "null"]},
    },
    ["phase", "step_index", "cf", "cf_target", "delta_cf", "mu_used"],
)
_TRUTH = _obj(
    "gentle_grasp.GroundTruth",
    "Simulator ground truth (twin.sim.backend.GroundTruth); only recorded on the twin.",
    {
        "mu": _NUM,
        "mass_kg": _NUM,
        "slip_mm": _vec(),
        "stick_fraction": _vec(),
        "slip_load_fraction": _vec(),
        "normal_force_n": _vec(),
        "tangential_force_n": _vec(),
        "held": _BOOL,
        "dropped": _BOOL,
        "min_normal_force_n": _NUM,
        "object_pos_m": _vec(3),
        "object_lin_vel_m_s": _vec(3),
        "patch_force_on_object_n": _vec(3),
        "patch_force_on_pads_n": {"type": "array", "items": _vec(3), "minItems": 2, "maxItems": 2},
        "slip_points_force_n": _vec(2),
    },
    [],
)

#: topic -> JSON schema (its ``title`` is the MCAP schema name).
SCHEMAS: dict[str, dict[str, Any]] = {
    **{t: _TACTILE for t in TACTILE_TOPICS},
    "/gripper/state": _GRIPPER,
    "/arm/state": _ARM,
    "/contact": _CONTACT,
    "/estimate": _ESTIMATE,
    "/command": _COMMAND,
    "/controller": _CONTROLLER,
    "/ground_truth": _TRUTH,
}


# -- encoding -----------------------------------------------------------------------------------------------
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


def _clean(x: Any) -> Any:
    """JSON-ready: numpy scalars to Python, tuples to lists, NaN and inf to None (JSON has neither)."""
    if isinstance(x, bool) or x is None or isinstance(x, str | int):
        return x
    if isinstance(x, float):
        return x if math.isfinite(x) else None
    if isinstance(x, Mapping):
        return {str(k): _clean(v) for k, v in x.items()}
    if isinstance(x, list | tuple):
        return [_clean(v) for v in x]
    if isinstance(x, np.ndarray):
        return _clean(x.tolist())
    if isinstance(x, np.generic):
        return _clean(x.item())
    if hasattr(x, "value") and isinstance(getattr(x, "value", None), str):  # an Enum
        return x.value
    if is_dataclass(x) and not isinstance(x, type):
        return _clean(asdict(x))
    return str(x)


def _frame_message(frame: Mapping[str, Any], sensor: int, fresh: bool | None) -> dict[str, Any]:
    arrays: dict[str, Any] = {}
    extra: dict[str, Any] = {}
    for k, v in frame.items():
        if isinstance(v, np.ndarray):
            arrays[k] = encode_array(v)
        elif k not in ("SN", "index", "sendTimestamp", "recvTimestamp", "message"):
            extra[k] = _clean(v)
    msg: dict[str, Any] = {
        "sensor": sensor,
        "fresh": fresh,
        "SN": str(frame.get("SN", "")),
        "index": int(frame.get("index", -1)),
        "sendTimestamp": _clean(frame.get("sendTimestamp")),
        "recvTimestamp": _clean(frame.get("recvTimestamp")),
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
            msg[dst] = _clean(np.asarray(frame[src], dtype=np.float64).reshape(-1))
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
        values[k] = decode_array(v)
    keys = msg.get("keys") or list(values)
    return {k: values[k] for k in keys if k in values}


def tactile_topic(i: int) -> str:
    return TACTILE_TOPICS[i] if i < len(TACTILE_TOPICS) else f"/tactile/{i}"


def _tick_messages(snap: Any) -> list[tuple[str, dict[str, Any]]]:
    """The messages of one Snapshot, (topic, body) without the common fields."""
    obs = snap.observation
    out: list[tuple[str, dict[str, Any]]] = []
    fresh = tuple(obs.tactile_fresh) if obs.tactile_fresh else ()
    for i, frame in enumerate(obs.tactile):
        f = bool(fresh[i]) if i < len(fresh) else None
        out.append((tactile_topic(i), {**_frame_message(frame, i, f), "obs_time_s": float(obs.time_s)}))
    g = obs.gripper
    out.append(
        (
            "/gripper/state",
            {
                "obs_time_s": float(obs.time_s),
                "POS": int(g.POS),
                "PRE": int(g.PRE),
                "OBJ": int(g.OBJ),
                "STA": int(g.STA),
                "FLT": int(g.FLT),
                "width_mm": float(g.width_mm),
            },
        )
    )
    a = obs.arm
    out.append(
        (
            "/arm/state",
            {
                "obs_time_s": float(obs.time_s),
                "tcp_pose": _clean(a.tcp_pose),
                "tcp_speed": _clean(a.tcp_speed),
                "q": _clean(a.q),
                "timestamp_s": float(a.timestamp_s),
            },
        )
    )
    c = snap.contact
    if c is not None:
        out.append(
            (
                "/contact",
                {
                    "in_contact": bool(c.in_contact),
                    "normal_force_n": float(c.normal_force_n),
                    "max_normal_force_n": float(c.max_normal_force_n),
                    "tangential_force_n": float(c.tangential_force_n),
                    "sensors": [
                        {
                            "normal_force_n": float(s.normal_force_n),
                            "tangential_force_n": float(s.tangential_force_n),
                            "in_contact": bool(s.in_contact),
                        }
                        for s in c.sensors
                    ],
                },
            )
        )
    e = snap.estimate
    if e is not None:
        out.append(
            (
                "/estimate",
                {
                    "mean": float(e.mean),
                    "std": float(e.std),
                    "ci_low": float(e.ci_low),
                    "ci_high": float(e.ci_high),
                    "ess": float(e.ess),
                    "resampled": bool(e.resampled),
                    "updated": bool(e.updated),
                    "histogram": _clean(e.histogram),
                    "bin_edges": _clean(e.bin_edges),
                    "mu_control": float(snap.mu_control),
                },
            )
        )
    o = snap.output
    cmd: dict[str, Any] = {
        "gripper": {
            "POS": int(o.command.position),
            "SPE": int(o.command.speed),
            "FOR": int(o.command.force),
            "width_mm": float(o.command.width_mm),
        },
        "arm": None,
    }
    full = getattr(snap, "command", None)  # the Command written, if the runner passes it along
    arm = getattr(full, "arm", None)
    if arm is not None:
        cmd["arm"] = {
            "kind": arm.kind,
            "target": list(arm.target),
            "speed": arm.speed,
            "acceleration": arm.acceleration,
            "time": arm.time,
            "lookahead_time": arm.lookahead_time,
            "gain": arm.gain,
        }
    out.append(("/command", cmd))
    out.append(
        (
            "/controller",
            {
                "phase": str(snap.phase),
                "step_index": int(snap.step_index),
                "cf": o.cf,
                "cf_target": snap.cf_target,
                "delta_cf": snap.delta_cf,
                "mu_used": o.mu_used,
                "mu_control": snap.mu_control,
                "acting_sensor": o.acting_sensor,
                "dx_mm": o.dx_mm,
                "load_done": bool(o.load_done),
                "events": list(snap.events),
                "tick_compute_s": snap.tick_compute_s,
                "object_name": snap.object_name,
            },
        )
    )
    if snap.truth is not None:
        t = snap.truth
        out.append(("/ground_truth", asdict(t) if is_dataclass(t) and not isinstance(t, type) else dict(t)))
    return out


# -- the sink -----------------------------------------------------------------------------------------------
def _open_output(path: Path) -> BinaryIO:
    return open(path, "wb")


class Recorder:
    """A runner sink writing every tick to an MCAP file; see the module docstring.

    Args:
        path: the .mcap file (created or overwritten; its directory must exist).
        chunk_size: cut a chunk once this many message bytes are pending [bytes].
        flush_interval_s: ... or once this much wall time passed since the last cut [s].
        compression: ``zstd``, ``lz4`` or ``none``.
        metadata: run metadata (scenario, seed, estimator, ...), written as the MCAP metadata ``run``.
        min_free_bytes: refuse to start with less free space than this on the file's disk.
        fsync: also fsync at every chunk (survives power loss, not just a killed process).
    """

    def __init__(
        self,
        path: str | os.PathLike[str],
        *,
        chunk_size: int = _DEFAULT_CHUNK,
        flush_interval_s: float = 1.0,
        compression: str = "zstd",
        metadata: Mapping[str, Any] | None = None,
        min_free_bytes: int = 64 << 20,
        fsync: bool = False,
    ) -> None:
        from mcap.writer import CompressionType, Writer

        self.path = Path(path)
        self.chunk_size = int(chunk_size)
        self.flush_interval_s = float(flush_interval_s)
        self.fsync = fsync
        kinds = {"zstd": CompressionType.ZSTD, "lz4": CompressionType.LZ4, "none": CompressionType.NONE}
        if compression not in kinds:
            raise RecordingError(f"compression {brief(compression)} unknown; known: {', '.join(kinds)}")
        if chunk_size <= 0:
            raise RecordingError(f"chunk_size must be > 0 bytes, got {chunk_size}")
        self._check_path(min_free_bytes)
        try:
            self._fh = _open_output(self.path)
        except OSError as e:
            raise RecordingError(f"cannot record to {self.path}: {e.strerror or e}") from None
        try:
            self._writer = Writer(self._fh, chunk_size=_NEVER, compression=kinds[compression])
            self._writer.start(profile=PROFILE, library=LIBRARY)
            meta = {
                str(k): v if isinstance(v, str) else json.dumps(_clean(v))
                for k, v in (metadata or {}).items()
            }
            meta.setdefault("recorder_started_unix_s", repr(time.time()))
            self._writer.add_metadata("run", meta)
            self._schema_ids: dict[str, int] = {}
            self._channels: dict[str, int] = {}
            for topic in SCHEMAS:
                if topic != "/ground_truth":
                    self._channel(topic)
            self._writer.flush()  # the test write: header, metadata and schemas reach the disk now
            self._fh.flush()
            if fsync:
                os.fsync(self._fh.fileno())
        except OSError as e:
            with contextlib.suppress(OSError):
                self._fh.close()
            raise RecordingError(f"cannot record to {self.path}: {e.strerror or e}") from None
        self.ticks_written = 0
        self._calibration_written = False
        self.messages_written = 0
        self.chunks_written = 0
        self.errors = 0
        self.error: BaseException | None = None
        self.stopped = False
        self.closed = False
        self._pending = 0
        self._last_cut = time.monotonic()

    def _check_path(self, min_free_bytes: int) -> None:
        p = self.path
        parent = p.parent if str(p.parent) else Path(".")
        if p.is_dir():
            raise RecordingError(f"cannot record to {p}: it is a directory")
        if not parent.is_dir():
            raise RecordingError(f"cannot record to {p}: directory {parent} does not exist")
        try:
            st = os.statvfs(parent)
        except OSError as e:
            raise RecordingError(f"cannot record to {p}: {e.strerror or e}") from None
        free = st.f_bavail * st.f_frsize
        if free < min_free_bytes:
            raise RecordingError(
                f"cannot record to {p}: only {free / 2**20:.1f} MiB free on its disk, "
                f"need at least {min_free_bytes / 2**20:.0f} MiB"
            )

    def _channel(self, topic: str) -> int:
        cid = self._channels.get(topic)
        if cid is None:
            key = topic if topic in SCHEMAS else TACTILE_TOPICS[0]
            schema = SCHEMAS[key]
            name = schema["title"]
            sid = self._schema_ids.get(name)
            if sid is None:
                sid = self._writer.register_schema(name, "jsonschema", json.dumps(schema).encode())
                self._schema_ids[name] = sid
            cid = self._writer.register_channel(topic, "json", sid)
            self._channels[topic] = cid
        return cid

    # the sink
    def __call__(self, snap: Any) -> None:
        if self.stopped or self.closed:
            return
        cal = getattr(snap, "calibration", None)
        if cal and not self._calibration_written:
            # the tactile noise floor measured before the first tick: a replay needs the same
            # contact-area mask to compute the same metrics
            self._calibration_written = True
            self.add_metadata("calibration", {k: str(v) for k, v in cal.items()})
        try:
            t_ns = max(0, round(float(snap.time_s) * 1e9))
            common = {"tick": int(snap.tick), "time_s": float(snap.time_s), "wall_s": float(snap.wall_s)}
            encoded = [
                (
                    topic,
                    json.dumps(_clean({**common, **body}), allow_nan=False, separators=(",", ":")).encode(),
                )
                for topic, body in _tick_messages(snap)
            ]
        except Exception as e:  # a bug in encoding: count it, keep the loop and the file going
            self._fail(e, stop=False)
            return
        try:
            for topic, data in encoded:
                self._writer.add_message(
                    self._channel(topic), log_time=t_ns, data=data, publish_time=t_ns, sequence=int(snap.tick)
                )
                self._pending += len(data)
                self.messages_written += 1
            self.ticks_written += 1
            now = time.monotonic()
            if self._pending >= self.chunk_size or now - self._last_cut >= self.flush_interval_s:
                self._cut(now)
        except OSError as e:  # disk full, device gone: stop recording, never stop the loop
            self._fail(e, stop=True)

    def _cut(self, now: float | None = None) -> None:
        self._writer.flush()  # finalises the chunk and flushes the stream
        if self.fsync:
            os.fsync(self._fh.fileno())
        self.chunks_written += 1
        self._pending = 0
        self._last_cut = time.monotonic() if now is None else now

    def _fail(self, e: BaseException, *, stop: bool) -> None:
        self.errors += 1
        if self.error is None:
            self.error = e
            what = "recording stopped" if stop else "tick not recorded"
            log.error("recorder %s: %s (%s)", self.path, e, what)
        if stop:
            self.stopped = True

    def add_metadata(self, name: str, data: Mapping[str, Any]) -> None:
        """Add an MCAP metadata record (e.g. the run's summary), values as strings or JSON."""
        if self.stopped or self.closed:
            return
        try:
            self._writer.add_metadata(
                name, {str(k): v if isinstance(v, str) else json.dumps(_clean(v)) for k, v in data.items()}
            )
        except OSError as e:
            self._fail(e, stop=True)

    def close(self) -> None:
        """Write the summary section (channels, schemas, statistics, indexes) and close the file."""
        if self.closed:
            return
        self.closed = True
        try:
            if not self.stopped:
                self._writer.finish()
                if self.fsync:
                    self._fh.flush()
                    os.fsync(self._fh.fileno())
        except OSError as e:
            self._fail(e, stop=True)
        finally:
            try:
                self._fh.close()
            except OSError as e:
                self._fail(e, stop=True)

    @property
    def bytes_written(self) -> int:
        try:
            return self.path.stat().st_size
        except OSError:
            return 0

    def __enter__(self) -> Recorder:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


# -- reading ------------------------------------------------------------------------------------------------
@dataclass
class Recording:
    """A whole recording in memory: metadata, channels, and messages per topic in log order."""

    path: Path
    metadata: dict[str, dict[str, str]] = field(default_factory=dict)
    schemas: dict[str, str] = field(default_factory=dict)  # topic -> schema name
    messages: dict[str, list[dict[str, Any]]] = field(default_factory=dict)
    complete: bool = False  # the file ended with a footer (not truncated)
    error: str | None = None  # why reading stopped early, if it did

    @property
    def run(self) -> dict[str, Any]:
        """The ``run`` metadata with JSON values decoded where they parse."""
        out: dict[str, Any] = {}
        for k, v in self.metadata.get("run", {}).items():
            try:
                out[k] = json.loads(v)
            except (ValueError, TypeError):
                out[k] = v
        return out

    def topic(self, name: str) -> list[dict[str, Any]]:
        return self.messages.get(name, [])

    @property
    def n_ticks(self) -> int:
        return len(self.topic("/controller"))


#: the bytes an MCAP file starts and ends with
_MCAP_MAGIC = b"\x89MCAP0\r\n"


def iter_messages(
    path: str | os.PathLike[str], *, state: Recording | None = None
) -> Iterator[tuple[str, int, dict[str, Any]]]:
    """(topic, log_time_ns, decoded JSON) for every message, in file order.

    Reads sequentially and validates chunk CRCs, so it also reads a file whose writer was killed:
    it stops quietly at the first incomplete or corrupt record (``state.error`` says why), after
    the last complete chunk. ``state`` collects metadata and schemas on the way.
    """
    from mcap.records import Channel, Footer, Message, Metadata, Schema
    from mcap.stream_reader import StreamReader

    st = state if state is not None else Recording(Path(path))
    p = Path(path)
    try:
        fh = open(p, "rb")
    except OSError as e:
        raise RecordingError(f"cannot read recording {p}: {e.strerror or e}") from None
    with fh:
        schemas: dict[int, str] = {}
        channels: dict[int, tuple[str, str]] = {}
        reader = StreamReader(fh, validate_crcs=True)
        records = reader.records
        n = 0
        footer = False
        while True:
            try:
                rec = next(records)
            except StopIteration:
                break
            except Exception as e:  # truncated or corrupt: everything before it stands
                if n == 0 and p.stat().st_size < 8:
                    raise RecordingError(f"{p} is empty or not an MCAP file") from None
                if n == 0:
                    raise RecordingError(
                        f"{p} is not a readable MCAP file: {type(e).__name__}: {e}"
                    ) from None
                st.error = f"{type(e).__name__}: {e}".strip()
                break
            n += 1
            if isinstance(rec, Schema):
                schemas[rec.id] = rec.name
            elif isinstance(rec, Channel):
                channels[rec.id] = (rec.topic, schemas.get(rec.schema_id, ""))
                st.schemas[rec.topic] = schemas.get(rec.schema_id, "")
            elif isinstance(rec, Metadata):
                st.metadata[rec.name] = dict(rec.metadata)
            elif isinstance(rec, Message):
                topic = channels.get(rec.channel_id, (f"#{rec.channel_id}", ""))[0]
                try:
                    body = json.loads(rec.data)
                except ValueError as e:
                    st.error = f"undecodable message on {topic}: {e}"
                    break
                yield topic, rec.log_time, body
            elif isinstance(rec, Footer):
                footer = True
        # complete: a footer, nothing wrong after it, and the closing magic as the file's last bytes
        fh.seek(max(0, p.stat().st_size - len(_MCAP_MAGIC)))
        st.complete = footer and st.error is None and fh.read() == _MCAP_MAGIC


def read_recording(path: str | os.PathLike[str]) -> Recording:
    """The whole recording (complete or truncated) in memory; see :func:`iter_messages`."""
    rec = Recording(Path(path))
    for topic, _t, body in iter_messages(path, state=rec):
        rec.messages.setdefault(topic, []).append(body)
    return rec
