"""Controllers and observation models of your own, by name, on the command line and in the evaluation.

A plugin is an importable module that registers them when it is imported
(:func:`twin.estimators.register_controller`, :func:`controllers.register_observation_model`). Two ways
to load one:

* ``--plugin MODULE`` on any command (``python -m twin run --plugin mylab.floor --controller floor``),
  or ``plugins=[...]`` in :func:`twin.api.run_scenario` and :func:`twin.api.evaluate`; a module found
  on ``sys.path``, the current folder included;
* an installed package that declares an entry point in the group ``gentle_grasp.plugins`` (in its
  pyproject.toml: ``[project.entry-points."gentle_grasp.plugins"] floor = "mylab.floor"``): loaded
  by every command and every evaluation worker, nothing to pass.

The evaluation's workers import the same plugins before their first task.
"""

from __future__ import annotations

import importlib
import logging
import sys
from collections.abc import Iterable

from twin.errors import TwinConfigError, brief, one_line

__all__ = ["ENTRY_POINT_GROUP", "load_entry_points", "load_plugins", "plugins_in_argv"]

logger = logging.getLogger(__name__)

#: the entry-point group installed packages declare their plugin modules in
ENTRY_POINT_GROUP = "gentle_grasp.plugins"
#: at most this many --plugin modules (a command line is untrusted input too)
MAX_PLUGINS = 32
_loaded_entry_points = False


def load_plugins(modules: Iterable[str]) -> list[str]:
    """Import each module (it registers what it brings); their names. A module that cannot be imported
    is a one-line :class:`TwinConfigError`."""
    names = [str(m) for m in modules]
    if len(names) > MAX_PLUGINS:
        raise TwinConfigError(f"--plugin: at most {MAX_PLUGINS} modules, got {len(names)}")
    if "" not in sys.path and "." not in sys.path:  # a module beside the user's script or in the cwd
        sys.path.append("")
    for name in names:
        try:
            importlib.import_module(name)
        except Exception as e:  # an ImportError, or whatever the module raised while importing
            raise TwinConfigError(f"--plugin {brief(name)}: cannot import it: {one_line(e)}") from None
    return names


def load_entry_points() -> list[str]:
    """Import the modules installed packages declare in :data:`ENTRY_POINT_GROUP` (once per process); a
    broken one is logged and skipped, so that one package cannot stop every command."""
    global _loaded_entry_points
    if _loaded_entry_points:
        return []
    _loaded_entry_points = True
    from importlib.metadata import entry_points

    done = []
    for ep in entry_points(group=ENTRY_POINT_GROUP):
        try:
            ep.load()
            done.append(ep.value)
        except Exception as e:
            logger.warning("plugin entry point %s = %s failed to load: %s", ep.name, ep.value, one_line(e))
    return done


def plugins_in_argv(argv: Iterable[str]) -> list[str]:
    """The ``--plugin MODULE`` / ``--plugin=MODULE`` values of a command line, wherever they stand (the
    parser's name checks need them loaded before it is built)."""
    out: list[str] = []
    args = list(argv)
    for i, a in enumerate(args):
        if a == "--plugin" and i + 1 < len(args):
            out.append(args[i + 1])
        elif a.startswith("--plugin="):
            out.append(a.split("=", 1)[1])
    return out
