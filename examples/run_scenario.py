"""Run a scenario on the twin from Python and look at its ticks.

python examples/run_scenario.py [--scenario shake] [--estimator paper --controller paper]

The recommended stack (field / catch) unless --estimator and --controller say otherwise.
"""

from __future__ import annotations

import argparse

import numpy as np

from twin.api import run_scenario
from twin.estimators import RECOMMENDED_STACK


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--scenario", default="pick_cup")
    ap.add_argument("--estimator", default=RECOMMENDED_STACK[0])
    ap.add_argument("--controller", default=RECOMMENDED_STACK[1])
    args = ap.parse_args()

    result = run_scenario(args.scenario, estimator=args.estimator, controller=args.controller, duration_s=8.0)
    s = result.summary
    ratio = s["grip_ratio_median"]
    print(f"{s['scenario']}: held {s['held']}, dropped {s['dropped']}, grip / least grip {ratio:.2f}")

    # the rows are the trace's columns, one per tick
    t = np.array([r["t_s"] for r in result.rows])
    fn = np.array([r["fn_n"] for r in result.rows])
    mu_hat = np.array([r["mu_hat"] for r in result.rows], dtype=float)
    print(
        f"{len(t)} ticks over {t[-1]:.1f} s; peak F_n {fn.max():.2f} N; final mu-hat {mu_hat[-1]:.3f} "
        f"(true {s['mu_true_final']:.3f})"
    )
    phases = [r["phase"] for r in result.rows]
    print("phases:", " -> ".join(dict.fromkeys(phases)))


if __name__ == "__main__":
    main()
