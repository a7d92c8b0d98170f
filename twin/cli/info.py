"""``python -m twin list``: what there is (backends, scenarios, suites, estimators, controllers, objects)."""

from __future__ import annotations

import argparse
from typing import Any

__all__ = ["cmd_list", "register_cli"]


def register_cli(sub: Any) -> None:
    ls = sub.add_parser("list", help="list backends, scenarios, suites, estimators, controllers, objects")
    ls.set_defaults(func=cmd_list)


def cmd_list(args: argparse.Namespace) -> int:
    from twin.backend import registered_backends
    from twin.estimators import CONTROLLERS, ESTIMATORS, RECOMMENDED_STACK, reads_truth
    from twin.evaluation.suite import list_suites, load_suite
    from twin.objects import load_catalogue
    from twin.scenario import list_scenarios

    est, ctl = RECOMMENDED_STACK

    def mark(name: str, recommended: str) -> str:
        if reads_truth(name):
            return f"{name} (evaluation only: reads ground truth)"
        return f"{name} (recommended)" if name == recommended else name

    print("backends:   ", ", ".join(registered_backends()))
    print("scenarios:  ", ", ".join(list_scenarios()))

    def suite(name: str) -> str:
        s = load_suite(name)
        return f"{name} (held out)" if s.held_out else (f"{name} (tuning)" if s.tuned else name)

    print("suites:     ", ", ".join(suite(n) for n in list_suites()))
    print("estimators: ", ", ".join(mark(n, est) for n in sorted(ESTIMATORS)))
    print("controllers:", ", ".join(mark(n, ctl) for n in sorted(CONTROLLERS)))
    print("objects:    ", ", ".join(sorted(load_catalogue())))
    print(f"recommended: --estimator {est} --controller {ctl} (docs/results.md)")
    return 0
