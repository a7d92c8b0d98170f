"""A conformance check for backends, in the spirit of gymnasium's ``check_env``.

:func:`check_backend` drives one unconfigured backend through its whole lifecycle and asserts what
every backend promises the runner (``twin/backend.py``): reads before ``configure`` and writes
before ``activate`` are refused with :class:`~twin.errors.BackendStateError`; an active backend's
:class:`~twin.backend.Observation` carries one Tac3D frame per sensor with the SDK's keys, shapes
and dtypes, a fresh flag per frame, Robotiq registers in their ranges and a 6-D TCP pose; writes
are taken while active; ``close`` is idempotent and ends the lifecycle (reads refused after it).
A backend that offers ground truth answers ``ground_truth()`` while active.

It raises :class:`AssertionError` naming the first broken promise; it is used by the tests over
every registered backend, and a new backend can run it the same way.
"""

from __future__ import annotations

import itertools
import math
from collections.abc import Mapping
from typing import Any

import numpy as np

from twin.backend import (
    Backend,
    Command,
    GripperRequest,
    GroundTruthSource,
    LifecycleState,
    Observation,
)
from twin.errors import BackendStateError

__all__ = ["FRAME_ARRAYS", "check_backend", "check_observation"]

#: the Tac3D SDK's frame arrays and their shapes (the 20 x 20 grid)
FRAME_ARRAYS: dict[str, tuple[int, int]] = {
    "3D_Positions": (400, 3),
    "3D_Displacements": (400, 3),
    "3D_Normals": (400, 3),
    "3D_Forces": (400, 3),
    "3D_ResultantForce": (1, 3),
    "3D_ResultantMoment": (1, 3),
}
FRAME_SCALARS = ("SN", "index", "sendTimestamp", "recvTimestamp")


def _refused(what: str, call: Any) -> None:
    try:
        call()
    except BackendStateError:
        return
    raise AssertionError(f"{what} was not refused with BackendStateError")


def check_observation(obs: Any, n_sensors: int = 2) -> None:
    """Assert the shape of one :class:`~twin.backend.Observation`."""
    assert isinstance(obs, Observation), f"read() returned {type(obs).__name__}, not Observation"
    assert math.isfinite(obs.time_s), "time_s is not finite"
    assert len(obs.tactile) == n_sensors, f"{len(obs.tactile)} tactile frames, expected {n_sensors}"
    assert len(obs.tactile_fresh) == n_sensors, "one fresh flag per frame"
    assert all(isinstance(f, bool) for f in obs.tactile_fresh), "fresh flags are bools"
    sns = []
    for frame in obs.tactile:
        missing = [k for k in (*FRAME_SCALARS, *FRAME_ARRAYS) if k not in frame]
        assert not missing, f"frame lacks {missing}"
        for key, shape in FRAME_ARRAYS.items():
            a = frame[key]
            assert isinstance(a, np.ndarray) and a.dtype == np.float64, f"{key} is not a float64 array"
            assert a.shape == shape, f"{key} has shape {a.shape}, expected {shape}"
        assert isinstance(frame["SN"], str) and frame["SN"], "SN is a non-empty string"
        sns.append(frame["SN"])
    assert len(set(sns)) == n_sensors, f"sensors share a serial: {sns}"
    g = obs.gripper
    for reg in ("POS", "PRE", "STA", "OBJ", "FLT"):
        v = getattr(g, reg)
        ok = isinstance(v, int | np.integer) and 0 <= v <= 255
        assert ok, f"gripper {reg} = {v!r} is not a register value"
    assert math.isfinite(g.width_mm) and -1.0 <= g.width_mm <= 86.0, f"gripper width {g.width_mm} mm"
    pose = obs.arm.tcp_pose
    assert len(pose) == 6 and all(math.isfinite(x) for x in pose), "tcp_pose is 6 finite numbers"


def check_backend(backend: Backend, config: Mapping[str, Any] | None = None, *, reads: int = 3) -> None:
    """Drive ``backend`` (unconfigured) through its lifecycle with ``config`` (see the module docstring)."""
    assert backend.state is LifecycleState.UNCONFIGURED, "the backend must start unconfigured"
    hold = Command(gripper=GripperRequest(POS=0, SPE=0, FOR=0))
    try:
        _refused("read() before configure()", backend.read)
        _refused("write() before configure()", lambda: backend.write(hold))
        backend.configure(dict(config or {}))
        assert backend.state is LifecycleState.INACTIVE, "configure() leaves the backend inactive"
        _refused("write() while inactive", lambda: backend.write(hold))
        backend.activate()
        assert backend.state is LifecycleState.ACTIVE, "activate() makes the backend active"
        _refused("activate() twice", backend.activate)
        times = []
        for _ in range(reads):
            obs = backend.read()
            check_observation(obs)
            times.append(obs.time_s)
            backend.write(Command(gripper=GripperRequest(obs.gripper.POS, 0, 0)))
        assert all(b >= a for a, b in itertools.pairwise(times)), f"time ran back: {times}"
        if isinstance(backend, GroundTruthSource):
            backend.ground_truth()
        backend.deactivate()
        assert backend.state is LifecycleState.INACTIVE, "deactivate() leaves the backend inactive"
        _refused("write() after deactivate()", lambda: backend.write(hold))
    finally:
        backend.close()
    assert backend.state is LifecycleState.FINALIZED, "close() finalizes"
    backend.close()  # idempotent
    assert backend.state is LifecycleState.FINALIZED, "a second close() keeps it finalized"
    _refused("read() after close()", backend.read)
