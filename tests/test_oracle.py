"""The evaluation-only oracle: it reads the twin's ground truth, so it is refused on a backend
without any, and on the twin it is the floor of gentleness the other methods are measured by."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from controllers import GraspController
from twin.backend import BackendBase, make_backend
from twin.errors import TwinConfigError
from twin.estimators import CONTROLLERS, register_controller, unregister_controller
from twin.evaluation import OracleController
from twin.runner import Runner
from twin.scenario import backend_config, load_scenario


def test_the_oracle_is_registered_as_reading_ground_truth_and_lives_outside_controllers() -> None:
    import twin.evaluation.oracle as oracle_module

    # the references, and no controller a rig can run, read the truth
    assert {n for n, e in CONTROLLERS.items() if e.reads_truth} == {"oracle", "catch_true_mu"}
    assert "controllers" not in Path(oracle_module.__file__).parts[-2:]


def test_the_references_are_known_before_the_evaluation_is_imported() -> None:
    code = (
        "import sys, twin.estimators as e\n"
        "print(e.reads_truth('oracle'), e.reads_truth('catch_true_mu'), 'twin.evaluation' in sys.modules)"
    )
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120, check=True)
    assert r.stdout.split() == ["True", "True", "False"]


def test_a_taken_controller_name_is_refused_unless_replaced() -> None:
    def mine(scenario, cfg):
        return GraspController(cfg)

    catch = CONTROLLERS["catch"]
    with pytest.raises(ValueError, match=r"controller catch is registered already \(by twin.estimators\)"):
        register_controller("catch", mine)
    with pytest.raises(ValueError, match="controller oracle is registered already"):
        register_controller("oracle", mine)  # a rig controller cannot take a reference's name quietly
    assert CONTROLLERS["catch"] == catch and CONTROLLERS["oracle"].reads_truth
    try:
        register_controller("mine", mine, mu_quantile=0.2)
        register_controller("mine", mine, mu_quantile=0.2)  # the same entry again: a module imported twice
        with pytest.raises(ValueError, match="registered already"):
            register_controller("mine", mine, mu_quantile=0.3)
        register_controller("mine", mine, mu_quantile=0.3, replace=True)
        assert CONTROLLERS["mine"].mu_quantile == 0.3
    finally:
        unregister_controller("mine")
    assert "mine" not in CONTROLLERS
    with pytest.raises(TypeError):
        CONTROLLERS["other"] = catch  # type: ignore[index]  # the registry is read-only
    with pytest.raises(ValueError, match="mu_quantile in"):
        register_controller("bad", mine, mu_quantile=1.5)
    with pytest.raises(ValueError, match="built in"):
        unregister_controller("oracle")


def test_a_controllers_quantile_is_its_entrys_unless_the_scenario_sets_one() -> None:
    from twin.estimators import make_stack

    rng = np.random.default_rng(0)

    def quantile(controller: str, *over: tuple[str, float]) -> float | None:
        sc = load_scenario("pick_cup", list(over))
        stack = make_stack(sc, estimator="paper", controller=controller, contact_threshold_n=0.5, rng=rng)
        return stack.mu_quantile

    register_controller("q20", lambda scenario, cfg: GraspController(cfg), mu_quantile=0.2)
    try:
        got = quantile("q20"), quantile("catch"), quantile("risk_aware"), quantile("paper")
        assert got == (0.2, 0.05, 0.1, None)
        q30 = ("risk.mu_quantile", 0.3)
        assert quantile("q20", q30) == quantile("catch", q30) == 0.3
    finally:
        unregister_controller("q20")


class _NoTruth(BackendBase):
    """A backend without ground truth (as the real rig); activating it would be a failure here."""

    def __init__(self) -> None:
        super().__init__(name="no_truth")
        self.activated = False

    def _on_configure(self, config: dict) -> None:
        pass

    def _on_activate(self) -> None:
        self.activated = True
        raise AssertionError("activated before the controller was checked")


@pytest.mark.parametrize("controller", ["oracle", "catch_true_mu"])
def test_the_references_are_refused_before_a_backend_without_truth_is_activated(controller: str) -> None:
    b = _NoTruth()
    b.configure({})
    runner = Runner(b, load_scenario("pick_cup"), controller=controller)
    with pytest.raises(TwinConfigError, match=r"reads ground truth.*backend 'no_truth' has none"):
        runner.run()
    assert not b.activated


def _run(scenario: str, estimator: str, controller: str) -> dict:
    sc = load_scenario(scenario)
    b = make_backend("sim")
    try:
        b.configure(backend_config(sc, seed=sc.seed, headless=True))
        return Runner(b, sc, estimator=estimator, controller=controller, seed=sc.seed).run().summary
    finally:
        b.close()


def test_the_oracle_holds_and_is_at_least_as_gentle_as_the_estimating_controllers() -> None:
    oracle = _run("cup_watering", "paper", "oracle")
    field = _run("cup_watering", "field", "paper")
    paper = _run("cup_watering", "paper", "paper")
    assert oracle["held"] and not oracle["dropped"]
    assert oracle["grip_ratio_median"] <= 1.01 * field["grip_ratio_median"]
    assert oracle["grip_ratio_median"] < 0.5 * paper["grip_ratio_median"]


def test_the_oracle_needs_the_truth_every_tick() -> None:
    from controllers import GraspConfig

    c = OracleController(GraspConfig())
    with pytest.raises(RuntimeError, match="observe_truth"):
        from frames import uniform_grip

        from controllers import Phase, grasp_contact

        c.start(40.0)
        c.phase = Phase.HOLD
        c.step(grasp_contact([uniform_grip(2.0, 0.5), uniform_grip(2.0, 0.5)]), 0.5, 40.0)


def test_the_true_mu_reference_is_the_catch_controller_forming_cf_with_the_true_mu() -> None:
    from types import SimpleNamespace

    from frames import uniform_grip

    from controllers import Phase, grasp_contact
    from twin.estimators import make_stack

    sc = load_scenario("pick_cup")
    ref = CONTROLLERS["catch_true_mu"].factory(sc, sc.grasp_config(0.5))
    rng = np.random.default_rng(0)
    catch = make_stack(sc, estimator="paper", controller="catch", contact_threshold_n=0.5, rng=rng).controller
    assert ref.config == catch.config and ref.config.catch_step_mm > 0.0  # the reflex, as configured
    contact = grasp_contact([uniform_grip(2.0, 0.5), uniform_grip(2.0, 0.5)])
    for c in (ref, catch):
        c.start(40.0)
        c.phase = Phase.HOLD
    ref.observe_truth(SimpleNamespace(mu=0.4))
    out = ref.step(contact, 0.9, 40.0)  # the estimate (0.9) is ignored
    assert out.mu_used == 0.4 and out.cf == pytest.approx(contact.cf(0.4))
    assert catch.step(contact, 0.4, 40.0).command == out.command


def test_a_small_suite_runs_the_oracle_and_the_recommended_stack_against_it(tmp_path: Path) -> None:
    """What CI runs of the evaluation: two trials with a load step, the oracle beside the
    recommended stack; every row is paired with the oracle's run of the same trial."""
    import json

    from twin.estimators import RECOMMENDED_STACK
    from twin.evaluation import parse_suite
    from twin.evaluation.run import run_suite

    est, ctl = RECOMMENDED_STACK
    suite = parse_suite(
        {
            "name": "oracle_ci",
            "seed": 5,
            "trials": 2,
            "methods": [
                {"estimator": "paper", "controller": "oracle"},
                {"estimator": est, "controller": ctl},
            ],
            "objects": ["cup", "kiwifruit"],
            "mass_step": {"probability": 1.0, "increase": [1.0, 1.5], "ramp_s": 0.05},
            "event_time_s": [6.0, 6.2],
            "hold_s": 3.0,
            "duration_s": 14,
            "figures": [],
        }
    )
    res = run_suite(suite, out=tmp_path, workers=2, figures=False, progress=False)
    assert res.meta["errors"] == []
    oracle = [r for r in res.rows if r["controller"] == "oracle"]
    assert all(r["held"] and not r["dropped"] for r in oracle)
    assert all(r["grip_ratio_vs_oracle"] == 1.0 for r in oracle)
    for r in res.rows:
        assert r["oracle_dropped"] is False and r["load_step_carried"] is True
    summary = json.loads((tmp_path / "summary.json").read_text())
    by = {m["method"]: m for m in summary["methods"]}
    assert by[f"{est}/{ctl}"]["grip_ratio_vs_oracle_median"] is not None
    assert "grip / oracle" in (tmp_path / "summary.md").read_text()


def test_the_recommended_stack_against_the_oracle_on_held_out_trials(tmp_path) -> None:
    """A small run of the held-out wetting suite with the recommended stack and the oracle, on a process
    pool: the per-trial grip over the oracle's comes with its tail, and the trials lost where the oracle
    held are counted (the README's columns)."""
    from msgspec.structs import replace

    from twin.api import evaluate
    from twin.estimators import RECOMMENDED_STACK
    from twin.evaluation.suite import Method, load_suite

    suite = replace(
        load_suite("wet_stick"), trials=2, methods=(Method(*RECOMMENDED_STACK), Method("paper", "oracle"))
    )
    res = evaluate(suite, workers=2, out=tmp_path)
    stack, oracle = res.summaries
    assert stack["trials"] == oracle["trials"] == 2 and res.meta["held_out"] is True
    assert oracle["grip_ratio_vs_oracle_geomean"] == 1.0 and oracle["drops_beyond_oracle"] == 0
    assert isinstance(stack["drops_beyond_oracle"], int)
    held = [
        r for r in res.rows if r["method"] == "field/catch" and r["held"] and r["oracle_dropped"] is False
    ]
    if held:
        assert stack["grip_ratio_vs_oracle_max"] >= stack["grip_ratio_vs_oracle_geomean"] > 0
    assert "lost where the oracle held" in (tmp_path / "summary.md").read_text()


def test_the_catch_stack_reads_the_resultant_and_a_low_quantile_unless_the_scenario_says_otherwise() -> None:
    """The recommended controller's two defaults beside the paper's: its law on the resultant shear and
    cf from the posterior's 5 % quantile; a scenario's grasp.holding_load and risk.mu_quantile win, and
    the paper's and the risk-aware controllers keep the paper's F_t and 10 %."""
    from dataclasses import replace

    from twin.estimators import CATCH_MU_QUANTILE, make_stack

    sc = load_scenario("pick_cup")

    def stack(controller: str, scenario=sc):
        return make_stack(scenario, estimator="field", controller=controller, contact_threshold_n=0.5,
                          rng=np.random.default_rng(0))  # fmt: skip

    catch = stack("catch")
    assert catch.controller.config.holding_load == "resultant" and catch.mu_quantile == CATCH_MU_QUANTILE
    assert stack("risk_aware").mu_quantile == 0.1 and stack("risk_aware").controller.config.holding_load == (
        "magnitudes"
    )
    assert (
        stack("paper").controller.config.holding_load == "magnitudes" and stack("paper").mu_quantile is None
    )
    own = replace(sc, grasp={**sc.grasp, "holding_load": "magnitudes"}, risk={"mu_quantile": 0.2})
    assert (
        stack("catch", own).controller.config.holding_load == "magnitudes"
        and stack("catch", own).mu_quantile == 0.2
    )
