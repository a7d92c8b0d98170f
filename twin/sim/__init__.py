"""The PyBullet digital twin: the only package that imports pybullet.

* :mod:`twin.sim.patch` -- the soft tactile patch model (pure numpy, testable without pybullet);
* :mod:`twin.sim.kinematics` -- the TCP trajectory generator (moveL/servoL/speedL/stop) and the
  gripper's position servo (pure python);
* :mod:`twin.sim.world` -- the PyBullet scene (table, object, UR5e, gripper);
* :mod:`twin.sim.backend` -- :class:`SimBackend`, registered as ``"sim"``.
"""

from __future__ import annotations

import os as _os
import sys as _sys

__all__: list[str] = []


def _flush_c_stdio() -> None:
    try:
        import ctypes

        ctypes.CDLL(None).fflush(None)
    except (OSError, AttributeError):
        pass


def _import_pybullet_quietly() -> None:
    """Import pybullet with the process's stderr closed for the moment: its C extension prints
    ``pybullet build time: ...`` on import (through the C library, past ``sys.stderr``), on every
    command, ``list`` and ``-q`` included, and once per evaluation worker. An error of the import
    itself is raised as usual once stderr is back."""
    if "pybullet" in _sys.modules:
        return
    try:
        _sys.stderr.flush()
        saved, devnull = _os.dup(2), _os.open(_os.devnull, _os.O_WRONLY)
    except (OSError, ValueError, AttributeError):  # no stdout to guard: import as is
        import pybullet

        return
    try:
        _os.dup2(devnull, 2)
        import pybullet  # noqa: F401
    finally:
        _flush_c_stdio()
        _os.dup2(saved, 2)
        _os.close(saved)
        _os.close(devnull)


_import_pybullet_quietly()
