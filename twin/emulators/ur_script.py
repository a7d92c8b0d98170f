"""ur_rtde's control script, run by the UR controller emulator: its main loop and its commands, read off
the script itself (``rtde_control.script`` of ur_rtde 1.6, the text the library uploads on the script
port).

The script is a register protocol. A client writes a command id to ``input_int_register_0`` and its
arguments to ``input_double_register_0..`` and ``input_int_register_1..`` (the recipes of
``RTDEControlInterface``); the script answers in ``output_int_register_0``: 1 ready for a command, 2
done with it. The register numbers shift by the offset the library injects (0, or 24 with the upper
range). One call of :meth:`ControlScript.cycle` is one pass of the script's ``while keep_running``
loop, i.e. one controller cycle (``sync()``, 2 ms on an e-Series):

* realtime commands (servoJ, servoL, speedJ, speedL, ...) are processed and the script signals ready
  at once;
* any other command is processed once (``executing_cmd``) and signals done when it returns. A
  blocking move (moveJ, moveL, movePath, moveUntilContact, the stops) holds the loop until it has
  ended, as the script's ``movej`` / ``movel`` / ``stopl`` do; an asynchronous move runs in the script's
  ``move_thread``, whose progress ``output_int_register_2`` reports in the script's bit layout (running
  bit 15, the progress in bits 0-14, write counter bits 16-22, operation id bits 24-30);
* command 0 clears ``executing_cmd`` and signals ready.

Emulated (ids as in ur_rtde's ``RobotCommand::Type``): moveJ 1, moveJ_IK 2, moveL 3, moveL_FK 4,
zeroFtSensor 8, speedJ 9, speedL 10, servoJ 11, speedStop 15, servoStop 16, setPayload 17, servoL 24,
getStepTime 26, getActualJointPositionsHistory 27 (the present angles), setTcp 29, protective stop 31,
stopL 33, stopJ 34, the RTDE watchdog 35, isPoseWithinSafetyLimits 36 and isJointsWithinSafetyLimits 37
(the reach and the joint limits), getTcpOffset 40, getForwardKinematics 43 / 44,
movePath 45, getInverseKinematics 46, isSteady 47, moveUntilContact 51, getActualToolFlangePose 58,
getInverseKinematicsHasSolution 60 / 61, stop script 255. The motions run on :class:`ArmDrive` (the
twin's arm, :mod:`twin.sim.kinematics`) on the UR5e's kinematics (:mod:`twin.rig_geometry`), with the
limits a controller applies: a non-finite argument, a pose with no inverse kinematics, or joint angles
outside the joint limits are a runtime error that stops the program, as on the controller.

* movePath: ur_rtde injects the path into the script it uploads (``exec_move_path``: one
  ``signal_async_progress(i)`` and one ``movej`` / ``movel`` / ``movep`` per entry, a pose ``p[...]`` or joint
  angles); :func:`parse_move_path` reads it back and the script runs it as ur_rtde's code does. A blend
  radius r > 0 ends an entry when the TCP is within r of its target and starts the next one from the
  motion's speed along it (the controller blends along a curve instead). movep runs as movel.
* moveUntilContact: speedL until the twin's gripper touches the table or the object
  (:meth:`ArmDrive.clearance_m`), a stopL at 3 m/s^2, then a moveL back to the pose where the clearance
  reached zero (interpolated between two cycles), as the script's ``tool_contact`` and
  ``get_actual_joint_positions_history`` do.
* A sync ``stopj(a)`` after a Cartesian motion stops the TCP at ``a`` m/s^2 (the controller decelerates
  the joints at ``a`` rad/s^2).

Any other command the script knows (force mode, teach and freedrive modes, servoC, direct torque, the
I/O and dynamics queries, ...) cannot be honoured by the twin: it is a runtime error (the program stops,
so the client's next call returns False and ``isProgramRunning()`` reads False), named, counted and
logged once per kind per second, never "done". An id the script does not know is answered done, as the
script does, and logged the same way.
"""

from __future__ import annotations

import logging
import math
import re
import time
from collections import Counter, deque
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Protocol

import numpy as np

from twin.rig_geometry import (
    JOINT_LIMITS_RAD,
    flange_of_tcp,
    flange_transform,
    inverse_kinematics,
    pose_transform,
    tcp_transform,
    transform_pose,
)

__all__ = [
    "COMMAND_NAMES",
    "EMULATED_COMMANDS",
    "REALTIME_COMMANDS",
    "ArmDrive",
    "ControlScript",
    "PathEntry",
    "Registers",
    "ScriptError",
    "is_control_script",
    "parse_move_path",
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
#: the commands this interpreter executes (the rest of the script's are refused)
EMULATED_COMMANDS = frozenset(
    {0, 1, 2, 3, 4, 8, 9, 10, 11, 15, 16, 17, 24, 26, 27, 29, 31, 33, 34, 35, 36, 37, 40, 43, 44, 45, 46, 47,
     51, 58, 60, 61, 255}
)  # fmt: skip

READY_FOR_CMD = 1
DONE_WITH_CMD = 2
#: the UR5e's reach from the base axis [m]: a target farther away has no inverse kinematics
UR5E_REACH_M = 0.85
STEP_TIME_S = 0.002
#: moveUntilContact's stop after the contact [m/s^2] and its return move (movel's defaults)
CONTACT_STOP_DECEL = 3.0
CONTACT_RETURN_SPEED, CONTACT_RETURN_ACCEL = 0.25, 1.2
#: a movePath longer than this is refused (the script's text is bounded too)
MAX_PATH_ENTRIES = 10_000
#: one log line per command kind in this many seconds, with the count since the last
LOG_EVERY_S = 1.0


class ScriptError(RuntimeError):
    """A runtime error of the control script (the program stops, as on the controller)."""


class ArmDrive(Protocol):
    """The arm the script moves (the twin's arm): Cartesian and joint-space motions, its state."""

    def move_l(self, pose: Sequence[float], speed: float, acceleration: float) -> None: ...
    def speed_l(self, xd: Sequence[float], acceleration: float) -> None: ...
    def stop(self, deceleration: float) -> None: ...
    def move_j(self, q: Sequence[float], speed: float, acceleration: float) -> None: ...
    def speed_j(self, qd: Sequence[float], acceleration: float) -> None: ...
    def servo_j(self, q: Sequence[float], gain: float) -> None: ...
    def stop_j(self, deceleration: float) -> None: ...
    def watch_contact(self, on: bool) -> None: ...
    def moving(self) -> bool: ...
    def pose(self) -> tuple[float, ...]: ...
    def joints(self) -> tuple[float, ...]: ...
    def clearance_m(self) -> float:
        """The gripper's distance to the table or the object [m] while a contact is watched (<= 0:
        touching)."""
        ...


@dataclass(frozen=True, slots=True)
class PathEntry:
    """One entry of a movePath: ``movej`` / ``movel`` / ``movep`` to a pose or to joint angles."""

    move: str
    joints: bool
    target: tuple[float, ...]
    acceleration: float
    speed: float
    blend: float


_PATH_LINE = re.compile(r"(movej|movel|movep)\((p?)\[([^\]]*)\],a=([^,]+),v=([^,]+),r=([^)]+)\)$")
_PROGRESS_LINE = re.compile(r"signal_async_progress\((\d+)\)$")


def parse_move_path(program: str) -> tuple[PathEntry, ...]:
    """The path ur_rtde injected into ``exec_move_path`` of its script (empty when there is none). A line
    there that is not ur_rtde's path code is a :class:`ScriptError` (the program does not start)."""
    marker = "# inject move path\n"
    at = program.find(marker)
    if at < 0:
        return ()
    entries: list[PathEntry] = []
    for line in program[at + len(marker) :].splitlines():
        text = line.strip()
        if text == "end":
            break
        if not text or _PROGRESS_LINE.match(text):
            continue
        m = _PATH_LINE.match(text)
        if m is None:
            raise ScriptError(f"exec_move_path: a line that is not a path entry ({len(text)} characters)")
        if len(entries) >= MAX_PATH_ENTRIES:
            raise ScriptError(f"exec_move_path: more than {MAX_PATH_ENTRIES} entries")
        try:
            target = tuple(float(v) for v in m.group(3).split(","))
            a, v, r = float(m.group(4)), float(m.group(5)), float(m.group(6))
        except ValueError:
            raise ScriptError("exec_move_path: a number that does not parse") from None
        if len(target) != 6 or not all(math.isfinite(x) for x in (*target, a, v, r)):
            raise ScriptError("exec_move_path: an entry needs 6 finite values and finite a, v, r")
        entries.append(PathEntry(m.group(1), m.group(2) != "p", target, a, v, max(r, 0.0)))
    return tuple(entries)


class _RateLimitedLog:
    """A log line per key at most once per ``LOG_EVERY_S``, with the count of the calls since the last."""

    def __init__(self, clock: Callable[[], float] = time.monotonic) -> None:
        self._clock = clock
        self._last: dict[str, tuple[float, int]] = {}  # key -> (time of the last line, calls since)

    def __call__(self, key: str, message: str) -> None:
        now = self._clock()
        last, since = self._last.get(key, (-math.inf, 0))
        since += 1
        if now - last >= LOG_EVERY_S:
            suffix = "" if since == 1 else f" ({since} times since the last report)"
            logger.error("UR controller emulator: %s%s", message, suffix)
            self._last[key] = (now, 0)
        else:
            self._last[key] = (last, since)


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


class _Rest:
    """A blocking move, or a move thread: it ends when the arm is at rest."""

    def __init__(self, name: str) -> None:
        self.name = name

    def step(self, script: ControlScript) -> bool:
        return not script.arm.moving()


class _PathRun:
    """movePath's ``exec_move_path``: its entries one after another, each announced by its index."""

    name = "move_path"

    def __init__(self, entries: Sequence[PathEntry]) -> None:
        self._entries = list(entries)
        self._next = 0
        self._target: np.ndarray | None = None  # the running entry's TCP position
        self._blend = 0.0

    def step(self, script: ControlScript) -> bool:
        if self._target is not None:
            at_rest = not script.arm.moving()
            last = self._next >= len(self._entries)
            near = (
                self._blend > 0.0
                and not last
                and (float(np.linalg.norm(np.asarray(script.arm.pose()[:3]) - self._target)) < self._blend)
            )
            if not (at_rest or near):
                return False
        if self._next >= len(self._entries):
            return True
        e = self._entries[self._next]
        script._write_async_progress(self._next)  # signal_async_progress(i)
        self._next += 1
        script.run_entry(e)
        self._target = script.entry_tcp(e)[:3, 3]
        self._blend = e.blend
        return False


class _ContactRun:
    """moveUntilContact: speedL until the gripper touches, a stop, a moveL back to the contact's pose."""

    name = "move_until_contact"

    def __init__(self, xd: Sequence[float], acceleration: float) -> None:
        self.xd, self.acceleration = list(xd), acceleration
        self.phase = "start"
        self._last: tuple[list[float], float] | None = None  # the previous cycle's (pose, clearance)
        self.contact_pose: list[float] | None = None

    def step(self, script: ControlScript) -> bool:
        arm = script.arm
        if self.phase == "start":
            arm.watch_contact(True)
            arm.speed_l(self.xd, self.acceleration)
            self.phase = "seek"
            return False
        if self.phase == "seek":
            pose, gap = list(arm.pose()), arm.clearance_m()
            script.check_reach(pose, "move_until_contact")
            if gap > 0.0 or math.isnan(gap):
                self._last = (pose, gap)
                return False
            if self._last is None:
                self.contact_pose = pose  # touching from the start
            else:
                p0, g0 = self._last
                w = g0 / (g0 - gap)
                self.contact_pose = [a + w * (b - a) for a, b in zip(p0, pose, strict=True)]
            arm.watch_contact(False)
            arm.stop(CONTACT_STOP_DECEL)
            self.phase = "stop"
            return False
        if arm.moving():
            return False
        if self.phase == "stop":
            assert self.contact_pose is not None
            arm.move_l(self.contact_pose, CONTACT_RETURN_SPEED, CONTACT_RETURN_ACCEL)
            self.phase = "return"
            return False
        return True


class ControlScript:
    """One running instance of the control script over ``regs`` and ``arm`` (see the module docstring).

    ``path``: the movePath injected into the uploaded script (:func:`parse_move_path`).
    ``on_protective_stop`` is how the script's ``protective_stop()`` reaches the controller;
    ``on_watchdog(min_hz)`` its ``rtde_set_watchdog``; ``on_text(message)`` its ``textmsg`` of errors.
    """

    def __init__(
        self,
        regs: Registers,
        arm: ArmDrive,
        *,
        offsets: tuple[int, int] = (0, 0),
        path: Sequence[PathEntry] = (),
        on_protective_stop: Callable[[], None] = lambda: None,
        on_watchdog: Callable[[float], None] = lambda hz: None,
        on_text: Callable[[str], None] = lambda text: None,
        clock: Callable[[], float] = time.monotonic,
    ) -> None:
        self.regs = regs
        self.arm = arm
        self.off_float, self.off_int = offsets
        self.path = tuple(path)
        self._on_protective_stop = on_protective_stop
        self._on_watchdog = on_watchdog
        self._on_text = on_text
        self._log = _RateLimitedLog(clock)
        self.keep_running = True
        self.executing_cmd = False
        self._blocking: _Rest | _PathRun | _ContactRun | None = None  # the call holding the main loop
        self._move_thread: _Rest | _PathRun | None = None  # the running asynchronous move or stop
        self.is_speeding = False
        self.is_servoing = False
        self._servo: tuple[list[float], float, float] | None = None  # the servo thread's (q, lookahead, gain)
        self._servo_window: deque[list[float]] = deque()  # its latest targets, one per cycle
        self.speed_type = 0  # 0 speedl, 1 speedj
        self.stop_type = 0  # 0 stopj, 1 stopl (set by an asynchronous stop)
        self.async_wr_count = 0
        self.async_op_id = 0
        self.payload: tuple[float, float, float, float] = (0.0, 0.0, 0.0, 0.0)
        self.tcp_offset: tuple[float, ...] = (0.0,) * 6
        self.commands = 0  #: commands processed
        self.not_emulated: Counter[str] = Counter()  #: commands refused (or unknown), by name
        # the script's start: reset_async_progress(); signal_ready()
        self._write_async_progress(-1)
        self._out_int(0, READY_FOR_CMD)

    @property
    def blocked(self) -> str | None:
        """The blocking call holding the main loop (movej, movel, stopl, move_path, ...), or None."""
        return None if self._blocking is None else self._blocking.name

    @property
    def move_thread(self) -> bool:
        """Whether an asynchronous move or stop is running."""
        return self._move_thread is not None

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
            if self._blocking is not None:
                if not self._blocking.step(self):
                    return True
                self._blocking = None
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
        """The script's threads: the servo thread's servoj on its latest target, once per cycle; the move
        and stop threads end (and signal it) when their motion has ended."""
        if self.is_servoing and self._servo is not None:
            q, lookahead, gain = self._servo
            window = self._servo_window
            window.append(q)
            while len(window) > max(1, round(lookahead / STEP_TIME_S)):
                window.popleft()
            # the lookahead smooths: the arm tracks the targets' mean over that time
            self.arm.servo_j([sum(v) / len(window) for v in zip(*window, strict=True)], gain)
        if self._move_thread is not None and self._move_thread.step(self):
            self._move_thread = None
            self._write_async_progress(-1)

    def _servo_to(self, q: list[float], lookahead: float, gain: float) -> None:
        """servoj(q, t, lookahead_time, gain) in the servo thread (started by the first call)."""
        if not (0.03 <= lookahead <= 0.2 and 100.0 <= gain <= 2000.0):
            raise ScriptError("servoj: lookahead_time in [0.03, 0.2] s and gain in [100, 2000]")
        if not self.is_servoing:
            self._servo_window.clear()
        self.is_servoing = True
        self._servo = (q, lookahead, gain)

    def _stop_async_move(self) -> None:
        if self._move_thread is not None:
            self._move_thread = None
            self._write_async_progress(-1)

    def _start(self, job: _Rest | _PathRun, asynchronous: bool) -> bool:
        """Run ``job`` in the move thread (signalled as started) or as a blocking call."""
        if asynchronous:
            self._move_thread = job
            self._write_async_progress(0)
            if isinstance(job, _PathRun):
                job.step(self)  # the thread begins the path in the same cycle
            self._out_int(0, DONE_WITH_CMD)
        else:
            self._blocking = job
            if isinstance(job, _PathRun):
                job.step(self)
        return True

    # -- kinematics, as the controller's script functions --------------------------------------------------
    def check_reach(self, pose: Sequence[float], what: str) -> list[float]:
        p = _finite(pose, what)
        if math.hypot(p[0], p[1]) > UR5E_REACH_M or abs(p[2]) > UR5E_REACH_M + 0.2:
            raise ScriptError(f"{what}: inverse kinematics failed, the target is out of the UR5e's reach")
        return p

    def _joints(self, q: Sequence[float], what: str) -> list[float]:
        out = _finite(q, what)
        for qi, (lo, hi) in zip(out, JOINT_LIMITS_RAD, strict=True):
            if not lo <= qi <= hi:
                raise ScriptError(f"{what}: a joint position outside the joint limits")
        return out

    def _inverse(self, pose: Sequence[float], seed: Sequence[float] | None = None) -> list[float] | None:
        """``get_inverse_kin``: the joint angles for a TCP pose nearest ``seed`` (the present ones)."""
        q = inverse_kinematics(
            flange_of_tcp(pose_transform(pose)), self.arm.joints() if seed is None else seed
        )
        return None if q is None else [float(x) for x in q]

    def entry_tcp(self, e: PathEntry) -> np.ndarray:
        """The TCP transform a path entry ends at."""
        return tcp_transform(e.target) if e.joints else pose_transform(e.target)

    def run_entry(self, e: PathEntry) -> None:
        """Start one path entry's motion."""
        what = f"move_path {e.move}"
        if e.move == "movej":
            if e.joints:
                q = self._joints(e.target, what)
            else:
                found = self._inverse(self.check_reach(e.target, what))
                if found is None:
                    raise ScriptError(f"{what}: inverse kinematics failed")
                q = found
            self.arm.move_j(q, e.speed, e.acceleration)
        else:
            pose = transform_pose(tcp_transform(self._joints(e.target, what))) if e.joints else e.target
            self.arm.move_l(self.check_reach(pose, what), e.speed, e.acceleration)

    def _refuse(self, cmd: int) -> None:
        name = COMMAND_NAMES[cmd]
        self.not_emulated[name] += 1
        self._log(name, f"ur_rtde command {cmd} ({name}) is not emulated; the program stops")
        self._on_text(f"command {name} is not emulated")
        raise ScriptError(f"{name} is not emulated by the twin's controller")

    def _process(self, cmd: int) -> bool:
        """``process_cmd``: False for stop script (the loop ends), True otherwise."""
        self.commands += 1
        if cmd in (1, 2):  # movej(q) / movej(get_inverse_kin(pose)), async in move_thread
            what = "movej" if cmd == 1 else "movej_ik"
            if cmd == 1:
                q = self._joints(self._in_floats(0, 6), what)
            else:
                found = self._inverse(self.check_reach(self._in_floats(0, 6), what))
                if found is None:
                    raise ScriptError(f"{what}: inverse kinematics failed")
                q = found
            v, a = _finite((self._in_float(6), self._in_float(7)), what)
            self._stop_async_move()
            self.arm.move_j(q, v, a)
            return self._start(_Rest(what), self._in_int(1) == 1)
        if cmd in (3, 4):  # movel(pose) / movel(q), async in move_thread
            what = "movel" if cmd == 3 else "movel_fk"
            if cmd == 3:
                pose = self.check_reach(self._in_floats(0, 6), what)
            else:
                pose = transform_pose(tcp_transform(self._joints(self._in_floats(0, 6), what)))
            v, a = _finite((self._in_float(6), self._in_float(7)), what)
            self._stop_async_move()
            self.arm.move_l(pose, v, a)
            return self._start(_Rest("movel"), self._in_int(1) == 1)
        if cmd == 45:  # movePath: exec_move_path, async in move_thread
            self._stop_async_move()
            return self._start(_PathRun(self.path), self._in_int(1) == 1)
        if cmd == 51:  # move_until_contact (blocking)
            xd = _finite(self._in_floats(0, 6), "move_until_contact")
            (a,) = _finite((self._in_float(12),), "move_until_contact")
            self._blocking = _ContactRun(xd, a)
            return True
        if cmd in (15, 16, 33, 34):
            return self._stop(cmd)
        if cmd == 9:  # speedJ: the speed thread re-issues speedj until speedStop
            qd = _finite(self._in_floats(0, 6), "speedj")
            (a,) = _finite((self._in_float(6),), "speedj")
            self.is_speeding, self.speed_type = True, 1
            self.arm.speed_j(qd, a)
        elif cmd == 10:  # speedL: the speed thread re-issues speedl until speedStop
            xd = _finite(self._in_floats(0, 6), "speedl")
            (a,) = _finite((self._in_float(6),), "speedl")
            self.is_speeding, self.speed_type = True, 0
            self.arm.speed_l(xd, a)
        elif cmd == 11:  # servoJ: the servo thread tracks the latest target
            q = self._joints(self._in_floats(0, 6), "servoj")
            _v, _a, _t, lookahead, gain = _finite(self._in_floats(6, 5), "servoj")
            self._servo_to(q, lookahead, gain)
        elif cmd == 24:  # servoL: the servo thread tracks the latest target, servoj of its IK
            pose = self.check_reach(self._in_floats(0, 6), "servol")
            _v, _a, _t, lookahead, gain = _finite(self._in_floats(6, 5), "servol")
            seed = self._servo[0] if self.is_servoing and self._servo is not None else None
            found = self._inverse(pose, seed)
            if found is None:
                raise ScriptError("servol: inverse kinematics failed")
            self._servo_to(found, lookahead, gain)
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
        elif cmd == 27:  # the joint positions some steps ago: the present ones (the twin keeps no history)
            self._out_floats(0, self.arm.joints())
        elif cmd == 40:
            self._out_floats(0, self.tcp_offset)
        elif cmd in (36, 37):
            if cmd == 36:
                pose = _finite(self._in_floats(0, 6), "is_within_safety_limits")
                ok = math.hypot(pose[0], pose[1]) <= UR5E_REACH_M and self._inverse(pose) is not None
            else:
                q = _finite(self._in_floats(0, 6), "is_within_safety_limits")
                ok = all(lo <= qi <= hi for qi, (lo, hi) in zip(q, JOINT_LIMITS_RAD, strict=True))
            self._out_int(1, int(ok))
        elif cmd in (43, 44):  # get_forward_kin(): the TCP; (q, tcp_offset): that offset from the flange
            if cmd == 43:
                self._out_floats(0, self.arm.pose())
            else:
                q = _finite(self._in_floats(0, 6), "get_forward_kin")
                offset = _finite(self._in_floats(6, 6), "get_forward_kin")
                self._out_floats(0, transform_pose(flange_transform(q) @ pose_transform(offset)))
        elif cmd == 46:
            pose = _finite(self._in_floats(0, 6), "get_inverse_kin")
            solution = self._inverse(pose)
            if solution is None:
                raise ScriptError("get_inverse_kin: no solution for the pose")
            self._out_floats(0, solution)
        elif cmd in (60, 61):
            pose = _finite(self._in_floats(0, 6), "get_inverse_kin_has_solution")
            seed = _finite(self._in_floats(6, 6), "get_inverse_kin_has_solution") if cmd == 61 else None
            self._out_int(1, int(self._inverse(pose, seed) is not None))
        elif cmd == 58:
            self._out_floats(0, transform_pose(flange_of_tcp(pose_transform(self.arm.pose()))))
        elif cmd == 47:
            self._out_int(1, 0 if self.arm.moving() else 1)
        elif cmd == 8:
            pass  # zero_ftsensor: the twin's arm has no force sensor offset to remove
        elif cmd == 255:
            return False
        elif cmd in COMMAND_NAMES:
            self._refuse(cmd)
        else:
            self._log(f"id {cmd}", f"a command id the script does not know ({cmd}); answered done")
        if cmd not in REALTIME_COMMANDS:
            self._out_int(0, DONE_WITH_CMD)
        return True

    def _stop(self, cmd: int) -> bool:
        """speed_stop, servo_stop (kill the thread, then a blocking stop), exec_stopl_stopj."""
        (dec,) = _finite((self._in_float(0),), "stopl")
        if cmd == 15:  # speed_stop: stopl after speedl, stopj after speedj
            self.is_speeding = False
            (self.arm.stop_j if self.speed_type == 1 else self.arm.stop)(dec)
            self._blocking = _Rest("stopj" if self.speed_type == 1 else "stopl")
            return True
        if cmd == 16:  # servo_stop: stopl
            self.is_servoing, self._servo = False, None
            self.arm.stop(dec)
            self._blocking = _Rest("stopl")
            return True
        self._stop_async_move()
        if self._in_int(1) == 1:
            self.stop_type = 1  # the script's asynchronous stop runs stopl
            self.arm.stop(dec)
            return self._start(_Rest("stopl"), True)
        (self.arm.stop if self.stop_type == 1 else self.arm.stop_j)(dec)
        self._blocking = _Rest("stopl" if self.stop_type == 1 else "stopj")
        return True
