"""The paper's scenarios on the twin for every estimator and controller: a markdown table of the
summary figures (last line JSON).

    python benchmarks/scenario_table.py [--scenarios cup_watering shake] [--seed 0]
"""

from __future__ import annotations

import argparse
import json

from twin.backend import make_backend
from twin.runner import Runner
from twin.scenario import backend_config, load_scenario

METHODS = (("paper", "paper"), ("paper", "risk_aware"), ("field", "paper"), ("field", "risk_aware"),
           ("paper", "fixed_force"))  # fmt: skip
COLS = ("held", "dropped", "max_slip_mm", "mu_true_final", "mu_hat_final", "mu_abs_err_median",
        "grip_ratio_median", "peak_normal_force_n", "real_time_factor")  # fmt: skip


def fmt(v: object) -> str:
    if isinstance(v, bool) or v is None:
        return str(v)
    if isinstance(v, float):
        return f"{v:.3g}"
    return str(v)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scenarios", nargs="+", default=["cup_watering", "shake"])
    ap.add_argument("--seed", type=int, default=0)
    args = ap.parse_args()
    out = []
    print("| scenario | estimator | controller | " + " | ".join(COLS) + " |")
    print("|" + "---|" * (3 + len(COLS)))
    for name in args.scenarios:
        sc = load_scenario(name)
        for est, ctl in METHODS:
            b = make_backend("sim")
            b.configure(backend_config(sc, seed=args.seed, headless=True))
            try:
                s = Runner(b, sc, estimator=est, controller=ctl, seed=args.seed).run().summary
            finally:
                b.close()
            out.append({k: s[k] for k in ("scenario", "estimator", "controller", *COLS)})
            print(f"| {name} | {est} | {ctl} | " + " | ".join(fmt(s[k]) for k in COLS) + " |")
    print(json.dumps(out))


if __name__ == "__main__":
    main()
