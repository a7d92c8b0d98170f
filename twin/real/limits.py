"""The rig's limits as pure functions: what a command may ask of the robot, decided without sockets.

:class:`~twin.real.backend.RealBackend` applies them to every write, with the limits of its
:class:`~twin.real.rig_config.RigConfig`:

* the gripper: FOR clamped to the force cap's register, POS moved at most
  ``max_gripper_step_counts`` from the last position sent (:func:`limit_gripper`);
* the arm: speeds and accelerations clamped, a speedL vector scaled to the speed limit and its
  time bounded, targets outside the workspace box refused, a speedL from a TCP outside it
  refused, a servoL target farther than ``max_servo_step_m`` from the TCP refused, a stop
  decelerating at least at ``stop_acc_m_s2`` (:func:`limit_arm`).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

from controllers.robotiq_units import force_to_register

__all__ = ["ArmLimited", "GripperLimited", "inside_workspace", "limit_arm", "limit_gripper"]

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


def limit_arm(motion: Any, *, tcp_pose: Any, rig: Any) -> ArmLimited:
    """``motion`` (an :class:`~twin.backend.ArmMotion`) within the rig's limits, from the TCP at
    ``tcp_pose``."""
    kind, target = motion.kind, tuple(float(x) for x in motion.target)
    acc = min(motion.acceleration, rig.limits.max_acc_m_s2)
    speed = min(motion.speed, rig.limits.max_speed_m_s)
    clamped = motion.acceleration > rig.limits.max_acc_m_s2 or (
        kind in ("moveL", "servoL") and motion.speed > rig.limits.max_speed_m_s
    )

    def out(**kw: Any) -> ArmLimited:
        base: dict[str, Any] = dict(
            kind=kind, target=target, speed=speed, acceleration=acc, time=motion.time, clamped=clamped
        )
        return ArmLimited(**{**base, **kw})

    if kind == "stop":
        return out(acceleration=max(acc, rig.watchdog.stop_acc_m_s2))
    if kind == "speedL":
        if not inside_workspace(tcp_pose, rig.limits.workspace.box):
            return out(refused=f"speedL from a TCP outside the workspace {tuple(tcp_pose[:3])}")
        v = target[:3]
        n = math.sqrt(sum(x * x for x in v))
        if n > rig.limits.max_speed_m_s:
            v = tuple(x * rig.limits.max_speed_m_s / n for x in v)
            clamped = True
        t = motion.time if 0 < motion.time <= rig.limits.max_speed_time_s else rig.limits.max_speed_time_s
        return out(target=(*v, *target[3:]), time=t, clamped=clamped)
    if not inside_workspace(target, rig.limits.workspace.box):
        where = tuple(round(x, 4) for x in target[:3])
        return out(refused=f"{kind} target {where} outside the workspace {rig.limits.workspace.box}")
    if kind == "servoL":
        d = math.dist(target[:3], tuple(float(x) for x in tcp_pose[:3]))
        if d > rig.limits.max_servo_step_m:
            return out(refused=f"servoL step of {d:.4f} m > max_servo_step_m {rig.limits.max_servo_step_m}")
        return out(time=motion.time or 0.002)
    return out()
