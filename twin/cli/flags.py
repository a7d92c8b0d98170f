"""The one set of run flags that every command running the closed loop shares (run, hil, rig)."""

from __future__ import annotations

import argparse

from twin.cliargs import MAX_OVERRIDES, duration_s, output_file, override, port, seed

__all__ = ["add_run_flags", "scenario_overrides"]


def _names(kind: str) -> str:
    """The registered names of ``kind`` (at the time the parser is built), for the help texts."""
    if kind == "estimator":
        from twin.estimators import ESTIMATORS

        return ", ".join(sorted(ESTIMATORS))
    if kind == "controller":
        from twin.estimators import CONTROLLERS

        return ", ".join(sorted(CONTROLLERS))
    from twin.scenario import list_scenarios

    return ", ".join(list_scenarios())


def scenario_overrides(args: argparse.Namespace) -> list[tuple[str, object]]:
    """The ``--set`` pairs of a parsed command line (at most MAX_OVERRIDES; a one-line error beyond)."""
    pairs = list(getattr(args, "set", None) or [])
    if len(pairs) > MAX_OVERRIDES:
        from twin.errors import TwinConfigError

        raise TwinConfigError(f"--set: at most {MAX_OVERRIDES} overrides, got {len(pairs)}")
    return pairs


def add_run_flags(p: argparse.ArgumentParser) -> None:
    """Scenario and stack, seed and duration, the outputs (summary, trace, recording), the dashboard."""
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
        "--estimator", default="paper", help=f"observation model: {_names('estimator')}; default paper"
    )
    p.add_argument(
        "--controller", default="paper", help=f"controller: {_names('controller')}; default paper"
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
