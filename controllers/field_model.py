"""A field-aware observation model: mu from the whole tactile force field, not from F_t / F_n.

The paper's model explains F_t with mu F_n (1 - cf_target): its likelihood peaks at
mu = F_t / (F_n (1 - cf_target)) whatever the true mu is (physics.md, the identifiability gap).
This model reads the 20 x 20 field instead, per point, in force space.

Coulomb at every point i: |f_t,i| <= mu |f_n,i|, with equality where the point slips. A
sticking point's tangential force is the elastomer's shear stiffness times the point's
tangential displacement relative to the object, and over the contact that displacement is a
smooth field: the object's rigid motion relative to the pad (a translation from the load, a
rotation about the normal from a torque) plus the radial shift a domed pad makes as it is
pressed flat against the object (the squeeze alone shears it, with |f_t| / |f_n| of 0.1 or so
near the rim). To first order it is affine in the position on the pad, so the stick demand is

    D_i = A x_i + b          (x_i the point's position in the pad plane; A 2x2, b 2-vector)

and a point slips exactly where its cap mu |f_n,i| is below |D_i|: the lightly loaded outer
ring. The field is then

    |f_t,i| = min(|D_i|, mu |f_n,i|) + noise         (stick inside, slip ring outside)

a description of all points by a few parameters, which is what couples stick and slip
spatially (a per-point stick-or-slip mixture would reward any mu equal to some point's ratio,
the pitfall physics.md describes). A and b are fitted by least squares to the most heavily
loaded points, which stick first and longest, and extrapolated to the rest; without positions
(or with too few points) the demand falls back to one common magnitude d. The likelihood over
mu then compares every loaded point with its prediction:

* with a slip ring, points whose cap is below d are predicted at mu |f_n,i|: a mu too high
  over-predicts them, a mu too low under-predicts them and the stick points near the ring, so
  the likelihood is sharp at the true mu;
* in full stick every point reads about its demand and only mu >= |D_i| / |f_n,i| of the
  most critical point is ruled out: a lower bound, flat above it (a controller should then act on a
  conservative quantile, see ``mu_quantile`` in the risk-aware controller).

The noise model works in force space with the sensor's own per-point noise ``point_noise_n``
(per component). A tangential magnitude of a vector v plus 2-D Gaussian noise is biased upward
(the floor that makes unloaded points look sheared) but its square is not: E|v + n|^2 =
|v|^2 + 2 sigma^2 exactly, with variance about 4 |v|^2 sigma^2 + 4 sigma^4. The residuals are
taken on the squares; a slipping point's prediction mu |f_n,i| also carries the normal force's
noise (sigma^2 (1 + mu^2) in place of sigma^2). Residuals enter through a Student-t (robust
to points the two-parameter picture does not fit) and the sum is tempered by ``tempering``,
because neighbouring points of a vision-based sensor are not independent.

Only sensor data enters: the per-point normal and tangential magnitudes of each frame.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from controllers.contact import GraspContact, SensorContact
from controllers.errors import ConfigError

__all__ = ["FieldObservationModel", "field_prediction"]


def field_prediction(
    mu: NDArray[np.float64] | float,
    point_normal_n: NDArray[np.float64],
    demand_n: float | NDArray[np.float64],
) -> NDArray[np.float64]:
    """Noise-free |f_t,i| = min(|D_i|, mu |f_n,i|) for friction ``mu`` (rows) at each point
    (columns); ``demand_n`` is one common |D| or one per point."""
    mu_col = np.atleast_1d(np.asarray(mu, dtype=np.float64))[:, None]
    return np.minimum(
        np.asarray(demand_n)[None, ...] if np.ndim(demand_n) else demand_n, mu_col * point_normal_n[None, :]
    )


@dataclass(frozen=True, slots=True)
class FieldObservationModel:
    """Per-point Coulomb model of the whole field (see the module docstring).

    Attributes:
        point_noise_n: the sensor's force noise per point and component [N].
        min_load_sigmas: points pressing with less than this many sigmas are left out (their
            ratio is noise).
        demand_quantile: the stick force d is this quantile of |f_t,i|^2 (less the noise floor)
            over the most heavily loaded fifth of the points.
        dof: Student-t degrees of freedom of the residuals (large = Gaussian).
        tempering: multiplies the summed log-likelihood (1 = points independent).
        grid_points: mu values at which the likelihood is evaluated exactly; particles between
            them are interpolated (the likelihood is smooth on the grid's 0.005-wide spacing).
        stick_fraction: the share of loaded points (most heavily loaded first) the demand field
            is fitted to.
    """

    point_noise_n: float = 0.0005
    min_load_sigmas: float = 4.0
    demand_quantile: float = 0.5
    dof: float = 4.0
    tempering: float = 0.2
    grid_points: int = 200
    stick_fraction: float = 0.3
    name: str = "field"

    def __post_init__(self) -> None:
        if not self.point_noise_n > 0.0:
            raise ConfigError(f"point_noise_n must be > 0, got {self.point_noise_n!r}")
        if not self.min_load_sigmas >= 0.0:
            raise ConfigError(f"min_load_sigmas must be >= 0, got {self.min_load_sigmas!r}")
        if not 0.0 < self.demand_quantile <= 1.0:
            raise ConfigError(f"demand_quantile must be in (0, 1], got {self.demand_quantile!r}")
        if not self.dof > 0.0:
            raise ConfigError(f"dof must be > 0, got {self.dof!r}")
        if not 0.0 < self.tempering <= 1.0:
            raise ConfigError(f"tempering must be in (0, 1], got {self.tempering!r}")
        if not (isinstance(self.grid_points, int) and self.grid_points >= 8):
            raise ConfigError(f"grid_points must be an int >= 8, got {self.grid_points!r}")
        if not 0.0 < self.stick_fraction <= 1.0:
            raise ConfigError(f"stick_fraction must be in (0, 1], got {self.stick_fraction!r}")

    def loaded_points(self, s: SensorContact) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        """(|f_n,i|, |f_t,i|) of the points that press clearly above the noise."""
        m = self._loaded(s)
        return s.point_normal_n[m], s.point_tangential_n[m]

    def _loaded(self, s: SensorContact) -> NDArray[np.bool_]:
        return s.point_normal_n > self.min_load_sigmas * self.point_noise_n

    def demand_field(self, s: SensorContact) -> NDArray[np.float64] | None:
        """|D_i| at the loaded points from an affine fit to the most heavily loaded ones, or
        None when the frame has no positions or too few points for the fit."""
        if s.positions_mm is None or s.tangential_vectors is None:
            return None
        m = self._loaded(s)
        n = int(m.sum())
        k = max(8, int(self.stick_fraction * n))
        if n < k:
            return None
        pn = s.point_normal_n[m]
        x = s.positions_mm[m, :2]
        v = s.tangential_vectors[m, :2]
        top = np.argpartition(pn, -k)[-k:]
        design = np.column_stack([x, np.ones(n)])
        w, *_ = np.linalg.lstsq(design[top], v[top], rcond=None)
        d = design @ w
        return np.sqrt(np.einsum("ij,ij->i", d, d))

    def demand(self, pn: NDArray[np.float64], pt: NDArray[np.float64]) -> float:
        """Stick force d from the most heavily loaded fifth of the points.

        Their squared tangential magnitudes read d^2 + 2 sigma^2 on average (2-D noise), so the
        noise floor is taken off in the square, not in the magnitude.
        """
        k = max(3, len(pn) // 5)
        top = np.argpartition(pn, -k)[-k:] if len(pn) > k else np.arange(len(pn))
        sq = float(np.quantile(pt[top] ** 2, self.demand_quantile))
        return max(sq - 2.0 * self.point_noise_n**2, 0.0) ** 0.5

    def sensor_log_likelihood(self, grid: NDArray[np.float64], s: SensorContact) -> NDArray[np.float64]:
        pn, pt = self.loaded_points(s)
        if len(pn) < 3:
            return np.zeros_like(grid)
        field = self.demand_field(s)
        d: float | NDArray[np.float64] = self.demand(pn, pt) if field is None else field
        # residuals of the squared magnitude: E|v + n|^2 = |v|^2 + 2 sigma^2 holds exactly for 2-D
        # Gaussian noise n, at any signal-to-noise ratio (the magnitude itself is biased there)
        s2 = self.point_noise_n**2
        pred = field_prediction(grid, pn, d)
        slip = (grid[:, None] * pn[None, :]) < (d if np.ndim(d) == 0 else np.asarray(d)[None, :])
        var_t = s2 * (1.0 + np.where(slip, grid[:, None] ** 2, 0.0))  # a slipping point's prediction
        var = 4.0 * pred * pred * var_t + 4.0 * s2 * s2  # carries the normal force's noise too
        r2 = (pt[None, :] ** 2 - pred * pred - 2.0 * s2) ** 2 / var
        nu = self.dof
        ll = (-0.5 * (nu + 1.0) * np.log1p(r2 / nu) - 0.5 * np.log(var)).sum(axis=1)
        return self.tempering * (ll - ll.max())

    def log_likelihood(self, mu: NDArray[np.float64], contact: GraspContact) -> NDArray[np.float64]:
        lo, hi = float(mu.min()), float(mu.max())
        if hi - lo < 1e-9:
            hi = lo + 1e-9
        grid = np.linspace(lo, hi, self.grid_points)
        total = np.zeros(self.grid_points)
        for s in contact.sensors:
            if s.in_contact:
                total += self.sensor_log_likelihood(grid, s)
        return np.interp(mu, grid, total)
