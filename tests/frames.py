"""Synthetic Tac3D-shaped force fields for the controller tests (no simulator involved)."""

from __future__ import annotations

import numpy as np

GRID = 20


def flat_normals(n: int = GRID * GRID) -> np.ndarray:
    out = np.zeros((n, 3))
    out[:, 2] = 1.0
    return out


def press(normal_loads_n: np.ndarray, shear_n: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
    """(forces, normals) of a flat sensor: per-point normal loads (pressing = -z) and x shear."""
    p = np.asarray(normal_loads_n, dtype=float).ravel()
    normals = flat_normals(len(p))
    forces = np.zeros((len(p), 3))
    forces[:, 2] = -p
    if shear_n is not None:
        forces[:, 0] = np.asarray(shear_n, dtype=float).ravel()
    return forces, normals


#: the central 6 x 6 points of the grid: a small contact whose points all press well above the
#: per-point contact threshold for the loads used in the tests
CENTRE = np.zeros((GRID, GRID), dtype=bool)
CENTRE[7:13, 7:13] = True
CENTRE = CENTRE.ravel()


def uniform_grip(normal_force_n: float, tangential_force_n: float) -> tuple[np.ndarray, np.ndarray]:
    """A flat field whose integrals are exactly F_n and F_t, spread evenly over the central
    6 x 6 points (shear in proportion to load), zero elsewhere."""
    k = int(CENTRE.sum())
    p = np.where(CENTRE, normal_force_n / k, 0.0)
    s = np.where(CENTRE, tangential_force_n / k, 0.0)
    return press(p, s)


def hertz_loads(total_n: float, radius_mm: float = 7.0, pitch_mm: float = 1.0) -> np.ndarray:
    """Per-point normal loads of a Hertz contact (p ~ sqrt(1 - r^2/a^2)) centred on the grid."""
    x = (np.arange(GRID) - (GRID - 1) / 2) * pitch_mm
    xx, yy = np.meshgrid(x, x)
    r2 = (xx**2 + yy**2) / radius_mm**2
    p = np.sqrt(np.clip(1.0 - r2, 0.0, None)).ravel()
    return p * (total_n / p.sum())


def brush_shear(loads: np.ndarray, mu: float, tangential_n: float) -> np.ndarray:
    """Per-point tangential magnitudes of a brush contact under a rigid tangential shift.

    Every sticking point carries the same spring force d; a point slips where mu p_i < d, so
    |f_t,i| = min(d, mu p_i), with d chosen so that the points sum to ``tangential_n``
    (all points slip, |f_t,i| = mu p_i, once ``tangential_n`` >= mu sum p_i).
    """
    cap = mu * loads
    if tangential_n >= cap.sum():
        return cap
    lo, hi = 0.0, float(cap.max())
    for _ in range(80):
        d = 0.5 * (lo + hi)
        if np.minimum(d, cap).sum() < tangential_n:
            lo = d
        else:
            hi = d
    return np.minimum(0.5 * (lo + hi), cap)


def brush_frame(
    mu: float,
    normal_n: float,
    tangential_n: float,
    *,
    noise_n: float = 0.0,
    rng: np.random.Generator | None = None,
) -> tuple[np.ndarray, np.ndarray]:
    """(forces, normals) of a flat pad under a Hertz load sheared along x, with optional noise."""
    p = hertz_loads(normal_n)
    t = brush_shear(p, mu, tangential_n)
    forces, normals = press(p, t)
    if noise_n > 0.0:
        forces = forces + (rng or np.random.default_rng(0)).normal(0.0, noise_n, forces.shape)
    return forces, normals
