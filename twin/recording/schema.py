"""The recording's channels and their JSON schemas (draft 2020-12, what Foxglove reads).

A channel that carries one dataclass (the gripper and arm state, the estimate, the ground truth)
is declared once, in :data:`DATACLASS_TOPICS`: the dataclass, the fields it records (all by
default) and the extra fields the writer adds. Both its schema (:func:`dataclass_schema`, from
the fields' type hints) and its message (:func:`dataclass_message`) follow from that one
declaration, so a field added to the dataclass is recorded and declared at once, and a field the
writer adds is declared where it is added. The other channels are views composed of several
objects (a Tac3D frame, the contact metrics, the command, the controller's state); their schemas
are written out here. Every schema forbids undeclared properties, so a message that outgrows its
schema fails validation (``tests/test_record_replay.py`` validates a recorded run).
"""

from __future__ import annotations

import dataclasses
import enum
import types
import typing
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from controllers import Estimate
from twin.backend import ArmState, GripperState, GroundTruth
from twin.recording.codec import clean

__all__ = [
    "DATACLASS_TOPICS",
    "SCHEMAS",
    "TACTILE_TOPICS",
    "DataclassTopic",
    "dataclass_message",
    "dataclass_schema",
    "tactile_topic",
]

#: Topics of the tactile sensors, in the backend's sensor order (more sensors: /tactile/2, ...).
TACTILE_TOPICS = ("/tactile/left", "/tactile/right")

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
        "additionalProperties": False,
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


# -- schemas derived from dataclasses -------------------------------------------------------------------
def _type_schema(tp: Any) -> dict[str, Any]:
    """The JSON schema of a field's type hint (float, int, bool, str, fixed or open tuples, numpy
    arrays, enums, optionals)."""
    origin = typing.get_origin(tp)
    if origin in (typing.Union, types.UnionType):
        options = [a for a in typing.get_args(tp) if a is not type(None)]
        inner = _type_schema(options[0]) if len(options) == 1 else {}
        kinds = inner.get("type", [])
        kinds = [kinds] if isinstance(kinds, str) else list(kinds)
        return {**inner, "type": [*kinds, "null"]} if kinds else {}
    if tp is bool:
        return dict(_BOOL)
    if tp is int:
        return dict(_INT)
    if tp is float:
        return dict(_NUM_OR_NULL)  # NaN and inf are written as null
    if tp is str:
        return dict(_STR)
    if isinstance(tp, type) and issubclass(tp, enum.Enum):
        return dict(_STR)
    if origin is tuple:
        args = typing.get_args(tp)
        if len(args) == 2 and args[1] is Ellipsis:
            return {"type": "array", "items": _type_schema(args[0])}
        items = [_type_schema(a) for a in args]
        out: dict[str, Any] = {"type": "array", "minItems": len(items), "maxItems": len(items)}
        if all(i == items[0] for i in items):
            out["items"] = items[0]
        else:
            out["prefixItems"] = items
        return out
    if origin is np.ndarray or tp is np.ndarray:
        return {"type": "array", "items": _NUM_OR_NULL}
    raise TypeError(f"no JSON schema for the type {tp!r}")


@dataclass(frozen=True)
class DataclassTopic:
    """A channel carrying one dataclass: its ``fields`` (None: all), the ``extra`` properties the
    writer adds (name -> schema) and which of those are required."""

    cls: type
    title: str
    description: str
    fields: tuple[str, ...] | None = None
    extra: Mapping[str, Any] = field(default_factory=dict)
    extra_required: tuple[str, ...] = ()
    #: field -> message key, for a field whose name the common properties already use
    rename: Mapping[str, str] = field(default_factory=dict)

    def names(self) -> tuple[str, ...]:
        every = tuple(f.name for f in dataclasses.fields(self.cls))
        return every if self.fields is None else self.fields

    def key(self, name: str) -> str:
        """The message key of field ``name``."""
        return self.rename.get(name, name)


def dataclass_schema(topic: DataclassTopic) -> dict[str, Any]:
    """The channel's schema, from the dataclass's type hints and the declared extras."""
    hints = typing.get_type_hints(topic.cls)
    props = {topic.key(name): _type_schema(hints[name]) for name in topic.names()}
    required = [
        topic.key(f.name)
        for f in dataclasses.fields(topic.cls)
        if topic.key(f.name) in props
        and f.default is dataclasses.MISSING
        and f.default_factory is dataclasses.MISSING
    ]
    return _obj(topic.title, topic.description, {**props, **topic.extra}, [*topic.extra_required, *required])


def dataclass_message(topic: DataclassTopic, obj: Any, **extra: Any) -> dict[str, Any]:
    """The channel's message: the declared fields of ``obj``, JSON-ready, and ``extra``."""
    undeclared = set(extra) - set(topic.extra)
    if undeclared:
        raise KeyError(f"{topic.title}: undeclared extra fields {sorted(undeclared)}")
    if isinstance(obj, Mapping):  # ground truth replayed from a recording is a dict
        body = {topic.key(name): clean(obj.get(name)) for name in topic.names()}
    else:
        body = {topic.key(name): clean(getattr(obj, name)) for name in topic.names()}
    return {**body, **{k: clean(v) for k, v in extra.items()}}


_OBS_TIME = {"obs_time_s": {**_NUM, "description": "Observation.time_s (the backend's clock) [s]"}}

#: topic -> its dataclass declaration
DATACLASS_TOPICS: dict[str, DataclassTopic] = {
    "/gripper/state": DataclassTopic(
        GripperState,
        "gentle_grasp.GripperState",
        "Robotiq 2F-85 status registers (0-255 / codes) and the opening [mm] (twin.backend.GripperState).",
        extra=_OBS_TIME,
        extra_required=("obs_time_s",),
    ),
    "/arm/state": DataclassTopic(
        ArmState,
        "gentle_grasp.ArmState",
        "ur_rtde receive: TCP pose [m, rotation vector], TCP speed [m/s, rad/s], joints [rad] "
        "(twin.backend.ArmState).",
        extra=_OBS_TIME,
        extra_required=("obs_time_s",),
    ),
    "/estimate": DataclassTopic(
        Estimate,
        "gentle_grasp.Estimate",
        "The friction estimate after the tick (controllers.Estimate); from the first contact on. "
        "ci_low / ci_high: the 90 % credible interval; histogram: posterior mass per bin.",
        extra={"mu_control": {**_NUM, "description": "the mu the controller used this tick"}},
    ),
    "/ground_truth": DataclassTopic(
        GroundTruth,
        "gentle_grasp.GroundTruth",
        "Simulator ground truth (twin.backend.GroundTruth); only recorded on the twin. Its "
        "time_s (the simulator's clock) is recorded as sim_time_s.",
        rename={"time_s": "sim_time_s"},
    ),
}

#: topic -> JSON schema (its ``title`` is the MCAP schema name).
SCHEMAS: dict[str, dict[str, Any]] = {
    **{t: _TACTILE for t in TACTILE_TOPICS},
    "/gripper/state": dataclass_schema(DATACLASS_TOPICS["/gripper/state"]),
    "/arm/state": dataclass_schema(DATACLASS_TOPICS["/arm/state"]),
    "/contact": _CONTACT,
    "/estimate": dataclass_schema(DATACLASS_TOPICS["/estimate"]),
    "/command": _COMMAND,
    "/controller": _CONTROLLER,
    "/ground_truth": dataclass_schema(DATACLASS_TOPICS["/ground_truth"]),
}


def tactile_topic(i: int) -> str:
    return TACTILE_TOPICS[i] if i < len(TACTILE_TOPICS) else f"/tactile/{i}"
