"""Sweep one parameter over a list of values and seeds, and print a table (any scenario key that
--set takes: grasp.cf_target, grasp.kp_mm, estimator.paper.sigma_o, mu, ...).

    python examples/sweep.py [--key grasp.cf_target] [--values 0.2 0.25 0.4] [--seeds 0 1]
"""

from __future__ import annotations

import argparse

import yaml

from twin.api import sweep


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--scenario", default="pick_cup")
    ap.add_argument("--key", default="grasp.cf_target")
    ap.add_argument("--values", nargs="+", default=["0.2", "0.25", "0.4"])
    ap.add_argument("--seeds", nargs="+", type=int, default=[0])
    args = ap.parse_args()

    values = [yaml.safe_load(v) for v in args.values]
    rows = sweep(args.scenario, args.key, values, seeds=args.seeds, duration_s=8.0)
    print(f"| {args.key} | seed | held | grip / least grip | peak F_n [N] |")
    print("| --- | --- | --- | --- | --- |")
    for r in rows:
        print(
            f"| {r[args.key]} | {r['seed']} | {r['held']} | {r['grip_ratio_median']:.2f} | "
            f"{r['peak_normal_force_n']:.2f} |"
        )


if __name__ == "__main__":
    main()
