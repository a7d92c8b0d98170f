"""A bootstrap particle filter over the scalar friction coefficient mu.

The filter is a generic engine (particles, log-weights, ESS, resampling, summaries); what it
believes about the sensors is an :class:`ObservationModel` plugged into it. The paper's model
(:class:`PaperObservationModel`, Algorithm 1) is one such model; others sit beside it and are
chosen by name through :data:`OBSERVATION_MODELS`.

One :meth:`ParticleFilter.update` is one tick of Algorithm 1:

1. transition: mu_j <- clip(mu_j + N(0, sigma_p^2), mu_min, mu_max) for every particle;
2. log w_j += log p(z | mu_j) (skipped without contact: there is nothing to observe);
3. normalise in log space (max + log-sum-exp);
4. ESS = 1 / sum w_j^2; if ESS < ess_fraction * M, resample and reset the weights to 1/M;
5. report the weighted mean (the paper's estimate), standard deviation, a 90 % credible
   interval and a particle histogram, all from the weighted particles of step 3.

Every random draw comes from the injected :class:`numpy.random.Generator`.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import Protocol

import numpy as np
from numpy.typing import NDArray

from controllers.contact import GraspContact
from controllers.errors import ConfigError, UnknownNameError, brief
from controllers.field_model import FieldObservationModel
from controllers.resampling import get_resampler

__all__ = [
    "OBSERVATION_MODELS",
    "Estimate",
    "FilterConfig",
    "ObservationModel",
    "PaperObservationModel",
    "ParticleFilter",
    "make_observation_model",
    "register_observation_model",
    "weighted_quantile",
]


class ObservationModel(Protocol):
    """log p(observation | mu) for every particle."""

    @property
    def name(self) -> str: ...

    def log_likelihood(self, mu: NDArray[np.float64], contact: GraspContact) -> NDArray[np.float64]:
        """Log-likelihood of ``contact`` for each value in ``mu`` (shape (M,)), up to a constant.

        Called once per tick with contact; a model that keeps a history between frames may
        also define ``forget()``, which the filter calls on a tick without contact.
        """
        ...


@dataclass(frozen=True, slots=True)
class PaperObservationModel:
    """The paper's observation model: F_t = mu F_n (1 - cf_target) + N(0, sigma_o^2).

    With two sensors in contact each contributes one independent Gaussian term (the product of
    their likelihoods); a sensor out of contact contributes nothing.
    """

    sigma_o: float = 0.05
    cf_target: float = 0.25
    name: str = "paper"

    def __post_init__(self) -> None:
        if not self.sigma_o > 0.0:
            raise ConfigError(f"sigma_o must be > 0, got {brief(self.sigma_o)}")
        if not 0.0 <= self.cf_target < 1.0:
            raise ConfigError(f"cf_target must be in [0, 1), got {brief(self.cf_target)}")

    def log_likelihood(self, mu: NDArray[np.float64], contact: GraspContact) -> NDArray[np.float64]:
        ll = np.zeros_like(mu)
        scale = 1.0 - self.cf_target
        inv_var = -0.5 / (self.sigma_o * self.sigma_o)
        for s in contact.sensors:
            if s.in_contact:
                r = s.tangential_force_n - mu * (s.normal_force_n * scale)
                ll += inv_var * (r * r)
        return ll


#: Observation models by name; each factory takes keyword parameters.
OBSERVATION_MODELS: dict[str, Callable[..., ObservationModel]] = {
    "paper": PaperObservationModel,
    "field": FieldObservationModel,
}


def register_observation_model(name: str, factory: Callable[..., ObservationModel]) -> None:
    """Add an observation model by name (``factory(**params)``, the parameters of the scenario's
    ``estimator.<name>`` section); it is then chosen like the packaged ones (``--estimator <name>``)."""
    if not name or not isinstance(name, str):
        raise ValueError(f"an observation model needs a name, got {brief(name)}")
    OBSERVATION_MODELS[name] = factory


def make_observation_model(name: str, **params: float) -> ObservationModel:
    try:
        factory = OBSERVATION_MODELS[name]
    except KeyError:
        raise UnknownNameError("observation model", name, list(OBSERVATION_MODELS)) from None
    return factory(**params)


#: The most particles a filter may have: a tick of 100 000 takes a few ms, well inside the 33 ms budget;
#: far more would overrun it (and a config file is untrusted: 10^8 particles is gigabytes).
MAX_PARTICLES = 100_000
MAX_HISTOGRAM_BINS = 10_000


@dataclass(frozen=True, slots=True)
class FilterConfig:
    """Particle filter parameters (the paper's M, mu_min, mu_max, sigma_p; resampling)."""

    n_particles: int = 1000
    mu_min: float = 0.05
    mu_max: float = 1.5
    sigma_p: float = 0.01
    ess_fraction: float = 0.5
    resampler: str = "systematic"
    histogram_bins: int = 40
    credible_mass: float = 0.90

    def __post_init__(self) -> None:
        if not (isinstance(self.n_particles, int) and 2 <= self.n_particles <= MAX_PARTICLES):
            raise ConfigError(
                f"n_particles must be an int in 2..{MAX_PARTICLES}, got {brief(self.n_particles)}"
            )
        if not 0.0 < self.mu_min < self.mu_max or not np.isfinite(self.mu_max):
            raise ConfigError(
                f"need 0 < mu_min < mu_max < inf, got mu_min={brief(self.mu_min)}, "
                f"mu_max={brief(self.mu_max)}"
            )
        if not self.sigma_p >= 0.0:
            raise ConfigError(f"sigma_p must be >= 0, got {brief(self.sigma_p)}")
        if not 0.0 < self.ess_fraction <= 1.0:
            raise ConfigError(f"ess_fraction must be in (0, 1], got {brief(self.ess_fraction)}")
        if not (isinstance(self.histogram_bins, int) and 1 <= self.histogram_bins <= MAX_HISTOGRAM_BINS):
            raise ConfigError(
                f"histogram_bins must be an int in 1..{MAX_HISTOGRAM_BINS}, got {brief(self.histogram_bins)}"
            )
        if not 0.0 < self.credible_mass < 1.0:
            raise ConfigError(f"credible_mass must be in (0, 1), got {brief(self.credible_mass)}")
        get_resampler(self.resampler)  # raises with the known names


@dataclass(frozen=True, slots=True)
class Estimate:
    """The filter's summary after one update.

    ``histogram`` holds the posterior mass per bin (sums to 1) over ``bin_edges``, which span
    [mu_min, mu_max] in ``histogram_bins`` equal bins.
    """

    mean: float
    std: float
    ci_low: float
    ci_high: float
    ess: float
    resampled: bool
    updated: bool
    histogram: NDArray[np.float64]
    bin_edges: NDArray[np.float64]


def weighted_quantile(
    values: NDArray[np.float64], weights: NDArray[np.float64], q: NDArray[np.float64] | float
) -> NDArray[np.float64]:
    """Quantiles of a weighted sample (inverse of the weighted empirical CDF, midpoint rule)."""
    order = np.argsort(values)
    v = values[order]
    w = weights[order]
    cdf = np.cumsum(w)
    total = cdf[-1]
    cdf -= 0.5 * w
    cdf /= total
    return np.asarray(np.interp(q, cdf, v), dtype=np.float64)


class ParticleFilter:
    """Bootstrap particle filter over mu with a pluggable observation model."""

    def __init__(
        self,
        model: ObservationModel,
        config: FilterConfig | None = None,
        *,
        rng: np.random.Generator,
    ) -> None:
        if not isinstance(rng, np.random.Generator):
            raise ConfigError(f"rng must be a numpy.random.Generator, got {type(rng).__name__}")
        self.model = model
        self.config = config or FilterConfig()
        self.rng = rng
        self._resample = get_resampler(self.config.resampler)
        c = self.config
        self.bin_edges = np.linspace(c.mu_min, c.mu_max, c.histogram_bins + 1)
        self._bin_scale = c.histogram_bins / (c.mu_max - c.mu_min)
        self._tails = np.array([0.5 * (1.0 - c.credible_mass), 0.5 * (1.0 + c.credible_mass)])
        self.particles: NDArray[np.float64]
        self.log_weights: NDArray[np.float64]
        self.reset()

    def reset(self) -> None:
        """Uniform prior on [mu_min, mu_max], equal weights."""
        c = self.config
        self.particles = self.rng.uniform(c.mu_min, c.mu_max, c.n_particles)
        self.log_weights = np.full(c.n_particles, -np.log(c.n_particles))
        self.n_updates = 0
        self.n_resamples = 0

    @property
    def weights(self) -> NDArray[np.float64]:
        w = np.exp(self.log_weights - self.log_weights.max())
        return w / w.sum()

    def predict(self) -> None:
        """Random-walk transition with clamping to [mu_min, mu_max]."""
        c = self.config
        if c.sigma_p > 0.0:
            step = self.rng.standard_normal(c.n_particles)
            step *= c.sigma_p
            step += self.particles
            self.particles = np.clip(step, c.mu_min, c.mu_max, out=step)

    def update(self, contact: GraspContact) -> Estimate:
        """One tick of Algorithm 1: predict, weight, normalise, resample if ESS < fraction * M."""
        self.predict()
        updated = contact.in_contact
        if not updated:
            forget = getattr(self.model, "forget", None)
            if forget is not None:
                forget()
        w: NDArray[np.float64] | None = None
        if updated:
            ll = self.model.log_likelihood(self.particles, contact)
            lw = self.log_weights + ll
            m = lw.max()
            if not np.isfinite(m):
                # Every particle was ruled out (an observation far outside the model): keep the
                # prior weights rather than divide by zero; the estimate stays where it was.
                updated = False
            else:
                lw -= m
                w = np.exp(lw)
                total = w.sum()
                w /= total
                lw -= np.log(total)  # normalised in log space as well: log w = lw
                self.log_weights = lw
        if w is None:
            w = np.exp(self.log_weights)
            w /= w.sum()
        est = self._summarise(w, updated)
        ess = est.ess
        resampled = False
        if ess < self.config.ess_fraction * self.config.n_particles:
            idx = self._resample(w, self.rng)
            self.particles = self.particles[idx]
            self.log_weights = np.full(self.config.n_particles, -np.log(self.config.n_particles))
            self.n_resamples += 1
            resampled = True
        self.n_updates += 1
        if resampled:
            est = Estimate(
                est.mean, est.std, est.ci_low, est.ci_high, ess, True, updated, est.histogram, est.bin_edges
            )
        return est

    def quantile(self, q: float) -> float:
        """Posterior quantile of mu (e.g. q = 0.1 for a conservative estimate)."""
        if not 0.0 <= q <= 1.0:
            raise ConfigError(f"quantile q must be in [0, 1], got {brief(q)}")
        return float(weighted_quantile(self.particles, self.weights, q))

    def _summarise(self, w: NDArray[np.float64], updated: bool) -> Estimate:
        p = self.particles
        mean = float(w @ p)
        d = p - mean
        var = float(w @ (d * d))
        lo, hi = weighted_quantile(p, w, self._tails)
        nb = self.config.histogram_bins
        bins = ((p - self.config.mu_min) * self._bin_scale).astype(np.intp)
        np.minimum(bins, nb - 1, out=bins)  # mu_max itself falls in the last bin
        hist = np.asarray(np.bincount(bins, weights=w, minlength=nb), dtype=np.float64)
        ess = float(1.0 / (w @ w))
        return Estimate(mean, var**0.5, float(lo), float(hi), ess, False, updated, hist, self.bin_edges)
