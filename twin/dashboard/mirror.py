"""Mirror mode: a display-only twin that shadows the real arm and gripper.

:class:`TwinMirror` is a runner sink. On every snapshot it puts the twin's TCP at the real TCP pose and its
gripper at the real opening (no physics is stepped: the twin is a puppet), reads the twin back (which solves
the arm's joint angles by IK and moves the PyBullet bodies, visible with ``gui: true``), and forwards the
snapshot to the dashboard. Where the real joint angles are missing (all zero, e.g. a receive interface that
reports none), the twin's IK angles stand in, so the dashboard's 3D view always shows the real rig's pose.

Enable it with ``mirror: true`` in the rig YAML (``python -m twin rig``). The twin is looked up by name in
the backend registry, so this module does not import ``twin.sim``.
"""

from __future__ import annotations

import dataclasses
import logging
from collections.abc import Callable, Mapping
from typing import Any

from twin.backend import make_backend

__all__ = ["TwinMirror"]

logger = logging.getLogger(__name__)


class TwinMirror:
    """Follow the real state with a ``sim`` twin; ``forward`` (e.g. ``dashboard.publish``) gets each snapshot,
    its arm joint angles filled from the twin where the real ones are missing."""

    def __init__(
        self, sim_config: Mapping[str, Any] | None = None, *, forward: Callable[[Any], None] | None = None
    ) -> None:
        cfg = {
            k: v
            for k, v in dict(sim_config or {}).items()
            if k in ("object", "gui", "gripper_start_width_mm", "tcp_start_pose")
        }
        cfg["read_advances"] = "none"
        cfg["update_arm_ik"] = True
        self.sim: Any = make_backend("sim")
        self.sim.configure(cfg)
        self.sim.activate()
        self.forward = forward
        self.updates = 0
        self.last_q: tuple[float, ...] | None = None

    def follow(self, observation: Any) -> tuple[float, ...]:
        """Put the twin at the real TCP pose and gripper opening; returns the twin's IK joint angles."""
        sim = self.sim
        sim.tcp = type(sim.tcp)(tuple(observation.arm.tcp_pose))  # a fresh trajectory at rest at that pose
        width = float(observation.gripper.width_mm)
        sim.servo.width_mm = sim.servo.target_mm = width
        sim.servo.velocity_mm_s = 0.0
        twin_obs = sim.read()
        self.updates += 1
        self.last_q = tuple(float(x) for x in twin_obs.arm.q)
        return self.last_q

    def __call__(self, snap: Any) -> None:
        q = self.follow(snap.observation)
        if self.forward is None:
            return
        obs = snap.observation
        if not any(obs.arm.q):
            obs = dataclasses.replace(obs, arm=dataclasses.replace(obs.arm, q=q))
            snap = dataclasses.replace(snap, observation=obs)
        self.forward(snap)

    def close(self) -> None:
        self.sim.close()
