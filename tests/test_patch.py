"""The tactile patch model (pure numpy) against closed-form contact results (docs/physics.md)."""

from __future__ import annotations

import numpy as np
import pytest

from controllers import sensor_contact
from twin.errors import TwinConfigError
from twin.sim.patch import ObjectGeometry, PadParams, PatchModel, pad_reference

# gripper frame G = world; pad 0 (left) at +y with z_s = -y_G, x_s = z_G
R_PAD_G = np.array(
    [
        [[0.0, -1.0, 0.0], [0.0, 0.0, -1.0], [1.0, 0.0, 0.0]],
        [[0.0, 1.0, 0.0], [0.0, 0.0, 1.0], [1.0, 0.0, 0.0]],
    ]
)
Z3 = np.zeros(3)
I3 = np.eye(3)
HALF_W = 0.03  # half opening, m


def _model(shape: str = "sphere", size: dict | None = None, **pad_kw: float) -> PatchModel:
    pm = PatchModel(PadParams(**pad_kw), ObjectGeometry(shape, size or {"radius_m": 0.03}))
    pm.set_pad_layout(R_PAD_G, PadParams(**pad_kw).apex_height_mm * 1e-3)
    return pm


def _step(pm: PatchModel, obj_pos: np.ndarray, *, mu: float = 0.5, implicit: bool = False, v=Z3, ext=None):
    return pm.step_gripper(
        grip_rot=I3,
        grip_pos=Z3,
        grip_lin_vel=Z3,
        grip_ang_vel=Z3,
        half_width_m=HALF_W,
        finger_speed_m_s=0.0,
        obj_pos=obj_pos,
        obj_rot=I3,
        obj_lin_vel=v,
        obj_ang_vel=Z3,
        mu=mu,
        dt_s=1 / 240,
        mass_kg=0.02,
        inertia_diag=np.full(3, 7e-6),
        external_wrench=ext,
        implicit=implicit,
    )


def _left_pad_metrics(pm: PatchModel, mu: float):
    force, _, normals = pm.sensor_arrays()[0]
    return sensor_contact(force, normals), force


def test_pad_reference_is_a_domed_20x20_grid():
    pts, nrm = pad_reference(PadParams())
    assert pts.shape == (400, 3) and nrm.shape == (400, 3)
    assert np.allclose(np.linalg.norm(nrm, axis=1), 1.0)
    assert 7.0 < pts[:, 2].min() < pts[:, 2].max() <= 11.0 + 1e-12
    assert np.allclose(np.diff(pts[:20, 0]), 1.0)  # 1 mm pitch, row-major
    with pytest.raises(TwinConfigError, match="dome_radius_mm"):
        PadParams(dome_radius_mm=5.0)


@pytest.mark.parametrize(
    ("shape", "size", "inside", "outside"),
    [
        ("sphere", {"radius_m": 0.02}, [0.019, 0, 0], [0.025, 0, 0]),
        ("cylinder", {"radius_m": 0.02, "height_m": 0.04}, [0.0, 0.019, 0.0], [0.0, 0.0, 0.021]),
        ("box", {"half_extents_m": (0.01, 0.02, 0.03)}, [0.009, 0, 0], [0.0, 0.021, 0]),
        ("ellipsoid", {"semi_axes_m": (0.02, 0.03, 0.04)}, [0.0, 0.029, 0.0], [0.0, 0.0, 0.041]),
    ],
)
def test_sdf_inside_exact_outside_positive(shape, size, inside, outside):
    g = ObjectGeometry(shape, size)
    d = g.sdf(np.array([inside, outside], dtype=float))
    assert d[0] == pytest.approx(-0.001, abs=2e-4)
    assert d[1] > 0


def _tangential_sweep(pm: PatchModel, depth_m: float, mu: float, shifts_m: np.ndarray):
    """Quasi-static: a sphere pressed to a fixed depth into pad 0, then moved along the pad's x (= G z)."""
    y0 = HALF_W - 0.03 + depth_m  # sphere surface reaches depth_m past the left pad's apex (y = HALF_W)
    out = []
    for dz in shifts_m:
        st = _step(pm, np.array([0.0, y0, dz]), mu=mu)
        (m, force) = _left_pad_metrics(pm, mu)
        P = -st.wrench_on_object[1]  # the left pad pushes the object towards -y
        Q = -st.wrench_on_object[2]
        c = st.idx < pm.n_per_pad
        pts = pm.ref_mm[st.idx[c]]
        radius = np.hypot(pts[:, 0], pts[:, 1])
        a = radius.max()
        cr = radius[st.stick[c]].max() if st.stick[c].any() else 0.0
        out.append(
            dict(
                P=P, Q=Q, stick=pm.stick_fraction()[0], slip_load=pm.slip_load_fraction()[0],
                cf=m.cf(mu), a=a, c=cr, fz=force[:, 2], m=m,
            )
        )  # fmt: skip
    return out


def test_stick_fraction_falls_continuously_and_follows_the_brush_closed_form():
    """Brush model on a paraboloid gap (sphere on a domed pad): with Q/(mu P) = 1 - s^2,
    the stick area fraction is s = (c/a)^2 = sqrt(1 - Q/(mu P)) = sqrt(cf)
    (docs/physics.md: c/a 0.71 at cf 0.25)."""
    pm = _model()
    mu = 0.5
    res = _tangential_sweep(pm, 1e-3, mu, np.linspace(0.0, 1.2e-3, 61))
    P = np.array([r["P"] for r in res])
    assert np.ptp(P) / P.mean() < 0.02  # constant normal load
    load = np.array([r["Q"] for r in res]) / (mu * P)
    stick = np.array([r["stick"] for r in res])
    cf = np.array([r["cf"] for r in res])
    # continuous fall: no jump bigger than a few points' worth, monotone up to noise of the grid
    assert stick[0] == 1.0 and stick[-1] < 0.05
    assert np.max(np.abs(np.diff(stick))) < 0.1
    assert np.all(np.diff(stick) <= 0.02)
    assert np.all(np.diff(load[load < 0.9]) > 0)
    sel = (load > 0.05) & (load < 0.9)
    assert sel.sum() > 20
    # cf from the sensor field and the true mu is the applied load margin (pure translation; in gross
    # slip the sliding directions fan out a little, so cf = 0 while Q stays a few % under mu P)
    assert np.allclose(cf[sel], 1.0 - load[sel], atol=0.03)
    assert cf[-1] < 0.02
    # the closed-form trend of the stick fraction
    pred = np.sqrt(1.0 - load[sel])
    assert np.max(np.abs(stick[sel] - pred)) < 0.1
    assert abs(np.mean(stick[sel] - pred)) < 0.05
    # the stick region shrinks from the edge: c/a ~ (1 - Q/(mu P))^(1/4) for paraboloid pressure
    ca = np.array([r["c"] / r["a"] for r in res])[sel]
    err = ca - (1.0 - load[sel]) ** 0.25  # grid-quantised radii: 1 mm pitch on a ~6 mm contact radius
    assert abs(np.mean(err)) < 0.05 and np.max(np.abs(err)) < 0.25
    # the share of the normal load on the slipping ring: (1 - s)^2 for paraboloid pressure
    slip_load = np.array([r["slip_load"] for r in res])
    assert slip_load[0] == 0.0 and slip_load[-1] > 0.95
    assert np.max(np.abs(slip_load[sel] - (1.0 - pred) ** 2)) < 0.1
    # gross sliding carries (almost) the full friction force
    assert load[-1] > 0.93


def test_uniform_pressure_flat_pad_has_no_partial_slip():
    """A flat pad on a flat box: uniform pressure, so the whole patch goes from stick to slip at once."""
    pm = _model("box", {"half_extents_m": (0.03, 0.03, 0.03)}, dome_radius_mm=1e6)
    mu = 0.5
    y0 = HALF_W - 0.03 + 5e-4
    fr = []
    for dz in np.linspace(0, 2e-3, 41):
        _step(pm, np.array([0.0, y0, dz]), mu=mu)
        fr.append(pm.stick_fraction()[0])
    fr = np.array(fr)
    assert set(np.round(fr, 6)) <= {0.0, 1.0}


def test_frames_follow_tac3d_conventions_and_pads_get_the_opposite_force():
    pm = _model()
    st = _step(pm, np.array([0.0, HALF_W - 0.03 + 8e-4, 2e-4]), mu=0.8)
    force, disp, normals = pm.sensor_arrays()[0]
    assert force.shape == (400, 3) and disp.shape == (400, 3)
    assert force[:, 2].sum() < -0.5 and np.all(force[:, 2] <= 1e-12)  # pressing: negative z
    assert disp[:, 2].min() < -0.05  # the elastomer is pushed in (mm)
    assert np.allclose(np.linalg.norm(normals, axis=1), 1.0)
    # the right pad is not touched
    assert not np.any(pm.sensor_arrays()[1][0])
    # action = reaction: sum over pads of the force on the pads is minus the force on the object
    assert np.allclose(st.pad_force_n.sum(axis=0), -st.wrench_on_object[:3], atol=1e-12)
    # the sensor-frame field rotated to G sums to the force on the pad
    f_g = force @ R_PAD_G[0].T
    assert np.allclose(f_g.sum(axis=0), st.pad_force_n[0], atol=1e-9)


def test_implicit_step_is_consistent_and_stable_for_a_stiff_light_contact():
    """A 20 g sphere squeezed by two stiff pads at 240 Hz (dt sqrt(k/m) >> 2): integrate the object
    with the implicit wrench and check it settles instead of blowing up."""
    pm = _model(normal_stiffness_n_per_mm=0.5)
    m = 0.02
    x = np.array([0.0, 4e-4, 0.0])  # off-centre: pushed by the left pad
    v = np.zeros(3)
    g = np.array([0.0, 0.0, 0.0])
    dt = 1 / 240
    # a symmetric squeeze: half opening = 30 mm - 1 mm
    global HALF_W
    old, HALF_W = HALF_W, 0.029
    try:
        for _ in range(480):
            ext = np.concatenate([m * g, Z3])
            st = _step(pm, x, mu=0.8, implicit=True, v=v, ext=ext)
            v = v + dt * st.wrench_on_object[:3] / m
            x = x + dt * v
        assert np.all(np.isfinite(x)) and abs(x[1]) < 5e-5 and np.linalg.norm(v) < 1e-3
        f = st.force_on_object_n
        # per-point end-of-step forces sum to the applied force (no clipping active in a settled squeeze)
        assert np.allclose(f.sum(axis=0), st.wrench_on_object[:3], atol=1e-6)
    finally:
        HALF_W = old
