"""Plug in a controller and an observation model of your own, by name, and run them in the closed loop
(also from the command line: register them in a module you import, then --controller / --estimator).

    python examples/custom_controller.py
"""

from __future__ import annotations

from typing import Any

from controllers import GraspController, PaperObservationModel
from twin.api import register_controller, register_observation_model, run_scenario


class CautiousController(GraspController):
    """The paper's controller with twice its cf margin: it aims at cf = 2 x the scenario's target."""

    def __init__(self, cfg: Any) -> None:
        super().__init__(cfg.replace(cf_target=min(0.9, 2.0 * cfg.cf_target)))


class WideNoiseModel(PaperObservationModel):
    """The paper's observation model, trusting each cf observation less (sigma_o x 2)."""

    def __init__(self, **params: float) -> None:
        params["sigma_o"] = 2.0 * params.get("sigma_o", 0.05)
        super().__init__(**params)


def main() -> None:
    # a controller factory gets the scenario and its GraspConfig; a model factory the scenario's params
    register_controller("cautious", lambda scenario, cfg: CautiousController(cfg))
    register_observation_model("wide_noise", WideNoiseModel)
    base = run_scenario("pick_cup", duration_s=8.0)
    mine = run_scenario("pick_cup", estimator="wide_noise", controller="cautious", duration_s=8.0)
    for name, r in (("paper / paper", base), ("wide_noise / cautious", mine)):
        s = r.summary
        print(
            f"{name:22s} held {s['held']}, grip / least grip {s['grip_ratio_median']:.2f}, "
            f"peak F_n {s['peak_normal_force_n']:.2f} N"
        )


if __name__ == "__main__":
    main()
