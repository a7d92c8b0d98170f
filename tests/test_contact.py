"""Contact metrics against hand-computed cases."""

from __future__ import annotations

import math

import numpy as np
import pytest
from frames import GRID, flat_normals, hertz_loads, press, uniform_grip

from controllers import (
    ConfigError,
    ContactState,
    InvalidFrameError,
    contact_coefficient,
    grasp_contact,
    sensor_contact,
    split_normal_tangential,
)

N = GRID * GRID


def _dome_loads() -> np.ndarray:
    """A paraboloid pressure profile over the 20 x 20 grid (0.5 N at the centre, 0 at the rim)."""
    x = np.linspace(-1, 1, GRID)
    xx, yy = np.meshgrid(x, x)
    return np.clip(0.5 * (1 - xx**2 - yy**2), 0, None).ravel()


def test_pure_press_has_no_shear_and_cf_one():
    loads = _dome_loads()
    s = sensor_contact(*press(loads), point_threshold_n=0.0)
    assert s.state is ContactState.CONTACT
    assert s.normal_force_n == pytest.approx(loads.sum(), rel=1e-12)
    assert s.tangential_force_n == pytest.approx(0.0, abs=1e-12)
    assert s.cf(0.3) == pytest.approx(1.0)


@pytest.mark.parametrize("mu", [0.2, 0.5, 1.1])
def test_every_point_at_the_friction_limit_gives_cf_zero(mu):
    loads = _dome_loads()
    angle = np.linspace(0, 2 * np.pi, N)  # shear in every direction, each at |f_t| = mu |f_n|
    forces = np.zeros((N, 3))
    forces[:, 0] = mu * loads * np.cos(angle)
    forces[:, 1] = mu * loads * np.sin(angle)
    forces[:, 2] = -loads
    s = sensor_contact(forces, flat_normals(), point_threshold_n=0.0)
    assert s.tangential_force_n == pytest.approx(mu * s.normal_force_n, rel=1e-12)
    assert s.cf(mu) == pytest.approx(0.0, abs=1e-12)


def test_integrals_are_of_magnitudes_not_vectors():
    # two points sheared in opposite directions: the vector sum is 0, the paper's F_t is 0.2 N
    forces = np.array([[0.1, 0, -1.0], [-0.1, 0, -1.0]])
    s = sensor_contact(forces, flat_normals(2))
    assert s.tangential_force_n == pytest.approx(0.2)
    assert s.normal_force_n == pytest.approx(2.0)
    assert s.force_ratio == pytest.approx(0.1)
    assert s.cf(0.4) == pytest.approx(1 - 0.1 / 0.4)


def test_the_resultant_shear_is_the_vector_sum_and_carries_no_noise_bias():
    # the two opposite points above: a resultant of 0 beside the paper's F_t of 0.2 N
    s = sensor_contact(np.array([[0.1, 0, -1.0], [-0.1, 0, -1.0]]), flat_normals(2))
    assert s.resultant_tangential_n == pytest.approx(0.0)
    # a Hertz contact carrying 0.1 N of shear along x, with 3 mN of noise per component: over 2000
    # frames F_t sits about 1.25 sigma per contact point above the shear (E|N(0, s^2 I_2)| =
    # s sqrt(pi / 2)), the resultant on it within its spread s sqrt(|C|)
    rng = np.random.default_rng(3)
    loads = hertz_loads(4.0)
    sigma, shear = 0.003, 0.1
    area = loads > 0.002
    n_area = int(area.sum())
    ft, res = [], []
    for _ in range(2000):
        forces, normals = press(loads, np.where(area, shear / n_area, 0.0))
        forces = forces + rng.normal(0.0, sigma, forces.shape) * np.array([1.0, 1.0, 0.0])
        c = sensor_contact(forces, normals)
        ft.append(c.tangential_force_n)
        res.append(c.resultant_tangential_n)
    assert np.mean(ft) - shear > 0.8 * sigma * math.sqrt(math.pi / 2) * n_area  # biased by the noise
    assert abs(np.mean(res) - shear) < 0.1 * shear  # not biased: a spread of sigma sqrt(|C|) about it
    assert np.std(res) == pytest.approx(sigma * math.sqrt(n_area), rel=0.15)


def test_tilted_normals_split_by_hand():
    # a vertical 1 N press on a surface tilted by a: normal part cos a, tangential part sin a
    a = np.deg2rad([0.0, 10.0, 30.0, 45.0])
    normals = np.stack([np.sin(a), np.zeros_like(a), np.cos(a)], axis=1)
    forces = np.tile([0.0, 0.0, -1.0], (len(a), 1))
    fn_vec, ft_vec = split_normal_tangential(forces, normals)
    np.testing.assert_allclose(np.linalg.norm(fn_vec, axis=1), np.cos(a), atol=1e-12)
    np.testing.assert_allclose(np.linalg.norm(ft_vec, axis=1), np.sin(a), atol=1e-12)
    np.testing.assert_allclose(np.einsum("ij,ij->i", ft_vec, normals), 0.0, atol=1e-12)
    s = sensor_contact(forces, normals)
    assert s.normal_force_n == pytest.approx(np.cos(a).sum())
    assert s.tangential_force_n == pytest.approx(np.sin(a).sum())


def test_unnormalised_normals_are_renormalised():
    forces = np.array([[0.3, 0.0, -1.0]])
    s1 = sensor_contact(forces, np.array([[0.0, 0.0, 1.0]]))
    assert s1.normal_force_n == pytest.approx(1.0)
    s2 = sensor_contact(forces, np.array([[0.0, 0.0, 2.5]]))
    assert s1.normal_force_n == pytest.approx(s2.normal_force_n)
    assert s1.tangential_force_n == pytest.approx(s2.tangential_force_n)


def test_no_contact_is_explicit_and_never_nan():
    s = sensor_contact(np.zeros((N, 3)), flat_normals())
    assert s.state is ContactState.NO_CONTACT
    assert not s.in_contact
    assert s.cf(0.5) is None
    assert s.force_ratio is None
    g = grasp_contact([(np.zeros((N, 3)), flat_normals())] * 2)
    assert g.state is ContactState.NO_CONTACT
    assert g.cf(0.5) is None
    assert g.acting_sensor(0.5) is None
    assert g.normal_force_n == 0.0 and g.tangential_force_n == 0.0


def test_contact_threshold_is_on_the_integral():
    f, n = uniform_grip(0.04, 0.0)
    assert not sensor_contact(f, n, contact_threshold_n=0.05, point_threshold_n=0.0).in_contact
    assert sensor_contact(f, n, contact_threshold_n=0.03, point_threshold_n=0.0).in_contact


def test_noise_outside_the_contact_does_not_add_up():
    """Magnitude integrals of pure noise would read ~0.15 N / ~0.25 N; the contact-area mask keeps 0."""
    rng = np.random.default_rng(0)
    noise = rng.normal(0.0, 0.0005, (N, 3))
    raw = sensor_contact(noise, flat_normals(), point_threshold_n=0.0)
    assert raw.normal_force_n > 0.05 and raw.tangential_force_n > 0.1  # why the mask exists
    masked = sensor_contact(noise, flat_normals())
    assert masked.normal_force_n < 0.01 and not masked.in_contact
    # a real 2 N press over the centre plus the same noise: F_n is recovered within the noise
    f, n = uniform_grip(2.0, 0.0)
    s = sensor_contact(f + noise, n)
    assert s.normal_force_n == pytest.approx(2.0, abs=0.02)
    assert s.tangential_force_n < 0.05


def test_points_that_pull_are_not_in_the_contact_area():
    forces = np.array([[0.0, 0.0, -0.5], [0.2, 0.0, +0.5]])  # the second point pulls (adhesion/noise)
    s = sensor_contact(forces, flat_normals(2))
    assert s.normal_force_n == pytest.approx(0.5)
    assert s.tangential_force_n == 0.0
    np.testing.assert_array_equal(s.point_normal_n, [0.5, 0.0])


@pytest.mark.parametrize("bad", [np.nan, np.inf, -np.inf])
def test_nan_or_inf_frames_are_rejected(bad):
    f, n = uniform_grip(2.0, 0.5)
    f[17, 1] = bad
    with pytest.raises(InvalidFrameError, match="NaN or inf"):
        sensor_contact(f, n)
    n2 = n.copy()
    n2[3, 0] = bad
    with pytest.raises(InvalidFrameError, match="normals"):
        sensor_contact(uniform_grip(2.0, 0.5)[0], n2)


def test_bad_shapes_and_zero_normals_are_rejected():
    with pytest.raises(InvalidFrameError, match=r"shape \(N, 3\)"):
        sensor_contact(np.zeros((400, 2)), np.zeros((400, 2)))
    with pytest.raises(InvalidFrameError, match="differ"):
        sensor_contact(np.zeros((400, 3)), flat_normals(399))
    with pytest.raises(InvalidFrameError, match="zero-length"):
        sensor_contact(np.zeros((400, 3)), np.zeros((400, 3)))
    with pytest.raises(InvalidFrameError, match="at least one"):
        grasp_contact([])


def test_cf_is_clipped_to_the_papers_range_and_validates():
    assert contact_coefficient(3.0, 1.0, 0.5) == 0.0  # F_t above mu F_n (mu under-estimated)
    assert contact_coefficient(0.0, 1.0, 0.5) == 1.0
    assert contact_coefficient(1.0, 4.0, 0.5) == pytest.approx(0.5)
    with pytest.raises(ConfigError, match="mu"):
        contact_coefficient(1.0, 1.0, 0.0)
    with pytest.raises(ConfigError, match="normal_force_n"):
        contact_coefficient(1.0, 0.0, 0.5)


def test_grasp_acts_on_the_sensor_closest_to_slip():
    left = uniform_grip(4.0, 1.0)  # ratio 0.25
    right = uniform_grip(4.0, 2.0)  # ratio 0.5: closer to slip
    g = grasp_contact([left, right])
    assert g.acting_sensor(0.8) == 1
    assert g.cf(0.8) == pytest.approx(1 - 0.5 / 0.8)
    assert g.normal_force_n == pytest.approx(4.0)
    assert g.tangential_force_n == pytest.approx(2.0)
    assert g.n_in_contact == 2


def test_grasp_with_one_pad_out_of_contact_uses_the_other():
    empty = (np.zeros((N, 3)), flat_normals())
    g = grasp_contact([empty, uniform_grip(3.0, 0.6)])
    assert g.acting_sensor(0.5) == 1
    assert g.cf(0.5) == pytest.approx(1 - 0.2 / 0.5)
    assert g.normal_force_n == pytest.approx(3.0)
    assert g.max_normal_force_n == pytest.approx(3.0)
