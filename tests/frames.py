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
