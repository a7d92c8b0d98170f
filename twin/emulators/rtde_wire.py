"""The RTDE wire format (UR's Real-Time Data Exchange, protocol version 2), server side: message framing,
the variable names and types a UR e-Series controller knows, and the payloads it sends back.

Every message is ``uint16 size`` (big endian, the whole message including this 3-byte header), ``uint8
type``, then the payload; every number on the wire is big endian. The types (ASCII letters):

* ``V`` request protocol version: client ``uint16 version``; reply ``uint8 accepted``;
* ``v`` get URControl version: reply ``uint32 major, minor, bugfix, build``;
* ``O`` setup outputs: client ``double frequency`` then the variable names, comma separated; reply ``uint8
  recipe id`` then the variable types, comma separated (``NOT_FOUND`` for a name the controller does not
  have, and the recipe id 0: not usable);
* ``I`` setup inputs: client the variable names; reply ``uint8 recipe id`` then the types (``NOT_FOUND``,
  or ``IN_USE`` for an input another client writes; id 0 then);
* ``S`` start / ``P`` pause: reply ``uint8 accepted``;
* ``U`` data package: ``uint8 recipe id`` then the recipe's values packed in order;
* ``M`` text message (v2): ``uint8 length, message, uint8 length, source, uint8 warning level``.

The tables below are the controller's variables for the PolyScope 5 releases this emulator reports (see
:data:`CONTROLLER_VERSION`). Nothing here touches a socket; :mod:`twin.emulators.ur_controller` serves it.
"""

from __future__ import annotations

import struct
from collections.abc import Mapping, Sequence
from typing import Any

__all__ = [
    "CONTROLLER_VERSION",
    "HEADER",
    "INPUTS",
    "MAX_RECIPE_VARIABLES",
    "OUTPUTS",
    "PROTOCOL_VERSION",
    "TYPE_FORMATS",
    "Recipe",
    "RtdeProtocolError",
    "message",
    "parse_names",
    "text_message",
]

#: the only RTDE protocol version this server speaks (the one ur_rtde 1.6 asks for)
PROTOCOL_VERSION = 2
#: the URControl version the emulator reports: an e-Series on PolyScope 5.15 (ur_rtde then streams at
#: 500 Hz, asks the dashboard server for the serial number and, off localhost, for remote control)
CONTROLLER_VERSION = (5, 15, 0, 0)
HEADER = struct.Struct(">HB")
#: a recipe longer than this is refused (the controller's variables would fill about 900 slots; no real
#: client asks for more than a few dozen)
MAX_RECIPE_VARIABLES = 512
_MAX_NAME_BYTES = 64

REQUEST_PROTOCOL_VERSION = ord("V")
GET_URCONTROL_VERSION = ord("v")
TEXT_MESSAGE = ord("M")
DATA_PACKAGE = ord("U")
SETUP_OUTPUTS = ord("O")
SETUP_INPUTS = ord("I")
START = ord("S")
PAUSE = ord("P")
MESSAGE_TYPES = frozenset(
    {
        REQUEST_PROTOCOL_VERSION,
        GET_URCONTROL_VERSION,
        TEXT_MESSAGE,
        DATA_PACKAGE,
        SETUP_OUTPUTS,
        SETUP_INPUTS,
        START,
        PAUSE,
    }
)

#: struct format of each RTDE type
TYPE_FORMATS: Mapping[str, str] = {
    "BOOL": "?",
    "UINT8": "B",
    "UINT32": "I",
    "UINT64": "Q",
    "INT32": "i",
    "DOUBLE": "d",
    "VECTOR3D": "3d",
    "VECTOR6D": "6d",
    "VECTOR6INT32": "6i",
    "VECTOR6UINT32": "6I",
}
TEXT_WARNING_LEVELS = {"EXCEPTION": 0, "ERROR": 1, "WARNING": 2, "INFO": 3}


class RtdeProtocolError(ValueError):
    """A client message that breaks the protocol (one line; the connection is closed after it)."""


def _registers(prefix: str, kind: str, first: int, last: int) -> dict[str, str]:
    return {f"{prefix}_{i}": kind for i in range(first, last + 1)}


#: the controller's output variables and their types (the RTDE guide's list for PolyScope 5)
OUTPUTS: Mapping[str, str] = {
    "timestamp": "DOUBLE",
    **{n: "VECTOR6D" for n in ("target_q", "target_qd", "target_qdd", "target_current", "target_moment")},
    **{n: "VECTOR6D" for n in ("actual_q", "actual_qd", "actual_current", "actual_current_window")},
    "actual_current_as_torque": "VECTOR6D",
    "joint_control_output": "VECTOR6D",
    **{n: "VECTOR6D" for n in ("actual_TCP_pose", "actual_TCP_speed", "actual_TCP_force")},
    **{n: "VECTOR6D" for n in ("target_TCP_pose", "target_TCP_speed")},
    "actual_digital_input_bits": "UINT64",
    "joint_temperatures": "VECTOR6D",
    "actual_execution_time": "DOUBLE",
    "robot_mode": "INT32",
    "joint_mode": "VECTOR6INT32",
    "safety_mode": "INT32",
    "safety_status": "INT32",
    "actual_tool_accelerometer": "VECTOR3D",
    "speed_scaling": "DOUBLE",
    "target_speed_fraction": "DOUBLE",
    "actual_momentum": "DOUBLE",
    "actual_main_voltage": "DOUBLE",
    "actual_robot_voltage": "DOUBLE",
    "actual_robot_current": "DOUBLE",
    "actual_joint_voltage": "VECTOR6D",
    "actual_digital_output_bits": "UINT64",
    "runtime_state": "UINT32",
    "elbow_position": "VECTOR3D",
    "elbow_velocity": "VECTOR3D",
    "robot_status_bits": "UINT32",
    "safety_status_bits": "UINT32",
    "analog_io_types": "UINT32",
    **{f"standard_analog_{d}{i}": "DOUBLE" for d in ("input", "output") for i in (0, 1)},
    "io_current": "DOUBLE",
    "tool_mode": "UINT32",
    "tool_analog_input_types": "UINT32",
    "tool_analog_input0": "DOUBLE",
    "tool_analog_input1": "DOUBLE",
    "tool_output_voltage": "INT32",
    "tool_output_current": "DOUBLE",
    "tool_temperature": "DOUBLE",
    "tcp_force_scalar": "DOUBLE",
    "output_bit_registers0_to_31": "UINT32",
    "output_bit_registers32_to_63": "UINT32",
    **_registers("output_bit_register", "BOOL", 64, 127),
    **_registers("output_int_register", "INT32", 0, 47),
    **_registers("output_double_register", "DOUBLE", 0, 47),
    "input_bit_registers0_to_31": "UINT32",
    "input_bit_registers32_to_63": "UINT32",
    **_registers("input_bit_register", "BOOL", 64, 127),
    **_registers("input_int_register", "INT32", 0, 47),
    **_registers("input_double_register", "DOUBLE", 0, 47),
    "tool_output_mode": "UINT8",
    "tool_digital_output0_mode": "UINT8",
    "tool_digital_output1_mode": "UINT8",
    "payload": "DOUBLE",
    "payload_cog": "VECTOR3D",
    "payload_inertia": "VECTOR6D",
    "script_control_line": "UINT32",
    "ft_raw_wrench": "VECTOR6D",
    "joint_position_deviation_ratio": "VECTOR6D",
    "collision_detection_ratio": "DOUBLE",
    "time_scale_source": "UINT32",
}

#: the controller's input variables (what a client may write) and their types
INPUTS: Mapping[str, str] = {
    "speed_slider_mask": "UINT32",
    "speed_slider_fraction": "DOUBLE",
    **{f"{n}_mask": "UINT8" for n in ("standard_digital_output", "configurable_digital_output")},
    **{n: "UINT8" for n in ("standard_digital_output", "configurable_digital_output")},
    "tool_digital_output_mask": "UINT8",
    "tool_digital_output": "UINT8",
    "standard_analog_output_mask": "UINT8",
    "standard_analog_output_type": "UINT8",
    "standard_analog_output_0": "DOUBLE",
    "standard_analog_output_1": "DOUBLE",
    "input_bit_registers0_to_31": "UINT32",
    "input_bit_registers32_to_63": "UINT32",
    **_registers("input_bit_register", "BOOL", 64, 127),
    **_registers("input_int_register", "INT32", 0, 47),
    **_registers("input_double_register", "DOUBLE", 0, 47),
    "external_force_torque": "VECTOR6D",
}


def message(kind: int, payload: bytes = b"") -> bytes:
    """One framed message."""
    return HEADER.pack(HEADER.size + len(payload), kind) + payload


def text_message(text: str, source: str = "URControl", level: str = "INFO") -> bytes:
    """A v2 text message (``M``), the message and source cut to 255 bytes each."""
    t = text.encode("utf-8", "replace")[:255]
    s = source.encode("utf-8", "replace")[:255]
    return message(
        TEXT_MESSAGE, bytes([len(t)]) + t + bytes([len(s)]) + s + bytes([TEXT_WARNING_LEVELS[level]])
    )


def parse_names(payload: bytes) -> list[str]:
    """The comma-separated variable names of a setup request (ASCII, bounded in count and length)."""
    try:
        text = payload.decode("ascii")
    except UnicodeDecodeError:
        raise RtdeProtocolError("variable names are not ASCII") from None
    names = [n.strip() for n in text.split(",")]
    if names and names[-1] == "":  # ur_rtde ends the list with a comma
        names.pop()
    if not names:
        raise RtdeProtocolError("a recipe with no variables")
    if len(names) > MAX_RECIPE_VARIABLES:
        raise RtdeProtocolError(f"a recipe of {len(names)} variables (at most {MAX_RECIPE_VARIABLES})")
    for n in names:
        if not n or len(n) > _MAX_NAME_BYTES or not n.replace("_", "").isalnum():
            raise RtdeProtocolError(f"a malformed variable name ({len(n)} characters)")
    return names


class Recipe:
    """A set-up recipe: its id, names, types and the struct that packs or unpacks a data package of it
    (``None`` when a name was not found or in use: such a recipe cannot be used)."""

    def __init__(self, recipe_id: int, names: Sequence[str], types: Sequence[str]) -> None:
        self.id = int(recipe_id)
        self.names = tuple(names)
        self.types = tuple(types)
        usable = all(t in TYPE_FORMATS for t in self.types)
        self.struct = struct.Struct(">B" + "".join(TYPE_FORMATS[t] for t in self.types)) if usable else None
        self._widths = tuple(int(TYPE_FORMATS[t][:-1] or 1) for t in self.types) if usable else ()

    def reply(self) -> bytes:
        """The setup reply payload: the recipe id (0 if unusable) and the types."""
        return bytes([self.id if self.struct is not None else 0]) + ",".join(self.types).encode("ascii")

    def pack(self, values: Mapping[str, Any]) -> bytes:
        """A data package of this recipe from ``values`` (name -> number or sequence)."""
        assert self.struct is not None
        flat: list[Any] = [self.id]
        for name, width in zip(self.names, self._widths, strict=True):
            v = values[name]
            if width == 1:
                flat.append(v)
            else:
                flat.extend(v)
        return message(DATA_PACKAGE, self.struct.pack(*flat))

    def unpack(self, payload: bytes) -> dict[str, Any]:
        """The values of a data package payload (recipe id first), by name."""
        if self.struct is None or len(payload) != self.struct.size:
            raise RtdeProtocolError(
                f"a data package of {len(payload)} bytes for recipe {self.id} "
                f"(it packs {self.struct.size if self.struct else 0})"
            )
        flat = self.struct.unpack(payload)[1:]
        out: dict[str, Any] = {}
        i = 0
        for name, width in zip(self.names, self._widths, strict=True):
            out[name] = flat[i] if width == 1 else flat[i : i + width]
            i += width
        return out
