"""The field-aware observation model against brush-model force fields with known mu."""

from __future__ import annotations

import numpy as np
import pytest
from frames import brush_frame, brush_shear, hertz_loads, press

from controllers import (
    FilterConfig,
    PaperObservationModel,
    ParticleFilter,
    grasp_contact,
    make_observation_model,
)
from controllers.field_model import FieldObservationModel

NOISE = 0.0005


def run_filter(model, mu, normal_n, loads, *, seed=0, frame=brush_frame):
    """Feed two pads whose tangential load follows ``loads`` (one value per tick)."""
    rng = np.random.default_rng(seed)
    pf = ParticleFilter(model, FilterConfig(sigma_p=0.005), rng=np.random.default_rng(seed + 1))
    for q in loads:
        frames = [frame(mu, normal_n, q, noise_n=NOISE, rng=rng) for _ in range(2)]
        est = pf.update(grasp_contact(frames))
    return pf, est


def ramp(lo, hi, n=90):
    return np.linspace(lo, hi, n)


def test_brush_fields_have_a_slip_ring_whose_size_follows_the_load():
    p = hertz_loads(4.0)
    slipping = []
    for q_frac in (0.1, 0.5, 0.75, 0.99):
        t = brush_shear(p, 0.5, q_frac * 0.5 * 4.0)
        assert t.sum() == pytest.approx(q_frac * 2.0, rel=1e-6)
        loaded = p > 0
        slipping.append(np.mean(np.isclose(t[loaded], 0.5 * p[loaded])))
    assert slipping == sorted(slipping) and slipping[0] < slipping[-1]


@pytest.mark.parametrize("mu", [0.3, 0.6, 1.0])
def test_locks_onto_the_true_mu_once_a_slip_ring_exists_and_the_load_moves(mu):
    """The load rises to cf 0.25 (a slip ring over most of the rim) and then wobbles."""
    normal = 3.0
    q = np.concatenate([ramp(0.3, 0.75, 30), 0.75 + 0.1 * np.sin(np.arange(90) / 4)]) * mu * normal
    _, est = run_filter(FieldObservationModel(point_noise_n=NOISE), mu, normal, q)
    assert est.mean == pytest.approx(mu, rel=0.10)


def test_the_paper_model_on_the_same_fields_reads_the_force_ratio_instead():
    mu, normal = 0.6, 3.0
    q = np.concatenate([ramp(0.2, 0.5, 30), 0.5 + 0.1 * np.sin(np.arange(90) / 4)]) * mu * normal
    _, paper = run_filter(PaperObservationModel(sigma_o=0.05), mu, normal, q)
    _, field = run_filter(FieldObservationModel(point_noise_n=NOISE), mu, normal, q)
    assert field.mean == pytest.approx(mu, rel=0.10)
    assert abs(paper.mean - 0.5 * mu / 0.75) < 0.05  # F_t / (0.75 F_n), not mu


def test_static_frames_give_only_the_lower_bound():
    """Without any change of load nothing tells a slipping point from a sticking one: the ring
    at its cap makes the bound sit just about at mu, and above it the posterior stays open."""
    mu, normal = 0.6, 3.0
    _, est = run_filter(
        FieldObservationModel(point_noise_n=NOISE), mu, normal, np.full(60, 0.5 * mu * normal)
    )
    assert est.ci_low > 0.85 * mu  # the bound is seen
    assert est.ci_high > 1.5 * mu and est.std > 0.15  # nothing above it is ruled out


def test_a_static_slip_ring_does_not_push_the_bound_above_mu():
    """300 frames (10 s) of one field with a slip ring, fresh noise on each: the true mu stays
    inside the posterior (its 1 % quantile within about 10 % of mu; an exact bound would put it
    at mu plus 1 % of the open width above, 0.41). Applying the bound to each frame anew (a
    window of one frame) counts the same points' noise as new evidence every frame and rules
    the true mu out (1 % quantile 0.47-0.50 over seeds)."""
    mu, normal = 0.4, 3.0

    def low_quantile(window):
        rng = np.random.default_rng(0)
        model = FieldObservationModel(point_noise_n=NOISE, bound_window_frames=window)
        pf = ParticleFilter(model, FilterConfig(sigma_p=0.005), rng=np.random.default_rng(1))
        for _ in range(300):
            pads = [brush_frame(mu, normal, 0.75 * mu * normal, noise_n=NOISE, rng=rng) for _ in range(2)]
            pf.update(grasp_contact(pads))
        return pf.quantile(0.01)

    assert low_quantile(30) < 1.12 * mu
    assert low_quantile(1) > 1.15 * mu


def late_contact_frame(mu, normal_n, tangential_n, *, noise_n=0.0, rng=None):
    """Full stick where the rim, which touched last, carries half the shear of the centre: the
    pattern a single-frame model takes for a slip ring at a low mu."""
    p = hertz_loads(normal_n)
    x = np.arange(20) - 9.5
    r = np.hypot(*np.meshgrid(x, x)).ravel()
    share = np.where(r > 5.0, 0.5, 1.0) * (p > 0)
    t = share * tangential_n / share.sum()
    assert np.all(t <= mu * p + 1e-12)
    forces, normals = press(p, t)
    if noise_n:
        forces = forces + rng.normal(0.0, noise_n, forces.shape)
    return forces, normals


def test_late_contact_stick_is_not_taken_for_a_slip_ring():
    mu, normal = 0.8, 3.0
    q = np.concatenate([ramp(0.05, 0.12, 60), 0.12 + 0.02 * np.sin(np.arange(60) / 3)]) * mu * normal
    _, est = run_filter(FieldObservationModel(point_noise_n=NOISE), mu, normal, q, frame=late_contact_frame)
    assert est.ci_low < mu < est.ci_high  # the truth is not ruled out
    assert est.mean > 0.5  # and no collapse onto the rim's ratio (about 0.1-0.2 here)


def test_macro_slip_reads_mu_directly():
    mu = 0.45
    q = np.concatenate([ramp(0.5, 1.0, 30), 1.0 - 0.1 * np.abs(np.sin(np.arange(60) / 4))]) * mu * 2.0
    _, est = run_filter(FieldObservationModel(point_noise_n=NOISE), mu, 2.0, q)
    assert est.mean == pytest.approx(mu, rel=0.10)


def test_history_is_dropped_when_contact_ends():
    m = FieldObservationModel(point_noise_n=NOISE)
    pf = ParticleFilter(m, FilterConfig(), rng=np.random.default_rng(0))
    pf.update(grasp_contact([brush_frame(0.5, 2.0, 0.5)] * 2))
    assert m.slip_scores(0) is not None
    pf.update(grasp_contact([(np.zeros((400, 3)), np.tile([0.0, 0.0, 1.0], (400, 1)))] * 2))
    assert m.slip_scores(0) is None


def test_selectable_by_name_and_validated():
    m = make_observation_model("field", point_noise_n=0.001)
    assert isinstance(m, FieldObservationModel) and m.name == "field"
    with pytest.raises(ValueError, match="point_noise_n"):
        FieldObservationModel(point_noise_n=0.0)
    with pytest.raises(ValueError, match="tempering"):
        FieldObservationModel(tempering=0.0)
    with pytest.raises(ValueError, match="window_frames"):
        FieldObservationModel(window_frames=0)


def test_bound_pull_trades_an_open_posterior_for_a_conservative_one():
    """With no load change nothing is classified; a pull on the highest ratios moves the
    estimate down towards the bound (safer, firmer), none leaves it open above."""
    mu, normal = 0.8, 3.0
    q = np.full(60, 0.3 * mu * normal)
    _, open_est = run_filter(FieldObservationModel(point_noise_n=NOISE), mu, normal, q)
    _, pulled = run_filter(FieldObservationModel(point_noise_n=NOISE, bound_pull=0.1), mu, normal, q)
    assert pulled.mean < open_est.mean - 0.1
    assert pulled.std < open_est.std
    with pytest.raises(ValueError, match="bound_pull"):
        FieldObservationModel(bound_pull=2.0)


def flat_frame(ratio, normal_n, *, noise_n=NOISE, rng):
    """Every point at the same |f_t| / |f_n|: a patch sliding at mu = ratio, or one left on its
    caps by an earlier slide and stuck since."""
    p = hertz_loads(normal_n)
    forces, normals = press(p, ratio * p)
    return forces + rng.normal(0.0, noise_n, forces.shape), normals


def feed(model, frames, *, seed=1):
    pf = ParticleFilter(model, FilterConfig(sigma_p=0.005), rng=np.random.default_rng(seed))
    verdicts = []
    for f in frames:
        est = pf.update(grasp_contact([f, f]))
        verdicts.append(model.sliding(0))
    return est, verdicts


def test_a_patch_sliding_as_a_whole_reads_mu_within_a_few_frames():
    """A grip too weak for the load: partial slip, then the whole patch slides at constant grip.
    The per-point cue sees no increment to follow; the flat, steady field is the slide."""
    mu, normal = 0.35, 2.0
    rng = np.random.default_rng(0)
    partial = [brush_frame(mu, normal, q * mu * normal, noise_n=NOISE, rng=rng) for q in ramp(0.3, 0.7, 15)]
    sliding = [flat_frame(mu, normal, rng=rng) for _ in range(6)]
    m = FieldObservationModel(point_noise_n=NOISE)
    before, v0 = feed(m, partial)
    assert before.mean > 0.6 and not any(v0)  # only the bound: the prior's optimism
    m2 = FieldObservationModel(point_noise_n=NOISE)
    est, verdicts = feed(m2, partial + sliding)
    assert not any(verdicts[:15]) and all(verdicts[-2:])
    assert verdicts.index(True) - 15 <= 4  # 4 frames: the window and one confirmation
    assert est.mean == pytest.approx(mu, rel=0.05)


def test_a_flat_patch_that_sticks_is_no_slide():
    """After a slide every spring sits on its cap, so a stuck patch is flat too. Squeezing it
    lowers the ratio with F_n (it sticks), and long after any event a flat, steady patch is no
    evidence: no verdict either way, and no ratchet of mu down onto the ratio."""
    mu, r = 0.8, 0.3
    rng = np.random.default_rng(2)
    # F_t fixed while F_n rises by 9 % a frame (a count of the 2F-85 moves it far more)
    squeeze = [flat_frame(r * 2.0 / fn, fn, rng=rng) for fn in np.linspace(2.0, 2.6, 4)]
    steady = [flat_frame(r * 2.0 / 2.6, 2.6, rng=rng) for _ in range(60)]
    # the varied field before: the partial slip that left the patch on its caps
    before = [brush_frame(mu, 2.0, q * mu * 2.0, noise_n=NOISE, rng=rng) for q in ramp(0.2, 0.37, 10)]
    est, verdicts = feed(FieldObservationModel(point_noise_n=NOISE), before + squeeze + steady)
    assert not any(verdicts)
    assert est.mean > r + 0.3


def test_the_slide_test_abstains_on_a_field_too_noisy_to_show_flatness():
    mu, normal = 0.35, 0.3  # a light grasp: a few mN per point
    rng = np.random.default_rng(3)
    noisy = 0.004
    frames = [brush_frame(mu, normal, q * mu * normal, noise_n=noisy, rng=rng) for q in ramp(0.3, 0.7, 15)]
    frames += [flat_frame(0.15, normal, noise_n=noisy, rng=rng) for _ in range(20)]
    _, verdicts = feed(FieldObservationModel(point_noise_n=noisy), frames)
    assert not any(verdicts)


def test_slide_parameters_are_validated():
    for key, bad in [
        ("slide_weight", -1.0),
        ("slide_groups", 1),
        ("slide_window_frames", 0),
        ("slide_force_change", 0.0),
        ("slide_memory_frames", -1),
        ("slide_max_noise", 0.0),
        ("bound_window_frames", 0),
        ("bound_change_p", 1.0),
    ]:
        with pytest.raises(ValueError, match=key):
            FieldObservationModel(**{key: bad})


def test_the_parameters_are_a_frozen_config_apart_from_the_state():
    import dataclasses

    from controllers.field_model import FieldModelConfig

    cfg = FieldModelConfig(point_noise_n=0.002)
    m = FieldObservationModel(cfg)
    assert m.config is cfg and m.point_noise_n == 0.002
    with pytest.raises(dataclasses.FrozenInstanceError):
        cfg.point_noise_n = 0.1  # type: ignore[misc]
    with pytest.raises(AttributeError, match=r"assign model\.config"):
        m.point_noise_n = 0.1
    assert FieldObservationModel(cfg, tempering=0.5).config == dataclasses.replace(cfg, tempering=0.5)
    m.config = dataclasses.replace(cfg, point_noise_n=0.004)  # e.g. the noise measured at start-up
    assert m.point_noise_n == 0.004 and m.config.point_noise_n == 0.004


class _ReferenceBound(FieldObservationModel):
    """The field model with its bound evaluated on the whole grid x point matrix (with
    ``kernel="numpy"``: the compiled path does not go through ``_bound_sum``)."""

    def _bound_sum(self, grid, windows):
        return sum(w * self._bound_reference(grid, pn, pt, n) for pn, pt, n, w in windows)


@pytest.mark.parametrize("frames", [1, 7, 30])
def test_the_bound_on_violating_prefixes_equals_the_full_grid_evaluation(frames):
    rng = np.random.default_rng(frames)
    model = FieldObservationModel(kernel="numpy")
    s = model.point_noise_n
    for _ in range(50):
        n = int(rng.integers(1, 300))
        pn = rng.uniform(0.0, 0.05, n)
        pn[: n // 10] = rng.uniform(0.0, 2 * s, n // 10)  # points loaded at the noise level
        pt = pn * rng.uniform(0.0, 1.6, n) + rng.normal(0.0, s, n).clip(0.0)
        lo = rng.uniform(0.01, 1.4)
        grid = np.linspace(lo, lo + rng.choice([1e-9, 0.05, 1.0]), 200)
        ref = model._bound_reference(grid, pn, pt, frames)  # sums of up to 1e7: rounding is relative
        np.testing.assert_allclose(model._bound(grid, pn, pt, frames), ref, rtol=1e-12, atol=1e-9)
        pn2, pt2 = pn * 1.01, pt * 0.99
        pair = model._bound_sum(grid, ((pn, pt, frames, 1.0), (pn2, pt2, frames + 1, -1.0)))
        ref_prev = model._bound_reference(grid, pn2, pt2, frames + 1)
        scale = np.abs(ref).max() + np.abs(ref_prev).max()  # a difference of two large sums
        np.testing.assert_allclose(pair, ref - ref_prev, rtol=0, atol=1e-9 + 1e-12 * scale)


def test_the_filter_follows_the_reference_bound_tick_by_tick():
    """Same log-likelihoods within 1e-9 and the same estimates over a load ramp that opens a slip
    ring (the filter's random draws are seeded alike)."""
    runs = []
    for model in (FieldObservationModel(kernel="numpy"), _ReferenceBound(kernel="numpy")):
        rng = np.random.default_rng(4)
        lls = []
        inner = model.log_likelihood

        def recorded(mu, contact, inner=inner, lls=lls):
            ll = inner(mu, contact)
            lls.append(ll)
            return ll

        model.log_likelihood = recorded
        pf = ParticleFilter(model, FilterConfig(sigma_p=0.005), rng=np.random.default_rng(5))
        means = []
        for q in ramp(0.1, 0.9, 60):
            contact = grasp_contact([brush_frame(0.6, 3.0, q, noise_n=NOISE, rng=rng) for _ in range(2)])
            means.append(pf.update(contact).mean)
        runs.append((np.array(lls), np.array(means)))
    assert np.ptp(runs[1][0]) > 1.0  # the bound does shape the posterior
    np.testing.assert_allclose(runs[0][0], runs[1][0], rtol=0, atol=1e-9)
    np.testing.assert_allclose(runs[0][1], runs[1][1], rtol=0, atol=1e-9)


def test_the_quantile_and_flatness_shortcuts_equal_numpy_bit_for_bit():
    from scipy.stats import chi2

    from controllers.field_model import _chi2_quantile, _quantile

    for dof in range(1, 1500):
        for p in (0.99, 0.9999, 0.999):
            assert _chi2_quantile(p, dof) == float(chi2.ppf(p, dof))

    rng = np.random.default_rng(0)
    for _ in range(2000):
        a = rng.uniform(0.0, 2.0, int(rng.integers(1, 400)))
        if rng.random() < 0.3:
            a = np.round(a, 1)  # ties
        q = float(rng.choice([0.05, 0.5, 0.95, 1.0]))
        assert _quantile(a, q) == float(np.quantile(a, q))
    model = FieldObservationModel()
    bt, bn, bc = rng.uniform(0.1, 1.0, 3), rng.uniform(1.0, 3.0, 3), rng.integers(20, 80, 3).astype(float)
    ratio = float(bt.sum() / bn.sum())
    rb = bt / bn
    var = model._ratio_variance(bc, bn, rb)
    stat = float(np.sum((rb - ratio) ** 2 / (var + (model.slide_tolerance * ratio) ** 2)))
    assert model._flatness(bt.tolist(), bn.tolist(), bc.tolist(), ratio) == (stat, float(var.max()))
