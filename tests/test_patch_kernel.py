"""The compiled tactile kernel (twin/sim/patch_kernel.py) against the numpy patch model, point by
point, on steps recorded from the twin: grasp, lift, hold and an opening grip that makes the object
slide, for each of the four object shapes."""

from __future__ import annotations

import copy
from typing import Any

import numpy as np
import pytest

from twin.backend import ArmMotion, Command, GripperRequest, make_backend
from twin.errors import TwinConfigError
from twin.sim.backend import _R_PAD_G
from twin.sim.patch import ObjectGeometry, PadParams, PatchModel

# one object per shape in the catalogue
OBJECTS = {"cylinder": "cup", "sphere": "balloon", "ellipsoid": "kiwifruit", "box": "plastic_chips"}


def _record(obj: str) -> tuple[list[tuple[str, dict[str, Any]]], PadParams, tuple[str, Any], float]:
    """The inputs of every patch step of a short grasp on the twin (numpy kernel)."""
    be = make_backend("sim")
    be.configure({"object": obj, "physics_hz": 240, "seed": 0, "tactile_kernel": "numpy"})
    calls: list[tuple[str, dict[str, Any]]] = []
    pm = be.patch
    full, linear = pm.step_gripper, pm.step_linear

    def step_gripper(**kw: Any) -> Any:
        calls.append(("full", copy.deepcopy(kw)))
        return full(**kw)

    def step_linear(**kw: Any) -> Any:
        calls.append(("linear", copy.deepcopy(kw)))
        return linear(**kw)

    pm.step_gripper, pm.step_linear = step_gripper, step_linear  # type: ignore[method-assign]
    be.activate()
    obs = be.read()
    pos = obs.gripper.POS
    while min(be.ground_truth().normal_force_n) <= be.spec.contact_threshold_n and obs.time_s < 10:
        pos += 1
        be.write(Command(gripper=GripperRequest(POS=pos, SPE=0, FOR=0)))
        obs = be.read()
    be.write(Command(gripper=GripperRequest(POS=pos + 1, SPE=0, FOR=0)))
    pose = list(obs.arm.tcp_pose)
    pose[2] += 0.05
    be.write(Command(arm=ArmMotion("moveL", tuple(pose), speed=0.25, acceleration=1.2)))
    t = obs.time_s
    while obs.time_s < t + 1.5:
        obs = be.read()
    for _ in range(8):  # open count by count until the object slides
        pos -= 1
        be.write(Command(gripper=GripperRequest(POS=pos, SPE=0, FOR=0)))
        for _ in range(3):
            obs = be.read()
    out = (calls, be.pad, (be.spec.shape, be.spec.size), be.spec.compliance_mm_per_n)
    be.close()
    return out


def _replay(recorded: Any, kernel: str) -> list[Any]:
    calls, pad, geometry, compliance = recorded
    pm = PatchModel(pad, ObjectGeometry(*geometry), object_compliance_mm_per_n=compliance, kernel=kernel)
    pm.set_pad_layout(_R_PAD_G, pad.apex_height_mm * 1e-3)
    out = []
    for i, (kind, kw) in enumerate(calls):
        st = pm.step_gripper(**kw) if kind == "full" else pm.step_linear(**kw)
        if st is None:
            out.append(None)
            continue
        arrays = pm.sensor_arrays()
        truth = (*pm.pad_normal_tangential_n(), pm.stick_fraction(), pm.slip_load_fraction())
        # a noisy frame (the same normals for both kernels) and its slipping points' measured sums
        z = np.random.default_rng(i).standard_normal(12 * pm.n_per_pad)
        measured = pm.measured_arrays(z, 0.02, 0.001)
        out.append(
            (st.idx, st.stick, st.wrench_on_object, st.pad_force_n, st.force_on_object_n, arrays, truth,
             measured)
        )  # fmt: skip
    return out


@pytest.mark.parametrize("shape", sorted(OBJECTS))
def test_compiled_kernel_matches_the_numpy_reference_point_by_point(shape: str) -> None:
    recorded = _record(OBJECTS[shape])
    ref, got = _replay(recorded, "numpy"), _replay(recorded, "numba")
    full_steps = sum(kind == "full" for kind, _ in recorded[0])
    assert full_steps > 500
    slipping = slip_frames = 0
    for a, b in zip(ref, got, strict=True):
        assert (a is None) == (b is None)  # the same steps run on the linearisation
        if a is None:
            continue
        assert np.array_equal(a[0], b[0])  # the same contact points
        assert np.array_equal(a[1], b[1])  # the same stick/slip sets
        slipping += int((~a[1]).sum())
        np.testing.assert_allclose(b[4], a[4], rtol=0, atol=1e-9)  # per-point forces, N
        np.testing.assert_allclose(b[2], a[2], rtol=0, atol=1e-9)
        np.testing.assert_allclose(b[3], a[3], rtol=0, atol=1e-9)
        for (fa, da, na), (fb, db, nb) in zip(a[5], b[5], strict=True):  # the sensor frames
            np.testing.assert_allclose(fb, fa, rtol=0, atol=1e-9)
            np.testing.assert_allclose(db, da, rtol=0, atol=1e-9)
            np.testing.assert_allclose(nb, na, rtol=0, atol=1e-12)
        # the noise-free truth per pad: F_n, F_t, stick fraction, slip load fraction
        np.testing.assert_allclose(np.array(b[6]), np.array(a[6]), rtol=0, atol=1e-9)
        (pads_a, slip_a), (pads_b, slip_b) = a[7], b[7]
        for xa, xb in zip(pads_a, pads_b, strict=True):  # forces, displacements, normals, positions,
            for ya, yb in zip(xa, xb, strict=True):  # resultant force and moment
                np.testing.assert_allclose(yb, ya, rtol=0, atol=1e-9)
        np.testing.assert_allclose(slip_b, slip_a, rtol=0, atol=1e-9)
        if not a[1].all():
            slip_frames += slip_a[1] > 0
    assert slipping > 100  # the recording reaches partial and full slip
    assert slip_frames > 20, slip_frames  # and the slipping points' sums are compared on loaded points


def test_the_compiled_resultants_equal_the_numpy_ones() -> None:
    """A frame's resultant force (the same sum, bit for bit) and moment (within rounding)."""
    from twin.sim import patch_kernel
    from twin.sim.patch import _sum_cross

    rng = np.random.default_rng(1)
    for _ in range(200):
        n = int(rng.integers(1, 400))
        positions, force = rng.normal(0.0, 10.0, (n, 3)), rng.normal(0.0, 0.05, (n, 3))
        f, m = patch_kernel.resultants(positions, force)
        np.testing.assert_array_equal(f, force.sum(axis=0, keepdims=True))
        np.testing.assert_allclose(
            m, np.cross(positions, force).sum(axis=0, keepdims=True), rtol=1e-12, atol=1e-12
        )
        np.testing.assert_allclose(m[0], _sum_cross(positions, force), rtol=1e-12, atol=1e-12)


def test_unknown_kernel_is_refused() -> None:
    with pytest.raises(TwinConfigError, match="tactile kernel"):
        PatchModel(PadParams(), ObjectGeometry("sphere", {"radius_m": 0.03}), kernel="fortran")
