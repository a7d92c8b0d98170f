"""The field-aware model's compiled per-frame arithmetic against its numpy path, the reference."""

from __future__ import annotations

import numpy as np
import pytest
from frames import brush_frame, hertz_loads, press
from scipy.special import log_ndtr as scipy_log_ndtr

from controllers import FilterConfig, ParticleFilter, grasp_contact
from controllers import field_kernel as fk
from controllers.contact import GraspContact, SensorContact
from controllers.field_model import FieldObservationModel

NOISE = 0.0005


def test_log_ndtr_agrees_with_scipy_to_a_few_units_in_the_last_place():
    @fk.njit
    def many(x, table):
        out = np.empty(x.size)
        for i in range(x.size):
            out[i] = fk.log_ndtr(x[i], table)
        return out

    x = -np.concatenate([np.linspace(0.0, 40.0, 400_001), np.geomspace(1e-15, 1e4, 100_000)])
    got, ref = many(x, fk.LOG_NDTR_TABLE), scipy_log_ndtr(x)
    ulps = np.abs(got - ref) / np.spacing(np.abs(ref))
    assert ulps.max() <= 16.0, x[ulps.argmax()]
    # the penalty log 2 Phi(x) is near 0 as x -> 0-: its absolute error stays at rounding size
    assert np.abs((got + np.log(2.0)) - (ref + np.log(2.0))).max() < 1e-14 * np.abs(ref).max()


@pytest.mark.parametrize("frames", [1, 7, 30])
def test_the_compiled_window_bound_equals_the_full_grid_evaluation(frames):
    """window_bound adds a frame to the window's sums and returns the change of the window's bound
    from its previous averages: against the numpy reference on the whole grid x point matrix."""
    rng = np.random.default_rng(frames)
    model = FieldObservationModel(kernel="numpy")
    s = model.point_noise_n
    floor = model.min_load_sigmas * s
    for _ in range(40):
        n = int(rng.integers(1, 300))
        fn = rng.uniform(0.0, 0.05, n)
        fn[: n // 10] = rng.uniform(0.0, 2 * s, n // 10)  # points loaded at the noise level
        v = np.zeros((n, 3))
        v[:, :2] = (fn * rng.uniform(0.0, 1.6, n))[:, None] * rng.normal(size=(n, 2)) / np.sqrt(2.0)
        lo = rng.uniform(0.01, 1.4)
        grid = np.linspace(lo, lo + rng.choice([1e-9, 0.05, 1.0]), 200)
        # the window held this same frame (frames - 1) times before: its averages are the frame
        sum_n, sum_v = fn * (frames - 1), v * (frames - 1)
        prev_pn = rng.uniform(0.005, 0.05, n // 2)
        prev_pt = prev_pn * rng.uniform(0.0, 1.6, n // 2)
        for prev_frames in (0, frames + 1):
            sn, sv = sum_n.copy(), sum_v.copy()
            got, pn_w, pt_w = fk.window_bound(fn, v, sn, sv, frames, floor, s**2, prev_pn, prev_pt,
                                              prev_frames, grid, s, model.bound_margin_sigmas,
                                              fk.LOG_NDTR_TABLE)  # fmt: skip
            np.testing.assert_allclose(sn, fn * frames, rtol=1e-15)
            np.testing.assert_allclose(sv, v * frames, rtol=1e-15)
            mean_n, mean_v = sn / frames, sv / frames
            loaded = mean_n > floor
            np.testing.assert_array_equal(pn_w, mean_n[loaded])
            ref_pt = np.sqrt(np.maximum((mean_v[loaded] ** 2).sum(axis=1) - 2.0 * s**2 / frames, 0.0))
            np.testing.assert_allclose(pt_w, ref_pt, rtol=1e-12, atol=1e-15)
            ref = model._bound_reference(grid, pn_w, pt_w, frames)
            scale = np.abs(ref).max()
            if prev_frames:
                ref_prev = model._bound_reference(grid, prev_pn, prev_pt, prev_frames)
                scale += np.abs(ref_prev).max()
                ref = ref - ref_prev
            np.testing.assert_allclose(got, ref, rtol=0, atol=1e-9 + 1e-12 * scale)
        one = fk.points_bound(
            grid, pn_w, pt_w, float(frames), s, model.bound_margin_sigmas, fk.LOG_NDTR_TABLE
        )
        ref = model._bound_reference(grid, pn_w, pt_w, frames)
        np.testing.assert_allclose(one, ref, rtol=0, atol=1e-9 + 1e-12 * np.abs(ref).max())


def flat_frame(ratio, normal_n, noise_n=NOISE, rng=None):
    p = hertz_loads(normal_n)
    forces, normals = press(p, ratio * p)
    return forces + rng.normal(0.0, noise_n, forces.shape), normals


def _sequences():
    """Frame sequences that take each cue through its branches: a load ramp that opens a slip ring,
    a partial slip that turns into a whole-patch slide, a squeezed flat patch that sticks, a light
    noisy grasp, and a wobbling hold."""
    rng = np.random.default_rng(11)
    mu, normal = 0.35, 2.0
    yield "ramp", [brush_frame(0.6, 3.0, q, noise_n=NOISE, rng=rng) for q in np.linspace(0.1, 0.9, 60)]
    partial = [
        brush_frame(mu, normal, q * mu * normal, noise_n=NOISE, rng=rng) for q in np.linspace(0.3, 0.7, 15)
    ]
    yield "slide", partial + [flat_frame(mu, normal, rng=rng) for _ in range(8)]
    before = [brush_frame(0.8, 2.0, q * 1.6, noise_n=NOISE, rng=rng) for q in np.linspace(0.2, 0.37, 10)]
    squeeze = [flat_frame(0.6 / fn, fn, rng=rng) for fn in np.linspace(2.0, 2.6, 4)]
    yield "squeeze", before + squeeze + [flat_frame(0.6 / 2.6, 2.6, rng=rng) for _ in range(30)]
    yield (
        "noisy",
        [brush_frame(mu, 0.3, q * mu * 0.3, noise_n=0.004, rng=rng) for q in np.linspace(0.3, 0.7, 30)],
    )
    wobble = 0.75 + 0.1 * np.sin(np.arange(80) / 4)
    yield "wobble", [brush_frame(0.6, 3.0, q * 0.6 * 3.0, noise_n=NOISE, rng=rng) for q in wobble]


@pytest.mark.parametrize("bound_pull", [0.0, 0.1])
def test_the_compiled_model_follows_the_numpy_model_tick_by_tick(bound_pull):
    """Same log-likelihoods within 1e-9, the same slide verdicts and slip scores, and the same
    estimates, on every sequence, with the filters' random draws seeded alike."""
    for name, frames in _sequences():
        noise = 0.004 if name == "noisy" else NOISE
        runs = []
        for kernel in ("numba", "numpy"):
            model = FieldObservationModel(point_noise_n=noise, bound_pull=bound_pull, kernel=kernel)
            pf = ParticleFilter(model, FilterConfig(sigma_p=0.005), rng=np.random.default_rng(5))
            lls, verdicts, scores, means = [], [], [], []
            inner = model.log_likelihood

            def recorded(mu, contact, inner=inner, lls=lls):
                lls.append(inner(mu, contact))
                return lls[-1]

            model.log_likelihood = recorded
            for f in frames:
                means.append(pf.update(grasp_contact([f, f])).mean)
                verdicts.append(model.sliding(0))
                scores.append(model.slip_scores(0).copy())
            runs.append((np.array(lls), verdicts, np.array(scores), np.array(means)))
        (ll_c, v_c, s_c, m_c), (ll_r, v_r, s_r, m_r) = runs
        assert v_c == v_r, name
        np.testing.assert_allclose(ll_c, ll_r, rtol=0, atol=1e-9, err_msg=name)
        np.testing.assert_allclose(s_c, s_r, rtol=0, atol=1e-12, err_msg=name)
        np.testing.assert_allclose(m_c, m_r, rtol=0, atol=1e-9, err_msg=name)
        if name == "slide":
            assert any(v_r)  # the sequence does reach the slide verdict


def test_frames_of_any_layout_run_without_compiling_again():
    """A frame replayed from a recording may be read-only, and an integer parameter from a config
    file is no float: neither makes numba compile a new specialisation inside the control loop."""
    model = FieldObservationModel(
        point_noise_n=NOISE, min_load_sigmas=4, bound_margin_sigmas=2, slide_weight=1
    )
    kernels = [name for name in fk.__all__ if hasattr(getattr(fk, name), "signatures")]
    before = {name: len(getattr(fk, name).signatures) for name in kernels}
    rng = np.random.default_rng(0)
    pf = ParticleFilter(model, FilterConfig(), rng=np.random.default_rng(1))
    for q in np.linspace(0.3, 0.9, 20):
        s = grasp_contact([brush_frame(0.6, 3.0, q, noise_n=NOISE, rng=rng)] * 2).sensors[0]
        fields = {}
        for key in ("point_normal_n", "point_tangential_n", "tangential_vectors"):
            a = np.asfortranarray(getattr(s, key)) if key == "tangential_vectors" else getattr(s, key).copy()
            a.flags.writeable = False
            fields[key] = a
        frozen = SensorContact(s.normal_force_n, s.tangential_force_n, s.state, **fields)
        pf.update(GraspContact((frozen, frozen)))
    after = {name: len(getattr(fk, name).signatures) for name in before}
    assert after == before and set(after.values()) == {1}, after
    assert model._state[0].slide_counts[fk.HIST_LEN] > 0  # the frames did reach the slide test


def test_the_kernel_is_chosen_by_name():
    assert FieldObservationModel().kernel == "numba"
    assert FieldObservationModel(kernel="numpy").kernel == "numpy"
    with pytest.raises(ValueError, match="kernel must be one of numba, numpy"):
        FieldObservationModel(kernel="fortran")


def _slide_state(model, index):
    st = model._state[index]
    if st.slide_counts is None:  # the numpy path's own fields
        return (len(st.history), st.flat_run, st.since_varied, st.since_event, st.varied_ratio)
    n, flat, varied, event = (int(c) for c in st.slide_counts)
    return (n, flat, varied, event, float(st.slide_varied[0]))


def test_the_compiled_slide_test_takes_the_numpy_tests_branches_alike():
    """Random walks of a field between flat (sliding or on its caps) and varied (a slip ring),
    with its ratio and F_n stepping by amounts on both sides of the test's thresholds: the same
    verdict, ratio, variance and state after every frame."""
    p = hertz_loads(2.0)
    p = p[p > 0]
    rim = (p.max() - p) / p.max()  # 0 at the core, 1 at the rim
    reached = set()
    for seed in range(60):
        rng = np.random.default_rng(seed)
        window, memory = int(rng.integers(1, 4)), int(rng.integers(0, 20))
        models = [
            FieldObservationModel(
                point_noise_n=NOISE, kernel=k, slide_window_frames=window, slide_memory_frames=memory
            )
            for k in ("numba", "numpy")
        ]
        for m in models:
            m._update_scores(0, grasp_contact([press(hertz_loads(2.0))] * 2).sensors[0])
        ratio, fn = 0.4, 1.0
        for _ in range(80):
            ratio *= float(np.exp(rng.choice([0.0, 0.0, 0.01, -0.01, 0.05, -0.05, -0.2, 0.3])))
            fn *= float(np.exp(rng.choice([0.0, 0.0, 0.01, 0.02, -0.04, 0.1, -0.2])))
            varied = rng.random() < 0.3
            pn = fn * p + rng.normal(0.0, NOISE, p.size).clip(-0.5 * fn * p.min())
            profile = ratio * (0.5 + rim) if varied else np.full(p.size, ratio)
            pt = np.abs(profile * pn + rng.normal(0.0, NOISE, p.size))
            if rng.random() < 0.03:
                pt[:] = 0.01 * pn  # below the minimum ratio: the history starts again
            out = [m._slide_test(0, pn.copy(), pt.copy()) for m in models]
            states = [_slide_state(m, 0) for m in models]
            assert (out[0] is None) == (out[1] is None), (seed, states)
            if out[0] is not None:
                np.testing.assert_allclose(out[0], out[1], rtol=1e-12)
                reached.add("slide")
            assert states[0][:4] == states[1][:4], (seed, states)
            assert states[0][4] == pytest.approx(states[1][4], rel=1e-12)
            reached.add(("event", min(states[1][3], 99)))
            reached.add(("flat", min(states[1][1], 3)))
    # the walks do go through the test's outcomes: slides, fresh events, the "it sticks" reset
    assert "slide" in reached and ("event", 0) in reached and ("event", 99) in reached
    assert {("flat", 0), ("flat", 1), ("flat", 3)} <= reached


def test_the_grid_and_the_interpolation_equal_numpys_bit_for_bit():
    rng = np.random.default_rng(0)
    for _ in range(300):
        mu = rng.uniform(0.05, 1.5, int(rng.integers(1, 3000)))
        if rng.random() < 0.2:
            mu[:] = mu[0]  # a collapsed cloud: the grid spans 1e-9
        points = int(rng.integers(8, 400))
        lo, hi = float(mu.min()), float(mu.max())
        grid = np.linspace(lo, max(hi, lo + 1e-9), points)
        np.testing.assert_array_equal(fk.particle_grid(mu, points), grid)
        values = rng.normal(0.0, 50.0, points)
        x = np.concatenate([mu, grid, rng.uniform(lo - 0.1, hi + 0.1, 50)])  # on the nodes and outside
        np.testing.assert_array_equal(fk.interpolate(x, grid, values), np.interp(x, grid, values))
