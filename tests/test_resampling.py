"""The vectorised resamplers against filterpy's loops, for the same uniform draws."""

from __future__ import annotations

import numpy as np
import pytest
from filterpy.monte_carlo import resampling as fp

from controllers import UnknownNameError, get_resampler
from controllers.resampling import RESAMPLERS, systematic_indices


def _weight_sets():
    rng = np.random.default_rng(7)
    for m in (2, 10, 1000):
        yield rng.dirichlet(np.ones(m))
        w = rng.exponential(size=m) ** 6  # very uneven: a few particles carry the mass
        yield w / w.sum()
    w = np.zeros(50)
    w[13] = 1.0  # degenerate: one particle
    yield w


@pytest.mark.parametrize("weights", list(_weight_sets()))
@pytest.mark.parametrize("u", [0.0, 1e-9, 0.37, 0.999999])
def test_systematic_matches_filterpy_for_the_same_offset(monkeypatch, weights, u):
    monkeypatch.setattr(fp, "random", lambda *a: u if not a else np.full(a[0], u))
    expected = fp.systematic_resample(weights)
    np.testing.assert_array_equal(systematic_indices(weights, u), expected)


@pytest.mark.parametrize("weights", list(_weight_sets())[:4])
def test_stratified_and_multinomial_match_filterpy_for_the_same_draws(monkeypatch, weights):
    draws = np.random.default_rng(3).random(len(weights))
    monkeypatch.setattr(fp, "random", lambda n: draws.copy())

    class Fixed:
        def random(self, n=None):
            return draws.copy() if n is not None else float(draws[0])

    np.testing.assert_array_equal(
        get_resampler("stratified")(weights, Fixed()), fp.stratified_resample(weights)
    )
    np.testing.assert_array_equal(
        get_resampler("multinomial")(weights, Fixed()), fp.multinomial_resample(weights)
    )


def test_indices_stay_in_range_when_the_weights_sum_to_just_under_one():
    w = np.full(1000, (1 - 1e-12) / 1000)
    for name in ("systematic", "stratified", "multinomial", "residual"):
        idx = get_resampler(name)(w, np.random.default_rng(0))
        assert idx.shape == (1000,)
        assert idx.min() >= 0 and idx.max() <= 999


@pytest.mark.parametrize("name", ["systematic", "stratified", "multinomial", "residual"])
def test_resamplers_are_unbiased_and_reproducible(name):
    w = np.array([0.1, 0.2, 0.3, 0.4])
    r = get_resampler(name)
    counts = np.zeros(4)
    rng = np.random.default_rng(11)
    for _ in range(500):
        counts += np.bincount(r(w, rng), minlength=4)
    np.testing.assert_allclose(counts / counts.sum(), w, atol=0.02)
    a = r(w, np.random.default_rng(5))
    b = r(w, np.random.default_rng(5))
    np.testing.assert_array_equal(a, b)


def test_residual_keeps_the_deterministic_copies():
    w = np.array([0.5, 0.25, 0.125, 0.125])
    idx = get_resampler("residual")(w, np.random.default_rng(0))
    np.testing.assert_array_equal(idx[:3], [0, 0, 1])  # floor(4 w) copies, no randomness
    assert idx[3] in (2, 3)  # the one remaining draw comes from the fractional parts


def test_filterpy_resamplers_are_selectable_by_name():
    w = np.random.default_rng(1).dirichlet(np.ones(100))
    np.random.seed(4)  # noqa: NPY002 (filterpy draws from the global state)
    u = np.random.random()  # noqa: NPY002
    np.random.seed(4)  # noqa: NPY002 (filterpy draws from the global state)
    idx = get_resampler("filterpy_systematic")(w, np.random.default_rng(0))
    np.testing.assert_array_equal(idx, systematic_indices(w, u))


def test_unknown_resampler_lists_the_known_ones():
    with pytest.raises(UnknownNameError) as e:
        get_resampler("sytematic")
    msg = str(e.value)
    assert "'sytematic'" in msg
    for name in RESAMPLERS:
        assert name in msg
