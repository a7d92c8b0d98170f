"""Contact metrics from Tac3D force fields (the paper's F_n, F_t and contact coefficient cf).

Input is one sensor's arrays as the Tac3D SDK delivers them: ``3D_Forces`` and ``3D_Normals``
(N x 3, N = 400 for a 20 x 20 sensor), forces in newtons per sensing point, normals unit
(or near-unit) vectors of the elastomer surface. For point i::

    f_n,i = (f_i . n_i) n_i          normal part
    f_t,i = f_i - f_n,i              tangential part
    F_n   = sum_{i in C} |f_n,i|     integral of magnitudes (not of vectors) over the contact area C
    F_t   = sum_{i in C} |f_t,i|
    cf    = 1 - F_t / (mu F_n)       0 = every point sliding, 1 = no shear

Tac3D reports a force per sensing point, not a pressure, so the integral is a plain sum.

The contact area C is the set of points that press on the elastomer with more than
``point_threshold_n`` (pressing = the force points into the surface, f . n < 0, as Tac3D's
negative z when pressed). The integrals are of magnitudes, so sensor noise on the ~400 points
outside the contact would otherwise add up: with 0.002 N of noise per component, an untouched
sensor would read F_n of about 0.6 N and F_t of about 1 N. Restricting to points that press
above the noise keeps an untouched sensor at zero (as the vendor SDK does with its per-point
contact threshold, whose presets are 0.02-0.03 N). The default here, 0.002 N, is four times the
per-point noise assumed for the sensor (0.0005 N per component): the lightly loaded rim of a
contact is where a slip ring starts, and a field-aware estimator needs it.

"No contact" (F_n at or below a small threshold) is an explicit state: its ``cf`` is ``None``
and nothing downstream ever sees a NaN or inf, because a frame holding either is rejected with
:class:`~controllers.errors.InvalidFrameError` before any arithmetic.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from enum import Enum

import numpy as np
from numpy.typing import ArrayLike, NDArray

from controllers.errors import ConfigError, InvalidFrameError, brief

__all__ = [
    "DEFAULT_CONTACT_THRESHOLD_N",
    "DEFAULT_POINT_THRESHOLD_N",
    "ContactState",
    "GraspContact",
    "SensorContact",
    "contact_coefficient",
    "grasp_contact",
    "sensor_contact",
    "split_normal_tangential",
]

#: Per-point pressing force above which a point belongs to the contact area [N].
DEFAULT_POINT_THRESHOLD_N = 0.002

#: Resultant normal force below which a sensor is "not in contact". The Tac3D SDK's own
#: per-point presets are 0.02-0.03 N; for the integral over 400 points 0.05 N sits just above
#: the noise floor of a zeroed sensor and far below any grasp.
DEFAULT_CONTACT_THRESHOLD_N = 0.05

_NORMAL_MIN_NORM = 1e-6


class ContactState(Enum):
    NO_CONTACT = "no_contact"
    CONTACT = "contact"


def _as_points(name: str, value: ArrayLike) -> NDArray[np.float64]:
    arr = np.asarray(value, dtype=np.float64)
    if arr.ndim != 2 or arr.shape[1] != 3 or arr.shape[0] == 0:
        raise InvalidFrameError(f"{name} must have shape (N, 3) with N >= 1, got {arr.shape}")
    # a sum is finite unless a value is NaN or inf (or the sum overflows: then look point by point);
    # one reduction instead of a mask and its test, on every frame of both sensors
    if not math.isfinite(np.add.reduce(arr, axis=None)) and not np.isfinite(arr).all():
        bad = int(np.count_nonzero(~np.isfinite(arr).all(axis=1)))
        raise InvalidFrameError(f"{name} holds NaN or inf at {bad} point(s)")
    return arr


def split_normal_tangential(
    forces: ArrayLike, normals: ArrayLike
) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """Per-point normal and tangential force vectors, each N x 3, in the sensor frame.

    Normals are re-normalised (the SDK's are unit to a few 1e-4); a zero-length normal is an
    :class:`InvalidFrameError` because the split would be undefined.
    """
    f = _as_points("forces", forces)
    n = _as_points("normals", normals)
    if f.shape != n.shape:
        raise InvalidFrameError(f"forces {f.shape} and normals {n.shape} differ in shape")
    f_normal, f_tangential, _ = _split(f, n)
    return f_normal, f_tangential


def _split(
    f: NDArray[np.float64], n: NDArray[np.float64]
) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.float64]]:
    """(normal part, tangential part, pressing component -f.n/|n|) of finite, same-shape f and n."""
    nn = np.einsum("ij,ij->i", n, n)
    if nn.min() < _NORMAL_MIN_NORM**2:
        raise InvalidFrameError(
            f"normals has {int(np.count_nonzero(nn < _NORMAL_MIN_NORM**2))} zero-length vector(s)"
        )
    fdn = np.einsum("ij,ij->i", f, n)
    f_normal = (fdn / nn)[:, None] * n
    return f_normal, f - f_normal, -fdn / np.sqrt(nn)


def contact_coefficient(tangential_force_n: float, normal_force_n: float, mu: float) -> float:
    """cf = 1 - F_t / (mu F_n), clipped to the paper's range [0, 1].

    Raises :class:`ConfigError` for mu <= 0 and for F_n <= 0: callers decide contact first
    (see :class:`SensorContact`), so a zero normal force here is a programming error.
    """
    if not 0.0 < mu < np.inf:
        raise ConfigError(f"mu must be a positive finite number, got {brief(mu)}")
    if not normal_force_n > 0.0:
        raise ConfigError(f"normal_force_n must be > 0 to form cf, got {brief(normal_force_n)}")
    return min(1.0, max(0.0, 1.0 - tangential_force_n / (mu * normal_force_n)))


@dataclass(frozen=True, slots=True)
class SensorContact:
    """Metrics of one tactile sensor for one frame.

    Attributes:
        normal_force_n: F_n, the integral of the per-point normal magnitudes [N].
        tangential_force_n: F_t, the integral of the per-point tangential magnitudes [N].
        state: CONTACT when F_n exceeds the contact threshold, else NO_CONTACT.
        point_normal_n: per-point |f_n,i| [N], shape (N,), 0 outside the contact area.
        point_tangential_n: per-point |f_t,i| [N], shape (N,), 0 outside the contact area.
        tangential_vectors: per-point f_t,i [N], shape (N, 3), sensor frame (all points).
        positions_mm: the frame's ``3D_Positions`` [mm], shape (N, 3), when it was given.
        resultant_tangential_n: |sum_{i in C} f_t,i|, the contact's resultant shear [N]. Unlike F_t it
            carries no bias from the sensor's noise (each |f_t,i| adds about 1.25 sigma of it; the
            sum's noise is sigma sqrt(|C|) and averages out); it misses shear that cancels (torsion).
    """

    normal_force_n: float
    tangential_force_n: float
    state: ContactState
    point_normal_n: NDArray[np.float64]
    point_tangential_n: NDArray[np.float64]
    tangential_vectors: NDArray[np.float64] | None = None
    positions_mm: NDArray[np.float64] | None = None
    resultant_tangential_n: float = 0.0

    @property
    def in_contact(self) -> bool:
        return self.state is ContactState.CONTACT

    @property
    def force_ratio(self) -> float | None:
        """F_t / F_n, or None without contact."""
        if not self.in_contact:
            return None
        return self.tangential_force_n / self.normal_force_n

    def cf(self, mu: float) -> float | None:
        """Contact coefficient for friction ``mu``; None without contact."""
        if not self.in_contact:
            return None
        return contact_coefficient(self.tangential_force_n, self.normal_force_n, mu)


def sensor_contact(
    forces: ArrayLike,
    normals: ArrayLike,
    *,
    contact_threshold_n: float = DEFAULT_CONTACT_THRESHOLD_N,
    point_threshold_n: float = DEFAULT_POINT_THRESHOLD_N,
    positions: ArrayLike | None = None,
) -> SensorContact:
    """Contact metrics of one sensor frame (``3D_Forces``, ``3D_Normals``, optionally
    ``3D_Positions``, which field-aware estimators use).

    Args:
        contact_threshold_n: F_n above which the sensor is in contact.
        point_threshold_n: pressing force above which a point is in the contact area (0 counts
            every pressing point).
    """
    if not contact_threshold_n >= 0.0:
        raise ConfigError(f"contact_threshold_n must be >= 0, got {brief(contact_threshold_n)}")
    if not point_threshold_n >= 0.0:
        raise ConfigError(f"point_threshold_n must be >= 0, got {brief(point_threshold_n)}")
    f = _as_points("forces", forces)
    n = _as_points("normals", normals)
    if f.shape != n.shape:
        raise InvalidFrameError(f"forces {f.shape} and normals {n.shape} differ in shape")
    _, f_tangential, press = _split(f, n)
    area = press > point_threshold_n
    pn = np.where(area, press, 0.0)
    pt = np.where(area, np.sqrt(np.einsum("ij,ij->i", f_tangential, f_tangential)), 0.0)
    fn = float(pn.sum())
    ft = float(pt.sum())
    resultant = np.where(area[:, None], f_tangential, 0.0).sum(axis=0)
    state = ContactState.CONTACT if fn > contact_threshold_n else ContactState.NO_CONTACT
    pos = None
    if positions is not None:
        pos = _as_points("positions", positions)
        if pos.shape != f.shape:
            raise InvalidFrameError(f"positions {pos.shape} and forces {f.shape} differ in shape")
    return SensorContact(fn, ft, state, pn, pt, f_tangential, pos, math.sqrt(float(resultant @ resultant)))


@dataclass(frozen=True, slots=True)
class GraspContact:
    """Metrics of the two-sensor grasp.

    The controller acts on the sensor closest to slip: the one with the lowest cf for the
    current mu estimate. With a parallel gripper both pads carry the same normal force (the
    object is in equilibrium between them), but the tangential load can split unevenly (an
    off-centre grasp, a torque, one pad wetter than the other); the object starts to slide as
    soon as either contact slides, so the smaller margin is the binding one, and acting on it
    is the conservative choice. A sensor out of contact is skipped; with one pad in contact
    that pad decides; with none the grasp is NO_CONTACT.
    """

    sensors: tuple[SensorContact, ...]

    @property
    def state(self) -> ContactState:
        return ContactState.CONTACT if any(s.in_contact for s in self.sensors) else ContactState.NO_CONTACT

    @property
    def in_contact(self) -> bool:
        return self.state is ContactState.CONTACT

    @property
    def n_in_contact(self) -> int:
        return sum(1 for s in self.sensors if s.in_contact)

    @property
    def normal_force_n(self) -> float:
        """Grip force: the mean F_n of the sensors in contact (0 without contact)."""
        vals = [s.normal_force_n for s in self.sensors if s.in_contact]
        return sum(vals) / len(vals) if vals else 0.0

    @property
    def max_normal_force_n(self) -> float:
        return max((s.normal_force_n for s in self.sensors), default=0.0)

    @property
    def tangential_force_n(self) -> float:
        """F_t of the pad with the highest force ratio (0 without contact)."""
        idx = self.acting_sensor_by_ratio()
        return 0.0 if idx is None else self.sensors[idx].tangential_force_n

    def acting_sensor_by_ratio(self) -> int | None:
        """Index of the in-contact sensor with the highest F_t / F_n (lowest cf for any mu)."""
        best: int | None = None
        best_ratio = -1.0
        for i, s in enumerate(self.sensors):
            r = s.force_ratio
            if r is not None and r > best_ratio:
                best, best_ratio = i, r
        return best

    def acting_sensor(self, mu: float) -> int | None:
        """Index of the sensor the controller acts on for friction ``mu`` (lowest cf)."""
        # cf = 1 - ratio / mu is monotone in the ratio for any mu > 0.
        del mu
        return self.acting_sensor_by_ratio()

    def cf(self, mu: float) -> float | None:
        """cf of the acting sensor; None without contact."""
        idx = self.acting_sensor(mu)
        return None if idx is None else self.sensors[idx].cf(mu)


def grasp_contact(
    frames: Sequence[tuple[ArrayLike, ...]],
    *,
    contact_threshold_n: float = DEFAULT_CONTACT_THRESHOLD_N,
    point_threshold_n: float = DEFAULT_POINT_THRESHOLD_N,
) -> GraspContact:
    """Grasp metrics from ``[(forces, normals[, positions]), ...]``, one tuple per sensor."""
    if len(frames) == 0:
        raise InvalidFrameError("a grasp needs at least one sensor frame")
    out = []
    for fr in frames:
        if len(fr) not in (2, 3):
            raise InvalidFrameError(f"a sensor frame is (forces, normals[, positions]), got {len(fr)} arrays")
        out.append(
            sensor_contact(
                fr[0],
                fr[1],
                contact_threshold_n=contact_threshold_n,
                point_threshold_n=point_threshold_n,
                positions=fr[2] if len(fr) == 3 else None,
            )
        )
    return GraspContact(tuple(out))
