"""Resamplers: pure functions ``resample(weights, rng) -> indices``, registered by name.

The vectorised schemes use ``numpy.searchsorted`` on the cumulative weights and draw every
random number from the injected :class:`numpy.random.Generator`. They return the same indices
as filterpy's loops for the same uniform draws (``systematic_indices`` is tested against
:func:`filterpy.monte_carlo.systematic_resample`), and the cumulative sum is pinned to exactly
1 so round-off can never push an index past the end (filterpy's loops can raise IndexError
there).

filterpy's own implementations are also registered (``filterpy_systematic`` and friends) for
comparison. They draw from the global ``numpy.random`` state, not from ``rng``: runs that use
them are reproducible only through ``numpy.random.seed``.
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np
from numpy.typing import NDArray

from controllers.errors import UnknownNameError

__all__ = [
    "RESAMPLERS",
    "Resampler",
    "get_resampler",
    "multinomial",
    "residual",
    "stratified",
    "systematic",
    "systematic_indices",
]

Resampler = Callable[[NDArray[np.float64], np.random.Generator], NDArray[np.intp]]


def _cumulative(weights: NDArray[np.float64]) -> NDArray[np.float64]:
    c = np.cumsum(weights)
    c[-1] = 1.0
    return c


def systematic_indices(weights: NDArray[np.float64], u: float) -> NDArray[np.intp]:
    """Systematic resampling for a given uniform offset ``u`` in [0, 1)."""
    n = len(weights)
    positions = (u + np.arange(n)) / n
    return np.searchsorted(_cumulative(weights), positions, side="right")


def systematic(weights: NDArray[np.float64], rng: np.random.Generator) -> NDArray[np.intp]:
    return systematic_indices(weights, float(rng.random()))


def stratified(weights: NDArray[np.float64], rng: np.random.Generator) -> NDArray[np.intp]:
    n = len(weights)
    positions = (rng.random(n) + np.arange(n)) / n
    return np.searchsorted(_cumulative(weights), positions, side="right")


def multinomial(weights: NDArray[np.float64], rng: np.random.Generator) -> NDArray[np.intp]:
    n = len(weights)
    return np.searchsorted(_cumulative(weights), rng.random(n), side="right")


def residual(weights: NDArray[np.float64], rng: np.random.Generator) -> NDArray[np.intp]:
    n = len(weights)
    scaled = n * np.asarray(weights)
    copies = np.floor(scaled).astype(np.intp)
    deterministic = np.repeat(np.arange(n), copies)
    k = n - len(deterministic)
    if k == 0:
        return deterministic
    rest = scaled - copies
    rest /= rest.sum()
    drawn = np.searchsorted(_cumulative(rest), rng.random(k), side="right")
    return np.concatenate([deterministic, drawn])


def _filterpy(name: str) -> Resampler:
    def run(weights: NDArray[np.float64], rng: np.random.Generator) -> NDArray[np.intp]:
        del rng  # filterpy draws from the global numpy.random state
        from filterpy.monte_carlo import resampling as fp  # lazy: scipy/matplotlib are heavy

        return np.asarray(getattr(fp, name)(weights), dtype=np.intp)

    run.__name__ = f"filterpy_{name}"
    return run


RESAMPLERS: dict[str, Resampler] = {
    "systematic": systematic,
    "stratified": stratified,
    "multinomial": multinomial,
    "residual": residual,
    "filterpy_systematic": _filterpy("systematic_resample"),
    "filterpy_stratified": _filterpy("stratified_resample"),
    "filterpy_multinomial": _filterpy("multinomial_resample"),
    "filterpy_residual": _filterpy("residual_resample"),
}


def get_resampler(name: str) -> Resampler:
    try:
        return RESAMPLERS[name]
    except KeyError:
        raise UnknownNameError("resampler", name, list(RESAMPLERS)) from None
