"""The one set of run flags that every command running the closed loop shares (run, hil, rig)."""

from __future__ import annotations

import argparse
from collections.abc import Callable

from twin.cliargs import MAX_OVERRIDES, duration_s, output_file, override, port, seed
from twin.errors import brief

__all__ = ["STACKS", "add_plugin_flag", "add_run_flags", "resolve_stack", "scenario_overrides", "stack_name"]

#: the named stacks ``--stack`` sets: the recommended one (docs/results.md) and the paper's own
STACKS = {"recommended": None, "paper": ("paper", "paper")}


def _names(kind: str, *, truth: bool = True) -> str:
    """The registered names of ``kind`` (at the time the parser is built), for the help texts."""
    if kind == "estimator":
        from twin.estimators import ESTIMATORS

        return ", ".join(sorted(ESTIMATORS))
    if kind == "controller":
        from twin.estimators import CONTROLLERS

        return ", ".join(sorted(n for n, e in CONTROLLERS.items() if truth or not e.reads_truth))
    from twin.scenario import list_scenarios

    return ", ".join(list_scenarios())


def stack_name(kind: str, *, truth: bool = True) -> Callable[[str], str]:
    """An argparse type: a registered estimator or controller name (with ``truth`` False, not one that
    reads ground truth: the real rig has none), checked when the command line is parsed."""

    def check(text: str) -> str:
        from twin.errors import TwinError
        from twin.estimators import CONTROLLERS, ESTIMATORS, reads_truth
        from twin.policy import is_policy_name, load_policy

        known = ESTIMATORS if kind == "estimator" else CONTROLLERS
        if kind == "controller" and is_policy_name(text):
            try:
                load_policy(text)
            except TwinError as e:
                raise argparse.ArgumentTypeError(str(e)) from None
            return text
        if text not in known:
            raise argparse.ArgumentTypeError(
                f"unknown {kind} {brief(text)}; known: {_names(kind, truth=truth)} "
                "(your own: --plugin MODULE, or a policy as policy:MODULE:NAME; docs/api.md)"
            )
        if not truth and reads_truth(text):
            raise argparse.ArgumentTypeError(
                f"controller {brief(text)} reads ground truth (an evaluation reference); this command has "
                "none"
            )
        return text

    return check


def resolve_stack(args: argparse.Namespace) -> None:
    """Fill ``args.estimator`` and ``args.controller`` from ``--stack`` where they were not given (the
    recommended stack by default; an explicit ``--estimator`` or ``--controller`` wins)."""
    if not hasattr(args, "stack"):
        return
    from twin.estimators import RECOMMENDED_STACK

    est, ctl = STACKS[args.stack] or RECOMMENDED_STACK
    if args.estimator is None:
        args.estimator = est
    if args.controller is None:
        args.controller = ctl


def add_plugin_flag(p: argparse.ArgumentParser) -> None:
    p.add_argument(
        "--plugin",
        metavar="MODULE",
        action="append",
        default=[],
        help="import this module first: its controllers and observation models are then chosen by name "
        "(repeatable; docs/api.md)",
    )


def scenario_overrides(args: argparse.Namespace) -> list[tuple[str, object]]:
    """The ``--set`` pairs of a parsed command line (at most MAX_OVERRIDES; a one-line error beyond)."""
    pairs = list(getattr(args, "set", None) or [])
    if len(pairs) > MAX_OVERRIDES:
        from twin.errors import TwinConfigError

        raise TwinConfigError(f"--set: at most {MAX_OVERRIDES} overrides, got {len(pairs)}")
    return pairs


def add_run_flags(p: argparse.ArgumentParser, *, truth: bool = True) -> None:
    """Scenario and stack, seed and duration, the outputs (summary, trace, recording), the dashboard.
    ``truth`` False: the command has no ground truth (the real rig), so its controllers are those that
    do not read it."""
    p.add_argument(
        "--scenario",
        default="cup_watering",
        help=f"a packaged scenario ({_names('scenario')}) or a YAML path; default cup_watering",
    )
    p.add_argument(
        "--set",
        metavar="KEY=VALUE",
        type=override,
        action="append",
        help="override a scenario key before it is checked, as in its YAML (repeatable): "
        "grasp.cf_target=0.3, estimator.field.point_noise_n=0.001, mu=0.4, steps.3.duration_s=5",
    )
    p.add_argument(
        "--stack",
        choices=tuple(STACKS),
        default="recommended",
        help="the estimator and controller: recommended (field / catch, docs/results.md; the default) or "
        "paper (the paper's own filter and controller); --estimator and --controller override it",
    )
    p.add_argument(
        "--estimator",
        type=stack_name("estimator"),
        default=None,
        help=f"observation model: {_names('estimator')}; default the stack's",
    )
    p.add_argument(
        "--controller",
        type=stack_name("controller", truth=truth),
        default=None,
        help=f"controller: {_names('controller', truth=truth)}; default the stack's",
    )
    p.add_argument("--seed", type=seed, default=None, help="random seed (default: the scenario's)")
    p.add_argument(
        "--duration", type=duration_s, default=None, help="stop after this many seconds of run time"
    )
    p.add_argument("--summary", metavar="PATH", type=output_file, help="write the summary JSON here")
    p.add_argument(
        "--trace",
        metavar="CSV",
        type=output_file,
        help="write every tick (measurements, estimate, command, truth) here",
    )
    p.add_argument(
        "--record",
        metavar="MCAP",
        type=output_file,
        help="record every tick to this MCAP file (docs/recording.md)",
    )
    p.add_argument("--dashboard", action="store_true", help="serve the live dashboard (viser)")
    p.add_argument(
        "--foxglove",
        metavar="PORT",
        type=port,
        nargs="?",
        const=8765,
        default=None,
        help="stream the run live to Foxglove on ws://--host:PORT (default 8765; the foxglove extra)",
    )
    p.add_argument("--host", default="127.0.0.1", help="dashboard bind address; default 127.0.0.1")
    p.add_argument("--port", type=port, default=8080, help="dashboard port; default 8080")
    p.add_argument("--read-only", action="store_true", help="dashboard without controls")
    p.add_argument(
        "--dashboard-control",
        action="store_true",
        help="give the dashboard its controls on a backend that drives hardware (read-only by default)",
    )
    p.add_argument("-q", "--quiet", action="store_true", help="print nothing but errors")
