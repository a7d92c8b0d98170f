"""The rig's limits as pure functions (twin.real.limits), without sockets: the force cap and the
POS step of the gripper, the arm's speed, acceleration, workspace and servo-step bounds, the refusal
of non-finite arguments, speedL's angular bound and the cone of tool orientations."""

from __future__ import annotations

import math

import pytest
from scipy.spatial.transform import Rotation

from controllers.robotiq_units import force_to_register
from twin.backend import ArmMotion
from twin.real.limits import inside_workspace, limit_arm, limit_gripper, tool_tilt_deg
from twin.real.rig_config import RigConfig

RIG_CONFIG = {
    "robot_ip": "127.0.0.1",
    "tactile": {
        "sensors": [{"SN": "L", "port": 9988, "side": "left"}, {"SN": "R", "port": 9989, "side": "right"}]
    },
    "limits": {
        "max_speed_m_s": 0.25,
        "max_acc_m_s2": 1.2,
        "force_cap_n": 40.0,
        "max_gripper_step_counts": 20,
        "max_servo_step_m": 0.01,
        "max_speed_time_s": 0.5,
        "workspace": {"x_m": [0.2, 0.8], "y_m": [-0.5, 0.5], "z_m": [0.0, 0.6]},
    },
    "watchdog": {"stop_acc_m_s2": 2.0},
    "confirm_motion": True,
}
RIG = RigConfig.parse(RIG_CONFIG)
TCP = (0.5, 0.0, 0.3, 0.0, 3.14, 0.0)


def test_gripper_force_is_capped_and_pos_moves_a_bounded_step():
    cap = force_to_register(40.0)
    lim = limit_gripper(200, 10, 255, last_pos=100, rig=RIG)
    assert (lim.pos, lim.spe, lim.force) == (120, 10, cap) and lim.force_capped and lim.step_limited
    lim = limit_gripper(90, 10, cap, last_pos=100, rig=RIG)
    assert (lim.pos, lim.force) == (90, cap) and not lim.force_capped and not lim.step_limited
    assert limit_gripper(0, 0, 0, last_pos=100, rig=RIG).pos == 80  # opening is bounded too


def test_arm_speed_and_acceleration_are_clamped_and_a_stop_decelerates_enough():
    lim = limit_arm(
        ArmMotion("moveL", (0.5, 0.1, 0.3, 0, 3.14, 0), speed=3.0, acceleration=3.0), tcp_pose=TCP, rig=RIG
    )
    assert lim.refused is None and lim.clamped and (lim.speed, lim.acceleration) == (0.25, 1.2)
    lim = limit_arm(
        ArmMotion("moveL", (0.5, 0.1, 0.3, 0, 3.14, 0), speed=0.1, acceleration=0.5), tcp_pose=TCP, rig=RIG
    )
    assert not lim.clamped and (lim.speed, lim.acceleration) == (0.1, 0.5)
    assert limit_arm(ArmMotion("stop", (), acceleration=0.5), tcp_pose=TCP, rig=RIG).acceleration == 2.0


def test_speedl_is_scaled_to_the_speed_limit_and_its_time_bounded():
    lim = limit_arm(
        ArmMotion("speedL", (0.3, 0.4, 0.0, 0.0, 0.0, 0.1), acceleration=1.0, time=0.0), tcp_pose=TCP, rig=RIG
    )
    assert lim.refused is None and lim.clamped
    assert math.hypot(*lim.target[:3]) == pytest.approx(0.25) and lim.target[:2] == pytest.approx((0.15, 0.2))
    assert lim.target[3:] == (0.0, 0.0, 0.1) and lim.time == 0.5  # 0 (until the next command) is bounded
    outside = (0.9, 0.0, 0.3, 0.0, 3.14, 0.0)
    lim = limit_arm(ArmMotion("speedL", (0.01, 0, 0, 0, 0, 0), acceleration=1.0), tcp_pose=outside, rig=RIG)
    assert lim.refused is not None and "outside the workspace" in lim.refused


def test_targets_outside_the_workspace_and_long_servo_steps_are_refused():
    box = RIG.limits.workspace.box
    assert inside_workspace(TCP, box) and not inside_workspace((0.1, 0, 0.3), box)
    far = limit_arm(ArmMotion("moveL", (0.5, 0.6, 0.3, 0, 3.14, 0)), tcp_pose=TCP, rig=RIG)
    assert (
        far.refused
        == "moveL target (0.5, 0.6, 0.3) outside the workspace ((0.2, 0.8), (-0.5, 0.5), (0.0, 0.6))"
    )
    step = limit_arm(ArmMotion("servoL", (0.52, 0.0, 0.3, 0, 3.14, 0)), tcp_pose=TCP, rig=RIG)
    assert step.refused is not None and "0.0200 m > max_servo_step_m 0.01" in step.refused
    ok = limit_arm(ArmMotion("servoL", (0.505, 0.0, 0.3, 0, 3.14, 0), time=0.0), tcp_pose=TCP, rig=RIG)
    assert ok.refused is None and ok.time == 0.002


def test_non_finite_or_negative_speed_acceleration_and_time_are_refused():
    target = (0.5, 0.1, 0.3, 0, 3.14, 0)
    for kw in ({"speed": math.nan}, {"acceleration": math.nan}, {"time": math.inf}, {"speed": -0.1},
               {"acceleration": 0.0}, {"acceleration": -math.inf}):  # fmt: skip
        for kind in ("moveL", "servoL"):
            lim = limit_arm(ArmMotion(kind, target, **kw), tcp_pose=TCP, rig=RIG)
            assert lim.refused is not None, (kind, kw)
    lim = limit_arm(ArmMotion("speedL", (0.01, 0, 0, 0, 0, 0), acceleration=math.nan), tcp_pose=TCP, rig=RIG)
    assert lim.refused is not None and "non-finite" in lim.refused

    class Duck:  # what a caller that bypasses ArmMotion's own check could hand over
        kind, target, speed, acceleration, time = "speedL", (math.nan, 0, 0, 0, 0, 0), 0.1, 1.0, 0.0

    assert limit_arm(Duck(), tcp_pose=TCP, rig=RIG).refused is not None
    stop = limit_arm(ArmMotion("stop", (), acceleration=math.nan), tcp_pose=TCP, rig=RIG)
    assert stop.refused is None and stop.acceleration == 2.0  # a stop always goes out, decelerating enough


def test_speedl_angular_part_is_scaled_to_the_angular_limit():
    lim = limit_arm(
        ArmMotion("speedL", (0.0, 0.0, 0.0, 3.0, 0.0, 4.0), acceleration=1.0), tcp_pose=TCP, rig=RIG
    )
    assert lim.refused is None and lim.clamped
    assert math.hypot(*lim.target[3:]) == pytest.approx(RIG.limits.max_angular_speed_rad_s)
    assert lim.target[3:] == pytest.approx((0.6, 0.0, 0.8))  # the direction is kept
    slow = limit_arm(
        ArmMotion("speedL", (0.0, 0.0, 0.0, 0.1, 0.0, 0.0), acceleration=1.0), tcp_pose=TCP, rig=RIG
    )
    assert not slow.clamped and slow.target[3:] == (0.1, 0.0, 0.0)


def test_orientations_outside_the_cone_around_the_nominal_tool_axis_are_refused():
    assert tool_tilt_deg((math.pi, 0, 0), (0, math.pi, 0)) == pytest.approx(0.0, abs=1e-6)  # both down
    tilted = Rotation.from_rotvec((math.pi, 0, 0)) * Rotation.from_euler("x", 40, degrees=True)
    assert tool_tilt_deg(tilted.as_rotvec(), (math.pi, 0, 0)) == pytest.approx(40.0)
    twisted = Rotation.from_rotvec((math.pi, 0, 0)) * Rotation.from_euler("z", 90, degrees=True)
    for kind in ("moveL", "servoL"):
        pose = (0.505, 0.0, 0.3)
        far = limit_arm(ArmMotion(kind, (*pose, *tilted.as_rotvec())), tcp_pose=TCP, rig=RIG)
        assert far.refused is not None and "40.0 deg off nominal (max 30.0)" in far.refused
        turn = limit_arm(ArmMotion(kind, (*pose, *twisted.as_rotvec())), tcp_pose=TCP, rig=RIG)
        assert turn.refused is None  # a turn about the tool axis is not a tilt
    lim = limit_arm(
        ArmMotion("speedL", (0.01, 0, 0, 0, 0, 0)), tcp_pose=(0.5, 0, 0.3, *tilted.as_rotvec()), rig=RIG
    )
    assert lim.refused is not None and "tool axis" in lim.refused
    wide = RigConfig.parse({**RIG_CONFIG, "limits": {"orientation": {"max_tilt_deg": 45}}})
    assert (
        limit_arm(ArmMotion("moveL", (0.5, 0, 0.3, *tilted.as_rotvec())), tcp_pose=TCP, rig=wide).refused
        is None
    )


def test_servol_lookahead_and_gain_outside_urs_ranges_are_refused():
    pose = (0.505, 0.0, 0.3, 0, 3.14, 0)
    for kw in ({"lookahead_time": 0.01}, {"lookahead_time": math.nan}, {"gain": 5000.0}, {"gain": math.inf}):
        lim = limit_arm(ArmMotion("servoL", pose, **kw), tcp_pose=TCP, rig=RIG)
        assert lim.refused is not None and "UR's ranges" in lim.refused, kw
