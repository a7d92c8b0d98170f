"""Estimator and controller choices by name, assembled into one grasp stack per run.

* estimators: observation models of :mod:`controllers` (``paper``, ...), all run in the same
  particle filter;
* controllers: ``paper`` (Algorithm 2, cf from the posterior mean), ``risk_aware`` (the same
  law, cf from a conservative posterior quantile of mu: the scenario's ``risk.mu_quantile``,
  0.1 by default) and ``fixed_force`` (the baseline: a set normal force, no estimation in the
  loop; the filter still runs so that its estimate is logged).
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
from twin.scenario import Scenario

__all__ = ["CONTROLLERS", "ESTIMATORS", "GraspStack", "make_stack"]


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


CONTROLLERS: dict[str, Callable[[Scenario, Any], GraspController]] = {
    "paper": _paper_controller,
    "risk_aware": _paper_controller,
    "fixed_force": _fixed_force_controller,
}
ESTIMATORS = OBSERVATION_MODELS


def make_stack(
    scenario: Scenario,
    *,
    estimator: str,
    controller: str,
    contact_threshold_n: float,
    rng: np.random.Generator,
) -> GraspStack:
    if controller not in CONTROLLERS:
        raise UnknownNameError("controller", controller, list(CONTROLLERS))
    cfg = scenario.grasp_config(contact_threshold_n)
    params: dict[str, Any] = scenario.model_params(estimator)
    if estimator == "paper":
        params.setdefault("cf_target", cfg.cf_target)
    model = make_observation_model(estimator, **params)
    pf = ParticleFilter(model, scenario.filter_config(), rng=rng)
    ctl = CONTROLLERS[controller](scenario, cfg)
    q = scenario.risk_quantile() if controller == "risk_aware" else None
    return GraspStack(pf, ctl, mu_quantile=q)
