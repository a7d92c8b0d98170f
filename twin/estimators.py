"""Estimator and controller choices by name, assembled into one grasp stack per run.

* estimators: observation models of :mod:`controllers` (``paper``, ...), all run in the same
  particle filter;
* controllers: ``paper`` (Algorithm 2, cf from the posterior mean), ``risk_aware`` (the same
  law, cf from a conservative posterior quantile of mu: the scenario's ``risk.mu_quantile``,
  0.1 by default) and ``fixed_force`` (the baseline: a set normal force, no estimation in the
  loop; the filter still runs so that its estimate is logged), ``catch`` (``risk_aware`` with
  the catch reflex: a closing step within the tick, sized to what a load step, a slide or an
  opening that slipped needs, see :meth:`controllers.GraspController._catch_step`); more
  register themselves with :func:`register_controller` (the evaluation's ground-truth
  ``oracle`` does).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, replace
from typing import Any

import numpy as np

from controllers import (
    OBSERVATION_MODELS,
    Estimate,
    GraspContact,
    GraspController,
    ParticleFilter,
    UnknownNameError,
    make_observation_model,
)
from controllers.baseline import FixedForceController
from twin.policy import is_policy_name, policy_factory
from twin.scenario import Scenario

__all__ = [
    "CATCH_STEP_MM",
    "CONTROLLERS",
    "ESTIMATORS",
    "RECOMMENDED_STACK",
    "RISK_AWARE",
    "TRUTH_CONTROLLERS",
    "GraspStack",
    "make_stack",
    "register_controller",
]


@dataclass
class GraspStack:
    """A filter and a controller, fed in the same tick."""

    filter: ParticleFilter
    controller: GraspController
    mu_quantile: float | None = None

    def update(self, contact: GraspContact) -> Estimate:
        return self.filter.update(contact)

    def mu_for_control(self, estimate: Estimate | None) -> float:
        """The mu the controller forms cf with: the posterior mean (the paper's estimate), or
        the posterior's ``mu_quantile`` for the risk-aware controller."""
        if estimate is None:  # before the first frame: the prior's
            c = self.filter.config
            if self.mu_quantile is not None:
                return c.mu_min + self.mu_quantile * (c.mu_max - c.mu_min)
            return 0.5 * (c.mu_min + c.mu_max)
        if self.mu_quantile is not None:
            return self.filter.quantile(self.mu_quantile)
        return estimate.mean

    def set_cf_target(self, cf_target: float) -> None:
        """Keep the paper model's cf_target in step with the controller's."""
        model = self.filter.model
        if hasattr(model, "cf_target"):
            self.filter.model = replace(model, cf_target=cf_target)  # type: ignore[type-var]


def _paper_controller(scenario: Scenario, cfg: Any) -> GraspController:
    return GraspController(cfg)


def _fixed_force_controller(scenario: Scenario, cfg: Any) -> GraspController:
    return FixedForceController(cfg, scenario.fixed_force_config())


#: the catch reflex's step bound in the ``catch`` controller (GraspConfig.catch_step_mm): at the
#: 2F-85's top speed (150 mm/s) the fingers travel 5 mm in one 30 Hz tick
CATCH_STEP_MM = 4.0


def _catch_controller(scenario: Scenario, cfg: Any) -> GraspController:
    if cfg.catch_step_mm <= 0.0:  # the scenario's own value wins
        cfg = cfg.replace(catch_step_mm=CATCH_STEP_MM)
    if "holding_load" not in scenario.grasp:  # the resultant shear, unless the scenario says otherwise
        cfg = cfg.replace(holding_load="resultant")
    return GraspController(cfg)


ControllerFactory = Callable[[Scenario, Any], GraspController]
CONTROLLERS: dict[str, ControllerFactory] = {
    "paper": _paper_controller,
    "risk_aware": _paper_controller,
    "fixed_force": _fixed_force_controller,
    "catch": _catch_controller,
}
#: the (estimator, controller) pair the evaluation recommends (docs/results.md), chosen on the tuning
#: runs (standard at its seed and at 101, smoke, stress at 5) and reported on held-out seeds and
#: the stress suite at its own seed
RECOMMENDED_STACK = ("field", "catch")
#: controllers that form cf with a low posterior quantile of mu (the scenario's risk.mu_quantile)
RISK_AWARE = frozenset({"risk_aware", "catch"})
#: the ``catch`` controller's posterior quantile of mu unless the scenario sets one: its law on the
#: resultant shear grips closer to the least force, so the estimate's upper tail is cut further
#: (chosen on the tuning runs: standard at 2026, stress at 5, wet_stick at 77; docs/results.md)
CATCH_MU_QUANTILE = 0.05
#: controllers that read the simulator's ground truth (evaluation references): the runner hands
#: them the truth before every step and refuses them on a backend without it
TRUTH_CONTROLLERS: set[str] = set()
ESTIMATORS = OBSERVATION_MODELS


def register_controller(name: str, factory: ControllerFactory, *, needs_truth: bool = False) -> None:
    """Add a controller by name (``factory(scenario, grasp_config)``). A controller that
    ``needs_truth`` gets ``observe_truth(truth)`` before every step and runs only on a backend
    with ground truth."""
    CONTROLLERS[name] = factory
    if needs_truth:
        TRUTH_CONTROLLERS.add(name)
    else:
        TRUTH_CONTROLLERS.discard(name)


def make_stack(
    scenario: Scenario,
    *,
    estimator: str,
    controller: str,
    contact_threshold_n: float,
    rng: np.random.Generator,
) -> GraspStack:
    if controller in CONTROLLERS:
        factory = CONTROLLERS[controller]
    elif is_policy_name(controller):
        factory = policy_factory(controller)
    else:
        raise UnknownNameError("controller", controller, list(CONTROLLERS))
    cfg = scenario.grasp_config(contact_threshold_n)
    params: dict[str, Any] = scenario.model_params(estimator)
    if estimator == "paper":
        params.setdefault("cf_target", cfg.cf_target)
    model = make_observation_model(estimator, **params)
    pf = ParticleFilter(model, scenario.filter_config(), rng=rng)
    ctl = factory(scenario, cfg)
    q = None
    if controller in RISK_AWARE:
        q = scenario.risk_quantile(CATCH_MU_QUANTILE) if controller == "catch" else scenario.risk_quantile()
    return GraspStack(pf, ctl, mu_quantile=q)
