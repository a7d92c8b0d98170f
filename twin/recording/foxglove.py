"""Foxglove's well-known message types beside the project's own channels, so Foxglove's 3D panel shows the
rig, its frames and both tactile fields, and its Log panel the events (JSON encoding, Foxglove's
schemas by name; the replay reads the project's channels only, so it stays bit-exact):

* ``/tf``: ``foxglove.FrameTransforms``, the tick's tree in one message: ``base`` -> ``tool`` (the TCP:
  the pads' centre, from the arm's pose), ``tool`` -> ``pad_left`` and ``pad_right`` (the fingers at
  half the opening either side along the tool's y axis; each pad's z points at the object, x along
  the approach), and on the twin ``base`` -> ``object`` (its centre of mass);
* ``/tactile/left/field``, ``/tactile/right/field``: ``foxglove.PointCloud`` in the pad's frame, a point
  per taxel at its position (m, to 0.05 mm), with float32 fields ``x``, ``y``, ``z``, ``fn`` and ``ft``:
  the normal and tangential force at the point (N), from the frame's forces and normals;
* ``/log``: ``foxglove.Log``, one per controller event (level WARNING for a catch, a slip or a
  drop, INFO otherwise);
* ``/robot_description/arm`` and ``/robot_description/gripper``: the URDFs as ``std_msgs/String``, once
  (also attached to the file), for the 3D panel's URDF layers; ``/tf`` ties their root links in
  (``base`` -> ``base_link``, ``tool`` -> ``gripper_base``).

Timestamps are ``{sec, nsec}`` of the message's log time.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import Any

import numpy as np

from controllers import InvalidFrameError, split_normal_tangential
from twin.rig_geometry import PAD_FRAMES, TCP_OFFSET_M, pad_in_tool

__all__ = ["FOXGLOVE_SCHEMAS", "FRAMES", "foxglove_messages", "point_forces"]

#: the frames ``/tf`` publishes (``object`` on the twin only; ``base_link`` and ``gripper_base`` are the
#: URDFs' root links)
FRAMES = ("base", "tool", "pad_left", "pad_right", "base_link", "gripper_base", "object")
FIELD_TOPICS = ("/tactile/left/field", "/tactile/right/field")
#: the point clouds' positions are rounded to this [mm]
CLOUD_GRID_MM = 0.05
_FLOAT32 = 7  # foxglove.NumericType
_LOG_INFO, _LOG_WARNING = 2, 3
_WARN_WORDS = ("catch", "slip", "drop", "short_hold", "halt", "watchdog", "interlock")


def _obj(props: dict[str, Any], required: Sequence[str] | None = None) -> dict[str, Any]:
    return {"type": "object", "properties": props, "required": list(required or props)}


_TIME = _obj({"sec": {"type": "integer", "minimum": 0}, "nsec": {"type": "integer", "minimum": 0}})
_VEC3 = _obj({k: {"type": "number"} for k in "xyz"})
_QUAT = _obj({k: {"type": "number"} for k in "xyzw"})

_FRAME_TRANSFORM = _obj(
    {
        "timestamp": _TIME,
        "parent_frame_id": {"type": "string"},
        "child_frame_id": {"type": "string"},
        "translation": _VEC3,
        "rotation": _QUAT,
    }
)
#: the JSON schemas written for the well-known types (Foxglove recognises them by name)
FOXGLOVE_SCHEMAS: dict[str, dict[str, Any]] = {
    "foxglove.FrameTransforms": {
        "title": "foxglove.FrameTransforms",
        "description": "An array of FrameTransform messages",
        **_obj({"transforms": {"type": "array", "items": _FRAME_TRANSFORM}}),
    },
    "foxglove.PointCloud": {
        "title": "foxglove.PointCloud",
        "description": "A collection of N-dimensional points, which may contain additional fields",
        **_obj(
            {
                "timestamp": _TIME,
                "frame_id": {"type": "string"},
                "pose": _obj({"position": _VEC3, "orientation": _QUAT}),
                "point_stride": {"type": "integer", "minimum": 0},
                "fields": {
                    "type": "array",
                    "items": _obj(
                        {
                            "name": {"type": "string"},
                            "offset": {"type": "integer"},
                            "type": {"type": "integer"},
                        }
                    ),
                },
                "data": {"type": "string", "contentEncoding": "base64"},
            }
        ),
    },
    "foxglove.Log": {
        "title": "foxglove.Log",
        "description": "A log message",
        **_obj(
            {
                "timestamp": _TIME,
                "level": {"type": "integer"},
                "message": {"type": "string"},
                "name": {"type": "string"},
                "file": {"type": "string"},
                "line": {"type": "integer"},
            }
        ),
    },
}
#: the rig's URDFs, published once per recording (a ``data`` string, as ROS's std_msgs/String) for the 3D
#: panel's URDF layers, and attached to the file
ROBOT_DESCRIPTIONS = {
    "/robot_description/arm": "ur5e.urdf",
    "/robot_description/gripper": "gripper_2f85_tac3d.urdf",
}
STRING_SCHEMA = {"title": "std_msgs/String", "type": "object", "properties": {"data": {"type": "string"}},
                 "required": ["data"]}  # fmt: skip
#: topic -> schema name of every Foxglove channel
TOPIC_SCHEMAS = {"/tf": "foxglove.FrameTransforms", "/log": "foxglove.Log",
                 **dict.fromkeys(FIELD_TOPICS, "foxglove.PointCloud")}  # fmt: skip


def _quat_from_matrix(r: np.ndarray) -> dict[str, float]:
    w = math.sqrt(max(0.0, 1.0 + r[0, 0] + r[1, 1] + r[2, 2])) / 2.0
    x = math.copysign(math.sqrt(max(0.0, 1.0 + r[0, 0] - r[1, 1] - r[2, 2])) / 2.0, r[2, 1] - r[1, 2])
    y = math.copysign(math.sqrt(max(0.0, 1.0 - r[0, 0] + r[1, 1] - r[2, 2])) / 2.0, r[0, 2] - r[2, 0])
    z = math.copysign(math.sqrt(max(0.0, 1.0 - r[0, 0] - r[1, 1] + r[2, 2])) / 2.0, r[1, 0] - r[0, 1])
    n = math.sqrt(w * w + x * x + y * y + z * z) or 1.0
    return {"x": x / n, "y": y / n, "z": z / n, "w": w / n}


def _quat_from_rotvec(rv: Sequence[float]) -> dict[str, float]:
    th = math.sqrt(sum(float(v) * float(v) for v in rv))
    if th < 1e-12:
        return {"x": 0.0, "y": 0.0, "z": 0.0, "w": 1.0}
    s = math.sin(th / 2.0) / th
    return {"x": float(rv[0]) * s, "y": float(rv[1]) * s, "z": float(rv[2]) * s, "w": math.cos(th / 2.0)}


def _vec(v: Sequence[float]) -> dict[str, float]:
    return {"x": float(v[0]), "y": float(v[1]), "z": float(v[2])}


def _tf(
    stamp: dict[str, int], parent: str, child: str, t: Sequence[float], q: dict[str, float]
) -> dict[str, Any]:
    return {"timestamp": stamp, "parent_frame_id": parent, "child_frame_id": child, "translation": _vec(t),
            "rotation": q}  # fmt: skip


def point_forces(frame: dict[str, Any]) -> tuple[np.ndarray, np.ndarray] | None:
    """Each taxel's normal and tangential force vectors (N x 3 each, sensor frame) of a Tac3D frame, split
    by the contact metrics' own :func:`controllers.split_normal_tangential` (normals along the pad's z
    where the frame has none); None for a frame that cannot be split (non-finite values, zero normals)."""
    forces = frame.get("3D_Forces")
    if forces is None:
        return None
    f = np.asarray(forces, dtype=np.float64).reshape(-1, 3)
    normals = frame.get("3D_Normals")
    n = np.tile([0.0, 0.0, 1.0], (len(f), 1)) if normals is None else np.asarray(normals, dtype=np.float64)
    try:
        return split_normal_tangential(f, n.reshape(-1, 3))
    except InvalidFrameError:
        return None


def _field_cloud(stamp: dict[str, int], frame: dict[str, Any], pad: str) -> dict[str, Any] | None:
    pos = frame.get("3D_Positions")
    forces = frame.get("3D_Forces")
    if pos is None or forces is None:
        return None
    # mm -> m, to the display's 0.05 mm: the deformation a viewer can see; between messages the points
    # then repeat where the pad is at rest, which the recording's compression keeps small
    p = np.rint(np.asarray(pos, dtype=np.float64).reshape(-1, 3) / CLOUD_GRID_MM) * (CLOUD_GRID_MM * 1e-3)
    split = point_forces(frame)
    if split is None:
        return None
    f_normal, f_tangential = split
    fn, ft = np.linalg.norm(f_normal, axis=1), np.linalg.norm(f_tangential, axis=1)
    data = np.column_stack([p, fn, ft]).astype("<f4")
    return {
        "timestamp": stamp,
        "frame_id": pad,
        "pose": {"position": _vec((0.0, 0.0, 0.0)), "orientation": {"x": 0.0, "y": 0.0, "z": 0.0, "w": 1.0}},
        "point_stride": 20,
        "fields": [
            {"name": k, "offset": 4 * i, "type": _FLOAT32} for i, k in enumerate(("x", "y", "z", "fn", "ft"))
        ],
        "data": data.tobytes(),  # base64 in JSON (twin.recording.codec.clean)
    }


def foxglove_messages(snap: Any, log_time_ns: int) -> list[tuple[str, dict[str, Any]]]:
    """The Foxglove messages of one Snapshot (see the module docstring), (topic, body)."""
    stamp = {"sec": log_time_ns // 1_000_000_000, "nsec": log_time_ns % 1_000_000_000}
    obs = snap.observation
    out: list[tuple[str, dict[str, Any]]] = []
    pose = tuple(obs.arm.tcp_pose)
    tfs: list[dict[str, Any]] = []
    if len(pose) == 6 and all(map(math.isfinite, pose)):
        tfs.append(_tf(stamp, "base", "tool", pose[:3], _quat_from_rotvec(pose[3:])))
    width_mm = float(getattr(obs.gripper, "width_mm", 0.0) or 0.0)
    for side, pad in enumerate(PAD_FRAMES):
        t, r = pad_in_tool(side, width_mm)
        tfs.append(_tf(stamp, "tool", pad, t.tolist(), _quat_from_matrix(r)))
    # the URDFs' root links on the tree: the arm's base at the base, the gripper's at the flange
    ident = {"x": 0.0, "y": 0.0, "z": 0.0, "w": 1.0}
    tfs.append(_tf(stamp, "base", "base_link", (0.0, 0.0, 0.0), ident))
    tfs.append(_tf(stamp, "tool", "gripper_base", (0.0, 0.0, -TCP_OFFSET_M), ident))  # at the flange
    truth = getattr(snap, "truth", None)
    obj = getattr(truth, "object_pos_m", None)
    if obj is not None and all(map(math.isfinite, obj)):
        tfs.append(_tf(stamp, "base", "object", obj, {"x": 0.0, "y": 0.0, "z": 0.0, "w": 1.0}))
    out.append(("/tf", {"transforms": tfs}))  # the tick's tree in one message
    for i, frame in enumerate(obs.tactile[:2]):
        cloud = _field_cloud(stamp, frame, PAD_FRAMES[i])
        if cloud is not None:
            out.append((FIELD_TOPICS[i], cloud))
    for event in getattr(snap, "events", ()) or ():
        text = str(event)
        level = _LOG_WARNING if any(w in text for w in _WARN_WORDS) else _LOG_INFO
        out.append(("/log", {"timestamp": stamp, "level": level, "message": text[:1000], "name": "controller",
                             "file": "", "line": 0}))  # fmt: skip
    return out
