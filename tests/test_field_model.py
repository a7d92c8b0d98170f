"""The field-aware observation model against brush-model force fields with known mu."""

from __future__ import annotations

import numpy as np
import pytest
from frames import brush_frame, brush_shear, hertz_loads

from controllers import (
    FilterConfig,
    PaperObservationModel,
    ParticleFilter,
    grasp_contact,
    make_observation_model,
)
from controllers.field_model import FieldObservationModel

NOISE = 0.0005


def run_filter(model, mu, normal_n, tangential_n, *, ticks=40, seed=0):
    rng = np.random.default_rng(seed)
    pf = ParticleFilter(model, FilterConfig(sigma_p=0.005), rng=np.random.default_rng(seed + 1))
    for _ in range(ticks):
        frames = [brush_frame(mu, normal_n, tangential_n, noise_n=NOISE, rng=rng) for _ in range(2)]
        est = pf.update(grasp_contact(frames))
    return pf, est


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
@pytest.mark.parametrize("cf", [0.25, 0.5])
def test_locks_onto_the_true_mu_once_a_slip_ring_exists(mu, cf):
    normal = 3.0
    tangential = (1.0 - cf) * mu * normal  # cf = 1 - F_t / (mu F_n) with resultant loads
    _, est = run_filter(FieldObservationModel(point_noise_n=NOISE), mu, normal, tangential)
    assert est.mean == pytest.approx(mu, rel=0.10)
    assert est.ci_low < mu * 1.03 and est.ci_high > mu * 0.97


def test_the_paper_model_on_the_same_fields_reads_the_force_ratio_instead():
    mu, normal = 0.6, 3.0
    tangential = 0.5 * mu * normal  # cf = 0.5: the grip is looser than the paper assumes
    _, paper = run_filter(PaperObservationModel(sigma_o=0.05), mu, normal, tangential)
    _, field = run_filter(FieldObservationModel(point_noise_n=NOISE), mu, normal, tangential)
    assert abs(field.mean - mu) < 0.05
    assert abs(paper.mean - mu) > 0.1  # F_t / (0.75 F_n) -> about 0.45 here (plus the noise floor)


def test_full_stick_gives_a_lower_bound_not_a_ratchet():
    """Light shear: no point slips. The posterior must not exclude the true mu, and must not
    collapse onto the largest ratio (which would make a controller squeeze ever harder)."""
    mu, normal = 0.8, 3.0
    p = hertz_loads(normal)
    tangential = 0.1 * mu * normal
    t = brush_shear(p, mu, tangential)
    loaded = p > 4 * NOISE
    assert np.all(t[loaded] < mu * p[loaded] - 1e-9), "test setup: every loaded point must stick"
    pf, est = run_filter(FieldObservationModel(point_noise_n=NOISE), mu, normal, tangential)
    bound = float(np.max(t[loaded] / p[loaded]))
    assert bound < mu
    assert est.ci_low < mu < est.ci_high  # the truth is not ruled out
    assert est.mean > bound and est.std > 0.2  # broad above the bound: no collapse onto the largest ratio
    assert pf.quantile(0.02) > 0.5 * bound  # and well below the bound is ruled out


def test_macro_slip_reads_mu_directly():
    mu = 0.45
    _, est = run_filter(FieldObservationModel(point_noise_n=NOISE), mu, 2.0, mu * 2.0)
    assert est.mean == pytest.approx(mu, rel=0.05)


def test_selectable_by_name_and_validated():
    m = make_observation_model("field", point_noise_n=0.001)
    assert isinstance(m, FieldObservationModel) and m.name == "field"
    with pytest.raises(ValueError, match="point_noise_n"):
        FieldObservationModel(point_noise_n=0.0)
    with pytest.raises(ValueError, match="tempering"):
        FieldObservationModel(tempering=0.0)
