"""The backend interface: one lifecycle for the real rig, the PyBullet twin and replay.

Lifecycle (after ros2_control's hardware components)::

    configure(config) -> activate() -> [read() -> write(cmd)]* -> deactivate() -> close()

``write`` is refused with :class:`~twin.errors.BackendStateError` unless the backend is active.
The runner drives every backend through this interface and knows none of them by name;
backends are registered by name in :data:`BACKENDS`.

An :class:`Observation` holds only what the real devices report: the two tactile frames as the
Tac3D SDK delivers them (a dict per sensor with the vendor's keys, units mm / N / N*mm and sign
conventions, see docs/hardware.md), the gripper's state as the Robotiq reports it, and the arm's state
as ur_rtde reports it. Simulator ground truth is never in it; a simulated backend exposes it
separately (:class:`GroundTruthSource`) for scoring and logging.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from enum import Enum
from typing import Any, Literal, Protocol, runtime_checkable

import numpy as np
from numpy.typing import NDArray

from twin.errors import BackendStateError, UnknownBackendError, brief

__all__ = [
    "BACKENDS",
    "TACTILE_ARRAY_KEYS",
    "TACTILE_RESOLUTION",
    "TACTILE_RESULTANT_KEYS",
    "ArmMotion",
    "ArmState",
    "Backend",
    "BackendBase",
    "Command",
    "GripperRequest",
    "GripperState",
    "GroundTruth",
    "GroundTruthSource",
    "LifecycleState",
    "Observation",
    "TactileFrame",
    "at_sensor_precision",
    "frame_forces_normals",
    "make_backend",
    "register_backend",
    "registered_backends",
]

#: The per-point arrays of a Tac3D frame (N x 3 float64 each) and the resultants (1 x 3).
TACTILE_ARRAY_KEYS = ("3D_Positions", "3D_Displacements", "3D_Normals", "3D_Forces")
TACTILE_RESULTANT_KEYS = ("3D_ResultantForce", "3D_ResultantMoment")

#: A frame exactly as ``PyTac3D.Sensor.getFrame()`` returns it: keys SN (str), index (int),
#: sendTimestamp (float s since the sensor core started), recvTimestamp (float s), message (str),
#: and the float64 arrays named above.
TactileFrame = dict[str, Any]


#: The grid the backends hand the loop a Tac3D frame's per-point arrays on (N; mm; mm; unit vectors): far
#: finer than the sensor resolves (its point forces' noise is about half a millinewton, its markers' about a
#: micrometre), and what lets a recording store each array as small integers, bit for bit
#: (:mod:`twin.recording.proto`).
TACTILE_RESOLUTION = {"3D_Forces": 1e-4, "3D_Displacements": 1e-4, "3D_Positions": 1e-4, "3D_Normals": 1e-5}


def at_sensor_precision(frame: Mapping[str, Any]) -> TactileFrame:
    """The frame with its per-point arrays on :data:`TACTILE_RESOLUTION`'s grid (``rint(x / q) * q``, still
    float64) and its other float arrays (the resultants) at float32 precision."""
    out: TactileFrame = {}
    for k, v in frame.items():
        if isinstance(v, np.ndarray) and v.dtype.kind == "f":
            q = TACTILE_RESOLUTION.get(k)
            # (+ 0.0: a zero is +0.0, as the grid's integers give it back)
            v = np.rint(v / q) * q + 0.0 if q is not None else v.astype(np.float32).astype(np.float64)
        out[k] = v
    return out


def frame_forces_normals(frame: Mapping[str, Any]) -> tuple[NDArray[np.float64], ...]:
    """(``3D_Forces``, ``3D_Normals``, ``3D_Positions``) of a frame, for
    :func:`controllers.grasp_contact` (positions only where the frame has them)."""
    arrays = [np.asarray(frame[k], dtype=np.float64) for k in ("3D_Forces", "3D_Normals")]
    if frame.get("3D_Positions") is not None:
        arrays.append(np.asarray(frame["3D_Positions"], dtype=np.float64))
    return tuple(arrays)


@dataclass(frozen=True, slots=True)
class GripperState:
    """Robotiq status registers (0-255 / codes, see docs/hardware.md) and the opening in mm."""

    POS: int
    PRE: int
    OBJ: int
    STA: int
    FLT: int
    width_mm: float


@dataclass(frozen=True, slots=True)
class ArmState:
    """What ur_rtde's RTDEReceiveInterface reports: getActualTCPPose, getActualTCPSpeed, getActualQ.

    Poses are [x, y, z, rx, ry, rz] in m and rotation vector (base frame); speeds in m/s, rad/s.
    """

    tcp_pose: tuple[float, float, float, float, float, float]
    tcp_speed: tuple[float, float, float, float, float, float]
    q: tuple[float, float, float, float, float, float]
    timestamp_s: float = 0.0


@dataclass(frozen=True, slots=True)
class Observation:
    """One read of every device. ``tactile`` holds the newest frame per sensor, in the backend's
    sensor order (index 0 = the left pad); a frame is fresh when its ``index`` moved on."""

    time_s: float
    tactile: tuple[TactileFrame, ...]
    gripper: GripperState
    arm: ArmState
    tactile_fresh: tuple[bool, ...] = ()


@dataclass(frozen=True, slots=True)
class GroundTruth:
    """What the simulator knows and the sensors do not (for scoring and logging; the sim and hil
    backends report it through :class:`GroundTruthSource`).

    Attributes:
        time_s: simulated time.
        mu: true friction coefficient now.
        mass_kg: true object mass now.
        slip_mm: per pad, tangential displacement of the object relative to the pad since the grasp
            was established (both pads in contact), in mm (0 before).
        stick_fraction: per pad, fraction of the contact points that stick (1 without contact).
        slip_load_fraction: per pad, share of F_n carried by the slipping points (0 without contact).
        normal_force_n, tangential_force_n: per pad F_n = sum |f_n,i| and F_t = sum |f_t,i| (noise-free).
        held: the object is off the table and carried by both pads.
        dropped: it was held and then slid out or fell (latched until a new grasp).
        min_normal_force_n: least per-pad normal force that would hold it now,
            m |(a - g) tangential to the pads| / (2 mu), a the TCP's acceleration.
        object_pos_m, object_lin_vel_m_s: object centre of mass pose/velocity (world).
        patch_force_on_object_n: sum of the per-point forces on the object over the last step (world).
        patch_force_on_pads_n: per pad, the opposite forces on the pads (world), 2 x 3.
        slip_points_force_n: (sum of |f_t,i|, sum of |f_n,i|) over the points that truly slip, on
            both pads, read from the last emitted (noisy) tactile frames, |f_t,i| de-biased in
            the square as the field model does; (0, 0) while every point sticks. Their ratio is
            what an estimator that knew which points slip would read off the measured field: the
            evaluation's reference for the mu error on slip-ring ticks.
    """

    time_s: float
    mu: float
    mass_kg: float
    slip_mm: tuple[float, float]
    stick_fraction: tuple[float, float]
    slip_load_fraction: tuple[float, float]
    normal_force_n: tuple[float, float]
    tangential_force_n: tuple[float, float]
    held: bool
    dropped: bool
    min_normal_force_n: float
    object_pos_m: tuple[float, float, float]
    object_lin_vel_m_s: tuple[float, float, float]
    patch_force_on_object_n: tuple[float, float, float]
    patch_force_on_pads_n: tuple[tuple[float, float, float], tuple[float, float, float]]
    slip_points_force_n: tuple[float, float] = (0.0, 0.0)


@dataclass(frozen=True, slots=True)
class GripperRequest:
    """A Robotiq move: ``SET POS <POS> SPE <SPE> FOR <FOR> GTO 1``."""

    POS: int
    SPE: int
    FOR: int

    def __post_init__(self) -> None:
        for key in ("POS", "SPE", "FOR"):
            v = getattr(self, key)
            if not (isinstance(v, int | np.integer) and 0 <= int(v) <= 255):
                raise ValueError(f"GripperRequest.{key} must be an int in 0-255, got {brief(v)}")


ArmMotionKind = Literal["moveL", "servoL", "speedL", "stop"]


@dataclass(frozen=True, slots=True)
class ArmMotion:
    """An arm request of a kind ur_rtde's RTDEControlInterface takes.

    * ``moveL``: ``target`` = TCP pose [x, y, z, rx, ry, rz], ``speed`` m/s, ``acceleration`` m/s^2;
    * ``servoL``: ``target`` = pose, ``speed``, ``acceleration``, ``time`` s, ``lookahead_time`` s, ``gain``;
    * ``speedL``: ``target`` = TCP twist [vx, vy, vz, wx, wy, wz], ``acceleration``, ``time`` s;
    * ``stop``: decelerate at ``acceleration`` (stopL).
    """

    kind: ArmMotionKind
    target: tuple[float, ...] = ()
    speed: float = 0.25
    acceleration: float = 1.2
    time: float = 0.0
    lookahead_time: float = 0.1
    gain: float = 300.0

    def __post_init__(self) -> None:
        if self.kind not in ("moveL", "servoL", "speedL", "stop"):
            raise ValueError(
                f"ArmMotion.kind must be one of moveL, servoL, speedL, stop; got {brief(self.kind)}"
            )
        if self.kind != "stop" and len(self.target) != 6:
            raise ValueError(f"ArmMotion.target for {self.kind} needs 6 values, got {len(self.target)}")
        if not all(np.isfinite(self.target)):
            raise ValueError("ArmMotion.target holds NaN or inf")


@dataclass(frozen=True, slots=True)
class Command:
    """What the runner writes each tick: a gripper request, an arm request, either may be None."""

    gripper: GripperRequest | None = None
    arm: ArmMotion | None = None


class LifecycleState(Enum):
    UNCONFIGURED = "unconfigured"
    INACTIVE = "inactive"  # configured
    ACTIVE = "active"
    FINALIZED = "finalized"  # closed


@runtime_checkable
class Backend(Protocol):
    name: str
    state: LifecycleState

    def configure(self, config: Mapping[str, Any] | None = None) -> None: ...
    def activate(self) -> None: ...
    def read(self) -> Observation: ...
    def write(self, command: Command) -> None: ...
    def deactivate(self) -> None: ...
    def close(self) -> None: ...


@runtime_checkable
class GroundTruthSource(Protocol):
    """Implemented by simulated backends only: the truth, for scoring and logging."""

    def ground_truth(self) -> Any: ...


@dataclass
class BackendBase:
    """Lifecycle bookkeeping shared by backends; subclasses implement the ``_on_*`` hooks."""

    name: str = "base"
    state: LifecycleState = field(default=LifecycleState.UNCONFIGURED)

    def configure(self, config: Mapping[str, Any] | None = None) -> None:
        self._require({LifecycleState.UNCONFIGURED, LifecycleState.INACTIVE}, "configure")
        self._on_configure(dict(config or {}))
        self.state = LifecycleState.INACTIVE

    def activate(self) -> None:
        self._require({LifecycleState.INACTIVE}, "activate")
        self._on_activate()
        self.state = LifecycleState.ACTIVE

    def read(self) -> Observation:
        self._require({LifecycleState.INACTIVE, LifecycleState.ACTIVE}, "read")
        return self._on_read()

    def write(self, command: Command) -> None:
        self._require({LifecycleState.ACTIVE}, "write")
        self._on_write(command)

    def deactivate(self) -> None:
        if self.state is LifecycleState.ACTIVE:
            self._on_deactivate()
            self.state = LifecycleState.INACTIVE

    def close(self) -> None:
        if self.state is LifecycleState.FINALIZED:
            return
        self.deactivate()
        self._on_close()
        self.state = LifecycleState.FINALIZED

    def __enter__(self) -> BackendBase:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def _require(self, allowed: set[LifecycleState], what: str) -> None:
        if self.state not in allowed:
            want = " or ".join(sorted(s.value for s in allowed))
            raise BackendStateError(
                f"{self.name}: {what}() refused in state {brief(self.state.value)} (needs {want})"
            )

    # hooks
    def _on_configure(self, config: dict[str, Any]) -> None: ...
    def _on_activate(self) -> None: ...
    def _on_read(self) -> Observation:
        raise NotImplementedError

    def _on_write(self, command: Command) -> None: ...
    def _on_deactivate(self) -> None: ...
    def _on_close(self) -> None: ...


BackendFactory = Callable[..., Backend]
BACKENDS: dict[str, BackendFactory] = {}


def register_backend(name: str) -> Callable[[BackendFactory], BackendFactory]:
    """Class decorator: make a backend constructible by ``make_backend(name)``."""

    def deco(factory: BackendFactory) -> BackendFactory:
        BACKENDS[name] = factory
        return factory

    return deco


def _load_builtin_backends() -> None:
    # Importing the modules registers them; each imports its heavy dependencies lazily.
    import importlib

    for mod in ("twin.sim.backend", "twin.replay", "twin.real.backend"):
        try:
            importlib.import_module(mod)
        except ModuleNotFoundError as e:  # a backend whose module is not there yet is simply unknown
            if not (e.name and mod.startswith(e.name)):
                raise


def registered_backends() -> list[str]:
    """The names :func:`make_backend` knows, the built-in backends loaded first."""
    _load_builtin_backends()
    return sorted(BACKENDS)


def make_backend(name: str, **kwargs: Any) -> Backend:
    """A new, unconfigured backend by registered name."""
    _load_builtin_backends()
    try:
        factory = BACKENDS[name]
    except KeyError:
        raise UnknownBackendError(name, list(BACKENDS)) from None
    return factory(**kwargs)
