"""The task sequencer: walks a scenario's steps, requests phases from the grasp controller and
issues the arm's moves. It reads only what a real rig reports (controller output, arm state).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from controllers import ControllerOutput, GraspController, Phase, PhaseError
from twin.backend import ArmMotion, ArmState
from twin.scenario import ArmMove, Scenario, Step

__all__ = ["ARM_DONE_POS_TOL_M", "ARM_DONE_SPEED_TOL_M_S", "RESUME_TICKS", "RESUME_TRIES", "Sequencer",
           "SequencerTick"]  # fmt: skip

ARM_DONE_POS_TOL_M = 0.001
ARM_DONE_SPEED_TOL_M_S = 0.002
#: a move found at rest short of its target this many ticks in a row (a safety stop of the rig's
#: interlock interrupted it) is sent again, at most RESUME_TRIES times a move
RESUME_TICKS = 15
RESUME_TRIES = 3


@dataclass(frozen=True, slots=True)
class SequencerTick:
    arm: ArmMotion | None
    step_index: int
    finished: bool
    events: tuple[str, ...]


class Sequencer:
    """One scenario, one grasp. Call :meth:`tick` once per control tick after the controller."""

    def __init__(self, scenario: Scenario, controller: GraspController) -> None:
        self.scenario = scenario
        self.controller = controller
        self.index = -1
        self.step_started_s = 0.0
        self.finished = False
        self.start_pose: tuple[float, ...] | None = None
        self._moves: list[ArmMove] = []
        self._target: np.ndarray | None = None
        self._move: ArmMotion | None = None  # the move under way (sent again if a stop cut it short)
        self._rest_ticks = 0
        self._tries = 0
        self.release_started_s: float | None = None
        self._timed_out = False
        #: a reach that failed: the grasp is released, and the scenario ends once the release is commanded
        #: open (the runner writes that tick's command before it stops)
        self.aborting = False

    @property
    def step(self) -> Step | None:
        return self.scenario.steps[self.index] if 0 <= self.index < len(self.scenario.steps) else None

    def begin(self, t_s: float, arm: ArmState, width_mm: float) -> list[str]:
        self.start_pose = tuple(arm.tcp_pose)
        self.controller.start(width_mm)
        return self._enter(0, t_s)

    def _enter(self, index: int, t_s: float) -> list[str]:
        events: list[str] = []
        self.index = index
        self.step_started_s = t_s
        if index >= len(self.scenario.steps):
            self.finished = True
            events.append("scenario_done")
            return events
        step = self.scenario.steps[index]
        events.append(f"step:{index}:{step.phase.value}")
        if step.phase not in (Phase.REACH, Phase.LOAD) and self.controller.phase is not step.phase:
            prev = self.scenario.steps[index - 1] if index > 0 else None
            forced = prev is not None and prev.phase is Phase.LOAD and self._timed_out
            try:
                self.controller.request(step.phase, force=forced)
            except PhaseError as e:
                events.append(f"request_refused:{e}")
        if step.phase is Phase.RELEASE and self.release_started_s is None:
            self.release_started_s = t_s
        self._moves = list(step.moves)
        self._target = None
        self._timed_out = False
        return events

    def _next_move(self) -> ArmMotion | None:
        if not self._moves or self.start_pose is None:
            return None
        mv = self._moves.pop(0)
        pose = np.array(self.start_pose, dtype=float)
        pose[:3] += mv.offset_m
        self._target = pose
        self._move = ArmMotion("moveL", tuple(pose.tolist()), speed=mv.speed, acceleration=mv.acceleration)
        self._rest_ticks = self._tries = 0
        return self._move

    def _resume(self, arm: ArmState, events: list[str]) -> ArmMotion | None:
        """The move under way again, when the arm has rested short of its target for RESUME_TICKS ticks
        (the rig's interlock stopped it and has let it go since; on the twin a move never stops short)."""
        if self._target is None or self._move is None or self._arm_at_target(arm):
            self._rest_ticks = 0
            return None
        at_rest = float(np.linalg.norm(np.asarray(arm.tcp_speed[:3]))) < ARM_DONE_SPEED_TOL_M_S
        self._rest_ticks = self._rest_ticks + 1 if at_rest else 0
        if self._rest_ticks < RESUME_TICKS or self._tries >= RESUME_TRIES:
            return None
        self._rest_ticks = 0
        self._tries += 1
        events.append(f"move_resumed:{self._tries}")
        return self._move

    def _arm_at_target(self, arm: ArmState) -> bool:
        if self._target is None:
            return True
        err = np.linalg.norm(np.asarray(arm.tcp_pose[:3]) - self._target[:3])
        speed = np.linalg.norm(np.asarray(arm.tcp_speed[:3]))
        return bool(err < ARM_DONE_POS_TOL_M and speed < ARM_DONE_SPEED_TOL_M_S)

    def tick(self, t_s: float, out: ControllerOutput, arm: ArmState) -> SequencerTick:
        events: list[str] = []
        if self.finished or self.step is None:
            return SequencerTick(None, self.index, True, ())
        if self.aborting:
            if out.phase is Phase.RELEASE and out.command.width_mm >= self.controller.config.release_width_mm:
                self.finished = True
                events.append("reach_failed_released")
            return SequencerTick(None, self.index, self.finished, tuple(events))
        step = self.step
        cmd: ArmMotion | None = None
        if self._target is None or self._arm_at_target(arm):
            cmd = self._next_move()
        else:
            cmd = self._resume(arm, events)
        elapsed = t_s - self.step_started_s
        done = {
            "contact": out.phase is not Phase.REACH,
            "load_done": out.load_done,
            "arm_done": cmd is None and not self._moves and self._arm_at_target(arm),
            "duration": step.duration_s is not None and elapsed >= step.duration_s,
            "unloaded": "unloaded" in out.events,
        }[step.until]
        if step.until != "duration" and step.duration_s is not None:
            done = done and elapsed >= step.duration_s  # a minimum dwell on top of the condition
        if not done and step.timeout_s is not None and elapsed >= step.timeout_s:
            events.append(f"step_timeout:{self.index}:{step.phase.value}")
            done = True
            self._timed_out = True
        if step.phase is Phase.REACH and (
            "reach_failed" in out.events or (done and out.phase is Phase.REACH)
        ):
            # closed fully or timed out without touching anything: open, then end the scenario
            events.append("reach_failed_abort")
            self.controller.request(Phase.RELEASE)
            self.release_started_s = t_s
            self.aborting = True
            return SequencerTick(None, self.index, False, tuple(events))
        if done and not self.finished:
            events += self._enter(self.index + 1, t_s)
            if cmd is None:
                cmd = self._next_move()
        return SequencerTick(cmd, self.index, self.finished, tuple(events))
