"""The PyBullet scene of the twin: a table, the object, the UR5e and the gripper.

Only the object is dynamic. The arm and the gripper are kinematic (moved to the commanded
trajectory; their links collide with nothing), and the pads act on the object only through the
tactile patch model's forces (:mod:`twin.sim.patch`): PyBullet would keep only a few contact points
per body pair, so the 20 x 20 field is synthesised. The object collides with the table normally.
Every pybullet call on the client passes ``physicsClientId``.
"""

from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np
import pybullet as pb
from numpy.typing import NDArray
from scipy.spatial.transform import Rotation

from twin.errors import TwinConfigError
from twin.objects import ObjectSpec
from twin.resources import urdf_path

__all__ = ["BodyState", "SimWorld"]

F64 = NDArray[np.float64]
GRAVITY_M_S2 = 9.81
TABLE_CENTRE_XY_M = (0.45, 0.0)


class BodyState(NamedTuple):
    """Base pose and twist of a body (world frame): position m, rotation 3x3, velocities m/s, rad/s."""

    pos: F64
    rot: F64
    lin_vel: F64
    ang_vel: F64


def _ellipsoid_vertices(
    semi_axes: tuple[float, float, float], n_lat: int = 9, n_lon: int = 16
) -> list[list[float]]:
    verts = []
    for i in range(n_lat + 1):
        th = math.pi * i / n_lat
        for j in range(n_lon if 0 < i < n_lat else 1):
            ph = 2 * math.pi * j / n_lon
            verts.append(
                [
                    semi_axes[0] * math.sin(th) * math.cos(ph),
                    semi_axes[1] * math.sin(th) * math.sin(ph),
                    semi_axes[2] * math.cos(th),
                ]
            )
    return verts


class SimWorld:
    """Owns one pybullet DIRECT (or GUI) client and the scene's bodies."""

    def __init__(
        self,
        spec: ObjectSpec,
        *,
        physics_hz: float,
        object_xy_m: tuple[float, float] = TABLE_CENTRE_XY_M,
        object_yaw_rad: float = 0.0,
        table_mu: float = 0.5,
        gui: bool = False,
    ) -> None:
        self.cid = pb.connect(pb.GUI if gui else pb.DIRECT)
        if self.cid < 0:
            raise TwinConfigError("pybullet could not connect (gui=True needs a display)")
        c = self.cid
        pb.setGravity(0.0, 0.0, -GRAVITY_M_S2, physicsClientId=c)
        self.table = pb.loadURDF(
            str(urdf_path("table.urdf")), [*TABLE_CENTRE_XY_M, 0.0], useFixedBase=True, physicsClientId=c
        )
        self.arm = pb.loadURDF(
            str(urdf_path("ur5e.urdf")), [0.0, 0.0, 0.0], useFixedBase=True, physicsClientId=c
        )
        self.gripper = pb.loadURDF(
            str(urdf_path("gripper_2f85_tac3d.urdf")), [0.0, 0.0, 1.0], useFixedBase=True, physicsClientId=c
        )
        for body in (self.arm, self.gripper):
            for link in range(-1, pb.getNumJoints(body, physicsClientId=c)):
                pb.setCollisionFilterGroupMask(body, link, 0, 0, physicsClientId=c)
        self.arm_joints = list(range(6))
        self.tool0_link = 6
        self.gui = gui
        self.object = -1
        self._arm_q: F64 | None = None  # the joint angles set_arm last set
        self._tool_shapes: tuple[int, int] | None = None  # the gripper's shapes for tool_clearances_m
        self._place_object(spec, physics_hz, object_xy_m, object_yaw_rad, table_mu)

    def reset(
        self,
        spec: ObjectSpec,
        *,
        physics_hz: float,
        object_xy_m: tuple[float, float] = TABLE_CENTRE_XY_M,
        object_yaw_rad: float = 0.0,
        table_mu: float = 0.5,
    ) -> None:
        """Start a new run in this client: the object is replaced and the time step set; the table,
        the arm and the gripper stay loaded (building them is most of a new world's cost). The arm
        and the gripper are kinematic, placed by their owner on every frame."""
        pb.removeBody(self.object, physicsClientId=self.cid)
        self._arm_q = None
        self._place_object(spec, physics_hz, object_xy_m, object_yaw_rad, table_mu)

    def _place_object(
        self, spec: ObjectSpec, physics_hz: float, object_xy_m: tuple[float, float], object_yaw_rad: float,
        table_mu: float,
    ) -> None:  # fmt: skip
        c = self.cid
        self.dt_s = 1.0 / physics_hz
        pb.setTimeStep(self.dt_s, physicsClientId=c)
        self.spec = spec
        self.object = self._make_object(spec, object_xy_m, object_yaw_rad)
        # Bullet multiplies the two bodies' friction coefficients: the table's is 1, the pair's is table_mu.
        pb.changeDynamics(self.table, -1, lateralFriction=1.0, physicsClientId=c)
        pb.changeDynamics(
            self.object,
            -1,
            lateralFriction=table_mu,
            linearDamping=0.0,
            angularDamping=0.0,
            physicsClientId=c,
        )
        info = pb.getDynamicsInfo(self.object, -1, physicsClientId=c)
        self._mass0 = float(info[0])
        self._inertia0 = np.array(info[2], dtype=np.float64)
        self.mass_kg = self._mass0
        self.inertia_diag = self._inertia0.copy()
        s = spec.size
        self.bounding_radius_m = float(
            s.get("radius_m", 0.0)
            if spec.shape == "sphere"
            else math.hypot(s["radius_m"], s["height_m"] / 2)
            if spec.shape == "cylinder"
            else float(np.linalg.norm(s["half_extents_m"]))
            if spec.shape == "box"
            else max(s["semi_axes_m"])
        )

    def _make_object(self, spec: ObjectSpec, xy: tuple[float, float], yaw: float) -> int:
        c = self.cid
        s = spec.size
        if spec.shape == "sphere":
            col = pb.createCollisionShape(pb.GEOM_SPHERE, radius=s["radius_m"], physicsClientId=c)
            vis = pb.createVisualShape(pb.GEOM_SPHERE, radius=s["radius_m"], physicsClientId=c)
        elif spec.shape == "cylinder":
            col = pb.createCollisionShape(
                pb.GEOM_CYLINDER, radius=s["radius_m"], height=s["height_m"], physicsClientId=c
            )
            vis = pb.createVisualShape(
                pb.GEOM_CYLINDER, radius=s["radius_m"], length=s["height_m"], physicsClientId=c
            )
        elif spec.shape == "box":
            col = pb.createCollisionShape(
                pb.GEOM_BOX, halfExtents=list(s["half_extents_m"]), physicsClientId=c
            )
            vis = pb.createVisualShape(pb.GEOM_BOX, halfExtents=list(s["half_extents_m"]), physicsClientId=c)
        else:
            verts = _ellipsoid_vertices(s["semi_axes_m"])
            col = pb.createCollisionShape(pb.GEOM_MESH, vertices=verts, physicsClientId=c)
            vis = pb.createVisualShape(pb.GEOM_SPHERE, radius=max(s["semi_axes_m"]), physicsClientId=c)
        z = spec.half_extent_z_m + 1e-4
        return pb.createMultiBody(
            baseMass=spec.mass_kg(0.0),
            baseCollisionShapeIndex=col,
            baseVisualShapeIndex=vis,
            basePosition=[xy[0], xy[1], z],
            baseOrientation=pb.getQuaternionFromEuler([0.0, 0.0, yaw]),
            physicsClientId=c,
        )

    # -- hot path ------------------------------------------------------------------------------------
    def object_state(self) -> BodyState:
        c = self.cid
        pos, orn = pb.getBasePositionAndOrientation(self.object, physicsClientId=c)
        lin, ang = pb.getBaseVelocity(self.object, physicsClientId=c)
        rot = np.array(pb.getMatrixFromQuaternion(orn)).reshape(3, 3)  # arithmetic: no client needed
        v = np.array(pos + lin + ang)  # one array, three views
        return BodyState(v[0:3], rot, v[3:6], v[6:9])

    def apply_wrench(self, wrench: F64, com: F64) -> None:
        c = self.cid
        w = wrench.tolist()
        pb.applyExternalForce(self.object, -1, w[:3], com.tolist(), pb.WORLD_FRAME, physicsClientId=c)
        pb.applyExternalTorque(self.object, -1, w[3:], pb.WORLD_FRAME, physicsClientId=c)

    def table_force(self) -> tuple[tuple[float, float, float], bool]:
        """((fx, fy, fz): force of the table on the object at the last step (N, world), whether they
        touch)."""
        fx = fy = fz = 0.0
        cps = pb.getContactPoints(self.object, self.table, physicsClientId=self.cid)
        for cp in cps:
            # normal on B (table) points towards A (object); friction forces are reported along the
            # lateral directions as the force on A negated (checked in tests/test_sim_backend.py).
            # In floats, component by component: the same operations as on arrays, without them.
            fn, f1, f2 = cp[9], cp[10], cp[12]
            (nx, ny, nz), (ax, ay, az), (bx, by, bz) = cp[7], cp[11], cp[13]
            fx += fn * nx - f1 * ax - f2 * bx
            fy += fn * ny - f1 * ay - f2 * by
            fz += fn * nz - f1 * az - f2 * bz
        return (fx, fy, fz), len(cps) > 0

    def object_on_table(self) -> bool:
        return len(pb.getContactPoints(self.object, self.table, physicsClientId=self.cid)) > 0

    def step(self) -> None:
        pb.stepSimulation(physicsClientId=self.cid)

    def set_mass(self, mass_kg: float) -> None:
        scale = mass_kg / self._mass0
        self.mass_kg = mass_kg
        self.inertia_diag = self._inertia0 * scale
        pb.changeDynamics(
            self.object,
            -1,
            mass=mass_kg,
            localInertiaDiagonal=self.inertia_diag.tolist(),
            physicsClientId=self.cid,
        )

    # -- display -----------------------------------------------------------------------------------
    def set_gripper(self, flange_pos: F64, flange_quat: tuple[float, ...], half_width_m: float) -> None:
        c = self.cid
        pb.resetBasePositionAndOrientation(self.gripper, flange_pos.tolist(), flange_quat, physicsClientId=c)
        self.set_gripper_opening(half_width_m)

    def set_gripper_opening(self, half_width_m: float) -> None:
        c = self.cid
        pb.resetJointState(self.gripper, 0, half_width_m, physicsClientId=c)
        pb.resetJointState(self.gripper, 2, half_width_m, physicsClientId=c)

    def set_arm(self, q: F64) -> None:
        """Place the displayed arm at joint angles ``q`` [rad] (nothing to do when it is there)."""
        if self._arm_q is not None and np.array_equal(q, self._arm_q):
            return
        c = self.cid
        for j, qj in zip(self.arm_joints, q, strict=True):
            pb.resetJointState(self.arm, j, float(qj), physicsClientId=c)
        self._arm_q = np.array(q, dtype=np.float64)

    def tool_clearances_m(
        self, tcp_pos: F64, tcp_rot: F64, half_width_m: float, limit_m: float = 0.1
    ) -> tuple[float, ...]:
        """The distances [m] from the gripper's parts (left finger, right finger, body: the boxes and
        cylinder of urdf/gripper_2f85_tac3d.urdf) to the table and to the object, six in that order, at a
        TCP pose and half opening; negative where they overlap, ``limit_m`` where nothing is nearer. The
        gripper has no collision shapes of its own (the pads touch the object through the tactile patch
        model), so the query uses shapes made for it once."""
        c = self.cid
        if self._tool_shapes is None:
            finger = pb.createCollisionShape(
                pb.GEOM_BOX, halfExtents=[0.012, 0.004, 0.025], physicsClientId=c
            )
            body = pb.createCollisionShape(pb.GEOM_CYLINDER, radius=0.038, height=0.11, physicsClientId=c)
            self._tool_shapes = (finger, body)
        finger, body = self._tool_shapes
        y = half_width_m + 0.019
        quat = Rotation.from_matrix(tcp_rot).as_quat().tolist()  # (x, y, z, w), as pybullet's
        parts = ((finger, (0.0, y, -0.015)), (finger, (0.0, -y, -0.015)), (body, (0.0, 0.0, -0.095)))
        out = []
        for shape, offset in parts:
            at = (tcp_pos + tcp_rot @ np.array(offset)).tolist()
            for other in (self.table, self.object):
                hits = pb.getClosestPoints(
                    bodyA=-1, bodyB=other, distance=limit_m, collisionShapeA=shape,
                    collisionShapePositionA=at, collisionShapeOrientationA=quat, physicsClientId=c,
                )  # fmt: skip
                out.append(min([limit_m, *(float(h[8]) for h in hits)]))
        return tuple(out)

    def tool0_pose(self) -> tuple[F64, F64]:
        s = pb.getLinkState(
            self.arm, self.tool0_link, computeForwardKinematics=True, physicsClientId=self.cid
        )
        return np.array(s[4]), np.array(pb.getMatrixFromQuaternion(s[5], physicsClientId=self.cid)).reshape(
            3, 3
        )

    def close(self) -> None:
        if self.cid >= 0:
            try:
                pb.disconnect(physicsClientId=self.cid)
            except pb.error:
                pass
            self.cid = -1
