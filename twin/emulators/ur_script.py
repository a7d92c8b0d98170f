"""ur_rtde's control script, run by the UR controller emulator: its main loop and the commands the
rig uses, read off the script itself (``rtde_control.script`` of ur_rtde 1.6, the text the library
uploads on the script port).

The script is a register protocol. A client writes a command id to ``input_int_register_0`` and its
arguments to ``input_double_register_0..`` and ``input_int_register_1..`` (recipes 1-23 of
``RTDEControlInterface``); the script answers in ``output_int_register_0``: 1 ready for a command, 2
done with it. The register numbers shift by the offset the library injects (0, or 24 with the upper
range). One call of :meth:`ControlScript.cycle` is one pass of the script's ``while keep_running``
loop, i.e. one controller cycle (``sync()``, 2 ms on an e-Series):

* realtime commands (servoL, speedL, ...) are processed and the script signals ready at once;
* any other command is processed once (``executing_cmd``) and signals done when it returns. A
  blocking move (moveL, stopL, speedStop, servoStop) holds the loop until the arm is at rest, as the
  script's ``movel`` / ``stopl`` do; an asynchronous move runs in the script's ``move_thread``,
  whose progress ``output_int_register_2`` reports in the script's bit layout (running bit 15,
  write counter bits 16-22, operation id bits 24-30);
* command 0 clears ``executing_cmd`` and signals ready.

Commands (ids as in ur_rtde's ``RobotCommand::Type``): moveL 3, speedL 10, servoL 24, speedStop 15,
servoStop 16, protective stop 31, stopL 33, stopJ 34, the RTDE watchdog 35, zeroFtSensor 8,
setPayload 17, setTcp 29, getStepTime 26, getTcpOffset 40, isSteady 47, stop script 255. Any other
id the script knows is not emulated: it is logged by name, counted and answered done (so a client
does not wait out its 300 s timeout); an id the script does not know is answered done, as the
script does. The motions run on :class:`ArmDrive` (the twin's arm) with the limits a controller
applies: a non-finite argument or a target out of the UR5e's reach is a runtime error that stops
the program, as on the controller.

``stopj(a)`` (a sync stopL before any asynchronous one: the script's ``stop_type`` starts at 0) is a
joint-space stop on the robot; the twin's arm is driven in Cartesian space, so it is a TCP stop at
``a`` m/s^2 here.
"""

from __future__ import annotations

import logging
import math
import re
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Protocol

__all__ = [
    "COMMAND_NAMES",
    "EMULATED_COMMANDS",
    "REALTIME_COMMANDS",
    "ArmDrive",
    "ControlScript",
    "Registers",
    "ScriptError",
    "is_control_script",
    "register_offsets",
]

logger = logging.getLogger(__name__)

#: ur_rtde's command ids (``RobotCommand::Type``) and their names
COMMAND_NAMES = {
    0: "NO_CMD", 1: "MOVEJ", 2: "MOVEJ_IK", 3: "MOVEL", 4: "MOVEL_FK", 6: "FORCE_MODE", 7: "FORCE_MODE_STOP",
    8: "ZERO_FT_SENSOR", 9: "SPEEDJ", 10: "SPEEDL", 11: "SERVOJ", 12: "SERVOC", 13: "SET_STD_DIGITAL_OUT",
    14: "SET_TOOL_DIGITAL_OUT", 15: "SPEED_STOP", 16: "SERVO_STOP", 17: "SET_PAYLOAD", 18: "TEACH_MODE",
    19: "END_TEACH_MODE", 20: "FORCE_MODE_SET_DAMPING", 21: "FORCE_MODE_SET_GAIN_SCALING",
    22: "SET_SPEED_SLIDER", 23: "SET_STD_ANALOG_OUT", 24: "SERVOL", 25: "TOOL_CONTACT", 26: "GET_STEPTIME",
    27: "GET_ACTUAL_JOINT_POSITIONS_HISTORY", 28: "GET_TARGET_WAYPOINT", 29: "SET_TCP",
    30: "GET_INVERSE_KINEMATICS_ARGS", 31: "PROTECTIVE_STOP", 33: "STOPL", 34: "STOPJ", 35: "SET_WATCHDOG",
    36: "IS_POSE_WITHIN_SAFETY_LIMITS", 37: "IS_JOINTS_WITHIN_SAFETY_LIMITS", 38: "GET_JOINT_TORQUES",
    39: "POSE_TRANS", 40: "GET_TCP_OFFSET", 41: "JOG_START", 42: "JOG_STOP",
    43: "GET_FORWARD_KINEMATICS_DEFAULT", 44: "GET_FORWARD_KINEMATICS_ARGS", 45: "MOVE_PATH",
    46: "GET_INVERSE_KINEMATICS_DEFAULT", 47: "IS_STEADY",
    48: "SET_CONF_DIGITAL_OUT", 49: "SET_INPUT_INT_REGISTER", 50: "SET_INPUT_DOUBLE_REGISTER",
    51: "MOVE_UNTIL_CONTACT", 52: "FREEDRIVE_MODE", 53: "END_FREEDRIVE_MODE", 54: "GET_FREEDRIVE_STATUS",
    55: "SET_EXTERNAL_FORCE_TORQUE", 56: "FT_RTDE_INPUT_ENABLE", 57: "ENABLE_EXTERNAL_FT_SENSOR",
    58: "GET_ACTUAL_TOOL_FLANGE_POSE", 59: "SET_GRAVITY", 60: "GET_INVERSE_KINEMATICS_HAS_SOLUTION_DEFAULT",
    61: "GET_INVERSE_KINEMATICS_HAS_SOLUTION_ARGS", 62: "START_CONTACT_DETECTION",
    63: "STOP_CONTACT_DETECTION", 64: "READ_CONTACT_DETECTION", 65: "SET_TARGET_PAYLOAD",
    66: "DIRECT_TORQUE", 67: "GET_MASS_MATRIX",
    68: "GET_CORIOLIS_AND_CENTRIFUGAL_TORQUES", 69: "GET_TARGET_JOINT_ACCELERATIONS", 70: "GET_JACOBIAN",
    71: "GET_JACOBIAN_TIME_DERIVATIVE", 99: "WATCHDOG", 255: "STOP_SCRIPT",
}  # fmt: skip
#: the commands the script's main loop processes without the done handshake (its realtime list)
REALTIME_COMMANDS = frozenset({24, 11, 9, 10, 6, 25, 26, 27, 38, 58, 66, 67, 68, 69, 70, 71})
#: the commands this interpreter executes (the rest are logged as not emulated)
EMULATED_COMMANDS = frozenset({0, 3, 8, 10, 15, 16, 17, 24, 26, 29, 31, 33, 34, 35, 40, 47, 255})

READY_FOR_CMD = 1
DONE_WITH_CMD = 2
#: the UR5e's reach from the base axis [m]: a target farther away has no inverse kinematics
UR5E_REACH_M = 0.85
STEP_TIME_S = 0.002


class ScriptError(RuntimeError):
    """A runtime error of the control script (the program stops, as on the controller)."""


class ArmDrive(Protocol):
    """The arm the script moves (the twin's TCP trajectory)."""

    def move_l(self, pose: Sequence[float], speed: float, acceleration: float) -> None: ...
    def speed_l(self, xd: Sequence[float], acceleration: float) -> None: ...
    def servo_l(
        self, pose: Sequence[float], speed: float, acceleration: float, lookahead_s: float
    ) -> None: ...
    def stop(self, deceleration: float) -> None: ...
    def moving(self) -> bool: ...


@dataclass
class Registers:
    """The controller's general purpose registers (48 of each kind; a client writes the inputs)."""

    input_int: list[int] = field(default_factory=lambda: [0] * 48)
    input_double: list[float] = field(default_factory=lambda: [0.0] * 48)
    output_int: list[int] = field(default_factory=lambda: [0] * 48)
    output_double: list[float] = field(default_factory=lambda: [0.0] * 48)


_MARKERS = ("def rtde_control():", "# HEADER_BEGIN", "RTDE Control Script Loaded", "def process_cmd(cmd):")


def is_control_script(program: str) -> bool:
    """Whether ``program`` is ur_rtde's control script (its definition and markers are all there)."""
    return all(m in program for m in _MARKERS)


_OFFSET = re.compile(r"global reg_offset_(float|int) = *(\d+)")


def register_offsets(program: str) -> tuple[int, int]:
    """The (float, int) register offsets ur_rtde injected into its script (0 or 24)."""
    found = {k: int(v) for k, v in _OFFSET.findall(program)}
    offsets = (found.get("float", 0), found.get("int", 0))
    for o in offsets:
        if o not in (0, 24):
            raise ScriptError(f"register offset {o} (the script uses 0 or 24)")
    return offsets


def _finite(values: Sequence[float], what: str) -> list[float]:
    out = [float(v) for v in values]
    if not all(math.isfinite(v) for v in out):
        raise ScriptError(f"{what}: a non-finite argument")
    return out


class ControlScript:
    """One running instance of the control script over ``regs`` and ``arm`` (see the module docstring).

    ``on_protective_stop`` is how the script's ``protective_stop()`` reaches the controller;
    ``on_watchdog(min_hz)`` its ``rtde_set_watchdog``; ``on_text(message)`` its ``textmsg`` of errors.
    """

    def __init__(
        self,
        regs: Registers,
        arm: ArmDrive,
        *,
        offsets: tuple[int, int] = (0, 0),
        on_protective_stop: Callable[[], None] = lambda: None,
        on_watchdog: Callable[[float], None] = lambda hz: None,
        on_text: Callable[[str], None] = lambda text: None,
    ) -> None:
        self.regs = regs
        self.arm = arm
        self.off_float, self.off_int = offsets
        self._on_protective_stop = on_protective_stop
        self._on_watchdog = on_watchdog
        self._on_text = on_text
        self.keep_running = True
        self.executing_cmd = False
        self.blocked: str | None = None  # the blocking call holding the main loop (movel, stopl)
        self.move_thread = False  # an asynchronous move or stop is running
        self.is_speeding = False
        self.is_servoing = False
        self.stop_type = 0  # 0 stopj, 1 stopl (set by an asynchronous stop)
        self.async_wr_count = 0
        self.async_op_id = 0
        self.payload: tuple[float, float, float, float] = (0.0, 0.0, 0.0, 0.0)
        self.tcp_offset: tuple[float, ...] = (0.0,) * 6
        self.commands = 0  #: commands processed
        self.not_emulated: dict[str, int] = {}  #: known commands this interpreter does not execute, by name
        # the script's start: reset_async_progress(); signal_ready()
        self._write_async_progress(-1)
        self._out_int(0, READY_FOR_CMD)

    # -- registers, with the script's offsets -------------------------------------------------------------
    def _in_int(self, i: int) -> int:
        return int(self.regs.input_int[i + self.off_int])

    def _in_float(self, i: int) -> float:
        return float(self.regs.input_double[i + self.off_float])

    def _in_floats(self, i: int, n: int) -> list[float]:
        return [self._in_float(i + k) for k in range(n)]

    def _out_int(self, i: int, value: int) -> None:
        self.regs.output_int[i + self.off_int] = int(value)

    def _out_floats(self, i: int, values: Sequence[float]) -> None:
        for k, v in enumerate(values):
            self.regs.output_double[i + k + self.off_float] = float(v)

    def _write_async_progress(self, value: int) -> None:
        """The script's ``write_async_progress_register`` (bit layout in the module docstring)."""
        self.async_wr_count = 0 if self.async_wr_count + 1 > 127 else self.async_wr_count + 1
        if value == 0:
            self.async_op_id = 0 if self.async_op_id + 1 > 127 else self.async_op_id + 1
        reg = self.async_wr_count * 65536 + self.async_op_id * 16777216
        if value >= 0:
            reg += min(value, 32767) + 32768
        self._out_int(2, reg)

    # -- the main loop --------------------------------------------------------------------------------------
    def cycle(self) -> bool:
        """One pass of the main loop; False once the script has ended (stop script or a runtime error,
        which is raised as :class:`ScriptError` after the script has ended)."""
        if not self.keep_running:
            return False
        try:
            self._threads()
            if self.blocked is not None:
                if self.arm.moving():
                    return True
                self.blocked = None
                self._out_int(0, DONE_WITH_CMD)  # the blocking call returned: process_cmd signals done
                return True
            cmd = self._in_int(0)
            if cmd in REALTIME_COMMANDS:
                self._process(cmd)
                self._out_int(0, READY_FOR_CMD)
            elif cmd == 0:
                self.executing_cmd = False
                self._out_int(0, READY_FOR_CMD)
            else:
                if not self.executing_cmd:
                    self.keep_running = self._process(cmd)
                self.executing_cmd = True
        except ScriptError:
            self.keep_running = False
            raise
        return self.keep_running

    def _threads(self) -> None:
        """The script's move and stop threads end (and signal it) when the arm is at rest."""
        if self.move_thread and not self.arm.moving():
            self.move_thread = False
            self._write_async_progress(-1)

    def _stop_async_move(self) -> None:
        if self.move_thread:
            self.move_thread = False
            self._write_async_progress(-1)

    def _process(self, cmd: int) -> bool:
        """``process_cmd``: False for stop script (the loop ends), True otherwise."""
        self.commands += 1
        if cmd == 3:  # movel(pose, a, v), async in move_thread
            pose = self._target(self._in_floats(0, 6), "movel")
            v, a = _finite((self._in_float(6), self._in_float(7)), "movel")
            self._stop_async_move()
            self.arm.move_l(pose, v, a)
            if self._in_int(1) == 1:
                self.move_thread = True
                self._write_async_progress(0)
            else:
                self.blocked = "movel"
                return True
        elif cmd == 10:  # speedL: the speed thread re-issues speedl until speedStop
            xd = _finite(self._in_floats(0, 6), "speedl")
            (a,) = _finite((self._in_float(6),), "speedl")
            self.is_speeding = True
            self.arm.speed_l(xd, a)
        elif cmd == 24:  # servoL: the servo thread tracks the latest target (servoj of its IK)
            pose = self._target(self._in_floats(0, 6), "servol")
            v, a, _t, lookahead, _gain = _finite(self._in_floats(6, 5), "servol")
            self.is_servoing = True
            self.arm.servo_l(pose, v, a, lookahead)
        elif cmd in (15, 16):  # speed_stop / servo_stop: kill the thread, then a blocking stopl
            (dec,) = _finite((self._in_float(0),), "stopl")
            self.is_speeding = self.is_speeding and cmd != 15
            self.is_servoing = self.is_servoing and cmd != 16
            self.arm.stop(dec)
            self.blocked = "stopl"
            return True
        elif cmd in (33, 34):  # exec_stopl_stopj
            (dec,) = _finite((self._in_float(0),), "stopl")
            self._stop_async_move()
            self.arm.stop(dec)
            if self._in_int(1) == 1:
                self.stop_type = 1 if cmd == 33 else 0
                self.move_thread = True  # the stop thread signals like a move
                self._write_async_progress(0)
            else:
                self.blocked = "stopl" if self.stop_type == 1 else "stopj"
                return True
        elif cmd == 31:
            self._on_protective_stop()
        elif cmd == 35:
            (hz,) = _finite((self._in_float(0),), "rtde_set_watchdog")
            self._on_watchdog(hz)
        elif cmd == 17:
            self.payload = tuple(_finite(self._in_floats(0, 4), "set_payload"))  # type: ignore[assignment]
        elif cmd == 29:
            self.tcp_offset = tuple(_finite(self._in_floats(0, 6), "set_tcp"))
            if any(self.tcp_offset):
                self._on_text(
                    "set_tcp: the twin's TCP is fixed at the pads' centre; the offset is stored only"
                )
        elif cmd == 26:
            self._out_floats(0, [STEP_TIME_S])
        elif cmd == 40:
            self._out_floats(0, self.tcp_offset)
        elif cmd == 47:
            self._out_int(1, 0 if self.arm.moving() else 1)
        elif cmd == 255:
            return False
        elif cmd in COMMAND_NAMES and cmd not in EMULATED_COMMANDS:
            name = COMMAND_NAMES[cmd]
            self.not_emulated[name] = self.not_emulated.get(name, 0) + 1
            logger.error(
                "UR controller emulator: ur_rtde command %d (%s) is not emulated; answered done", cmd, name
            )
            self._on_text(f"command {name} is not emulated")
        if cmd not in REALTIME_COMMANDS:
            self._out_int(0, DONE_WITH_CMD)
        return True

    def _target(self, pose: Sequence[float], what: str) -> list[float]:
        p = _finite(pose, what)
        if math.hypot(p[0], p[1]) > UR5E_REACH_M or abs(p[2]) > UR5E_REACH_M + 0.2:
            raise ScriptError(f"{what}: inverse kinematics failed, the target is out of the UR5e's reach")
        return p
