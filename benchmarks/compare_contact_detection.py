"""Contact detection without a per-object threshold, compared with the paper's threshold test
(prints a table; last line is JSON).

    python benchmarks/compare_contact_detection.py [--estimator paper] [--controller paper]

For each catalogue object's pick-and-place on the twin, both ways of ending reach:
``threshold`` (F_n > F_n_thr from the catalogue, set per object weight, as the paper does) and
``field`` (both pads show a patch of >= 6 points pressing above the sensor noise; no per-object
value). Figures: the normal force when reach ended, the delay from the true first touch of both
pads (ground truth) to the detection, and the run's outcome (held, grip ratio in hold).
"""

from __future__ import annotations

import argparse
import json

import yaml

from twin.backend import make_backend
from twin.objects import load_catalogue
from twin.runner import Runner
from twin.scenario import SCENARIO_DIR, backend_config, parse_scenario


def one(obj: str, detection: str, estimator: str, controller: str) -> dict[str, object]:
    raw = yaml.safe_load((SCENARIO_DIR / f"pick_{obj}.yaml").read_text())
    raw.setdefault("grasp", {})["contact_detection"] = detection
    sc = parse_scenario(raw)
    b = make_backend("sim")
    b.configure(backend_config(sc, seed=0, headless=True))
    try:
        res = Runner(b, sc, estimator=estimator, controller=controller).run()
    finally:
        b.close()
    rows = res.rows
    touch = next(
        (r["t_s"] for r in rows if r["gt_normal_force_n_0"] > 0 and r["gt_normal_force_n_1"] > 0), None
    )
    det = next((r for r in rows if "contact" in r["events"].split(";")), None)
    return {
        "object": obj,
        "detection": detection,
        "reach_end_fn_n": det["fn_n"] if det else None,
        "delay_ms": (det["t_s"] - touch) * 1e3 if det and touch is not None else None,
        "held": res.summary["held"],
        "grip_ratio_median": res.summary["grip_ratio_median"],
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--estimator", default="paper")
    ap.add_argument("--controller", default="paper")
    args = ap.parse_args()
    out = []
    head = ("object", "detection", "F_n at reach end", "delay", "held", "grip ratio")
    print(f"{head[0]:14s} {head[1]:9s} {head[2]:>16s} {head[3]:>8s} {head[4]:>5s} {head[5]:>10s}")
    for obj in sorted(load_catalogue()):
        for det in ("threshold", "field"):
            r = one(obj, det, args.estimator, args.controller)
            out.append(r)
            fn = f"{r['reach_end_fn_n']:.2f} N" if r["reach_end_fn_n"] is not None else "-"
            dl = f"{r['delay_ms']:.0f} ms" if r["delay_ms"] is not None else "-"
            gr = f"{r['grip_ratio_median']:.1f}" if r["grip_ratio_median"] is not None else "-"
            print(f"{obj:14s} {det:9s} {fn:>16s} {dl:>8s} {r['held']!s:>5s} {gr:>10s}")
    print(json.dumps(out))


if __name__ == "__main__":
    main()
