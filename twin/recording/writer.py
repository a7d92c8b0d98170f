"""The recorder: a runner sink that writes every tick to MCAP (see :mod:`twin.recording`)."""

from __future__ import annotations

import contextlib
import json
import logging
import os
import sys
import time
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any, BinaryIO

from twin.errors import brief
from twin.offthread import OffThread
from twin.recording.codec import RecordingError, clean, frame_message
from twin.recording.foxglove import (
    FIELD_TOPICS,
    FOXGLOVE_SCHEMAS,
    ROBOT_DESCRIPTIONS,
    STRING_SCHEMA,
    foxglove_messages,
)
from twin.recording.foxglove import TOPIC_SCHEMAS as FOXGLOVE_TOPICS
from twin.recording.proto import PROTO_SCHEMAS, TACTILE_SCHEMA, TactileEncoder, point_cloud_message
from twin.recording.schema import DATACLASS_TOPICS as DC
from twin.recording.schema import SCHEMAS, TACTILE_TOPICS, dataclass_message, tactile_topic
from twin.resources import urdf_path

__all__ = [
    "ENCODINGS",
    "ChannelSpec",
    "Recorder",
    "TickEncoder",
    "channel_spec",
    "encode_tick",
    "replay_metadata",
    "schema_for",
    "tick_messages",
    "viewer_schema",
]

log = logging.getLogger(__name__)

PROFILE = ""  # no ROS profile: plain JSON messages
LIBRARY = "gentle-grasp twin.recording"
_DEFAULT_CHUNK = 1 << 20  # 1 MiB, about 4 ticks of two full Tac3D frames
_NEVER = 1 << 62  # the mcap writer's own chunk limit; we cut chunks at tick boundaries ourselves


def replay_metadata(
    scenario: Any,
    *,
    scenario_arg: str,
    seed: int,
    overrides: Sequence[Sequence[Any]] = (),
    estimator: str,
    controller: str,
    backend: str,
    duration_s: float | None,
    pacing: str,
) -> dict[str, Any]:
    """The ``run`` metadata a replay needs to rebuild the run: the scenario (name, and the name or absolute
    path it was loaded by), seed, the ``--set`` overrides, estimator, controller, backend, duration,
    rate, object, pacing and the command line."""
    p = Path(scenario_arg)
    return {
        "scenario": scenario.name,
        "scenario_arg": str(p.resolve()) if p.is_file() else scenario_arg,
        "seed": seed,
        "set": [[k, v] for k, v in overrides],
        "estimator": estimator,
        "controller": controller,
        "backend": backend,
        "duration_s": duration_s,
        "control_hz": scenario.control_hz,
        "object": scenario.object,
        "pacing": pacing,
        "argv": sys.argv[1:],
    }


def robot_description_message(urdf: bytes) -> bytes:
    """A URDF as the message of a ``/robot_description/*`` channel (a ``std_msgs/String`` in JSON)."""
    return json.dumps({"data": urdf.decode("utf-8")}).encode()


def schema_for(topic: str) -> dict[str, Any]:
    """The JSON schema of a topic: the project's, Foxglove's, or the URDFs' string."""
    if topic in ROBOT_DESCRIPTIONS:
        return STRING_SCHEMA
    if topic in FOXGLOVE_TOPICS:
        return FOXGLOVE_SCHEMAS[FOXGLOVE_TOPICS[topic]]
    return SCHEMAS[topic if topic in SCHEMAS else TACTILE_TOPICS[0]]


#: how the tactile channels and the fields' point clouds are encoded: ``protobuf`` (compact; the default)
#: or ``json`` (base64 float64 arrays, what older recordings hold); every other channel is JSON
ENCODINGS = ("protobuf", "json")


@dataclass(frozen=True)
class ChannelSpec:
    """How a topic is written: its message encoding and its schema (name, encoding, bytes)."""

    message_encoding: str  # "protobuf" or "json"
    schema_name: str
    schema_encoding: str  # "protobuf" (a FileDescriptorSet) or "jsonschema"
    schema_data: bytes


def _is_tactile_topic(topic: str) -> bool:
    return topic in TACTILE_TOPICS or (topic.startswith("/tactile/") and topic[9:].isdigit())


def _nested_array(schema: Any) -> bool:
    return (isinstance(schema, dict) and schema.get("type") == "array"
            and isinstance(schema.get("items"), dict) and schema["items"].get("type") == "array")  # fmt: skip


def viewer_schema(schema: Any) -> Any:
    """``schema`` as Foxglove-compatible viewers read JSON schemas: their reader derives one field type
    from each ``type``, so a nullable field (``"type": [T, "null"]``) is declared by ``T`` alone (a null in
    a message is then a missing value, which is what it stands for: NaN, or not reported), and a field that
    is an array of arrays, which it cannot type, is left undeclared (the viewer still shows it as it
    comes). The project's own schemas (:data:`SCHEMAS`) stay exact, for validation."""
    if isinstance(schema, dict):
        out = {k: viewer_schema(v) for k, v in schema.items()}
        t = schema.get("type")
        if isinstance(t, list):
            kinds = [k for k in t if k != "null"]
            out["type"] = kinds[0] if len(kinds) == 1 else t
        props = out.get("properties")
        if isinstance(props, dict):
            out["properties"] = {k: v for k, v in props.items() if not _nested_array(v)}
            if "required" in out:
                out["required"] = [k for k in out["required"] if k in out["properties"]]
        return out
    if isinstance(schema, list):
        return [viewer_schema(v) for v in schema]
    return schema


def channel_spec(topic: str, encoding: str = "protobuf") -> ChannelSpec:
    """The channel of ``topic`` in a recording (or the live view) of ``encoding`` (:data:`ENCODINGS`)."""
    if encoding == "protobuf":
        name = TACTILE_SCHEMA if _is_tactile_topic(topic) else ("foxglove.PointCloud" if topic in FIELD_TOPICS
                                                               else None)  # fmt: skip
        if name is not None:
            return ChannelSpec("protobuf", name, "protobuf", PROTO_SCHEMAS[name][1])
    schema = viewer_schema(schema_for(topic))
    return ChannelSpec("json", str(schema["title"]), "jsonschema", json.dumps(schema).encode())


def _json(body: Any) -> bytes:
    return json.dumps(clean(body), allow_nan=False, separators=(",", ":")).encode()


class TickEncoder:
    """A Snapshot's messages as (topic, bytes): the project's channels with the common fields (tick, time_s,
    wall_s), then Foxglove's types with their own fields only; NaN and inf as null in JSON.

    With ``encoding="protobuf"`` the tactile frames and the point clouds are protobuf (see
    :mod:`twin.recording.proto`); ``dedup`` writes an array that did not change since the same sensor's
    previous message without its data (a recording, whose chunks start afresh at :meth:`restart`; not a live
    view, whose clients join at any time)."""

    def __init__(self, encoding: str = "protobuf", *, dedup: bool = True) -> None:
        if encoding not in ENCODINGS:
            raise RecordingError(f"encoding {brief(encoding)} unknown; known: {', '.join(ENCODINGS)}")
        self.encoding = encoding
        self._tactile = TactileEncoder(dedup=dedup) if encoding == "protobuf" else None

    def restart(self) -> None:
        """Forget the previous messages (a new chunk starts: it must decode on its own)."""
        if self._tactile is not None:
            self._tactile.restart()

    def encode(self, snap: Any, log_time_ns: int) -> list[tuple[str, bytes]]:
        common = {"tick": int(snap.tick), "time_s": float(snap.time_s), "wall_s": float(snap.wall_s)}
        out: list[tuple[str, bytes]] = []
        obs = snap.observation
        fresh = tuple(obs.tactile_fresh) if obs.tactile_fresh else ()
        for i, frame in enumerate(obs.tactile):
            f = bool(fresh[i]) if i < len(fresh) else None
            if self._tactile is not None:
                data = self._tactile.encode(
                    frame, sensor=i, fresh=f, common=common, obs_time_s=float(obs.time_s)
                )
            else:
                data = _json({**common, **frame_message(frame, i, f), "obs_time_s": float(obs.time_s)})
            out.append((tactile_topic(i), data))
        out += [(t, _json({**common, **b})) for t, b in tick_messages(snap, tactile=False)]
        for t, b in foxglove_messages(snap, log_time_ns):
            out.append(
                (t, point_cloud_message(b) if self._tactile is not None and t in FIELD_TOPICS else _json(b))
            )
        return out


def encode_tick(snap: Any, log_time_ns: int) -> list[tuple[str, bytes]]:
    """Every message of one Snapshot in the JSON encoding (see :class:`TickEncoder`)."""
    return TickEncoder("json").encode(snap, log_time_ns)


def tick_messages(snap: Any, *, tactile: bool = True) -> list[tuple[str, dict[str, Any]]]:
    """The messages of one Snapshot, (topic, body) without the common fields (``tactile``: with the
    tactile frames, in the JSON encoding)."""
    obs = snap.observation
    out: list[tuple[str, dict[str, Any]]] = []
    fresh = tuple(obs.tactile_fresh) if obs.tactile_fresh else ()
    for i, frame in enumerate(obs.tactile if tactile else ()):
        f = bool(fresh[i]) if i < len(fresh) else None
        out.append((tactile_topic(i), {**frame_message(frame, i, f), "obs_time_s": float(obs.time_s)}))
    for topic, state in (("/gripper/state", obs.gripper), ("/arm/state", obs.arm)):
        out.append((topic, dataclass_message(DC[topic], state, obs_time_s=obs.time_s)))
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
        out.append(("/estimate", dataclass_message(DC["/estimate"], e, mu_control=snap.mu_control)))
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
        out.append(("/ground_truth", dataclass_message(DC["/ground_truth"], snap.truth)))
    return out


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
        epoch_log_time: log times in epoch time (the rig: aligns with other logs of the lab),
            instead of run time; the metadata's ``log_time`` says which.
        encoding: the tactile channels' and point clouds' encoding (:data:`ENCODINGS`).
        background: encode and write on a thread of the recorder's own, so the caller (the control
            loop) only hands the Snapshot over; ``False`` does it all in the call.
        max_pending_ticks: with ``background``, the ticks that may wait for the disk; a tick beyond
            them is not recorded (counted in :attr:`ticks_dropped`, logged once) rather than stall the
            caller.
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
        epoch_log_time: bool = False,
        encoding: str = "protobuf",
        background: bool = True,
        max_pending_ticks: int = 300,
    ) -> None:
        from mcap.writer import CompressionType, Writer

        self.epoch_log_time = bool(epoch_log_time)
        self.encoding = encoding
        self._encoder = TickEncoder(encoding)
        self.path = Path(path)
        self.chunk_size = int(chunk_size)
        self.flush_interval_s = float(flush_interval_s)
        self.fsync = fsync
        kinds = {"zstd": CompressionType.ZSTD, "lz4": CompressionType.LZ4, "none": CompressionType.NONE}
        if compression not in kinds:
            raise RecordingError(f"compression {brief(compression)} unknown; known: {', '.join(kinds)}")
        if chunk_size <= 0:
            raise RecordingError(f"chunk_size must be > 0 bytes, got {chunk_size}")
        if max_pending_ticks < 1:
            raise RecordingError(f"max_pending_ticks must be >= 1, got {max_pending_ticks}")
        self._check_path(min_free_bytes)
        try:
            self._fh = _open_output(self.path)
        except OSError as e:
            raise RecordingError(f"cannot record to {self.path}: {e.strerror or e}") from None
        try:
            self._writer = Writer(self._fh, chunk_size=_NEVER, compression=kinds[compression])
            self._writer.start(profile=PROFILE, library=LIBRARY)
            meta = {
                str(k): v if isinstance(v, str) else json.dumps(clean(v)) for k, v in (metadata or {}).items()
            }
            self._started_unix_s = time.time()
            meta.setdefault("recorder_started_unix_s", repr(self._started_unix_s))
            meta["log_time"] = "epoch" if self.epoch_log_time else "run"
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
        self.ticks_dropped = 0
        self._calibration_written = False
        self._descriptions_written = False
        self.messages_written = 0
        self.chunks_written = 0
        self.errors = 0
        self.error: BaseException | None = None
        self.stopped = False
        self.closed = False
        self._pending = 0
        self._last_cut = time.monotonic()
        self._thread = (
            OffThread(f"recorder {self.path.name}", max_pending=max_pending_ticks) if background else None
        )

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
            spec = channel_spec(topic, self.encoding)
            sid = self._schema_ids.get(spec.schema_name)
            if sid is None:
                sid = self._writer.register_schema(spec.schema_name, spec.schema_encoding, spec.schema_data)
                self._schema_ids[spec.schema_name] = sid
            cid = self._writer.register_channel(topic, spec.message_encoding, sid)
            self._channels[topic] = cid
        return cid

    # the sink
    def __call__(self, snap: Any) -> None:
        if self.stopped or self.closed:
            return
        if self._thread is None:
            self._write_tick(snap)
        elif not self._thread.submit(self._write_tick, snap):
            self.ticks_dropped += 1
            if self.ticks_dropped == 1:
                log.error("recorder %s: the disk falls behind (%d ticks wait); tick %s not recorded, further "
                          "ones only counted", self.path, self._thread.max_pending, snap.tick)  # fmt: skip

    def _write_tick(self, snap: Any) -> None:
        if self.stopped:
            return
        cal = getattr(snap, "calibration", None)
        if cal and not self._calibration_written:
            # the tactile noise floor measured before the first tick: a replay needs the same
            # contact-area mask to compute the same metrics
            self._calibration_written = True
            self._add_metadata("calibration", {k: str(v) for k, v in cal.items()})
        try:
            # the log time: run time, or on hardware the epoch time of the tick (the wall clock
            # since the recorder started; run time stays in every message's time_s)
            t_s = self._started_unix_s + float(snap.wall_s) if self.epoch_log_time else float(snap.time_s)
            t_ns = max(0, round(t_s * 1e9))
            encoded = self._encoder.encode(snap, t_ns)
        except Exception as e:  # a bug in encoding: count it, keep the loop and the file going
            self._fail(e, stop=False)
            return
        if not self._descriptions_written:  # the URDFs once, at the first tick, for Foxglove's 3D panel
            self._descriptions_written = True
            try:
                for topic, name in ROBOT_DESCRIPTIONS.items():
                    text = urdf_path(name).read_bytes()
                    self._writer.add_attachment(t_ns, t_ns, name, "application/xml", text)
                    body = robot_description_message(text)
                    cid = self._channel(topic)
                    self._writer.add_message(cid, log_time=t_ns, data=body, publish_time=t_ns)
            except OSError as e:
                self._fail(e, stop=True)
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
        self._encoder.restart()  # the next chunk decodes on its own

    def _fail(self, e: BaseException, *, stop: bool) -> None:
        self.errors += 1
        if self.error is None:
            self.error = e
            what = "recording stopped" if stop else "tick not recorded"
            log.error("recorder %s: %s (%s)", self.path, e, what)
        if stop:
            self.stopped = True

    def add_metadata(self, name: str, data: Mapping[str, Any]) -> None:
        """Add an MCAP metadata record (e.g. the run's summary), values as strings or JSON; after the ticks
        handed over before it."""
        if self.stopped or self.closed:
            return
        record = {str(k): v if isinstance(v, str) else json.dumps(clean(v)) for k, v in data.items()}
        if self._thread is None:
            self._add_metadata(name, record)
        else:
            self._thread.submit(self._add_metadata, name, record, block=True)

    def _add_metadata(self, name: str, record: dict[str, str]) -> None:
        if self.stopped:
            return
        try:
            self._writer.add_metadata(name, record)
        except OSError as e:
            self._fail(e, stop=True)

    def close(self) -> None:
        """Write what is pending, then the summary section (channels, schemas, statistics, indexes), and
        close the file."""
        if self.closed:
            return
        self.closed = True
        if self._thread is not None:
            self._thread.close()  # everything handed over is written first
            if self._thread.errors:
                self.errors += self._thread.errors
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
