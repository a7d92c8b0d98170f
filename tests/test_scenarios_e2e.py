"""The paper's experiments end to end on the twin, in fast mode, with their outcomes checked
against what physics and the method imply.

Measured outcomes, stated as they are (docs/twin.md, "Results on the twin"): the paper's observation
model cannot tell mu from the force ratio (docs/physics.md). On the twin this shows as an estimate
that follows F_t / (0.75 F_n) instead of the true mu; because one register count of the gripper
already gives several times the least holding force on these stiff contacts, the objects are
held, but at several times the least force, not at the paper's 1.33x. The field-aware model
holds the same scenarios at under 2x.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from twin.backend import make_backend
from twin.runner import Runner
from twin.scenario import backend_config, load_scenario

SUMMARY_KEYS = (
    "scenario", "backend", "estimator", "controller", "seed", "held", "dropped", "max_slip_mm",
    "mu_true_final", "mu_hat_final", "mu_abs_err_median", "grip_ratio_median", "peak_normal_force_n",
    "control_rate_hz", "sim_time_s", "wall_time_s", "real_time_factor",
)  # fmt: skip
PHASES = ("reach", "load", "lift", "hold", "replace", "unload", "release")


def run(name: str, estimator: str = "paper", controller: str = "paper", seed: int = 0):
    scenario = load_scenario(name)
    backend = make_backend("sim")
    backend.configure(backend_config(scenario, seed=seed, headless=True))
    try:
        return Runner(backend, scenario, estimator=estimator, controller=controller, seed=seed).run()
    finally:
        backend.close()


@pytest.fixture(scope="module")
def cup_paper():
    return run("cup_watering")


def test_cup_watering_walks_all_seven_phases_with_a_full_summary(cup_paper):
    s = cup_paper.summary
    for k in SUMMARY_KEYS:
        assert k in s, k
    phases = [r["phase"] for r in cup_paper.rows]
    seen = [p for i, p in enumerate(phases) if i == 0 or p != phases[i - 1]]
    assert [p for p in seen if p in PHASES] == list(PHASES)
    assert s["control_rate_hz"] == pytest.approx(30.0, rel=1e-6)
    assert s["sim_time_s"] == pytest.approx(len(cup_paper.rows) / 30.0, rel=1e-6)
    assert s["backend"] == "sim" and s["scenario"] == "cup_watering"


def test_cup_watering_pours_during_the_hold(cup_paper):
    """Ground truth of the scenario itself: mass up, friction down between 5 s and 8 s, in hold."""
    rows = cup_paper.rows
    at = {round(r["t_s"], 2): r for r in rows}
    assert at[4.0]["gt_mass_kg"] == pytest.approx(0.037) and at[4.0]["gt_mu"] == pytest.approx(0.8)
    assert at[9.0]["gt_mass_kg"] == pytest.approx(0.087) and at[9.0]["gt_mu"] == pytest.approx(0.5)
    assert {r["phase"] for r in rows if 5.0 <= r["t_s"] <= 8.0} == {"hold"}
    # the least holding force grows 0.23 N -> 0.85 N per pad: m g / (2 mu)
    assert at[9.0]["gt_min_normal_force_n"] == pytest.approx(0.087 * 9.81 / (2 * 0.5), rel=0.05)


def test_paper_estimator_follows_the_force_ratio_not_mu(cup_paper):
    s = cup_paper.summary
    hold = [r for r in cup_paper.rows if r["phase"] == "hold" and r["fresh"]]
    ratio = np.array([r["ft_n"] / r["fn_n"] for r in hold[-30:]])
    mu_hat = np.array([r["mu_hat"] for r in hold[-30:]])
    # the model's fixed point: mu_hat = F_t / ((1 - cf_target) F_n)
    assert np.median(mu_hat) == pytest.approx(np.median(ratio) / 0.75, rel=0.15)
    assert s["mu_abs_err_median"] > 0.2  # it does not find the true mu (0.8 -> 0.5)
    assert s["held"] and not s["dropped"]  # held, because it squeezes far above the least force
    assert s["grip_ratio_median"] > 2.0
    assert s["max_slip_mm"] < 1.0
    assert s["peak_normal_force_n"] < 25.0 + 3.0  # force cap (one count of overshoot allowed)


@pytest.mark.parametrize("controller", ["risk_aware", "fixed_force"])
def test_cup_watering_other_controllers_hold(controller):
    s = run("cup_watering", controller=controller).summary
    assert s["controller"] == controller
    assert s["held"] and not s["dropped"]
    assert s["max_slip_mm"] < 1.0
    if controller == "fixed_force":  # about the set force (4 N) over the least force, in hold
        assert 3.0 < s["grip_ratio_median"] < 20.0


# The water on the cup arrives in full stick: the paper's controller, which answers only a falling cf,
# loses the cup on 3 of 40 noise seeds with the field estimator (seeds 10-49); the catch reflex holds all
# 40 at the same median grip. The soft toy's shake is held by both (20 of 20 seeds with the paper's).
@pytest.mark.parametrize(
    ("name", "controller", "ratio_max"), [("cup_watering", "catch", 2.5), ("shake", "paper", 2.0)]
)
def test_field_aware_estimator_holds_the_paper_scenarios_gently(name, controller, ratio_max):
    s = run(name, estimator="field", controller=controller).summary
    assert s["held"] and not s["dropped"]
    assert s["grip_ratio_median"] < ratio_max  # measured 1.9 (cup) and 1.4 (shake)
    assert s["mu_abs_err_median"] < 0.35  # full stick most of the time: only a bound is known
    assert s["max_slip_mm"] < 1.0


def test_shake_holds_the_soft_toy_through_the_accelerations():
    res = run("shake")
    s = res.summary
    assert s["held"] and not s["dropped"]
    shake = [r for r in res.rows if r["phase"] == "hold"]
    fmin = np.array([r["gt_min_normal_force_n"] for r in shake])
    static = 0.06 * 9.81 / (2 * 0.9)
    # the inertial load of 3 m/s^2 strokes adds about |a| / g = 30 % to the least force
    assert fmin.max() == pytest.approx(static * math.hypot(1.0, 3.0 / 9.81), rel=0.1)
    assert fmin.min() == pytest.approx(static, rel=0.05)
    assert s["max_slip_mm"] < 2.0


def test_a_seed_reproduces_a_run():
    a = run("pick_balloon", seed=3).rows
    b = run("pick_balloon", seed=3).rows
    assert [r["mu_hat"] for r in a] == [r["mu_hat"] for r in b]
    assert [r["width_cmd_mm"] for r in a] == [r["width_cmd_mm"] for r in b]
