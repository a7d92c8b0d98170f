"""Plug in a controller and an observation model of your own, by name, and run them in the closed loop and
in an evaluation suite against the recommended stack (docs/api.md).

    python examples/custom_controller.py

From the command line: put the registrations in a module and pass it with --plugin, e.g.
``python -m twin run --plugin mylab.cautious --controller cautious --estimator wide_noise``.
"""

from __future__ import annotations

from typing import Any

from msgspec.structs import replace

from controllers import GraspController, PaperObservationModel
from twin.api import evaluate, register_controller, register_observation_model, run_scenario
from twin.evaluation.suite import Method, load_suite


class CautiousController(GraspController):
    """The paper's controller with twice its cf margin: it aims at cf = 2 x the scenario's target."""

    def __init__(self, cfg: Any) -> None:
        super().__init__(cfg.replace(cf_target=min(0.9, 2.0 * cfg.cf_target)))


class WideNoiseModel(PaperObservationModel):
    """The paper's observation model, trusting each cf observation less (sigma_o x 2)."""

    def __init__(self, **params: float) -> None:
        params["sigma_o"] = 2.0 * params.get("sigma_o", 0.05)
        super().__init__(**params)


# at the top level, so that the evaluation's worker processes (which import this script) register them too;
# a controller factory gets the scenario and its GraspConfig, a model factory the scenario's params
register_controller("cautious", lambda scenario, cfg: CautiousController(cfg))
register_observation_model("wide_noise", WideNoiseModel)


def main() -> None:
    base = run_scenario("pick_cup", duration_s=8.0)  # the recommended stack
    mine = run_scenario("pick_cup", estimator="wide_noise", controller="cautious", duration_s=8.0)
    for name, r in (("field / catch", base), ("wide_noise / cautious", mine)):
        s = r.summary
        print(
            f"{name:22s} held {s['held']}, grip / least grip {s['grip_ratio_median']:.2f}, "
            f"peak F_n {s['peak_normal_force_n']:.2f} N"
        )
    # two smoke trials, both stacks, on two worker processes
    suite = replace(
        load_suite("smoke"), trials=2, methods=(Method("field", "catch"), Method("wide_noise", "cautious"))
    )
    result = evaluate(suite, workers=2)
    for s in result.summaries:
        held, ratio = s["held_rate"], s["grip_ratio_median"]
        print(f"{s['method']:22s} {s['trials']} trials, held {held:.0%}, grip ratio {ratio:.2f}")


if (
    __name__ == "__main__"
):  # the workers import this script: without the guard each would start the suite again
    main()
