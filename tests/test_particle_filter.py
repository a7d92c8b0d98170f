"""The particle filter against an exact grid Bayes filter and the literal Algorithm 1."""

from __future__ import annotations

import numpy as np
import pytest
from frames import uniform_grip

from controllers import (
    ConfigError,
    FilterConfig,
    PaperObservationModel,
    ParticleFilter,
    UnknownNameError,
    grasp_contact,
    make_observation_model,
    weighted_quantile,
)
from controllers.reference import GridBayes, PaperParams, filterpy_step, literal_step

MU_MIN, MU_MAX = 0.05, 1.5


def _observations(mu_true: float, n: int, rng: np.random.Generator, sigma_o: float):
    """F_n varies tick to tick; F_t follows the paper's model with noise."""
    for _ in range(n):
        fn = rng.uniform(2.0, 6.0)
        ft = mu_true * fn * 0.75 + rng.normal(0, sigma_o)
        yield grasp_contact([uniform_grip(fn, max(ft, 0.0))])


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_posterior_matches_the_exact_grid_filter_at_m_1000(seed):
    """Tolerance: |mean error| <= 0.25 grid-posterior std + 0.002, std within 30 %, every tick."""
    sigma_o, sigma_p = 0.4, 0.02  # a broad posterior, so the comparison is not trivially tight
    model = PaperObservationModel(sigma_o=sigma_o)
    cfg = FilterConfig(n_particles=1000, mu_min=MU_MIN, mu_max=MU_MAX, sigma_p=sigma_p)
    pf = ParticleFilter(model, cfg, rng=np.random.default_rng(seed))
    grid = GridBayes(model, sigma_p=sigma_p, mu_min=MU_MIN, mu_max=MU_MAX)
    obs_rng = np.random.default_rng(100 + seed)
    for contact in _observations(0.6, 60, obs_rng, sigma_o):
        est = pf.update(contact)
        g_mean, g_std = grid.update(contact)
        assert abs(est.mean - g_mean) <= 0.25 * g_std + 0.002, (est.mean, g_mean, g_std)
        assert est.std == pytest.approx(g_std, rel=0.30)
    assert pf.n_resamples > 0  # the comparison covered resampling


def test_posterior_mean_converges_to_the_models_fixed_point():
    model = PaperObservationModel(sigma_o=0.05)
    pf = ParticleFilter(model, FilterConfig(sigma_p=0.005), rng=np.random.default_rng(0))
    for contact in _observations(0.45, 100, np.random.default_rng(1), 0.05):
        est = pf.update(contact)
    assert est.mean == pytest.approx(0.45, abs=0.01)
    assert est.ci_low < 0.45 < est.ci_high


def test_the_papers_model_reads_mu_from_the_force_ratio_alone():
    """docs/physics.md's identifiability gap: the estimate is F_t / (0.75 F_n) whatever mu really is."""
    model = PaperObservationModel(sigma_o=0.05)
    pf = ParticleFilter(model, FilterConfig(sigma_p=0.005), rng=np.random.default_rng(0))
    # an object sliding with true mu = 0.6: F_t = mu F_n, cf = 0
    for _ in range(150):
        est = pf.update(grasp_contact([uniform_grip(4.0, 0.6 * 4.0)]))
    assert est.mean == pytest.approx(0.6 / 0.75, abs=0.01)
    assert grasp_contact([uniform_grip(4.0, 2.4)]).cf(est.mean) == pytest.approx(0.25, abs=0.02)


def test_matches_the_literal_per_particle_algorithm_given_the_same_draws():
    p = PaperParams(sigma_o=0.1)
    m, sigma_p = 300, 0.01
    rng = np.random.default_rng(42)
    ref_rng = np.random.default_rng(42)
    model = PaperObservationModel(sigma_o=p.sigma_o)
    pf = ParticleFilter(model, FilterConfig(n_particles=m, sigma_p=sigma_p), rng=rng)
    parts = list(ref_rng.uniform(p.mu_min, p.mu_max, m))
    weights = [1.0 / m] * m
    n_resampled = 0
    for contact in _observations(0.7, 40, np.random.default_rng(9), p.sigma_o):
        s = contact.sensors[0]
        noise = list(ref_rng.normal(0.0, sigma_p, m))
        state = ref_rng.bit_generator.state
        u = float(ref_rng.random())
        parts, weights, ref_est, resampled = literal_step(
            parts, weights, noise, u, s.normal_force_n, s.tangential_force_n, p
        )
        if not resampled:
            ref_rng.bit_generator.state = state  # the production filter drew no offset either
        n_resampled += resampled
        est = pf.update(contact)
        assert est.mean == pytest.approx(ref_est, rel=1e-9, abs=1e-12)
        assert est.resampled == resampled
        np.testing.assert_allclose(pf.particles, parts, rtol=0, atol=1e-12)
    assert n_resampled > 3


def test_filterpy_variant_agrees_in_distribution():
    p = PaperParams(sigma_o=0.05)
    np.random.seed(0)  # noqa: NPY002 (filterpy draws from the global state)
    rng = np.random.default_rng(0)
    parts = rng.uniform(p.mu_min, p.mu_max, 1000)
    w = np.full(1000, 1e-3)
    for contact in _observations(0.5, 60, np.random.default_rng(2), 0.05):
        s = contact.sensors[0]
        parts, w, est = filterpy_step(
            parts, w, rng.normal(0, 0.005, 1000), s.normal_force_n, s.tangential_force_n, p
        )
    assert est == pytest.approx(0.5, abs=0.02)


def test_no_contact_skips_the_update_but_still_walks():
    model = PaperObservationModel()
    pf = ParticleFilter(model, FilterConfig(n_particles=500, sigma_p=0.01), rng=np.random.default_rng(3))
    empty = grasp_contact([(np.zeros((400, 3)), np.tile([0.0, 0.0, 1.0], (400, 1)))])
    before = pf.particles.copy()
    lw = pf.log_weights.copy()
    est = pf.update(empty)
    assert not est.updated
    np.testing.assert_array_equal(pf.log_weights, lw)
    assert not np.array_equal(pf.particles, before)
    assert np.all((pf.particles >= MU_MIN) & (pf.particles <= 1.5))
    assert np.isfinite(est.mean) and np.isfinite(est.std)


def test_estimate_summary_is_consistent():
    pf = ParticleFilter(
        PaperObservationModel(), FilterConfig(histogram_bins=30), rng=np.random.default_rng(0)
    )
    est = pf.update(grasp_contact([uniform_grip(3.0, 1.0)]))
    assert est.histogram.shape == (30,)
    assert est.bin_edges.shape == (31,)
    assert est.histogram.sum() == pytest.approx(1.0)
    assert est.bin_edges[0] == MU_MIN and est.bin_edges[-1] == 1.5
    assert est.ci_low <= est.mean <= est.ci_high
    assert 1.0 <= est.ess <= 1000
    assert pf.quantile(0.05) == pytest.approx(est.ci_low, abs=1e-9) or est.resampled
    assert pf.quantile(0.0) <= pf.quantile(0.5) <= pf.quantile(1.0)


def test_weighted_quantile_of_equal_weights_is_the_median():
    v = np.array([3.0, 1.0, 2.0, 5.0, 4.0])
    assert weighted_quantile(v, np.full(5, 0.2), 0.5) == pytest.approx(3.0)
    # all the mass on one value
    w = np.array([0.0, 0.0, 0.0, 1.0, 0.0])
    assert weighted_quantile(v, w, 0.5) == pytest.approx(5.0, abs=1e-6)


def test_clamping_keeps_particles_in_range_and_resampling_happens_when_ess_drops():
    cfg = FilterConfig(n_particles=1000, sigma_p=0.3)
    pf = ParticleFilter(PaperObservationModel(sigma_o=0.01), cfg, rng=np.random.default_rng(0))
    est = pf.update(grasp_contact([uniform_grip(5.0, 2.0)]))
    assert est.resampled and est.ess < 500
    assert pf.particles.min() >= cfg.mu_min and pf.particles.max() <= cfg.mu_max
    np.testing.assert_allclose(pf.weights, 1e-3)


def test_same_seed_same_run():
    def run(seed):
        pf = ParticleFilter(PaperObservationModel(), rng=np.random.default_rng(seed))
        return [pf.update(c).mean for c in _observations(0.5, 20, np.random.default_rng(0), 0.05)]

    assert run(5) == run(5)
    assert run(5) != run(6)


@pytest.mark.parametrize(
    ("kwargs", "key"),
    [
        ({"n_particles": 1}, "n_particles"),
        ({"mu_min": 0.0}, "mu_min"),
        ({"mu_min": 1.0, "mu_max": 0.5}, "mu_max"),
        ({"sigma_p": -1.0}, "sigma_p"),
        ({"ess_fraction": 0.0}, "ess_fraction"),
        ({"credible_mass": 1.0}, "credible_mass"),
    ],
)
def test_bad_filter_config_names_the_key(kwargs, key):
    with pytest.raises(ConfigError, match=key):
        FilterConfig(**kwargs)


def test_unknown_names_list_the_known_ones():
    with pytest.raises(UnknownNameError, match="systematic"):
        FilterConfig(resampler="nope")
    with pytest.raises(UnknownNameError, match="paper"):
        make_observation_model("nope")
    with pytest.raises(ConfigError, match="sigma_o"):
        make_observation_model("paper", sigma_o=0.0)
    with pytest.raises(ConfigError, match="Generator"):
        ParticleFilter(PaperObservationModel(), rng=np.random.RandomState(0))  # type: ignore[arg-type]
