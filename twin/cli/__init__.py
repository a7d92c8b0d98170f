"""Command line: ``python -m twin <command>`` (also installed as ``gentle-grasp``)::

    python -m twin run --scenario cup_watering --fast --headless --summary s.json
    python -m twin run --scenario shake --realtime --dashboard
    python -m twin run --scenario cup_watering --record run.mcap
    python -m twin replay run.mcap --estimator paper --summary replay.json
    python -m twin plot run.mcap --out run.png
    python -m twin evaluate --suite standard --workers 2
    python -m twin hil --scenario cup_watering --record hil.mcap
    python -m twin rig RIG.yaml --scenario cup_watering --dry-run
    python -m twin emulators --scenario cup_watering
    python -m twin list

One module per group of commands, each with a ``register_cli(subparsers)``: :mod:`.run`,
:mod:`.replay` (replay, plot), :mod:`.evaluate`, :mod:`.rig` (emulators, hil, rig) and :mod:`.info`
(list). The commands that run the closed loop (run, hil, rig) share one
set of flags (:mod:`.flags`) and one session (:mod:`.session`). The core (backends, runner,
scenarios, controllers) does not import this package.
"""

from __future__ import annotations

import importlib
import logging
import sys

from controllers import ControllerError
from twin.cli.flags import add_plugin_flag, resolve_stack
from twin.cli.session import dashboard_read_only
from twin.cliargs import OneLineParser
from twin.errors import TwinError
from twin.plugins import load_entry_points, load_plugins, plugins_in_argv

__all__ = ["build_parser", "dashboard_read_only", "main", "version"]


def version() -> str:
    """The installed distribution's version (``0+unknown`` when run from a tree that is not installed)."""
    from importlib.metadata import PackageNotFoundError
    from importlib.metadata import version as dist_version

    try:
        return dist_version("gentle-grasp")
    except PackageNotFoundError:
        return "0+unknown"

#: modules with a ``register_cli(subparsers)`` function, in the order ``--help`` lists them
COMMAND_MODULES = ("twin.cli.run", "twin.cli.replay", "twin.cli.evaluate", "twin.cli.rig", "twin.cli.info")


def build_parser() -> OneLineParser:
    p = OneLineParser(prog="python -m twin", description="Gentle grasp: twin, real rig, tools.")
    p.add_argument("-v", "--verbose", action="store_true", help="log at INFO level")
    p.add_argument("--version", action="version", version=f"gentle-grasp {version()}")
    add_plugin_flag(p)
    sub = p.add_subparsers(dest="command", required=True)
    for name in COMMAND_MODULES:
        importlib.import_module(name).register_cli(sub)
    for command in sub.choices.values():  # --plugin is taken before or after the command's name
        add_plugin_flag(command)
    return p


def main(argv: list[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    try:
        # the plugins first: the parser checks estimator and controller names against the registry
        load_entry_points()
        load_plugins(plugins_in_argv(argv))
    except TwinError as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    try:
        args = build_parser().parse_args(argv)
    except SystemExit as e:  # --help (0) or a bad argument (2, one line already on stderr)
        return e.code if isinstance(e.code, int) else 2
    resolve_stack(args)
    logging.basicConfig(
        level=logging.INFO if args.verbose else logging.WARNING, format="%(levelname)s %(name)s: %(message)s"
    )
    try:
        return int(args.func(args))
    except (TwinError, ControllerError) as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
