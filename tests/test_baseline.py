"""The fixed-force baseline: the same phases, the grip force regulated to a set point."""

from __future__ import annotations

import pytest
from frames import uniform_grip

from controllers import ConfigError, GraspConfig, Phase, grasp_contact
from controllers.baseline import FixedForceConfig, FixedForceController


def grip(fn, ft=0.0):
    return grasp_contact([uniform_grip(fn, ft), uniform_grip(fn, ft)])


def test_force_loop_closes_below_and_opens_above_the_set_point_ignoring_cf():
    c = FixedForceController(
        GraspConfig(contact_threshold_n=0.5, min_load_ticks=1),
        FixedForceConfig(force_set_n=4.0, gain_mm_per_n=0.2),
    )
    c.start(40.0)
    c.step(grip(1.0), 0.5, 40.0)
    assert c.phase is Phase.LOAD
    out = c.step(grip(2.0, 0.9), 0.5, c.width_cmd_mm)  # cf would say "near slip": irrelevant here
    assert out.dx_mm == pytest.approx(0.2 * 2.0)
    out = c.step(grip(6.0, 0.0), 0.5, c.width_cmd_mm)
    assert out.dx_mm == pytest.approx(-0.4)
    out = c.step(grip(4.1, 0.0), 0.5, c.width_cmd_mm)  # inside the tolerance: hold, load ends
    assert out.dx_mm == 0.0 and out.load_done


def test_scripted_plant_settles_at_the_set_force():
    c = FixedForceController(GraspConfig(contact_threshold_n=0.3), FixedForceConfig(force_set_n=3.0))
    width = 45.0
    c.start(width)
    for _ in range(200):
        fn = max(0.0, 2.0 * (40.0 - width))
        out = c.step(grip(fn, 0.2), 0.5, width)
        width = out.command.width_mm
    assert 2.0 * (40.0 - width) == pytest.approx(3.0, abs=0.25)


def test_set_point_must_sit_below_the_force_cap():
    with pytest.raises(ConfigError, match="force_set_n"):
        FixedForceController(GraspConfig(force_cap_n=5.0), FixedForceConfig(force_set_n=6.0))
    with pytest.raises(ConfigError, match="gain_mm_per_n"):
        FixedForceConfig(gain_mm_per_n=0)
