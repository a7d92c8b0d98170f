"""The oracle and the true-mu reference: evaluation-only controllers that read the twin's ground truth.

Every tick it knows what no sensor reports: the true friction coefficient, the true load and so the
least per-pad normal force that holds the object now (``min_normal_force_n``, which includes the
arm's acceleration), and the true normal force on each pad. It commands the gentlest register
count whose force still holds with the paper's margin, ``F_n >= F_min / (1 - cf_target)`` (cf at
the target for the true mu), and reacts on the very next tick to any change of load or friction.
It keeps everything else of the grasp controller it derives from: the phases, the 30 Hz tick,
the gripper model, the step bounds (``max_step_mm`` closing, ``max_open_step_mm`` opening) and
the force cap.

So its drops mark the trials that no 30 Hz controller on a 2F-85 with these step bounds could
save, and its grip ratio is the floor of gentleness on each trial: every method is reported
against it on the same trials. It never lives in ``controllers/`` (controllers consume only what
the real sensors report), and a run refuses it on a backend without ground truth.

``catch_true_mu`` is the recommended controller (``catch``: the law, the quantization memory and
the catch reflex, exactly as configured) fed the true mu instead of an estimate. It splits the
gap between the recommended stack and the oracle in two: what a perfect friction estimate would
win (the stack against it), and what the controller itself leaves (it against the oracle).
"""

from __future__ import annotations

import math
from collections import deque
from typing import Any

from controllers import GraspContact, GraspController
from controllers.grasp import Phase
from controllers.robotiq_units import MM_PER_COUNT, width_mm_to_position
from twin.estimators import CATCH_STEP_MM

__all__ = ["OracleController", "TrueMuController", "oracle_controller"]

#: the stiffness (N per mm of closing) assumed before two positions have been seen in contact: a
#: soft one, so that the oracle tries the next looser count when the margin may allow it (a count
#: that then proves too loose is closed again on the next tick and remembered by its true force)
DEFAULT_STIFFNESS_N_PER_MM = 1.0
STIFFNESS_RANGE_N_PER_MM = (0.2, 200.0)


class OracleController(GraspController):
    """A :class:`~controllers.GraspController` whose holding law reads the ground truth (see the
    module docstring). :meth:`observe_truth` must be called before every :meth:`step`."""

    def __init__(self, config: Any = None) -> None:
        super().__init__(config)
        self._truth: Any = None
        self._true_force_at: dict[int, float] = {}  # POS register -> least pad F_n last seen there
        self._recent: deque[tuple[float, float]] = deque(maxlen=8)  # (width command, F_n)

    def _reset_memory(self) -> None:
        super()._reset_memory()
        self._true_force_at = {}
        self._recent = deque(maxlen=8)

    def observe_truth(self, truth: Any) -> None:
        """This tick's ground truth (the sim backend's ``GroundTruth``)."""
        self._truth = truth

    def _true_stiffness(self) -> float:
        """N per mm of closing, from the two most recent distinct width commands in contact."""
        if len(self._recent) >= 2:
            w1, f1 = self._recent[-1]
            for w0, f0 in reversed(list(self._recent)[:-1]):
                if abs(w1 - w0) > 0.5 * MM_PER_COUNT:
                    k = (f1 - f0) / (w0 - w1)
                    if k > 0:
                        lo, hi = STIFFNESS_RANGE_N_PER_MM
                        return min(hi, max(lo, k))
                    break
        return DEFAULT_STIFFNESS_N_PER_MM

    def _regulate(
        self, contact: GraspContact, mu_hat: float, events: list[str]
    ) -> tuple[float, float | None, int | None]:
        truth = self._truth
        if truth is None:
            raise RuntimeError("the oracle needs observe_truth() before every step")
        c = self.config
        if not contact.in_contact:
            events.append("contact_lost")
            return c.reach_step_mm, None, None
        mu = float(truth.mu)
        cf = contact.cf(mu)
        acting = contact.acting_sensor(mu)
        force = min(float(f) for f in truth.normal_force_n)
        need = float(truth.min_normal_force_n) / (1.0 - c.cf_target)
        pos = width_mm_to_position(self.width_cmd_mm)
        self._true_force_at[pos] = force
        self._force_at[pos] = contact.normal_force_n
        if not self._recent or abs(self._recent[-1][0] - self.width_cmd_mm) > 1e-9:
            self._recent.append((self.width_cmd_mm, force))
        else:
            self._recent[-1] = (self.width_cmd_mm, force)
        if force < need:  # close by what the shortfall needs, at least one count
            dx = max(MM_PER_COUNT, (need - force) / self._true_stiffness())
            if dx > c.max_step_mm and c.catch_step_mm > 0.0:
                self._catching = True  # bounded by catch_step_mm, at the catch speed
                events.append("catch")
        else:  # open one count when the next looser one would still hold with the margin
            looser = self._true_force_at.get(pos - 1)
            predicted = looser if looser is not None else force - self._true_stiffness() * MM_PER_COUNT
            dx = -MM_PER_COUNT if predicted >= need and math.isfinite(predicted) else 0.0
        if dx > 0.0 and contact.max_normal_force_n >= c.force_cap_n:
            events.append("force_cap")
            dx = 0.0
        self._load_ticks += self.phase is Phase.LOAD
        if (
            self.phase is Phase.LOAD
            and not self.load_done
            and self._load_ticks >= c.min_load_ticks
            and force >= need
        ):
            self.load_done = True
            events.append("load_done")
        return dx, cf, acting


class TrueMuController(GraspController):
    """A :class:`~controllers.GraspController` that forms cf with the true mu, whatever the
    estimator says. :meth:`observe_truth` must be called before every :meth:`step`."""

    def __init__(self, config: Any = None) -> None:
        super().__init__(config)
        self._mu: float | None = None

    def observe_truth(self, truth: Any) -> None:
        """This tick's ground truth (the sim backend's ``GroundTruth``)."""
        self._mu = float(truth.mu)

    def step(self, contact: GraspContact | None, mu_hat: float, width_mm: float) -> Any:
        if self._mu is None:
            raise RuntimeError("the true-mu reference needs observe_truth() before every step")
        return super().step(contact, self._mu, width_mm)


def oracle_controller(scenario: Any, cfg: Any) -> GraspController:
    """The ``oracle`` controller of a run (:data:`twin.estimators.CONTROLLERS` makes it by name)."""
    # the same closing bound as the catch reflex of the recommended stack, so that the oracle is
    # the floor of what a controller with that step bound can do
    if cfg.catch_step_mm <= 0.0:
        cfg = cfg.replace(catch_step_mm=CATCH_STEP_MM)
    return OracleController(cfg)

