"""Reading a recording, also one whose writer was killed (see :mod:`twin.recording`)."""

from __future__ import annotations

import json
import os
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from twin.recording.codec import RecordingError

__all__ = ["Recording", "iter_messages", "read_recording"]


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


#: the project's own schemas' names start with this; the reader reads only those channels
OWN_SCHEMA_PREFIX = "gentle_grasp."
#: the bytes an MCAP file starts and ends with
_MCAP_MAGIC = b"\x89MCAP0\r\n"


def iter_messages(
    path: str | os.PathLike[str], *, state: Recording | None = None
) -> Iterator[tuple[str, int, dict[str, Any]]]:
    """(topic, log_time_ns, message) for every message of the project's channels, in file order: a dict
    as the channel's JSON schema describes it (a tactile frame's arrays as numpy arrays when the file holds
    them in protobuf, as ``{shape, dtype, data}`` when in JSON; :func:`twin.recording.decode_frame` reads
    both).

    Reads sequentially and validates chunk CRCs, so it also reads a file whose writer was killed:
    it stops quietly at the first incomplete or corrupt record (``state.error`` says why), after
    the last complete chunk. ``state`` collects metadata and schemas on the way.
    """
    from mcap.records import Channel, Footer, Message, Metadata, Schema
    from mcap.stream_reader import StreamReader

    from twin.recording.proto import TACTILE_SCHEMA, TactileDecoder

    st = state if state is not None else Recording(Path(path))
    tactile = TactileDecoder()
    p = Path(path)
    try:
        fh = open(p, "rb")
    except OSError as e:
        raise RecordingError(f"cannot read recording {p}: {e.strerror or e}") from None
    with fh:
        schemas: dict[int, str] = {}
        channels: dict[int, tuple[str, str, str]] = {}  # id -> topic, schema name, message encoding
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
                channels[rec.id] = (rec.topic, schemas.get(rec.schema_id, ""), rec.message_encoding)
                if channels[rec.id][1].startswith(OWN_SCHEMA_PREFIX):  # the project's channels only
                    st.schemas[rec.topic] = schemas.get(rec.schema_id, "")
            elif isinstance(rec, Metadata):
                st.metadata[rec.name] = dict(rec.metadata)
            elif isinstance(rec, Message):
                topic, schema_name, encoding = channels.get(rec.channel_id, (f"#{rec.channel_id}", "", ""))
                if not schema_name.startswith(OWN_SCHEMA_PREFIX):
                    continue  # Foxglove's views of the ticks and the URDFs (twin.recording.foxglove)
                try:
                    if encoding == "protobuf" and schema_name == TACTILE_SCHEMA:
                        body = tactile.decode(rec.data)
                    elif encoding == "json":
                        body = json.loads(rec.data)
                    else:
                        raise ValueError(f"message encoding {encoding[:40]!r} unknown")
                except Exception as e:  # bad JSON, bad protobuf (DecodeError), bad arrays: stop here
                    st.error = f"undecodable message on {topic[:80]}: {type(e).__name__}: {str(e)[:200]}"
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
