"""The runner loop on a scripted test backend: lifecycle, stale and corrupt frames, commands,
the summary's fields. (End-to-end scenario outcomes on the twin are in test_scenarios_e2e.py.)"""

from __future__ import annotations

import math
import queue

import numpy as np
import pytest
from frames import uniform_grip

from controllers import robotiq_units as ru
from twin.backend import ArmState, BackendBase, Command, GripperState, LifecycleState, Observation
from twin.errors import BackendStateError
from twin.runner import Runner
from twin.scenario import parse_scenario

SCENARIO = {
    "name": "scripted",
    "object": "cup",
    "duration_s": 6.0,
    "steps": [
        {"phase": "reach", "timeout_s": 3},
        {"phase": "load", "timeout_s": 1},
        {"phase": "lift", "arm": {"moves": [{"to": [0, 0, 0.05], "speed": 0.1, "acceleration": 1.0}]}},
        {"phase": "hold", "duration_s": 1.0},
        {"phase": "release", "duration_s": 0.5},
    ],
}

SUMMARY_FIELDS = {
    "scenario", "backend", "estimator", "controller", "seed", "held", "dropped", "max_slip_mm",
    "mu_true_final", "mu_hat_final", "mu_abs_err_median", "grip_ratio_median", "peak_normal_force_n",
    "control_rate_hz", "sim_time_s", "wall_time_s", "real_time_factor",
}  # fmt: skip


class ScriptedRig(BackendBase):
    """A test double: the grip force follows the commanded width into a compliant object, the
    tangential load follows the arm's height (the weight transfers as it lifts)."""

    def __init__(self, *, corrupt_ticks=(), stale_ticks=(), empty=False) -> None:
        super().__init__(name="scripted")
        self.empty = empty  # nothing between the fingers: the reach fails
        self.t = 0.0
        self.width = 80.0
        self.z = 0.3
        self.target_z = 0.3
        self.index = 0
        self.corrupt_ticks = set(corrupt_ticks)
        self.stale_ticks = set(stale_ticks)
        self.writes: list[Command] = []
        self.tick = 0

    def _on_read(self) -> Observation:
        fn = 0.0 if self.empty else max(0.0, 2.0 * (40.0 - self.width))
        load = min(1.0, (self.z - 0.3) / 0.003) * 0.4
        ft = min(load / 2, 0.8 * fn)
        stale = self.tick in self.stale_ticks
        if not stale:
            self.index += 1
        frames = []
        for sn in ("L", "R"):
            f, n = uniform_grip(fn, ft) if fn > 0 else (np.zeros((400, 3)), np.tile([0, 0, 1.0], (400, 1)))
            if self.tick in self.corrupt_ticks:
                f[5, 2] = np.nan
            frames.append({"SN": sn, "index": self.index, "3D_Forces": f, "3D_Normals": n})
        pose = (0.5, 0.0, self.z, 0.0, 3.14, 0.0)
        return Observation(
            self.t,
            tuple(frames),
            GripperState(ru.width_mm_to_position(self.width), 0, 0, 3, 0, self.width),
            ArmState(pose, (0.0,) * 6, (0.0,) * 6),
            tactile_fresh=(not stale, not stale),
        )

    def _on_write(self, command: Command) -> None:
        self.writes.append(command)
        if command.gripper is not None:
            self.width = ru.position_to_width_mm(command.gripper.POS)
        if command.arm is not None and command.arm.kind == "moveL":
            self.target_z = command.arm.target[2]
        self.z += float(np.clip(self.target_z - self.z, -0.1 / 30, 0.1 / 30))
        self.t += 1 / 30
        self.tick += 1


def test_runner_walks_the_phases_and_writes_a_full_summary():
    rig = ScriptedRig()
    rig.configure()
    result = Runner(rig, parse_scenario(SCENARIO), seed=0).run()
    phases = [r["phase"] for r in result.rows]
    for p in ("reach", "lift", "hold", "release"):
        assert p in phases
    assert set(result.summary) >= SUMMARY_FIELDS
    s = result.summary
    assert s["held"] is None and s["dropped"] is None  # no ground truth on this backend
    assert s["control_rate_hz"] == pytest.approx(30.0, rel=0.01)
    assert s["peak_normal_force_n"] > 0
    assert rig.state is LifecycleState.INACTIVE  # the runner deactivates, the owner closes
    assert all(0 <= w.gripper.POS <= 255 for w in rig.writes)


def test_corrupt_and_stale_frames_hold_the_gripper_and_are_counted():
    rig = ScriptedRig(corrupt_ticks={40, 41}, stale_ticks={50, 51, 52, 53, 54})
    rig.configure()
    result = Runner(rig, parse_scenario(SCENARIO), seed=0, stale_frame_limit=3).run()
    assert result.summary["counters"]["invalid_frames"] == 2
    assert result.summary["counters"]["stale_ticks"] == 5
    for tick in (40, 41, 50, 51, 52, 53, 54):
        row = result.rows[tick]
        assert not row["fresh"] and row["dx_mm"] == 0.0 and "no_frame_hold" in row["events"]
        assert math.isnan(row["fn_n"])
    assert any("tactile_watchdog" in e for _, e in result.events)


def test_operator_commands_reach_the_loop():
    rig = ScriptedRig()
    rig.configure()
    q: queue.Queue = queue.Queue()
    q.put(("cf_target", 0.4))
    q.put(("bogus", 1))
    q.put(("cf_target", 7.0))  # invalid: refused, recorded, the loop goes on
    seen = []
    result = Runner(rig, parse_scenario(SCENARIO), commands=q, sinks=[seen.append]).run()
    assert seen and seen[-1].cf_target == pytest.approx(0.4)
    texts = [e for _, e in result.events]
    assert "command:cf_target=0.4" in texts
    assert "command_unknown:bogus" in texts
    assert any(t.startswith("command_refused:cf_target") for t in texts)
    q.put(("stop", None))
    rig2 = ScriptedRig()
    rig2.configure()
    short = Runner(rig2, parse_scenario(SCENARIO), commands=q).run()
    assert len(short.rows) <= 1


def test_a_failing_display_never_stops_the_loop():
    def broken(snapshot):
        raise RuntimeError("display crashed")

    rig = ScriptedRig()
    rig.configure()
    result = Runner(rig, parse_scenario(SCENARIO), sinks=[broken], duration_s=1.0).run()
    assert result.summary["counters"]["sink_errors"] == len(result.rows) == 30


def test_commands_are_refused_unless_active():
    rig = ScriptedRig()
    with pytest.raises(BackendStateError, match="write"):
        rig.write(Command())
    rig.configure()
    with pytest.raises(BackendStateError, match="needs active"):
        rig.write(Command())
    rig.activate()
    rig.write(Command())
    rig.close()
    assert rig.state is LifecycleState.FINALIZED
    with pytest.raises(BackendStateError):
        rig.read()


def test_a_failed_reach_opens_the_gripper_before_the_run_ends():
    """Nothing between the fingers: the reach times out, the sequencer asks for the release, and the run
    goes on (past its duration if need be) until the release is commanded fully open."""
    rig = ScriptedRig(empty=True)
    rig.configure()
    sc = parse_scenario({**SCENARIO, "duration_s": 2.5, "steps": [{"phase": "reach", "timeout_s": 2.0},
                                                                  *SCENARIO["steps"][1:]]})  # fmt: skip
    result = Runner(rig, sc, seed=0).run()
    assert rig.writes[-1].gripper is not None
    assert rig.writes[-1].gripper.POS == ru.width_mm_to_position(ru.STROKE_MM)  # the open command went out
    t_abort = next(t for t, e in result.events if e == "reach_failed_abort")
    opening = [r["width_cmd_mm"] for r in result.rows if r["t_s"] > t_abort]
    assert opening == sorted(opening) and opening[-1] == pytest.approx(ru.STROKE_MM)
    assert "reach_failed_released" in [e for _, e in result.events]
    assert result.rows[-1]["t_s"] > 2.5  # past the duration: the release was not cut short
