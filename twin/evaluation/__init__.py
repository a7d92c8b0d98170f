"""The evaluation suite: randomized trials for every method, their metrics, the summary per method
and the figures (``python -m twin evaluate``, twin.evaluation.run), and the ground-truth ``oracle``
controller they are measured against (:mod:`twin.evaluation.oracle`)."""

from __future__ import annotations

from twin.evaluation.metrics import load_step_response_s, summarise_method, trial_metrics
from twin.evaluation.oracle import OracleController
from twin.evaluation.suite import (
    DEFAULT_METHODS,
    Method,
    Suite,
    Trial,
    build_scenario,
    generate_trials,
    list_suites,
    load_suite,
    parse_suite,
)

__all__ = [
    "DEFAULT_METHODS",
    "Method",
    "OracleController",
    "Suite",
    "Trial",
    "build_scenario",
    "generate_trials",
    "list_suites",
    "load_step_response_s",
    "load_suite",
    "parse_suite",
    "summarise_method",
    "trial_metrics",
]
