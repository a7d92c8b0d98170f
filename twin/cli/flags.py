"""The one set of run flags that every command running the closed loop shares (run, hil, rig)."""

from __future__ import annotations

import argparse

from twin.cliargs import duration_s, output_file, port, seed

__all__ = ["add_run_flags"]


def add_run_flags(p: argparse.ArgumentParser) -> None:
    """Scenario and stack, seed and duration, the outputs (summary, trace, recording), the dashboard."""
    p.add_argument("--scenario", default="cup_watering", help="a packaged scenario name or a YAML path")
    p.add_argument("--estimator", default="paper", help="observation model name (see `list`); default paper")
    p.add_argument("--controller", default="paper", help="controller name (see `list`); default paper")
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
    p.add_argument("--host", default="127.0.0.1", help="dashboard bind address; default 127.0.0.1")
    p.add_argument("--port", type=port, default=8080, help="dashboard port; default 8080")
    p.add_argument("--read-only", action="store_true", help="dashboard without controls")
    p.add_argument(
        "--dashboard-control",
        action="store_true",
        help="give the dashboard its controls on a backend that drives hardware (read-only by default)",
    )
    p.add_argument("-q", "--quiet", action="store_true", help="print nothing but errors")
