"""The recording's Foxglove channels against Foxglove's published JSON Schemas (the @foxglove/schemas
package from the npm registry, validated with jsonschema; a protobuf channel is decoded with the
FileDescriptorSet the file holds, in a pool of its own, and then validated as its JSON form), the frames
chaining from base to each pad, the point clouds decoding to the frame's own forces, and the shipped
layout naming only what a recording has. Skipped where node and npm are missing (CI has both)."""

from __future__ import annotations

import base64
import json
import shutil
import subprocess
import tarfile
from pathlib import Path

import numpy as np
import pytest

from twin.cli import main
from twin.recording.foxglove import CLOUD_GRID_MM, FIELD_TOPICS, FOXGLOVE_SCHEMAS, TOPIC_SCHEMAS

SCHEMAS_VERSION = "2.1.0"
ROOT = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="module")
def published() -> dict[str, dict]:
    """Foxglove's own JSON Schemas by name (foxglove.FrameTransform, ...), fetched once into a cache."""
    if shutil.which("npm") is None or shutil.which("node") is None:
        pytest.skip("needs node and npm for Foxglove's published schemas")
    cache = Path.home() / ".cache" / "gentle-grasp" / f"foxglove-schemas-{SCHEMAS_VERSION}"
    if not (cache / "package" / "jsonschema.js").exists():
        cache.mkdir(parents=True, exist_ok=True)
        subprocess.run(["npm", "pack", f"@foxglove/schemas@{SCHEMAS_VERSION}", "--silent"], cwd=cache,
                       check=True, capture_output=True, timeout=120)  # fmt: skip
        with tarfile.open(cache / f"foxglove-schemas-{SCHEMAS_VERSION}.tgz") as t:
            t.extractall(cache, filter="data")
    script = "const s = require('./package/jsonschema.js'); console.log(JSON.stringify(s));"
    out = subprocess.run(["node", "-e", script], cwd=cache, check=True, capture_output=True, text=True,
                         timeout=60).stdout  # fmt: skip
    return {v["title"]: v for v in json.loads(out).values() if isinstance(v, dict) and "title" in v}


@pytest.fixture(scope="module")
def recording(tmp_path_factory) -> Path:
    path = tmp_path_factory.mktemp("fox") / "run.mcap"
    args = ["run", "--scenario", "pick_cup", "--fast", "--headless", "--duration", "4", "--record", str(path)]
    assert main([*args, "-q"]) == 0
    return path


def _protobuf_class(schema):
    """The message class of an MCAP protobuf schema, from its FileDescriptorSet alone."""
    from google.protobuf import descriptor_pb2, descriptor_pool, message_factory

    pool = descriptor_pool.DescriptorPool()
    for fd in descriptor_pb2.FileDescriptorSet.FromString(schema.data).file:
        pool.Add(fd)
    return message_factory.GetMessageClass(pool.FindMessageTypeByName(schema.name))


def _json_form(msg) -> dict:
    """A decoded Foxglove protobuf message as the JSON encoding writes it (time as {sec, nsec}, enums as
    integers, bytes as base64)."""
    from google.protobuf.json_format import MessageToDict

    body = MessageToDict(msg, preserving_proto_field_name=True, use_integers_for_enums=True,
                         always_print_fields_with_no_presence=True)  # fmt: skip
    if msg.HasField("timestamp"):
        body["timestamp"] = {"sec": msg.timestamp.seconds, "nsec": msg.timestamp.nanos}
    return body


def _messages(path: Path) -> dict[str, list[tuple[str, dict]]]:
    from mcap.reader import make_reader

    out: dict[str, list[tuple[str, dict]]] = {}
    classes: dict[int, type] = {}
    with path.open("rb") as f:
        for schema, channel, message in make_reader(f).iter_messages():
            if channel.message_encoding == "protobuf":
                if schema.name.startswith("gentle_grasp."):
                    continue  # the project's own binary channels (test_record_replay.py)
                cls = classes.get(schema.id) or classes.setdefault(schema.id, _protobuf_class(schema))
                body = _json_form(cls.FromString(message.data))
            else:
                body = json.loads(message.data)
            out.setdefault(channel.topic, []).append((schema.name, body))
    return out


def test_every_foxglove_channel_validates_against_the_published_schema(published, recording) -> None:
    import jsonschema

    msgs = _messages(recording)
    for topic, name in TOPIC_SCHEMAS.items():
        assert topic in msgs, topic
        validator = jsonschema.Draft7Validator(published[name])
        for schema_name, body in msgs[topic]:
            assert schema_name == name
            errors = list(validator.iter_errors(body))
            assert not errors, (topic, errors[0].message)
    assert set(FOXGLOVE_SCHEMAS) <= set(published)  # the names Foxglove knows


def test_frames_chain_from_base_to_each_pad_and_the_object(recording) -> None:
    msgs = _messages(recording)
    parents = {b["child_frame_id"]: b["parent_frame_id"] for _, m in msgs["/tf"] for b in m["transforms"]}
    for frame in ("pad_left", "pad_right", "object"):
        chain = [frame]
        while chain[-1] in parents and len(chain) < 10:
            chain.append(parents[chain[-1]])
        assert chain[-1] == "base", chain
    tick = msgs["/tf"][0][1]["transforms"]
    left = next(b for b in tick if b["child_frame_id"] == "pad_left")["translation"]
    right = next(b for b in tick if b["child_frame_id"] == "pad_right")["translation"]
    width = msgs["/gripper/state"][0][1]["width_mm"] * 1e-3
    assert left["y"] - right["y"] == pytest.approx(width) and left["x"] == right["x"] == 0.0


def test_the_point_clouds_carry_each_taxels_forces(recording) -> None:
    from twin.recording import decode_frame, read_recording

    msgs = _messages(recording)
    rec = read_recording(recording)
    frame = decode_frame(rec.topic("/tactile/left")[-1])
    cloud = msgs[FIELD_TOPICS[0]][-1][1]
    pts = np.frombuffer(base64.b64decode(cloud["data"]), dtype="<f4").reshape(-1, 5)
    f, n = frame["3D_Forces"], frame["3D_Normals"]
    n = n / np.linalg.norm(n, axis=1, keepdims=True)
    fn = np.abs(np.sum(f * n, axis=1))
    assert pts.shape == (400, 5) and cloud["frame_id"] == "pad_left"
    # the positions to the display's grid (half of it at most, and float32's rounding)
    assert np.abs(pts[:, :3] - frame["3D_Positions"] * 1e-3).max() <= CLOUD_GRID_MM * 0.5e-3 + 1e-7
    assert np.allclose(pts[:, 3], fn, atol=1e-6) and pts[:, 3].max() > 0.0


def test_the_shipped_layout_names_only_what_a_recording_has(recording) -> None:
    layout = json.loads((ROOT / "docs" / "foxglove_layout.json").read_text())
    msgs = _messages(recording)
    text = json.dumps(layout["configById"])
    import re

    for path in set(re.findall(r'"(/[a-z_/]+)(?:\.[a-z_.\[\]0-9]+)?"', text)):
        assert path in msgs, path
    panels = {k.split("!")[0] for k in layout["configById"]}
    assert {"3D", "Plot", "RosOut", "StateTransitions"} <= panels  # RosOut: the Log panel


def _viewer_accepts(schema: dict, path: str) -> list[str]:
    """What Foxglove-compatible viewers' JSON-schema reader refuses in ``schema`` (the rules of Lichtblick's
    packages/mcap-support/src/parseJsonSchema.ts: one type per field, objects recursively, arrays of one item
    type, strings plain or base64; scripts/viewer_check.py runs the real reader in a browser)."""
    if schema.get("type") != "object":
        return [f"{path}: not an object"]
    errors = []
    for name, field in (schema.get("properties") or {}).items():
        where = f"{path}.{name}"
        if "oneOf" in field:
            if not all(isinstance(a.get("const"), int | float) for a in field["oneOf"]):
                errors.append(f"{where}: oneOf of non-numbers")
            continue
        t = field.get("type")
        if t == "object":
            errors += _viewer_accepts(field, where)
        elif t == "array":
            item = field.get("items", {})
            it = item.get("type")
            if it == "object":
                errors += _viewer_accepts(item, where + "[]")
            elif it not in ("boolean", "number", "integer", "string") or "contentEncoding" in item:
                errors.append(f"{where}[]: item type {it!r}")
        elif t == "string":
            if field.get("contentEncoding") not in (None, "base64"):
                errors.append(f"{where}: contentEncoding {field['contentEncoding']!r}")
        elif t not in ("boolean", "number", "integer"):
            errors.append(f"{where}: type {t!r}")
    return errors


def test_every_json_schema_in_a_recording_is_one_the_viewers_read(recording) -> None:
    from mcap.reader import make_reader

    with recording.open("rb") as f:
        summary = make_reader(f).get_summary()
    checked = 0
    for schema in summary.schemas.values():
        if schema.encoding == "jsonschema":
            assert _viewer_accepts(json.loads(schema.data), schema.name) == []
            checked += 1
    assert checked >= 10
