"""A grasp controller whose regulation is a policy: a function from what the sensors and the gripper report
to the closing travel of the tick, such as a learned one (the Gymnasium environment, twin/gym_env.py,
trains it; ``--controller policy:MODULE:NAME`` runs it).

:class:`PolicyController` is the seven-phase :class:`~controllers.grasp.GraspController` with its
proportional law replaced, in the regulated phases (load, lift, hold, replace), by the policy's action.
Everything around the law stays: the phases and the sequencer's requests, reach until contact, unload and
release, and the safety limits (no closing at the force cap, the step bound ``max_step_mm``, the opening
range, the lead over the measured opening, the speed and force registers). The law's own memory of loose
positions and its catch reflex are the law's, so the policy is not held back by them.

The policy sees :func:`policy_observation`, a vector of :data:`OBSERVATION_FIELDS`: the contact metrics,
a compact summary of both fields, the gripper, the phase and the estimator's mu. It is called every tick
(also outside the regulated phases, where its action is not used), so a policy can keep state.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from typing import Any

import numpy as np
from numpy.typing import NDArray

from controllers.contact import GraspContact
from controllers.grasp import ControllerOutput, GraspConfig, GraspController, Phase

__all__ = [
    "OBSERVATION_FIELDS",
    "PHASES",
    "CfPolicy",
    "Policy",
    "PolicyController",
    "cf_policy",
    "policy_observation",
]

#: the phases in the observation's one-hot order
PHASES = tuple(Phase)
_SENSOR_FIELDS = ("fn_n", "ft_n", "contact_fraction", "peak_point_fn_n", "centroid_x_mm", "centroid_y_mm")
#: the observation vector's entries, in order
OBSERVATION_FIELDS: tuple[str, ...] = (
    "fresh",  # 1: this tick has a fresh frame pair (else the contact entries are 0)
    "in_contact",
    "normal_force_n",  # the grip force: F_n of the pads in contact
    "tangential_force_n",  # F_t of the pad closest to slip
    "cf",  # the contact coefficient at mu_hat (1 without contact)
    "mu_hat",
    *(f"{side}_{f}" for side in ("left", "right") for f in _SENSOR_FIELDS),
    "width_mm",  # the measured opening
    "width_cmd_mm",  # the commanded opening
    *(f"phase_{p.value}" for p in PHASES),
)
#: a policy: observation -> closing travel this tick [mm] (positive closes; a scalar or a 1-element array)
Policy = Callable[[NDArray[np.float64]], Any]


def _sensor_summary(s: Any) -> list[float]:
    pn = np.asarray(s.point_normal_n, dtype=np.float64)
    total = float(pn.sum())
    cx = cy = 0.0
    if s.positions_mm is not None and total > 0.0:
        p = np.asarray(s.positions_mm, dtype=np.float64)
        cx, cy = (float(v) for v in (pn @ p[:, :2]) / total)
    frac = float(np.count_nonzero(pn)) / pn.size if pn.size else 0.0
    return [float(s.normal_force_n), float(s.tangential_force_n), frac, float(pn.max(initial=0.0)), cx, cy]


def policy_observation(
    contact: GraspContact | None, mu_hat: float, width_mm: float, width_cmd_mm: float, phase: Phase
) -> NDArray[np.float64]:
    """The policy's observation (:data:`OBSERVATION_FIELDS`), all finite."""
    n = len(_SENSOR_FIELDS)
    if contact is None:
        head = [0.0, 0.0, 0.0, 0.0, 1.0]
        sensors = [0.0] * (2 * n)
    else:
        cf = contact.cf(mu_hat) if contact.in_contact else None
        head = [1.0, float(contact.in_contact), float(contact.normal_force_n)]
        head += [float(contact.tangential_force_n), 1.0 if cf is None else float(cf)]
        sensors = []
        for s in list(contact.sensors[:2]) + [None] * (2 - len(contact.sensors[:2])):
            sensors += [0.0] * n if s is None else _sensor_summary(s)
    onehot = [1.0 if phase is p else 0.0 for p in PHASES]
    v = np.array([*head, float(mu_hat), *sensors, float(width_mm), float(width_cmd_mm), *onehot])
    return np.nan_to_num(v, nan=0.0, posinf=0.0, neginf=0.0)


class PolicyController(GraspController):
    """The grasp controller with a policy in place of its law (see the module docstring)."""

    def __init__(self, config: GraspConfig | None, policy: Policy) -> None:
        # the law's catch reflex is the law's: off, so the policy's openings are its own
        super().__init__((config or GraspConfig()).replace(catch_step_mm=0.0))
        self.policy = policy
        self.action_mm = 0.0
        self.last_observation: NDArray[np.float64] | None = None

    def step(self, contact: GraspContact | None, mu_hat: float, width_mm: float) -> ControllerOutput:
        obs = policy_observation(contact, mu_hat, width_mm, self.width_cmd_mm, self.phase)
        self.last_observation = obs
        raw = np.asarray(self.policy(obs), dtype=np.float64).reshape(-1)
        a = float(raw[0]) if raw.size else math.nan
        bound = self.config.max_step_mm
        self._invalid = not math.isfinite(a)
        self.action_mm = 0.0 if self._invalid else min(bound, max(-bound, a))
        out = super().step(contact, mu_hat, width_mm)
        if self._invalid:  # a policy that returns NaN holds still, and it is on the record
            out = ControllerOutput(out.command, out.phase, out.cf, out.mu_used, out.acting_sensor, out.dx_mm,
                                   out.load_done, (*out.events, "policy_invalid_action"))  # fmt: skip
        return out

    def _regulate(
        self, contact: GraspContact, mu_hat: float, events: list[str]
    ) -> tuple[float, float | None, int | None]:
        if not contact.in_contact:
            events.append("contact_lost")
            return self.action_mm, None, None
        dx = self.action_mm
        if dx > 0.0 and contact.max_normal_force_n >= self.config.force_cap_n:
            events.append("force_cap")
            dx = 0.0
        return dx, contact.cf(mu_hat), contact.acting_sensor(mu_hat)

    def _opens_into_loose(self, target_mm: float) -> bool:
        return False  # the law's memory; the policy has its own


class CfPolicy:
    """A policy that holds cf at ``cf_target`` proportionally, outside a dead band, closing by ``reach_mm`` a
    tick while out of contact: the paper's law without the controller's memory and reflexes, a baseline a
    learned policy is measured against. On the 2F-85 one register count (0.37 mm) can take a soft grasp
    from firm to lost, and without the controller's memory of loose counts the law then cycles between the
    two; ``opens=False`` only ever closes (it grips until cf reaches the band, and keeps that grip)."""

    def __init__(self, cf_target: float = 0.25, kp_mm: float = 2.0, dead_band: float = 0.05,
                 reach_mm: float = 0.5, opens: bool = True) -> None:  # fmt: skip
        self.cf_target, self.kp_mm, self.dead_band, self.reach_mm = cf_target, kp_mm, dead_band, reach_mm
        self.opens = opens
        self._cf = OBSERVATION_FIELDS.index("cf")
        self._in_contact = OBSERVATION_FIELDS.index("in_contact")
        self._fresh = OBSERVATION_FIELDS.index("fresh")

    def __call__(self, obs: NDArray[np.float64]) -> float:
        if obs[self._fresh] < 0.5:
            return 0.0  # no new frames: hold still
        if obs[self._in_contact] < 0.5:
            return self.reach_mm
        e = self.cf_target - float(obs[self._cf])
        if abs(e) <= self.dead_band or (e < 0.0 and not self.opens):
            return 0.0
        return self.kp_mm * e


#: the baseline policy, by name: ``--controller policy:controllers.policy:cf_policy`` (it only closes)
cf_policy = CfPolicy(opens=False)
