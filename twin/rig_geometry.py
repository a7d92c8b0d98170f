"""The rig's geometry, shared by the twin, the UR controller emulator, the dashboard and the Foxglove
channels: the UR5e's kinematics, the tool's TCP and the gripper's pad frames.

The tool frame is the TCP's: the pads' centre, ``TCP_OFFSET_M`` along the flange's z axis, z along the
approach. The fingers open along its y axis, the left pad at +y. Each pad's frame has z pointing at the
object and x along the approach.

The arm (:func:`flange_transform`, :func:`inverse_kinematics`) is the UR5e's Denavit-Hartenberg chain,
the one ``urdf/ur5e.urdf`` is built from: joint i+1's origin in link i's frame is Tz(d_i) Tx(a_i)
Rx(alpha_i), joint i turns about its z axis, and the flange (tool0) is frame 6. The base frame is the
controller's ``base``: the poses a UR5e reports over RTDE. Plain numpy: the emulator's process imports
no simulator.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np
from numpy.typing import NDArray

__all__ = [
    "HOME_Q",
    "JOINT_LIMITS_RAD",
    "JOINT_SPEED_LIMIT_RAD_S",
    "PAD_FRAMES",
    "R_TOOL_PAD",
    "TCP_OFFSET_M",
    "UR5E_DH",
    "flange_of_tcp",
    "flange_transform",
    "inverse_kinematics",
    "matrix_to_rotvec",
    "pad_in_tool",
    "pose_transform",
    "rotvec_to_matrix",
    "tcp_transform",
    "transform_pose",
    "vector_norm",
]

F64 = NDArray[np.float64]

#: flange -> pads' centre along the flange's z axis [m] (urdf/gripper_2f85_tac3d.urdf)
TCP_OFFSET_M = 0.15
#: the UR5e's DH parameters (d, a, alpha) per joint [m, m, rad], as Universal Robots publishes them
UR5E_DH = (
    (0.1625, 0.0, math.pi / 2),
    (0.0, -0.425, 0.0),
    (0.0, -0.3922, 0.0),
    (0.1333, 0.0, math.pi / 2),
    (0.0997, 0.0, -math.pi / 2),
    (0.0996, 0.0, 0.0),
)
#: joint position limits [rad]: +-2 pi, the elbow +-pi (the UR5e's, and the URDF's)
JOINT_LIMITS_RAD = (
    ((-2 * math.pi, 2 * math.pi),) * 2 + ((-math.pi, math.pi),) + ((-2 * math.pi, 2 * math.pi),) * 3
)
#: the joint angles the twin's arm starts near (its inverse kinematics' first seed) [rad]
HOME_Q = (0.0, -1.57, 1.57, -1.57, -1.57, 0.0)
#: the UR5e's joint speed limit, every joint [rad/s] (180 deg/s)
JOINT_SPEED_LIMIT_RAD_S = math.pi


_I3 = np.eye(3)
_I3.flags.writeable = False


def vector_norm(v: F64) -> float:
    """``numpy.linalg.norm`` of a vector, bit for bit (its sqrt of the dot product), without its
    dispatch."""
    v = np.asarray(v, dtype=np.float64)
    return math.sqrt(v.dot(v))


def rotvec_to_matrix(rv: F64) -> F64:
    """The rotation matrix of a rotation vector (a UR pose's rx, ry, rz)."""
    th = vector_norm(rv)
    if th < 1e-12:
        return np.eye(3)
    k = np.asarray(rv, dtype=np.float64) / th
    K = np.array([[0.0, -k[2], k[1]], [k[2], 0.0, -k[0]], [-k[1], k[0], 0.0]])
    return _I3 + math.sin(th) * K + (1.0 - math.cos(th)) * (K @ K)


def matrix_to_rotvec(R: F64) -> F64:
    """The rotation vector of a rotation matrix (angle in [0, pi])."""
    c = (np.trace(R) - 1.0) / 2.0
    th = math.acos(max(-1.0, min(1.0, c)))
    if th < 1e-9:
        return np.zeros(3)
    if th > math.pi - 1e-6:
        # axis from the symmetric part
        M = (R + _I3) / 2.0
        i = int(np.argmax(np.diag(M)))
        k = M[:, i] / math.sqrt(max(M[i, i], 1e-300))
        return k * th
    w = np.array([R[2, 1] - R[1, 2], R[0, 2] - R[2, 0], R[1, 0] - R[0, 1]]) / (2.0 * math.sin(th))
    return w * th


def _dh(theta: float, d: float, a: float, alpha: float) -> F64:
    ct, st, ca, sa = math.cos(theta), math.sin(theta), math.cos(alpha), math.sin(alpha)
    return np.array(
        [
            [ct, -st * ca, st * sa, a * ct],
            [st, ct * ca, -ct * sa, a * st],
            [0.0, sa, ca, d],
            [0.0, 0.0, 0.0, 1.0],
        ]
    )


def flange_transform(q: Sequence[float] | F64) -> F64:
    """The flange's (tool0's) 4x4 transform in the base frame at joint angles ``q`` [rad]."""
    T = np.eye(4)
    for qi, (d, a, alpha) in zip(q, UR5E_DH, strict=True):
        T = T @ _dh(float(qi), d, a, alpha)
    return T


def pose_transform(pose: Sequence[float]) -> F64:
    """The 4x4 transform of a UR pose [x, y, z, rx, ry, rz]."""
    T = np.eye(4)
    T[:3, :3] = rotvec_to_matrix(np.asarray(pose[3:], dtype=np.float64))
    T[:3, 3] = pose[:3]
    return T


def transform_pose(T: F64) -> list[float]:
    """The UR pose [x, y, z, rx, ry, rz] of a 4x4 transform."""
    return [*map(float, T[:3, 3]), *map(float, matrix_to_rotvec(T[:3, :3]))]


def flange_of_tcp(T: F64) -> F64:
    """The flange's 4x4 transform under a TCP at ``T`` (the TCP is ``TCP_OFFSET_M`` along its z axis)."""
    out = np.array(T, dtype=np.float64)
    out[:3, 3] -= TCP_OFFSET_M * out[:3, 2]
    return out


def tcp_transform(q: Sequence[float] | F64) -> F64:
    """The TCP's (pads' centre) 4x4 transform in the base frame at joint angles ``q``."""
    T = flange_transform(q)
    T[:3, 3] += TCP_OFFSET_M * T[:3, 2]
    return T


def _wrap_near(angle: float, ref: float, limits: tuple[float, float]) -> float | None:
    """``angle`` plus a multiple of 2 pi, within ``limits`` and nearest ``ref``; None if none fits."""
    best = None
    base = angle + 2 * math.pi * round((ref - angle) / (2 * math.pi))
    for k in (-1, 0, 1):
        c = base + 2 * math.pi * k
        if limits[0] - 1e-9 <= c <= limits[1] + 1e-9 and (best is None or abs(c - ref) < abs(best - ref)):
            best = c
    return best


def inverse_kinematics(flange: F64, seed: Sequence[float] | F64) -> F64 | None:
    """The joint angles that put the flange at the 4x4 transform ``flange``, of the (up to 8) analytic
    solutions the one nearest ``seed`` (largest joint difference, within the joint limits), as a UR
    controller's ``get_inverse_kin`` picks it; None when the pose is out of reach. At the wrist's
    singularity (joint 5 at 0 or pi) joint 6 keeps the seed's value."""
    (d1, _, _), (_, a2, _), (_, a3, _), (d4, _, _), (d5, _, _), (d6, _, _) = UR5E_DH
    R, p = flange[:3, :3], flange[:3, 3]
    n, o, z = R[:, 0], R[:, 1], R[:, 2]
    p5 = p - d6 * z
    r = math.hypot(p5[0], p5[1])
    if r < abs(d4) or r < 1e-12:
        return None
    seed = [float(v) for v in seed]
    best: tuple[float, F64] | None = None
    phi = math.atan2(p5[1], p5[0])
    psi = math.acos(max(-1.0, min(1.0, d4 / r)))
    for q1 in (phi + psi + math.pi / 2, phi - psi + math.pi / 2):
        s1, c1 = math.sin(q1), math.cos(q1)
        c5 = (p[0] * s1 - p[1] * c1 - d4) / d6
        if abs(c5) > 1.0 + 1e-9:
            continue
        for sign5 in (1.0, -1.0):
            q5 = sign5 * math.acos(max(-1.0, min(1.0, c5)))
            s5 = math.sin(q5)
            if abs(s5) < 1e-9:
                q6 = seed[5]
            else:
                z1 = np.array([s1, -c1, 0.0])
                q6 = math.atan2(-float(o @ z1) / s5, float(n @ z1) / s5)
            # frame 4 in frame 1: the planar chain of joints 2, 3, 4
            T14 = (
                np.linalg.inv(_dh(q1, d1, 0.0, math.pi / 2))
                @ flange
                @ np.linalg.inv(_dh(q6, d6, 0.0, 0.0))
                @ np.linalg.inv(_dh(q5, d5, 0.0, -math.pi / 2))
            )
            x, y = float(T14[0, 3]), float(T14[1, 3])
            c3 = (x * x + y * y - a2 * a2 - a3 * a3) / (2 * a2 * a3)
            if abs(c3) > 1.0 + 1e-9:
                continue
            for sign3 in (1.0, -1.0):
                q3 = sign3 * math.acos(max(-1.0, min(1.0, c3)))
                q2 = math.atan2(y, x) - math.atan2(a3 * math.sin(q3), a2 + a3 * math.cos(q3))
                q4 = math.atan2(float(T14[1, 0]), float(T14[0, 0])) - q2 - q3
                sol = []
                for qi, ref, lim in zip((q1, q2, q3, q4, q5, q6), seed, JOINT_LIMITS_RAD, strict=True):
                    w = _wrap_near(qi, ref, lim)
                    if w is None:
                        break
                    sol.append(w)
                else:
                    qs = np.array(sol)
                    cost = float(np.max(np.abs(qs - np.asarray(seed))))
                    if best is None or cost < best[0]:
                        best = (cost, qs)
    return None if best is None else best[1]


PAD_FRAMES = ("pad_left", "pad_right")
#: per pad (left, right), the rotation tool <- pad (columns: the pad's x, y, z in the tool frame)
R_TOOL_PAD = np.array(
    [
        [[0.0, -1.0, 0.0], [0.0, 0.0, -1.0], [1.0, 0.0, 0.0]],  # left: z = -y_tool, x = z_tool
        [[0.0, 1.0, 0.0], [0.0, 0.0, 1.0], [1.0, 0.0, 0.0]],  # right: z = +y_tool, x = z_tool
    ]
)
R_TOOL_PAD.setflags(write=False)


def pad_in_tool(side: int, width_mm: float) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """(translation [m], rotation) of pad ``side`` (0 left, 1 right) in the tool frame at opening
    ``width_mm``."""
    sign = 1.0 if side == 0 else -1.0
    return np.array([0.0, sign * float(width_mm) * 0.5e-3, 0.0]), R_TOOL_PAD[side].copy()
