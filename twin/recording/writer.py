"""The recorder: a runner sink that writes every tick to MCAP (see :mod:`twin.recording`)."""

from __future__ import annotations

import contextlib
import json
import logging
import os
import sys
import time
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any, BinaryIO

from twin.errors import brief
from twin.recording.codec import RecordingError, clean, frame_message
from twin.recording.foxglove import FOXGLOVE_SCHEMAS, ROBOT_DESCRIPTIONS, STRING_SCHEMA, foxglove_messages
from twin.recording.foxglove import TOPIC_SCHEMAS as FOXGLOVE_TOPICS
from twin.recording.schema import DATACLASS_TOPICS as DC
from twin.recording.schema import SCHEMAS, TACTILE_TOPICS, dataclass_message, tactile_topic
from twin.resources import urdf_path

__all__ = ["Recorder", "encode_tick", "replay_metadata", "schema_for", "tick_messages"]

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


def schema_for(topic: str) -> dict[str, Any]:
    """The JSON schema of a topic: the project's, Foxglove's, or the URDFs' string."""
    if topic in ROBOT_DESCRIPTIONS:
        return STRING_SCHEMA
    if topic in FOXGLOVE_TOPICS:
        return FOXGLOVE_SCHEMAS[FOXGLOVE_TOPICS[topic]]
    return SCHEMAS[topic if topic in SCHEMAS else TACTILE_TOPICS[0]]


def encode_tick(snap: Any, log_time_ns: int) -> list[tuple[str, bytes]]:
    """Every message of one Snapshot as (topic, JSON bytes): the project's channels with the common
    fields (tick, time_s, wall_s), then Foxglove's types with their own fields only; NaN and inf as null."""
    common = {"tick": int(snap.tick), "time_s": float(snap.time_s), "wall_s": float(snap.wall_s)}
    messages = [(t, {**common, **b}) for t, b in tick_messages(snap)] + foxglove_messages(snap, log_time_ns)
    return [(t, json.dumps(clean(b), allow_nan=False, separators=(",", ":")).encode()) for t, b in messages]


def tick_messages(snap: Any) -> list[tuple[str, dict[str, Any]]]:
    """The messages of one Snapshot, (topic, body) without the common fields."""
    obs = snap.observation
    out: list[tuple[str, dict[str, Any]]] = []
    fresh = tuple(obs.tactile_fresh) if obs.tactile_fresh else ()
    for i, frame in enumerate(obs.tactile):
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
    ) -> None:
        from mcap.writer import CompressionType, Writer

        self.epoch_log_time = bool(epoch_log_time)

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
                str(k): v if isinstance(v, str) else json.dumps(clean(v))
                for k, v in (metadata or {}).items()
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
            schema = schema_for(topic)
            name = str(schema["title"])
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
            # the log time: run time, or on hardware the epoch time of the tick (the wall clock
            # since the recorder started; run time stays in every message's time_s)
            t_s = self._started_unix_s + float(snap.wall_s) if self.epoch_log_time else float(snap.time_s)
            t_ns = max(0, round(t_s * 1e9))
            encoded = encode_tick(snap, t_ns)
        except Exception as e:  # a bug in encoding: count it, keep the loop and the file going
            self._fail(e, stop=False)
            return
        if not self._descriptions_written:  # the URDFs once, at the first tick, for Foxglove's 3D panel
            self._descriptions_written = True
            try:
                for topic, name in ROBOT_DESCRIPTIONS.items():
                    text = urdf_path(name).read_bytes()
                    self._writer.add_attachment(t_ns, t_ns, name, "application/xml", text)
                    body = json.dumps({"data": text.decode("utf-8")}).encode()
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
                name, {str(k): v if isinstance(v, str) else json.dumps(clean(v)) for k, v in data.items()}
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
