"""The PyBullet twin behind the backend interface: lifecycle, frames, grasp physics, reproducibility."""

from __future__ import annotations

import numpy as np
import pybullet as pb
import pytest

from controllers import grasp_contact
from controllers.robotiq_units import width_mm_to_position
from twin.backend import ArmMotion, Command, GripperRequest, Observation, at_sensor_precision, make_backend
from twin.errors import TwinConfigError, UnknownBackendError
from twin.resources import urdf_path
from twin.rig_geometry import flange_transform, inverse_kinematics
from twin.sim.backend import _R_PAD_G, SimBackend

QUIET = {"sensor_noise_n": 0.0, "displacement_noise_mm": 0.0}


def _backend(**cfg) -> SimBackend:
    be = make_backend("sim")
    assert isinstance(be, SimBackend)
    be.configure(cfg)
    be.activate()
    return be


def _grasp(be: SimBackend, force_n: float, extra_counts: int = 0) -> Observation:
    """Close one POS count per frame until both pads exceed force_n (the paper's reach phase)."""
    obs = be.read()
    pos = obs.gripper.POS
    while min(be.ground_truth().normal_force_n) <= force_n:
        pos += 1
        assert pos < 255, "the gripper closed without reaching the force"
        be.write(Command(gripper=GripperRequest(POS=pos, SPE=0, FOR=0)))
        obs = be.read()
    if extra_counts:
        be.write(Command(gripper=GripperRequest(POS=pos + extra_counts, SPE=0, FOR=0)))
    for _ in range(5):
        obs = be.read()
    return obs


def _lift(be: SimBackend, obs: Observation, dz_m: float, frames: int) -> Observation:
    pose = list(obs.arm.tcp_pose)
    pose[2] += dz_m
    be.write(Command(arm=ArmMotion("moveL", tuple(pose), speed=0.25, acceleration=1.2)))
    for _ in range(frames):
        obs = be.read()
    return obs


def test_registry_and_config_errors():
    """(The lifecycle is checked for every backend in test_backend_conformance.)"""
    with pytest.raises(UnknownBackendError, match=r"known: .*sim"):
        make_backend("nope")
    be = make_backend("sim")
    with pytest.raises(TwinConfigError, match=r"^sim config objekt: unknown key; known: catalogue"):
        be.configure({"objekt": "cup"})
    with pytest.raises(TwinConfigError, match=r"known: .*kiwifruit"):
        be.configure({"object": "teapot"})
    with pytest.raises(TwinConfigError, match=r"mu"):
        be.configure({"mu": {"schedule": []}})
    # YAML's "no" is a string, not false: a typed bool refuses it (it used to read as true)
    with pytest.raises(TwinConfigError, match=r"^sim config implicit: must be bool, got str$"):
        be.configure({"implicit": "no"})
    with pytest.raises(TwinConfigError, match=r"^sim config frame_hz: \(480\.0\) must not exceed physics_hz"):
        be.configure({"frame_hz": 480})
    with pytest.raises(TwinConfigError, match=r"^sim config pad: unknown key\(s\) 'dome'"):
        be.configure({"pad": {"dome": 1.0}})
    be.close()


def test_frames_follow_the_sdk_layout_at_30_hz():
    be = _backend(object="cup", physics_hz=240, read_advances="none")
    obs = be.read()
    assert obs.tactile_fresh == (True, True)
    assert [f["SN"] for f in obs.tactile] == ["AD2-0001L", "AD2-0002R"]
    f = obs.tactile[0]
    for key in ("3D_Positions", "3D_Displacements", "3D_Normals", "3D_Forces"):
        assert f[key].shape == (400, 3) and f[key].dtype == np.float64
    assert f["3D_ResultantForce"].shape == (1, 3) and f["3D_ResultantMoment"].shape == (1, 3)
    assert 7.0 < f["3D_Positions"][:, 2].min() and f["3D_Positions"][:, 2].max() < 11.1
    assert f["message"] == "" and isinstance(f["index"], int)
    assert be.read().tactile_fresh == (False, False)  # no physics ran
    be.step(0.5 / 30)
    assert not be.read().tactile_fresh[0]
    be.step(0.5 / 30)
    obs = be.read()
    assert obs.tactile_fresh[0] and obs.tactile[0]["index"] == 1
    assert obs.tactile[0]["sendTimestamp"] == pytest.approx(1 / 30, abs=1 / 240)
    be.close()
    # default: read() runs the physics to the next frame
    be = _backend(object="cup")
    idx = [be.read().tactile[0]["index"] for _ in range(4)]
    assert idx == [0, 1, 2, 3]
    assert be.read().time_s == pytest.approx(4 / 30, abs=1e-9)
    be.close()


def test_gripper_registers_and_force_limit():
    be = _backend(object="kiwifruit", update_arm_ik=False)
    obs = be.read()
    assert (obs.gripper.STA, obs.gripper.FLT, obs.gripper.OBJ) == (3, 0, 3)
    assert obs.gripper.width_mm == pytest.approx(85.0)
    target = width_mm_to_position(70.0)
    be.write(Command(gripper=GripperRequest(POS=target, SPE=0, FOR=0)))  # 20 mm/s
    obs = be.read()
    assert obs.gripper.PRE == target and obs.gripper.OBJ == 0
    assert obs.gripper.width_mm == pytest.approx(85.0 - 20.0 / 30, abs=0.05)
    for _ in range(30):
        obs = be.read()
    assert obs.gripper.OBJ == 3 and abs(obs.gripper.width_mm - 70.0) < 0.4
    # close fully at the least force (FOR 0 = 20 N): the fingers stall on the fruit
    be.write(Command(gripper=GripperRequest(POS=255, SPE=255, FOR=0)))
    for _ in range(30):
        obs = be.read()
    gt = be.ground_truth()
    assert obs.gripper.OBJ == 2 and obs.gripper.width_mm > 40.0
    assert 19.0 < np.mean(gt.normal_force_n) < 23.0
    be.close()


def test_lightest_object_is_held_and_lifted_without_blow_up():
    be = _backend(object="balloon")
    spec = be.spec
    assert spec.mass_kg(0.0) == min(
        o.mass_kg(0.0) for o in __import__("twin.objects").objects.load_catalogue().values()
    )
    obs = _grasp(be, spec.contact_threshold_n, extra_counts=2)
    z0 = be.ground_truth().object_pos_m[2]
    fn0 = np.mean(be.ground_truth().normal_force_n)
    obs = _lift(be, obs, 0.10, 45)
    for _ in range(30):
        obs = be.read()
        gt = be.ground_truth()
        for f in obs.tactile:
            assert np.all(np.isfinite(f["3D_Forces"])) and np.abs(f["3D_Forces"]).max() < 0.5
        assert np.linalg.norm(gt.object_lin_vel_m_s) < 0.02
    assert gt.held and not gt.dropped
    assert gt.object_pos_m[2] - z0 == pytest.approx(0.10, abs=0.005)
    assert 0.5 * fn0 < np.mean(gt.normal_force_n) < 2.0 * fn0
    assert max(gt.slip_mm) < 1.0
    be.close()


@pytest.mark.parametrize("multirate", [True, False])
def test_stick_fraction_and_cf_follow_the_load_then_the_object_slides(multirate):
    """A curved soft object under a constant grip while its mass rises: the tangential load per pad
    Q = m g / 2 grows against mu F_n. The stick fraction falls continuously, cf from the true mu follows
    1 - Q/(mu F_n), and the brush closed form sqrt(cf) for the stick fraction holds; past Q = mu F_n the
    object slides out."""
    be = _backend(object="soft_toy", multirate=multirate, **QUIET)
    obs = _grasp(be, 2.0)
    obs = _lift(be, obs, 0.05, 30)
    gt = be.ground_truth()
    assert gt.held
    t0, m0 = obs.time_s, gt.mass_kg
    be.set_schedules(mass_kg={"schedule": [[t0, m0], [t0 + 5.0, 1.0]]})
    loads, cfs, sfs, ring_ratios = [], [], [], []
    slid = False
    for _ in range(200):
        obs = be.read()
        gt = be.ground_truth()
        if not gt.held or max(gt.slip_mm) > 5.0:
            slid = True
            break
        contact = grasp_contact([(f["3D_Forces"], f["3D_Normals"]) for f in obs.tactile])
        q_over_mufn = gt.mass_kg * 9.81 / 2.0 / (gt.mu * np.mean(gt.normal_force_n))
        loads.append(q_over_mufn)
        cfs.append(contact.cf(gt.mu))
        sfs.append(np.mean(gt.stick_fraction))
        ft_slip, fn_slip = gt.slip_points_force_n
        ring_ratios.append(ft_slip / fn_slip if fn_slip > 0.0 else np.nan)
    loads, cfs, sfs, ring_ratios = map(np.array, (loads, cfs, sfs, ring_ratios))
    # the truly slipping points sit on their Coulomb cap: without noise their field reads mu (the
    # reference of the evaluation's mu error) within 1 % (the frame's forces are those of the last
    # physics step, whose linearised update leaves a point just under its cap), on every ring tick
    ring = sfs < 1.0
    assert ring.sum() > 20 and np.all(np.isfinite(ring_ratios[ring]))
    np.testing.assert_allclose(ring_ratios[ring], gt.mu, rtol=0.01)
    assert slid and loads.max() > 0.95, "the object should slide once the load passes mu F_n"
    for _ in range(15):
        be.read()
    gt = be.ground_truth()
    assert gt.dropped and not gt.held and gt.object_pos_m[2] < 0.055  # back on the table
    # gross slip (no point sticks) sets in as the load reaches mu F_n, not before
    onset = int(np.argmax(sfs == 0.0))
    assert sfs[onset] == 0.0 and 0.97 < loads[onset] < 1.06
    assert np.all(sfs[loads < 0.95] > 0.0)
    sel = loads < 0.9
    # cf from the field and the true mu follows the load margin
    assert np.max(np.abs(cfs[sel] - (1.0 - loads[sel]))) < 0.05
    # stick fraction: continuous, falling, and close to the brush closed form
    assert np.max(np.abs(np.diff(sfs[sel]))) < 0.08
    assert sfs[0] > 0.9 and sfs[(loads > 0.8) & sel].max() < 0.5
    assert np.corrcoef(loads[sel], sfs[sel])[0, 1] < -0.95
    band = sel & (loads > 0.2)
    err = sfs[band] - np.sqrt(1.0 - loads[band])  # rings of grid points slip together: steps of ~0.05
    assert np.max(np.abs(err)) < 0.12 and abs(np.mean(err)) < 0.05
    be.close()


def test_patch_force_on_the_object_is_minus_the_force_on_the_pads():
    be = _backend(object="cup", **QUIET)
    obs = _grasp(be, 2.0)
    obs = _lift(be, obs, 0.05, 40)
    gt = be.ground_truth()
    assert gt.held
    f_obj = np.array(gt.patch_force_on_object_n)
    f_pads = np.array(gt.patch_force_on_pads_n)
    assert np.allclose(f_pads.sum(axis=0), -f_obj, atol=1e-9)
    # held still: the pads carry the weight
    assert f_obj[2] == pytest.approx(gt.mass_kg * 9.81, rel=0.02)
    assert abs(f_obj[0]) < 0.01 and abs(f_obj[1]) < 0.01
    # the emitted frames (sensor frame, force on the sensor) rotated to the world match the pad forces
    be.step(1 / 240)  # stay in step with the frame
    be.read_advances = "none"
    obs = be.read()
    R_tcp = be.tcp.rot
    for k in range(2):
        fw = R_tcp @ _R_PAD_G[k] @ obs.tactile[k]["3D_ResultantForce"][0]
        assert np.allclose(fw, np.array(be.ground_truth().patch_force_on_pads_n[k]), atol=2e-3)
        # pressing gives negative z in the sensor frame
        assert obs.tactile[k]["3D_ResultantForce"][0, 2] < -1.0
    be.close()


def _run(seed: int) -> tuple[np.ndarray, tuple]:
    be = _backend(object="kiwifruit", seed=seed, sensor_noise_n=0.003, update_arm_ik=False)
    obs = _grasp(be, 1.0)
    obs = _lift(be, obs, 0.03, 10)
    out = np.stack([f["3D_Forces"] for f in obs.tactile]), be.ground_truth()
    be.close()
    return out


def test_a_seed_reproduces_a_run():
    f1, g1 = _run(3)
    f2, g2 = _run(3)
    f3, _ = _run(4)
    assert np.array_equal(f1, f2) and g1 == g2
    assert not np.array_equal(f1, f3)
    # the noise is the configured size: compare against the noise-free field of the same run
    assert 0.002 < np.std(f1 - f3) / np.sqrt(2) < 0.004


def test_arm_follows_ur_rtde_motions():
    be = _backend(object="cup", update_arm_ik=False)
    obs = be.read()
    p0 = np.array(obs.arm.tcp_pose)
    target = p0.copy()
    target[0] += 0.2
    be.write(Command(arm=ArmMotion("moveL", tuple(target), speed=0.5, acceleration=2.0)))
    speeds = []
    for _ in range(30):
        obs = be.read()
        speeds.append(np.linalg.norm(obs.arm.tcp_speed[:3]))
    assert np.allclose(obs.arm.tcp_pose, target, atol=1e-6) and max(speeds) <= 0.5 + 1e-9
    # speedL: 3 m/s at 3 m/s^2 (the shake scenario), then stop
    be.write(Command(arm=ArmMotion("speedL", (0.0, 3.0, 0.0, 0.0, 0.0, 0.0), acceleration=3.0)))
    for _ in range(32):
        obs = be.read()
    assert obs.arm.tcp_speed[1] == pytest.approx(3.0, abs=1e-6)
    be.write(Command(arm=ArmMotion("stop", acceleration=3.0)))
    for _ in range(32):
        obs = be.read()
    assert np.allclose(obs.arm.tcp_speed, 0.0)
    # servoL converges on its target
    goal = np.array(obs.arm.tcp_pose)
    goal[2] += 0.05
    be.write(Command(arm=ArmMotion("servoL", tuple(goal), speed=0.0, acceleration=2.0, lookahead_time=0.1)))
    for _ in range(60):
        obs = be.read()
    assert np.allclose(obs.arm.tcp_pose[:3], goal[:3], atol=1e-3)
    be.close()


def test_ur5e_urdf_and_the_rig_kinematics_match_the_official_dh_and_ik_reaches_the_tcp():
    """The URDF pybullet loads, the rig's forward kinematics and the DH parameters Universal Robots
    publishes give the same flange pose; the inverse kinematics returns the angles it was given; the
    displayed arm puts the pads' centre at the TCP the observation reports."""
    d = [0.1625, 0, 0, 0.1333, 0.0997, 0.0996]
    a = [0, -0.425, -0.3922, 0, 0, 0]
    alpha = [np.pi / 2, 0, 0, np.pi / 2, -np.pi / 2, 0]
    cid = pb.connect(pb.DIRECT)
    try:
        arm = pb.loadURDF(str(urdf_path("ur5e.urdf")), useFixedBase=True, physicsClientId=cid)
        rng = np.random.default_rng(1)
        for _ in range(20):
            q = rng.uniform(-np.pi, np.pi, 6)
            T = np.eye(4)
            for i in range(6):
                ct, st, ca, sa = np.cos(q[i]), np.sin(q[i]), np.cos(alpha[i]), np.sin(alpha[i])
                T = T @ np.array(
                    [
                        [ct, -st * ca, st * sa, a[i] * ct],
                        [st, ct * ca, -ct * sa, a[i] * st],
                        [0, sa, ca, d[i]],
                        [0, 0, 0, 1],
                    ]
                )
            for j in range(6):
                pb.resetJointState(arm, j, q[j], physicsClientId=cid)
            s = pb.getLinkState(arm, 6, computeForwardKinematics=True, physicsClientId=cid)
            R = np.array(pb.getMatrixFromQuaternion(s[5], physicsClientId=cid)).reshape(3, 3)
            assert np.allclose(s[4], T[:3, 3], atol=1e-9) and np.allclose(R, T[:3, :3], atol=1e-9)
            np.testing.assert_allclose(flange_transform(q), T, atol=1e-12)
            back = inverse_kinematics(T, q + 0.01)
            assert back is not None and np.allclose(flange_transform(back), T, atol=1e-9)
            assert np.max(np.abs(back - q)) < 1e-6 or abs(q[2]) < 0.05  # near the elbow's singularity
        masses = [pb.getDynamicsInfo(arm, j, physicsClientId=cid)[0] for j in range(6)]
        assert masses == pytest.approx([3.761, 8.058, 2.846, 1.37, 1.3, 0.365])
    finally:
        pb.disconnect(physicsClientId=cid)
    be = _backend(object="cup")
    obs = be.read()
    pos, R = be.world.tool0_pose()
    tcp = pos + R[:, 2] * 0.15
    assert np.allclose(tcp, obs.arm.tcp_pose[:3], atol=1e-9)
    be.close()


@pytest.mark.parametrize("kernel", ["numba", "numpy"])
@pytest.mark.parametrize("noise", [(0.002, 0.001), (0.002, 0.0), (0.0, 0.001)])
def test_a_frame_is_the_noise_free_field_plus_one_normal_draw_per_array(kernel, noise):
    """The twin draws a frame's noise in one call; the frame is what a Generator.normal call per
    array (each pad's forces, then its displacements) added to the patch's arrays gives, put on the
    sensor's grid, bit for bit."""
    sf, sd = noise
    be = _backend(object="cup", tactile_kernel=kernel, sensor_noise_n=sf, displacement_noise_mm=sd,
                  update_arm_ik=False)  # fmt: skip
    _grasp(be, be.spec.contact_threshold_n, extra_counts=2)
    clean = be.patch.sensor_arrays()
    assert any(np.abs(f).sum() > 0 for f, _, _ in clean), "no contact to test on"
    ref_rng = np.random.Generator(np.random.PCG64())
    ref_rng.bit_generator.state = be._rng.bit_generator.state
    be._emit_frame()
    for frame, (force, disp, normals) in zip(be._frames, clean, strict=True):
        if sf > 0:
            force = force + ref_rng.normal(0.0, sf, size=force.shape)
        if sd > 0:
            disp = disp + ref_rng.normal(0.0, sd, size=disp.shape)
        moment = np.cross(be.patch.ref_mm + disp, force).sum(axis=0, keepdims=True)
        # what the sensor reports: the field on its grid, the resultants at float32 precision
        want = at_sensor_precision({
            "3D_Forces": force, "3D_Displacements": disp, "3D_Normals": normals,
            "3D_Positions": be.patch.ref_mm + disp, "3D_ResultantForce": force.sum(axis=0, keepdims=True),
        })  # fmt: skip
        for key, value in want.items():
            np.testing.assert_array_equal(frame[key], value, err_msg=key)
        np.testing.assert_allclose(frame["3D_ResultantMoment"], moment, rtol=1e-6, atol=1e-9)
    # the stream moves on by exactly those draws
    assert be._rng.bit_generator.state == ref_rng.bit_generator.state
    be.close()


def test_the_scene_arm_follows_the_tcp_and_ik_runs_only_when_it_moves(monkeypatch):
    be = _backend(object="cup")
    calls = []
    ik = be.world.set_arm
    monkeypatch.setattr(be.world, "set_arm", lambda *a: calls.append(1) or ik(*a))
    obs = be.read()
    q0 = obs.arm.q
    for _ in range(5):  # at rest: the joints keep their angles, no IK
        obs = be.read()
    assert calls == [] and obs.arm.q == q0
    be.write(Command(gripper=GripperRequest(POS=100, SPE=255, FOR=0)))
    obs = be.read()  # the opening moves the displayed fingers, not the arm
    assert calls == [] and obs.arm.q == q0
    finger = pb.getJointState(be.world.gripper, 0, physicsClientId=be.world.cid)[0]
    assert finger == pytest.approx(be.servo.width_mm * 5e-4)
    pose = list(obs.arm.tcp_pose)
    pose[2] += 0.05
    be.write(Command(arm=ArmMotion("moveL", tuple(pose), speed=0.5, acceleration=2.0)))
    for _ in range(20):
        obs = be.read()
    assert len(calls) >= 5 and obs.arm.q != q0
    n = len(calls)
    for _ in range(3):
        obs = be.read()
    assert len(calls) == n  # arrived: no more IK
    pos, R = be.world.tool0_pose()
    assert np.allclose(pos + R[:, 2] * 0.15, obs.arm.tcp_pose[:3], atol=1e-3)
    be.close()


def test_a_drive_at_rest_says_so_and_its_update_then_changes_nothing():
    """The twin skips the TCP's and the servo's update while they report rest; that is sound only if
    an update then would change nothing."""
    from twin.sim.kinematics import GripperServo, TcpTrajectory

    tcp = TcpTrajectory((0.4, 0.0, 0.2, np.pi, 0.0, 0.0))
    assert tcp.at_rest
    tcp.move_l((0.45, 0.0, 0.25, np.pi, 0.0, 0.0), 0.5, 2.0)
    assert not tcp.at_rest
    for _ in range(2000):
        if tcp.at_rest:
            break
        tcp.update(1 / 240)
    assert tcp.at_rest and tcp.mode == "idle"
    before = (tcp.pos.copy(), tcp.rot.copy(), tcp.lin_vel.copy(), tcp.ang_vel.copy(), tcp.lin_acc.copy())
    tcp.update(1 / 240)
    for a, b in zip(before, (tcp.pos, tcp.rot, tcp.lin_vel, tcp.ang_vel, tcp.lin_acc), strict=True):
        np.testing.assert_array_equal(a, b)
    for command in (lambda: tcp.speed_l((0.0, 0.1, 0.0, 0.0, 0.0, 0.0), 1.0, 0.1), lambda: tcp.stop(1.0),
                    lambda: tcp.servo_l((0.4, 0.0, 0.2, np.pi, 0.0, 0.0), 0.1, 1.0, 0.1)):  # fmt: skip
        command()
        assert not tcp.at_rest
    servo = GripperServo(width_mm=80.0, target_mm=80.0, active=True)
    servo.request(width_mm_to_position(40.0), 255, 0)
    assert not servo.settled
    for _ in range(2000):
        if servo.settled:
            break
        servo.update(1 / 240, 0.0)
    assert servo.settled and servo.velocity_mm_s == 0.0 and servo.obj == 3
    state = (servo.width_mm, servo.velocity_mm_s, servo.obj)
    servo.update(1 / 240, 0.0)
    assert (servo.width_mm, servo.velocity_mm_s, servo.obj) == state
    servo.request(width_mm_to_position(60.0), 255, 0)
    assert not servo.settled


def test_a_constant_schedule_set_mid_run_takes_effect_at_once():
    be = _backend(object="cup", update_arm_ik=False)
    be.read()
    be.set_schedules(mu=0.3, mass_kg=0.05)
    assert be._cur_mu == 0.3 and be.world.mass_kg == 0.05
    be.read()
    truth = be.ground_truth()
    assert truth.mu == 0.3 and truth.mass_kg == 0.05
    be.set_schedules(mu={"schedule": [[0.0, 0.3], [be.time_s + 1.0, 0.6]]})
    for _ in range(40):
        be.read()
    assert be.ground_truth().mu == 0.6
    be.close()
