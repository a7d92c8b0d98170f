"""The rig's limits as pure functions: what a command may ask of the robot, decided without sockets.

:class:`~twin.real.backend.RealBackend` applies them to every write, with the limits of its
:class:`~twin.real.rig_config.RigConfig`:

* the gripper: FOR clamped to the force cap's register, POS moved at most
  ``max_gripper_step_counts`` from the last position sent (:func:`limit_gripper`);
* the arm (:func:`limit_arm`): a motion with a non-finite target, speed, acceleration or time
  refused (``min(nan, limit)`` is nan: a clamp alone would pass it on); speeds and accelerations
  clamped; a speedL's linear part scaled to the speed limit and its angular part to the angular
  one, its time bounded; targets outside the workspace box, or whose tool axis leaves the cone
  around the nominal orientation, refused; a speedL from a TCP outside the box or the cone
  refused; a servoL target farther than ``max_servo_step_m`` from the TCP refused; a stop
  decelerating at least at ``stop_acc_m_s2``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

from scipy.spatial.transform import Rotation

from controllers.robotiq_units import force_to_register

__all__ = ["ArmLimited", "GripperLimited", "inside_workspace", "limit_arm", "limit_gripper", "tool_tilt_deg"]

#: the ranges UR's servoL takes for its lookahead time [s] and its gain
SERVO_LOOKAHEAD_S = (0.03, 0.2)
SERVO_GAIN = (100.0, 2000.0)

Box = tuple[tuple[float, float], tuple[float, float], tuple[float, float]]


@dataclass(frozen=True, slots=True)
class GripperLimited:
    """A Robotiq request after the limits, and which of them acted."""

    pos: int
    spe: int
    force: int
    force_capped: bool
    step_limited: bool


def limit_gripper(pos: int, spe: int, force: int, *, last_pos: int, rig: Any) -> GripperLimited:
    """FOR at most the force cap's register, POS within ``rig.limits.max_gripper_step_counts`` of
    ``last_pos`` (the last position sent, or the measured one before any)."""
    cap = force_to_register(rig.limits.force_cap_n)
    capped = force > cap
    step = rig.limits.max_gripper_step_counts
    limited = abs(pos - last_pos) > step
    if limited:
        pos = last_pos + step if pos > last_pos else last_pos - step
    return GripperLimited(int(pos), int(spe), int(min(force, cap)), capped, limited)


def inside_workspace(pose: Any, workspace: Box) -> bool:
    """Whether the position of ``pose`` ([x, y, z, ...] in m) lies inside the box."""
    return all(lo <= float(x) <= hi for x, (lo, hi) in zip(pose[:3], workspace, strict=True))


@dataclass(frozen=True, slots=True)
class ArmLimited:
    """An arm request after the limits: ``refused`` names why it must not be sent (None: send
    it with these values); ``clamped`` says whether a speed or acceleration was lowered."""

    kind: str
    target: tuple[float, ...]
    speed: float
    acceleration: float
    time: float
    refused: str | None = None
    clamped: bool = False


def tool_tilt_deg(rotvec: Any, nominal_rotvec: Any) -> float:
    """The angle [deg] between the tool axes (z) of two orientations given as rotation vectors."""
    z = Rotation.from_rotvec(rotvec).apply((0.0, 0.0, 1.0))
    z0 = Rotation.from_rotvec(nominal_rotvec).apply((0.0, 0.0, 1.0))
    return math.degrees(math.acos(max(-1.0, min(1.0, float(z @ z0)))))


def _finite(*values: float) -> bool:
    return all(math.isfinite(v) for v in values)


def limit_arm(motion: Any, *, tcp_pose: Any, rig: Any) -> ArmLimited:
    """``motion`` (an :class:`~twin.backend.ArmMotion`) within the rig's limits, from the TCP at
    ``tcp_pose``."""
    lim = rig.limits
    kind = motion.kind
    try:
        target = tuple(float(x) for x in motion.target)
        speed_in, acc_in, time_in = float(motion.speed), float(motion.acceleration), float(motion.time)
    except (TypeError, ValueError):
        return ArmLimited(kind, (), 0.0, 0.0, 0.0, refused=f"{kind} with a non-numeric argument")
    acc = min(acc_in, lim.max_acc_m_s2)
    speed = min(speed_in, lim.max_speed_m_s)
    clamped = acc_in > lim.max_acc_m_s2 or (kind in ("moveL", "servoL") and speed_in > lim.max_speed_m_s)

    def out(**kw: Any) -> ArmLimited:
        base: dict[str, Any] = dict(
            kind=kind, target=target, speed=speed, acceleration=acc, time=time_in, clamped=clamped
        )
        return ArmLimited(**{**base, **kw})

    if kind == "stop":  # a stop always goes out, at least as hard as the safety stops
        a = acc if math.isfinite(acc) else rig.watchdog.stop_acc_m_s2
        return out(acceleration=max(a, rig.watchdog.stop_acc_m_s2), speed=0.0, time=0.0)
    if not _finite(*target, speed_in, acc_in, time_in):
        return out(refused=f"{kind} with a non-finite target, speed, acceleration or time")
    if len(target) != 6:
        return out(refused=f"{kind} with a target of {len(target)} values, not 6")
    if speed_in < 0 or acc_in <= 0 or time_in < 0:
        return out(refused=f"{kind} with a negative speed or time, or an acceleration <= 0")
    cone = lim.orientation
    if kind == "speedL":
        if not inside_workspace(tcp_pose, lim.workspace.box):
            return out(refused=f"speedL from a TCP outside the workspace {tuple(tcp_pose[:3])}")
        tilt = tool_tilt_deg(tcp_pose[3:6], cone.nominal_rotvec)
        if tilt > cone.max_tilt_deg:
            return out(
                refused=f"speedL from a tool axis {tilt:.1f} deg off nominal (max {cone.max_tilt_deg})"
            )
        v, w = target[:3], target[3:]
        n = math.sqrt(sum(x * x for x in v))
        if n > lim.max_speed_m_s:
            v = tuple(x * lim.max_speed_m_s / n for x in v)
            clamped = True
        nw = math.sqrt(sum(x * x for x in w))
        if nw > lim.max_angular_speed_rad_s:
            w = tuple(x * lim.max_angular_speed_rad_s / nw for x in w)
            clamped = True
        t = time_in if 0 < time_in <= lim.max_speed_time_s else lim.max_speed_time_s
        return out(target=(*v, *w), time=t, clamped=clamped)
    if not inside_workspace(target, lim.workspace.box):
        where = tuple(round(x, 4) for x in target[:3])
        return out(refused=f"{kind} target {where} outside the workspace {lim.workspace.box}")
    tilt = tool_tilt_deg(target[3:], cone.nominal_rotvec)
    if tilt > cone.max_tilt_deg:
        return out(refused=f"{kind} target's tool axis {tilt:.1f} deg off nominal (max {cone.max_tilt_deg})")
    if kind == "servoL":
        la, gain = float(motion.lookahead_time), float(motion.gain)
        if not (_finite(la, gain) and SERVO_LOOKAHEAD_S[0] <= la <= SERVO_LOOKAHEAD_S[1]
                and SERVO_GAIN[0] <= gain <= SERVO_GAIN[1]):  # fmt: skip
            return out(refused=f"servoL lookahead {la:.4g} s or gain {gain:.4g} outside UR's ranges")
        d = math.dist(target[:3], tuple(float(x) for x in tcp_pose[:3]))
        if d > lim.max_servo_step_m:
            return out(refused=f"servoL step of {d:.4f} m > max_servo_step_m {lim.max_servo_step_m}")
        return out(time=time_in or 0.002)
    return out()
