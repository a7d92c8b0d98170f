"""The twin's compiled steps through PyBullet's C API (twin.sim.direct) against its Python API path."""

from __future__ import annotations

from typing import Any

import numpy as np
import pybullet as pb
import pytest

from twin.backend import ArmMotion, Command, GripperRequest, make_backend
from twin.sim import direct
from twin.sim.backend import SimBackend
from twin.sim.world import SimWorld

pytestmark = pytest.mark.skipif(
    direct.c_api() is None, reason="PyBullet's C API is not reachable on this platform"
)


def _scenario(obj: str, use_direct: bool, force_reg: int) -> tuple[list[Any], int]:
    """Reach, squeeze, lift, hold (by reads and by step()), open count by count until the object
    drops, and wait; a snapshot of everything the twin reports after every read."""
    be = make_backend("sim")
    assert isinstance(be, SimBackend)
    be.configure({"object": obj, "seed": 3, "direct_steps": use_direct})
    be.activate()
    ran = 0
    if use_direct:
        assert be._direct is not None
        run = direct.run_steps

        def counted(*a: Any) -> Any:
            nonlocal ran
            res = run(*a)
            ran += int(res[1])
            return res

        direct.run_steps = counted
    rec: list[Any] = []

    def snap() -> None:
        obs = be.read()
        w = be.world
        state = (pb.getBasePositionAndOrientation(w.object, physicsClientId=w.cid),
                 pb.getBaseVelocity(w.object, physicsClientId=w.cid))  # fmt: skip
        frames = [{k: np.array(v, copy=True) if isinstance(v, np.ndarray) else v for k, v in f.items()}
                  for f in obs.tactile]  # fmt: skip
        rec.append((obs.time_s, state, frames, obs.gripper, obs.arm, be.ground_truth()))

    try:
        snap()
        pos = be.read().gripper.POS
        while min(be.ground_truth().normal_force_n) <= be.spec.contact_threshold_n and be.time_s < 10:
            pos += 1
            be.write(Command(gripper=GripperRequest(POS=pos, SPE=0, FOR=force_reg)))
            snap()
        be.write(Command(gripper=GripperRequest(POS=pos + 3, SPE=0, FOR=force_reg)))
        for _ in range(10):
            snap()
        pose = list(be.read().arm.tcp_pose)
        pose[2] += 0.08
        be.write(Command(arm=ArmMotion("moveL", tuple(pose), speed=0.25, acceleration=1.2)))
        for _ in range(40):
            snap()
        be.step(0.4)
        snap()
        for _ in range(15):
            pos -= 1
            be.write(Command(gripper=GripperRequest(POS=pos, SPE=0, FOR=force_reg)))
            for _ in range(3):
                snap()
        for _ in range(20):
            snap()
    finally:
        if use_direct:
            direct.run_steps = run
        be.close()
    return rec, ran


def _equal(a: Any, b: Any) -> bool:
    if isinstance(a, dict):
        return a.keys() == b.keys() and all(_equal(a[k], b[k]) for k in a)
    if isinstance(a, list | tuple):
        return len(a) == len(b) and all(_equal(x, y) for x, y in zip(a, b, strict=True))
    if isinstance(a, np.ndarray):
        return bool(np.array_equal(a, b))
    return bool(a == b)


@pytest.mark.parametrize(("obj", "force_reg"), [("cup", 0), ("kiwifruit", 0), ("plastic_chips", 0)])
def test_the_compiled_steps_give_the_python_api_path_bit_for_bit(obj: str, force_reg: int) -> None:
    """Positions, velocities, frames, gripper and arm state and the ground truth after every read,
    through reach (on the table), squeeze, lift, hold, opening and the drop."""
    fast, ran = _scenario(obj, True, force_reg)
    slow, _ = _scenario(obj, False, force_reg)
    assert len(fast) == len(slow)
    for k, (x, y) in enumerate(zip(fast, slow, strict=True)):
        assert _equal(x, y), f"read {k} (t = {y[0]:.4f} s) differs"
    steps = round(slow[-1][0] * 240)
    assert ran > 0.8 * steps, f"only {ran} of {steps} steps ran compiled"
    assert slow[-1][5].dropped  # the run did reach the drop


def test_the_handle_is_checked_against_the_python_api(monkeypatch: pytest.MonkeyPatch) -> None:
    from twin.objects import get_object

    w = SimWorld(get_object("cup"), physics_hz=240.0)
    try:
        assert direct.client_handle(w.cid, w.object) is not None
        assert direct.client_handle(w.cid + 1, w.object) is None  # no such connection
        assert direct.client_handle(-1, w.object) is None
        monkeypatch.setattr(direct, "API_VERSION", direct.API_VERSION + 1)
        assert direct.client_handle(w.cid, w.object) is None  # headers of another pybullet
    finally:
        w.close()
    assert direct.client_handle(w.cid, 0) is None  # disconnected


def test_without_the_c_api_the_twin_steps_through_python(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setattr(direct, "client_handle", lambda *a: None)
    be = make_backend("sim")
    be.configure({"object": "cup"})
    assert isinstance(be, SimBackend) and be._direct is None
    be.activate()
    be.read()  # the frame made at activation
    assert be.read().time_s == pytest.approx(1 / 30)
    be.close()


def test_the_elf_reader_refuses_what_is_not_an_elf64_file(tmp_path: Any) -> None:
    p = tmp_path / "x.so"
    p.write_bytes(b"MZ" + bytes(200))
    assert direct._elf_symbols(str(p), {b"sPhysicsClients1"}) == {}
    assert direct._elf_symbols(pb.__file__, {b"no_such_symbol_here"}) == {}
    assert b"b3GetNumBodies" in direct._elf_symbols(pb.__file__, {b"b3GetNumBodies"})


def test_the_compiled_servo_update_is_the_servo_s() -> None:
    """Every branch of GripperServo.update (moving either way, arriving, stalled at the force limit
    and yielding past it) on random states."""
    from twin.sim.kinematics import GripperServo

    rng = np.random.default_rng(0)
    seen = set()
    for _ in range(3000):
        s = GripperServo(width_mm=float(rng.uniform(0, 85)), active=True)
        s.request(int(rng.integers(0, 256)), int(rng.integers(0, 256)), int(rng.integers(0, 256)))
        if rng.random() < 0.2:
            s.target_mm = s.width_mm + float(rng.choice([0.0, 5e-10, -5e-10]))
        grip = float(rng.choice([0.0, s.force_limit_n, 1.01 * s.force_limit_n, 1.5 * s.force_limit_n]))
        a = s.state()
        direct._servo_update(a, 1 / 240, grip)
        s.update(1 / 240, grip)
        assert np.array_equal(a, s.state())
        seen.add(s.obj)
    assert seen == {0, 2, 3}


def test_the_compiled_tcp_update_is_the_trajectory_s() -> None:
    """A moveL that only translates, step by step to rest, from rest and from a moving start."""
    from twin.sim.kinematics import TcpTrajectory

    rng = np.random.default_rng(1)
    for _ in range(40):
        start = (0.4, 0.0, 0.2, np.pi, 0.0, 0.0)
        py, cc = TcpTrajectory(start), TcpTrajectory(start)
        moving_start = rng.random() < 0.5
        for tcp in (py, cc):
            if moving_start:
                tcp.speed_l((0.05, 0.0, 0.0, 0.0, 0.0, 0.0), 1.0, 0.0)
                for _ in range(10):
                    tcp.update(1 / 240)
        target = np.array(start) + np.r_[rng.uniform(-0.1, 0.1, 3), 0.0, 0.0, 0.0]
        speed, acc = float(rng.uniform(0.05, 1.0)), float(rng.uniform(0.5, 3.0))
        py.move_l(tuple(target), speed, acc)
        cc.move_l(tuple(target), speed, acc)
        for _ in range(2000):
            m = cc.motion()
            assert m is not None
            if m[0] == 0.0:
                break
            arrays = (cc.pos.copy(), cc.lin_vel.copy(), cc.ang_vel.copy(), cc.lin_acc.copy())
            direct._tcp_update(m, *arrays, 1 / 240)
            cc.load_motion(m, *arrays)
            py.update(1 / 240)
            for a, b in zip((cc.pos, cc.rot, cc.lin_vel, cc.ang_vel, cc.lin_acc),
                            (py.pos, py.rot, py.lin_vel, py.ang_vel, py.lin_acc), strict=True):  # fmt: skip
                assert np.array_equal(a, b)
            assert (cc.mode, cc.at_rest) == (py.mode, py.at_rest)
        assert py.at_rest and cc.at_rest
    turning = TcpTrajectory((0.4, 0.0, 0.2, np.pi, 0.0, 0.0))
    turning.move_l((0.4, 0.0, 0.2, np.pi, 0.0, 0.3), 0.5, 1.0)
    assert turning.motion() is None  # left to TcpTrajectory.update
