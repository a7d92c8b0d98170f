"""The rig's limits as pure functions (twin.real.limits), without sockets: the force cap and the
POS step of the gripper, the arm's speed, acceleration, workspace and servo-step bounds."""

from __future__ import annotations

import math

import pytest

from controllers.robotiq_units import force_to_register
from twin.backend import ArmMotion
from twin.real.limits import inside_workspace, limit_arm, limit_gripper
from twin.real.rig_config import RigConfig

RIG = RigConfig.parse(
    {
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
)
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
