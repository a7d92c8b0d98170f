"""Estimator and controller choices by name, assembled into one grasp stack per run.

* estimators: observation models of :mod:`controllers` (``paper``, ...), all run in the same
  particle filter;
* controllers: ``paper`` (Algorithm 2, cf from the posterior mean), ``risk_aware`` (the same
  law, cf from a conservative posterior quantile of mu: the scenario's ``risk.mu_quantile``,
  0.1 by default) and ``fixed_force`` (the baseline: a set normal force, no estimation in the
  loop; the filter still runs so that its estimate is logged), ``catch`` (``risk_aware`` with
  the catch reflex: a closing step within the tick, sized to what a load step, a slide or an
  opening that slipped needs, see :meth:`controllers.GraspController._catch_step`), and the
  evaluation's references that read the simulator's ground truth, ``oracle`` and ``catch_true_mu``
  (:mod:`twin.evaluation.oracle`, imported when one is made); more with :func:`register_controller`.

A controller is one :class:`ControllerEntry`: its factory, whether it reads the truth and the posterior
quantile of mu it forms cf with.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, replace
from types import MappingProxyType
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
from twin.errors import brief
from twin.policy import is_policy_name, policy_factory
from twin.scenario import DEFAULT_MU_QUANTILE, Scenario

__all__ = [
    "CATCH_STEP_MM",
    "CONTROLLERS",
    "ESTIMATORS",
    "RECOMMENDED_STACK",
    "ControllerEntry",
    "GraspStack",
    "make_stack",
    "reads_truth",
    "register_controller",
    "unregister_controller",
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


def _oracle(scenario: Scenario, cfg: Any) -> GraspController:
    from twin.evaluation.oracle import oracle_controller

    return oracle_controller(scenario, cfg)


def _true_mu_catch(scenario: Scenario, cfg: Any) -> GraspController:
    from twin.evaluation.oracle import TrueMuController

    return TrueMuController(_catch_controller(scenario, cfg).config)


ControllerFactory = Callable[[Scenario, Any], GraspController]


@dataclass(frozen=True, slots=True)
class ControllerEntry:
    """A controller by name.

    Attributes:
        factory: ``factory(scenario, grasp_config)`` makes the controller of a run.
        reads_truth: the runner calls its ``observe_truth(truth)`` before every step and refuses it on a
            backend without ground truth (evaluation references only).
        mu_quantile: cf is formed with this posterior quantile of mu unless the scenario's
            ``risk.mu_quantile`` sets one; None: with the posterior mean (the paper's estimate).
    """

    factory: ControllerFactory
    reads_truth: bool = False
    mu_quantile: float | None = None


#: the ``catch`` controller's posterior quantile of mu unless the scenario sets one: its law on the
#: resultant shear grips closer to the least force, so the estimate's upper tail is cut further
#: (chosen on the tuning runs: standard at 2026, stress at 5, wet_stick at 77; docs/results.md)
CATCH_MU_QUANTILE = 0.05

_CONTROLLERS: dict[str, ControllerEntry] = {
    "paper": ControllerEntry(_paper_controller),
    "risk_aware": ControllerEntry(_paper_controller, mu_quantile=DEFAULT_MU_QUANTILE),
    "fixed_force": ControllerEntry(_fixed_force_controller),
    "catch": ControllerEntry(_catch_controller, mu_quantile=CATCH_MU_QUANTILE),
    "oracle": ControllerEntry(_oracle, reads_truth=True),
    "catch_true_mu": ControllerEntry(_true_mu_catch, reads_truth=True),
}
_BUILT_IN = frozenset(_CONTROLLERS)
#: the registered controllers by name (read-only: :func:`register_controller` adds one)
CONTROLLERS = MappingProxyType(_CONTROLLERS)
#: the (estimator, controller) pair the evaluation recommends (docs/results.md), chosen on the tuning
#: runs (standard at its seed and at 101, smoke, stress at 5) and reported on held-out seeds and
#: the stress suite at its own seed
RECOMMENDED_STACK = ("field", "catch")
ESTIMATORS = OBSERVATION_MODELS


def register_controller(
    name: str,
    factory: ControllerFactory,
    *,
    reads_truth: bool = False,
    mu_quantile: float | None = None,
    replace: bool = False,
) -> None:
    """Add a controller by name (see :class:`ControllerEntry` for the arguments). A name that is taken
    is refused unless ``replace``; registering the very same entry again is a no-op."""
    if not isinstance(name, str) or not name.isidentifier():
        raise ValueError(f"a controller's name is an identifier; got {brief(name)}")
    shown = brief(name, quote=False)
    if mu_quantile is not None and not 0.0 < mu_quantile < 1.0:
        raise ValueError(f"controller {shown}: mu_quantile in (0, 1); got {brief(mu_quantile)}")
    entry = ControllerEntry(factory, reads_truth=reads_truth, mu_quantile=mu_quantile)
    old = _CONTROLLERS.get(name)
    if old is not None and old != entry and not replace:
        where = brief(getattr(old.factory, "__module__", "?"), quote=False)
        raise ValueError(
            f"controller {shown} is registered already (by {where}); pass replace=True to replace it"
        )
    _CONTROLLERS[name] = entry


def unregister_controller(name: str) -> None:
    """Remove a controller that :func:`register_controller` added (a built-in one is refused)."""
    if name in _BUILT_IN:
        raise ValueError(f"controller {brief(name, quote=False)} is built in")
    _CONTROLLERS.pop(name, None)


def reads_truth(controller: str) -> bool:
    """Whether ``controller`` reads the simulator's ground truth (a policy by path never does)."""
    entry = _CONTROLLERS.get(controller)
    return entry is not None and entry.reads_truth


def make_stack(
    scenario: Scenario,
    *,
    estimator: str,
    controller: str,
    contact_threshold_n: float,
    rng: np.random.Generator,
) -> GraspStack:
    entry = _CONTROLLERS.get(controller)
    if entry is None and is_policy_name(controller):
        entry = ControllerEntry(policy_factory(controller))
    if entry is None:
        raise UnknownNameError("controller", controller, list(CONTROLLERS))
    cfg = scenario.grasp_config(contact_threshold_n)
    params: dict[str, Any] = scenario.model_params(estimator)
    if estimator == "paper":
        params.setdefault("cf_target", cfg.cf_target)
    model = make_observation_model(estimator, **params)
    pf = ParticleFilter(model, scenario.filter_config(), rng=rng)
    ctl = entry.factory(scenario, cfg)
    q = None if entry.mu_quantile is None else scenario.risk_quantile(entry.mu_quantile)
    return GraspStack(pf, ctl, mu_quantile=q)
