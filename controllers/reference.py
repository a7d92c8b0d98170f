"""Reference implementations of Algorithm 1, for benchmarks and equivalence tests only.

* :func:`literal_step` follows the paper's pseudo-code particle by particle in plain Python
  (linear weights, a per-particle loop, filterpy's loop-based systematic resampler).
* :func:`literal_step_numpy` is the same loop written over numpy arrays element by element,
  the way the pseudo-code is usually transcribed (``for j in range(M): x[j] = ...``).
* :func:`filterpy_step` is vectorised like :class:`~controllers.particle_filter.ParticleFilter`
  but resamples with :func:`filterpy.monte_carlo.systematic_resample`.

Both take the transition noise and the resampling offset as arguments, so that a test can feed
them exactly the random numbers the production filter drew. Do not use them in the control loop.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

__all__ = ["GridBayes", "PaperParams", "filterpy_step", "literal_step", "literal_step_numpy"]


@dataclass(frozen=True, slots=True)
class PaperParams:
    mu_min: float = 0.05
    mu_max: float = 1.5
    sigma_o: float = 0.05
    cf_target: float = 0.25


def _loop_systematic(weights: list[float], u: float) -> list[int]:
    n = len(weights)
    cumulative = []
    acc = 0.0
    for w in weights:
        acc += w
        cumulative.append(acc)
    cumulative[-1] = 1.0
    out = []
    j = 0
    for i in range(n):
        pos = (u + i) / n
        while pos >= cumulative[j]:
            j += 1
        out.append(j)
    return out


def literal_step(
    particles: list[float],
    weights: list[float],
    noise: list[float],
    u: float,
    fn: float,
    ft: float,
    p: PaperParams,
) -> tuple[list[float], list[float], float, bool]:
    """One tick of Algorithm 1, particle by particle.

    Returns (particles, weights, estimate, resampled); ``u`` is used only when it resamples.
    """
    m = len(particles)
    new_particles = [0.0] * m
    new_weights = [0.0] * m
    scale = fn * (1.0 - p.cf_target)
    for j in range(m):
        mu = particles[j] + noise[j]
        mu = min(max(mu, p.mu_min), p.mu_max)
        r = ft - mu * scale
        new_particles[j] = mu
        new_weights[j] = weights[j] * math.exp(-0.5 * r * r / (p.sigma_o * p.sigma_o))
    total = sum(new_weights)
    for j in range(m):
        new_weights[j] /= total
    estimate = 0.0
    for j in range(m):
        estimate += new_weights[j] * new_particles[j]
    ess = 1.0 / sum(w * w for w in new_weights)
    resampled = ess < m / 2
    if resampled:
        idx = _loop_systematic(new_weights, u)
        new_particles = [new_particles[i] for i in idx]
        new_weights = [1.0 / m] * m
    return new_particles, new_weights, estimate, resampled


def literal_step_numpy(
    particles: NDArray[np.float64],
    weights: NDArray[np.float64],
    noise: NDArray[np.float64],
    u: float,
    fn: float,
    ft: float,
    p: PaperParams,
) -> tuple[NDArray[np.float64], NDArray[np.float64], float, bool]:
    """:func:`literal_step` over numpy arrays, one element at a time."""
    m = len(particles)
    new_particles = np.empty(m)
    new_weights = np.empty(m)
    for j in range(m):
        mu = min(max(particles[j] + noise[j], p.mu_min), p.mu_max)
        r = ft - mu * fn * (1.0 - p.cf_target)
        new_particles[j] = mu
        new_weights[j] = weights[j] * np.exp(-0.5 * r * r / (p.sigma_o * p.sigma_o))
    total = 0.0
    for j in range(m):
        total += new_weights[j]
    estimate = 0.0
    sq = 0.0
    for j in range(m):
        new_weights[j] /= total
        estimate += new_weights[j] * new_particles[j]
        sq += new_weights[j] * new_weights[j]
    resampled = 1.0 / sq < m / 2
    if resampled:
        idx = _loop_systematic(list(new_weights), u)
        new_particles = np.array([new_particles[i] for i in idx])
        new_weights = np.full(m, 1.0 / m)
    return new_particles, new_weights, float(estimate), resampled


def filterpy_step(
    particles: NDArray[np.float64],
    weights: NDArray[np.float64],
    noise: NDArray[np.float64],
    fn: float,
    ft: float,
    p: PaperParams,
) -> tuple[NDArray[np.float64], NDArray[np.float64], float]:
    """Vectorised Algorithm 1 with filterpy's systematic resampler (global numpy.random)."""
    from filterpy.monte_carlo import systematic_resample

    mu = np.clip(particles + noise, p.mu_min, p.mu_max)
    r = ft - mu * (fn * (1.0 - p.cf_target))
    w = weights * np.exp(-0.5 * r * r / (p.sigma_o * p.sigma_o))
    w /= w.sum()
    estimate = float(w @ mu)
    if 1.0 / float(w @ w) < len(mu) / 2:
        idx = systematic_resample(w)
        mu = mu[idx]
        w = np.full(len(mu), 1.0 / len(mu))
    return mu, w, estimate


class GridBayes:
    """Exact Bayes filter for a scalar-mu model on a dense grid over [mu_min, mu_max].

    The transition is Algorithm 1's clamped random walk: a Gaussian step, with the mass that
    would leave the interval piled onto the end cells (which is what clipping does to
    particles). The likelihood is the observation model's own, so the grid and the particle
    filter answer the same question exactly and approximately.
    """

    def __init__(
        self, model: object, *, sigma_p: float, mu_min: float, mu_max: float, n_cells: int = 1500
    ) -> None:
        from scipy.special import ndtr

        self.x = np.linspace(mu_min, mu_max, n_cells)
        edges = np.concatenate([[-np.inf], 0.5 * (self.x[1:] + self.x[:-1]), [np.inf]])
        cdf = ndtr((edges[None, :] - self.x[:, None]) / sigma_p)
        self.transition = np.diff(cdf, axis=1)  # [i, j] = P(next in cell j | now at x_i)
        self.p = np.full(n_cells, 1.0 / n_cells)
        self.model = model

    def update(self, contact: object) -> tuple[float, float]:
        """Predict and update; returns the posterior (mean, std)."""
        self.p = self.p @ self.transition
        ll = self.model.log_likelihood(self.x, contact)  # type: ignore[attr-defined]
        w = self.p * np.exp(ll - ll.max())
        self.p = w / w.sum()
        mean = float(self.p @ self.x)
        return mean, float(np.sqrt(self.p @ (self.x - mean) ** 2))
