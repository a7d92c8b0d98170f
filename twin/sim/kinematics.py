"""Kinematic drives of the twin (pure python/numpy): the TCP trajectory generator and the gripper servo.

The arm is driven kinematically along the commanded TCP trajectory (the UR5e's own controller
tracks Cartesian moves closely; what matters for the grasp is the TCP motion, its speed and
acceleration). Supported ur_rtde requests:

* ``moveL``: straight line to a pose with a trapezoidal speed profile (``speed`` m/s, ``acceleration``
  m/s^2; a pure rotation uses rad/s, rad/s^2), orientation slerped along the same profile; it starts
  from the current speed along the new path.
* ``servoL``: track a pose; the velocity demand is the pose error over ``lookahead_time``, limited
  by ``speed`` (if > 0) and changed at most by ``acceleration`` per second.
* ``speedL``: reach a TCP twist at ``acceleration``; after ``time`` s (if > 0) it stops (stopL).
* ``stop``: decelerate to rest at ``acceleration``.

and in joint space, on the UR5e's kinematics (:mod:`twin.rig_geometry`; the TCP follows by forward
kinematics):

* ``moveJ``: to joint angles with a trapezoidal profile of the joint that moves farthest (``speed``
  rad/s, ``acceleration`` rad/s^2), the others scaled so that all arrive together, as a UR controller's
  ``movej`` does; it starts from the joints' speed along the new path;
* ``speedJ``: reach joint speeds, the change bounded by ``acceleration`` on the joint that changes most;
* ``servoJ``: track joint angles with a proportional ``gain`` [1/s] (the error decays as exp(-gain t)),
  each joint bounded by its speed limit and its change of speed by ``JOINT_SERVO_ACCELERATION_RAD_S2``
  (a UR controller's servoj ignores its speed and acceleration arguments; the smoothing of its
  ``lookahead_time`` is the caller's, which sees every target);
* ``stopJ``: the joints decelerate to rest at ``acceleration``.

A joint at its position limit stops there. :meth:`TcpTrajectory.joints` gives the joint angles in every
mode: those the joint modes integrate, or after a Cartesian motion the inverse kinematics' solution
nearest the last known angles.

Limits: |v| <= 3 m/s (the paper's shake scenario needs 3.0 m/s and 3.0 m/s^2), |omega| <= pi rad/s; each
joint's speed <= pi rad/s.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray

from controllers.robotiq_units import (
    STROKE_MM,
    force_from_register,
    position_to_width_mm,
    speed_from_register,
    width_mm_to_position,
)
from twin.rig_geometry import (
    HOME_Q,
    JOINT_LIMITS_RAD,
    JOINT_SPEED_LIMIT_RAD_S,
    flange_of_tcp,
    inverse_kinematics,
    matrix_to_rotvec,
    rotvec_to_matrix,
    tcp_transform,
)
from twin.rig_geometry import vector_norm as _norm

__all__ = [
    "JOINT_MODES",
    "JOINT_SERVO_ACCELERATION_RAD_S2",
    "GripperServo",
    "TcpTrajectory",
    "matrix_to_rotvec",
    "profile_at",
    "rotvec_to_matrix",
    "trapezoid",
]

F64 = NDArray[np.float64]
MAX_LIN_SPEED_M_S = 3.0
MAX_ANG_SPEED_RAD_S = math.pi
#: the modes in which the joints drive the TCP
JOINT_MODES = frozenset({"moveJ", "speedJ", "servoJ", "stopJ"})
#: the bound on a joint's change of speed while it servos [rad/s^2] (ur_rtde's joint acceleration limit)
JOINT_SERVO_ACCELERATION_RAD_S2 = 40.0
_Q_LOW = np.array([lo for lo, _ in JOINT_LIMITS_RAD])
_Q_HIGH = np.array([hi for _, hi in JOINT_LIMITS_RAD])


def trapezoid(length: float, v0: float, vmax: float, amax: float) -> tuple[float, float, float, float]:
    """(t_acc, t_cruise, t_dec, v_peak) of a profile covering ``length`` from speed v0 (>= 0) to rest."""
    vmax = max(vmax, 1e-9)
    amax = max(amax, 1e-9)
    v0 = min(max(v0, 0.0), vmax)
    # distance to accelerate v0 -> vmax and stop
    d_full = (vmax**2 - v0**2) / (2 * amax) + vmax**2 / (2 * amax)
    if d_full <= length:
        t_acc = (vmax - v0) / amax
        t_dec = vmax / amax
        t_cr = (length - d_full) / vmax
        return t_acc, t_cr, t_dec, vmax
    vp2 = amax * length + v0**2 / 2.0
    vp = math.sqrt(max(vp2, v0**2))
    return (vp - v0) / amax, 0.0, vp / amax, vp


def profile_at(
    t: float, t_acc: float, t_cruise: float, t_dec: float, v_peak: float, v0: float, a: float, length: float
) -> tuple[float, float]:
    """(distance, speed) at time ``t`` along a :func:`trapezoid` profile (its first four values)
    started at speed ``v0`` with acceleration ``a`` over ``length``; the distance is at most
    ``length``. Plain arithmetic on floats, which compiled drivers run as it is (twin.sim.direct)."""
    if t < t_acc:
        s, sd = v0 * t + 0.5 * a * t * t, v0 + a * t
    elif t < t_acc + t_cruise:
        s, sd = v0 * t_acc + 0.5 * a * t_acc**2 + v_peak * (t - t_acc), v_peak
    elif t < t_acc + t_cruise + t_dec:
        s1 = v0 * t_acc + 0.5 * a * t_acc**2 + v_peak * t_cruise
        tt = t - t_acc - t_cruise
        s, sd = s1 + v_peak * tt - 0.5 * a * tt * tt, v_peak - a * tt
    else:
        s, sd = length, 0.0
    return min(s, length), sd


class TcpTrajectory:
    """TCP pose, twist and linear acceleration of the kinematically driven arm (world = robot base)."""

    def __init__(self, pose: tuple[float, ...] | F64) -> None:
        pose = np.asarray(pose, dtype=np.float64)
        self.pos = pose[:3].copy()
        self.rot = rotvec_to_matrix(pose[3:])
        self.lin_vel = np.zeros(3)
        self.ang_vel = np.zeros(3)
        self.lin_acc = np.zeros(3)
        self._acc_zero = True  # lin_acc is zeros (idle steps then skip resetting it)
        #: idle with no acceleration left: update() would change nothing (a driver may skip it)
        self.at_rest = True
        self._mode = "idle"
        self._p: dict[str, Any] = {}  # mode parameters
        self._rv_of: F64 | None = None
        self._rv = np.zeros(3)
        self.qd = np.zeros(6)  #: the joints' speeds in the joint modes [rad/s] (zeros otherwise)
        self._q = np.array(HOME_Q, dtype=np.float64)  # the joint angles at (_q_pos, _q_rot)
        self._q_pos: F64 | None = None
        self._q_rot: F64 | None = None

    @property
    def mode(self) -> str:
        return self._mode

    @property
    def joint_driven(self) -> bool:
        """Whether the joints drive the TCP (a joint mode): :attr:`qd` holds their speeds then."""
        return self._mode in JOINT_MODES

    def joints(self) -> F64:
        """The joint angles [rad] at the present pose: integrated in the joint modes, else the inverse
        kinematics' solution nearest the last known angles (computed once per pose; the last angles
        when the pose has none). Read-only."""
        if self._q_pos is not self.pos or self._q_rot is not self.rot:
            T = np.eye(4)
            T[:3, :3], T[:3, 3] = self.rot, self.pos
            q = inverse_kinematics(flange_of_tcp(T), self._q)
            if q is not None:
                self._q = q
            self._q_pos, self._q_rot = self.pos, self.rot
        return self._q

    def _set_joints(self, q: F64) -> None:
        """Put the arm at joint angles ``q`` (the TCP by forward kinematics)."""
        T = tcp_transform(q)
        self.pos, self.rot = T[:3, 3].copy(), T[:3, :3].copy()
        self._q, self._q_pos, self._q_rot = q, self.pos, self.rot

    def rotvec(self) -> F64:
        """The rotation as a rotation vector (computed once per rotation: ``rot`` is replaced, never
        modified, when it changes). Read-only."""
        if self._rv_of is not self.rot:
            self._rv = matrix_to_rotvec(self.rot)
            self._rv_of = self.rot
        return self._rv

    def pose(self) -> tuple[float, float, float, float, float, float]:
        rv = self.rotvec()
        return (*map(float, self.pos), *map(float, rv))  # type: ignore[return-value]

    def twist(self) -> tuple[float, float, float, float, float, float]:
        return (*map(float, self.lin_vel), *map(float, self.ang_vel))  # type: ignore[return-value]

    # -- for compiled drivers ----------------------------------------------------------------------
    #: the layout of :meth:`motion`: phase (0 at rest, 1 in a moveL that only translates, 2 arrived
    #: with the last update's acceleration still to clear), the moveL's time, its profile (t_acc,
    #: t_cruise, t_dec, v_peak), v0, a, L, moves, then its start, direction and rotation vector
    MOTION_SIZE = 19

    def motion(self) -> F64 | None:
        """The TCP's motion as an array (:attr:`MOTION_SIZE`) for compiled code that advances it as
        :meth:`update` does, or None for motions it does not take (servoL, speedL, stop, a turning
        moveL)."""
        m = np.zeros(self.MOTION_SIZE)
        if self.at_rest:
            return m
        if self._mode == "idle":
            m[0] = 2.0
            return m
        p = self._p
        if self._mode != "moveL" or p["turns"]:
            return None
        m[0], m[1] = 1.0, p["t"]
        m[2:6] = p["prof"]
        m[6], m[7], m[8], m[9] = p["v0"], p["a"], p["L"], float(p["moves"])
        m[10:13], m[13:16], m[16:19] = p["p0"], p["dir"], p["drv"]
        return m

    def load_motion(self, m: F64, pos: F64, lin_vel: F64, ang_vel: F64, lin_acc: F64) -> None:
        """Take back a motion compiled code advanced from :meth:`motion` (which was not at rest),
        with the TCP's position, velocities and acceleration it left."""
        phase = int(m[0])
        if self._mode == "moveL":
            self._p["t"] = float(m[1])
            self.rot = self._p["R0"]  # as _update_move leaves it
        self._mode = "moveL" if phase == 1 else "idle"
        self.pos, self.lin_vel, self.ang_vel, self.lin_acc = pos, lin_vel, ang_vel, lin_acc
        self._acc_zero = phase == 0
        self.at_rest = phase == 0

    # -- requests ---------------------------------------------------------------------------------
    def move_l(self, target: tuple[float, ...], speed: float, acceleration: float) -> None:
        tgt = np.asarray(target, dtype=np.float64)
        p1, R1 = tgt[:3], rotvec_to_matrix(tgt[3:])
        dp = p1 - self.pos
        lin = _norm(dp)
        drv = matrix_to_rotvec(R1 @ self.rot.T)
        ang = _norm(drv)
        speed = min(abs(speed), MAX_LIN_SPEED_M_S)
        acceleration = abs(acceleration)
        if lin > 1e-7:
            length, direction = lin, dp / lin
            v0 = max(float(self.lin_vel @ direction), 0.0)
        elif ang > 1e-7:
            length, direction = ang, np.zeros(3)
            speed = min(speed, MAX_ANG_SPEED_RAD_S)
            v0 = max(float(self.ang_vel @ (drv / ang)), 0.0)
        else:
            self._mode = "idle"
            self.lin_vel[:] = 0.0
            self.ang_vel[:] = 0.0
            return
        prof = trapezoid(length, v0, speed, acceleration)
        self._mode = "moveL"
        self.at_rest = False
        self._p = dict(
            p0=self.pos.copy(),
            R0=self.rot.copy(),
            dir=direction,
            L=length,
            drv=drv,
            moves=bool(direction.any()),  # (asked every step otherwise)
            turns=bool(drv.any()),
            prof=prof,
            v0=min(v0, speed),
            a=acceleration,
            t=0.0,
        )

    def servo_l(
        self, target: tuple[float, ...], speed: float, acceleration: float, lookahead_time: float
    ) -> None:
        tgt = np.asarray(target, dtype=np.float64)
        self._mode = "servoL"
        self.at_rest = False
        self._p = dict(
            p=tgt[:3].copy(),
            R=rotvec_to_matrix(tgt[3:]),
            vmax=abs(speed) if speed > 0 else MAX_LIN_SPEED_M_S,
            a=abs(acceleration),
            T=max(lookahead_time, 0.03),
        )

    def speed_l(self, twist: tuple[float, ...], acceleration: float, time_s: float) -> None:
        xd = np.asarray(twist, dtype=np.float64)
        v = xd[:3]
        n = _norm(v)
        if n > MAX_LIN_SPEED_M_S:
            v = v * (MAX_LIN_SPEED_M_S / n)
        self._mode = "speedL"
        self.at_rest = False
        self._p = dict(v=v, w=xd[3:].copy(), a=abs(acceleration), left=time_s if time_s > 0 else math.inf)

    def stop(self, acceleration: float) -> None:
        self._mode = "stop"
        self.at_rest = False
        self._p = dict(a=abs(acceleration) if acceleration > 0 else 10.0)

    def move_j(self, q: tuple[float, ...] | F64, speed: float, acceleration: float) -> None:
        """``movej``: to joint angles ``q`` (within the joint limits; the caller checks)."""
        q0 = self.joints().copy()
        dq = np.clip(np.asarray(q, dtype=np.float64), _Q_LOW, _Q_HIGH) - q0
        length = float(np.max(np.abs(dq)))
        if length < 1e-9:
            self._mode, self.qd = "idle", np.zeros(6)
            self.lin_vel, self.ang_vel = np.zeros(3), np.zeros(3)
            return
        u = dq / length  # the leading joint's component is +-1
        speed = min(abs(speed), JOINT_SPEED_LIMIT_RAD_S)
        v0 = min(max(float(self.qd @ u) / float(u @ u), 0.0), speed) if self._mode in JOINT_MODES else 0.0
        self._mode = "moveJ"
        self.at_rest = False
        self._p = dict(q0=q0, u=u, L=length, prof=trapezoid(length, v0, speed, abs(acceleration)), v0=v0,
                       a=abs(acceleration), t=0.0)  # fmt: skip

    def speed_j(self, qd: tuple[float, ...] | F64, acceleration: float) -> None:
        """``speedj``: to joint speeds ``qd`` (each bounded by the joint speed limit), until the next
        request."""
        self.joints()
        if self._mode not in JOINT_MODES:
            self.qd = np.zeros(6)
        target = np.clip(np.asarray(qd, dtype=np.float64), -JOINT_SPEED_LIMIT_RAD_S, JOINT_SPEED_LIMIT_RAD_S)
        self._mode = "speedJ"
        self.at_rest = False
        self._p = dict(qd=target, a=abs(acceleration))

    def servo_j(self, q: tuple[float, ...] | F64, gain: float) -> None:
        """``servoj``: track joint angles ``q`` with ``gain`` (see the module docstring)."""
        self.joints()
        if self._mode not in JOINT_MODES:
            self.qd = np.zeros(6)
        self._mode = "servoJ"
        self.at_rest = False
        self._p = dict(
            q=np.clip(np.asarray(q, dtype=np.float64), _Q_LOW, _Q_HIGH), gain=max(float(gain), 1.0)
        )

    def stop_j(self, acceleration: float) -> None:
        """``stopj``: the joints decelerate to rest (a Cartesian motion stops as :meth:`stop` does)."""
        if self._mode not in JOINT_MODES:
            self.stop(acceleration)
            return
        self._mode = "stopJ"
        self.at_rest = False
        self._p = dict(a=abs(acceleration) if acceleration > 0 else 10.0)

    # -- integration ----------------------------------------------------------------------------
    def update(self, dt: float) -> None:
        m = self._mode
        if m == "idle":
            if not self._acc_zero:
                self.lin_acc = np.zeros(3)
                self._acc_zero = True
            self.at_rest = True
            return
        v_old = self.lin_vel.copy()
        if m in JOINT_MODES:
            self._update_joints(dt)
            self.lin_acc = (self.lin_vel - v_old) / dt
            self._acc_zero = False
            return
        if m == "moveL":
            self._update_move(dt)
        elif m == "servoL":
            p = self._p
            v_des = (p["p"] - self.pos) / p["T"]
            w_des = matrix_to_rotvec(p["R"] @ self.rot.T) / p["T"]
            self._track(_clip_norm(v_des, p["vmax"]), _clip_norm(w_des, MAX_ANG_SPEED_RAD_S), p["a"], dt)
        elif m == "speedL":
            p = self._p
            self._track(p["v"], p["w"], p["a"], dt)
            p["left"] -= dt
            if p["left"] <= 0.0:
                self.stop(p["a"])
        elif m == "stop":
            self._track(np.zeros(3), np.zeros(3), self._p["a"], dt)
            if not self.lin_vel.any() and not self.ang_vel.any():
                self._mode = "idle"
        if m != "moveL":
            self.pos = self.pos + self.lin_vel * dt
            self.rot = rotvec_to_matrix(self.ang_vel * dt) @ self.rot
        self.lin_acc = (self.lin_vel - v_old) / dt
        self._acc_zero = False

    def _update_joints(self, dt: float) -> None:
        """One step of a joint mode: the joints move, the TCP follows by forward kinematics."""
        p, m = self._p, self._mode
        q0 = self.joints()
        if m == "moveJ":
            p["t"] += dt
            t_acc, t_cr, t_dec, vp = p["prof"]
            s, sd = profile_at(p["t"], t_acc, t_cr, t_dec, vp, p["v0"], p["a"], p["L"])
            q, self.qd = p["q0"] + p["u"] * s, p["u"] * sd
            if s >= p["L"]:
                self._mode, self.qd = "idle", np.zeros(6)
        else:
            if m == "speedJ":
                target, acc = p["qd"], p["a"]
            elif m == "servoJ":  # the speed that takes the error to exp(-gain dt) of itself in this step
                target = (p["q"] - q0) * (-math.expm1(-p["gain"] * dt) / dt)
                target = np.clip(target, -JOINT_SPEED_LIMIT_RAD_S, JOINT_SPEED_LIMIT_RAD_S)
                acc = JOINT_SERVO_ACCELERATION_RAD_S2
            else:  # stopJ
                target, acc = np.zeros(6), p["a"]
            change = target - self.qd
            biggest = float(np.max(np.abs(change)))
            if biggest > acc * dt:
                change = change * (acc * dt / biggest)
            self.qd = self.qd + change
            q = q0 + self.qd * dt
            if m == "stopJ" and not self.qd.any():
                self._mode = "idle"
        at_limit = (q <= _Q_LOW) | (q >= _Q_HIGH)
        if at_limit.any():
            q = np.clip(q, _Q_LOW, _Q_HIGH)
            self.qd = np.where(at_limit, 0.0, self.qd)
        pos0, rot0 = self.pos, self.rot
        self._set_joints(q)
        if self._mode == "idle":
            self.lin_vel, self.ang_vel = np.zeros(3), np.zeros(3)
        else:
            self.lin_vel = (self.pos - pos0) / dt
            self.ang_vel = matrix_to_rotvec(self.rot @ rot0.T) / dt

    def _track(self, v_des: F64, w_des: F64, acc: float, dt: float) -> None:
        self.lin_vel = self.lin_vel + _clip_norm(v_des - self.lin_vel, acc * dt)
        self.ang_vel = self.ang_vel + _clip_norm(w_des - self.ang_vel, max(acc, 1.0) * dt)

    def _update_move(self, dt: float) -> None:
        p = self._p
        p["t"] += dt
        t = p["t"]
        t_acc, t_cr, t_dec, vp = p["prof"]
        L = p["L"]
        s, sd = profile_at(t, t_acc, t_cr, t_dec, vp, p["v0"], p["a"], L)
        frac = s / L
        self.pos = p["p0"] + p["dir"] * (frac * L if p["moves"] else 0.0)
        if p["turns"]:
            self.rot = rotvec_to_matrix(p["drv"] * frac) @ p["R0"]
        else:  # a pure translation keeps the start's rotation (the same matrix, not recomputed)
            self.rot = p["R0"]
        self.lin_vel = p["dir"] * sd
        self.ang_vel = p["drv"] * (sd / L)
        if s >= L:
            self._mode = "idle"
            self.lin_vel = np.zeros(3)
            self.ang_vel = np.zeros(3)


def _clip_norm(v: F64, n: float) -> F64:
    m = _norm(v)
    return v if m <= n or m == 0.0 else v * (n / m)


@dataclass
class GripperServo:
    """Position servo of a 2F-85-like gripper with the Robotiq speed and force limits.

    The two fingers mirror each other about the TCP. The opening moves towards the request at the
    SPE speed (20-150 mm/s); while closing it stalls when the grip force reaches the FOR force
    (20-235 N), otherwise the position servo is stiff: the grip force comes from the pad (and
    object) compliance at the commanded position.
    """

    width_mm: float = STROKE_MM
    target_mm: float = STROKE_MM
    speed_mm_s: float = 150.0
    force_limit_n: float = 125.0
    requested_pos: int = 0
    active: bool = False
    velocity_mm_s: float = 0.0
    #: at the requested opening after an update: the next update would change nothing (a driver may
    #: skip it until the next request)
    settled: bool = False
    _obj: int = 3

    #: the order of :meth:`state` (obj is the OBJ register; active and settled are 0 or 1)
    STATE_FIELDS = ("width_mm", "target_mm", "speed_mm_s", "force_limit_n", "velocity_mm_s", "obj",
                    "settled", "active")  # fmt: skip

    def state(self) -> NDArray[np.float64]:
        """The servo's state as an array (:attr:`STATE_FIELDS`), for compiled code that advances it."""
        return np.array(
            (self.width_mm, self.target_mm, self.speed_mm_s, self.force_limit_n, self.velocity_mm_s,
             float(self._obj), float(self.settled), float(self.active))
        )  # fmt: skip

    def load_state(self, a: NDArray[np.float64]) -> None:
        """Take back what compiled code advanced: the opening, its rate, OBJ and settled."""
        self.width_mm = float(a[0])
        self.velocity_mm_s = float(a[4])
        self._obj = int(a[5])
        self.settled = bool(a[6])

    def request(self, pos: int, spe: int, force: int) -> None:
        self.requested_pos = int(pos)
        self.target_mm = position_to_width_mm(pos)
        self.speed_mm_s = speed_from_register(spe)
        self.force_limit_n = force_from_register(force)
        self._obj = 0
        self.settled = False

    def update(self, dt: float, grip_force_n: float) -> None:
        err = self.target_mm - self.width_mm
        if abs(err) < 1e-9:
            self.velocity_mm_s = 0.0
            self._obj = 3
            self.settled = True
            return
        if err < 0.0 and grip_force_n >= self.force_limit_n:
            # stalled on the object while closing; the motor's current limit yields a little when the
            # force overshoots (the last step of a fast close), so the grip settles at the limit
            back = 0.0
            if grip_force_n > 1.02 * self.force_limit_n:
                back = min(self.speed_mm_s * dt, 0.02)
            self.width_mm += back
            self.velocity_mm_s = back / dt
            self._obj = 2
            return
        step = math.copysign(min(abs(err), self.speed_mm_s * dt), err)
        self.width_mm += step
        self.velocity_mm_s = step / dt
        self._obj = 3 if abs(self.target_mm - self.width_mm) < 1e-9 else 0

    @property
    def obj(self) -> int:
        return self._obj

    @property
    def position_register(self) -> int:
        return width_mm_to_position(self.width_mm)
