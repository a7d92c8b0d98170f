"""A Gymnasium environment of the grasp on the twin: ``import twin.gym_env`` registers ``GentleGrasp-v0``.

    import gymnasium as gym, twin.gym_env
    env = gym.make("GentleGrasp-v0", suite="standard")
    obs, info = env.reset(seed=3)            # the same seed, the same trial
    obs, reward, terminated, truncated, info = env.step(env.action_space.sample())

An episode is one randomized trial of an evaluation suite (``suite``: a packaged name or a YAML path; the
trial is drawn from the suite's distributions with the ``reset`` seed, as the suite draws its own), run by
the ordinary closed loop: the sequencer's phases, the estimator (``estimator``), and
:class:`controllers.policy.PolicyController`, whose regulation is the agent. Each step is one 30 Hz tick.

* **Observation**: :func:`controllers.policy.policy_observation` (its fields in
  ``info["observation_fields"]``): what the sensors and the gripper report (the contact metrics, a summary of
  both fields), the phase, and the estimator's mu. Nothing of the simulator's truth.
* **Action**: the closing travel of the tick in mm (positive closes), bounded by the controller's step
  limit; the controller's safety limits apply (force cap, opening range). It acts in the regulated phases
  (load, lift, hold, replace); elsewhere the sequencer's phase logic runs and the action is ignored.
* **Reward** (scored with the twin's truth, as the evaluation scores): in the holding phases (lift, hold,
  replace), per tick the object is held ``+hold_reward`` minus ``force_penalty`` times how far the grip's
  ratio to the least force that holds exceeds the oracle's on the same trial
  (``max(0, ratio / oracle_ratio - 1)``; the oracle runs once per trial at reset, its result cached), so
  that with the defaults a tick held at twice the oracle's grip scores 0 and a gentler one more; per tick
  it is not held (slid out of the fingers, or never lifted) ``-drop_penalty / 30``; and ``-drop_penalty``
  when it drops, which ends the episode.
* **End**: ``terminated`` on a drop; ``truncated`` when the trial's time is up.

The same policy runs as a controller on any backend, the rig included: ``--controller
policy:MODULE:NAME`` (:mod:`twin.policy`), with an observation built the same way.
"""

from __future__ import annotations

import math
import queue
import threading
from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium import spaces
from msgspec.structs import replace

from controllers.policy import OBSERVATION_FIELDS, PolicyController
from twin.errors import TwinError

__all__ = ["ENV_ID", "GentleGraspEnv"]

ENV_ID = "GentleGrasp-v0"
_HOLDING = ("lift", "hold", "replace")
_STOP = object()


class _EpisodeStopped(Exception):
    """Raised in the loop's thread when the environment is reset or closed mid-episode."""


class _Bridge:
    """The policy the controller calls every tick: it hands the observation to the environment and waits
    for the agent's action (the loop and the agent in lockstep, one tick per step)."""

    def __init__(self) -> None:
        self.observations: queue.Queue[Any] = queue.Queue(maxsize=1)
        self.actions: queue.Queue[Any] = queue.Queue(maxsize=1)

    def __call__(self, obs: np.ndarray) -> float:
        self.observations.put(("obs", obs))
        a = self.actions.get()
        if a is _STOP:
            raise _EpisodeStopped
        return float(a)


class GentleGraspEnv(gym.Env[np.ndarray, np.ndarray]):
    """See the module docstring."""

    metadata = {"render_modes": []}  # noqa: RUF012  (gymnasium.Env declares it so)

    def __init__(
        self,
        suite: str = "standard",
        *,
        estimator: str = "field",
        hold_reward: float = 0.01,
        force_penalty: float = 0.01,
        drop_penalty: float = 10.0,
        reference: bool = True,
    ) -> None:
        from twin.evaluation.suite import load_suite

        self.suite = load_suite(suite)
        self.estimator = estimator
        self.hold_reward, self.force_penalty, self.drop_penalty = hold_reward, force_penalty, drop_penalty
        self.reference = reference
        self._max_step = self._scenario_for(0)[1].grasp_config(0.01).max_step_mm
        self.action_space = spaces.Box(-self._max_step, self._max_step, shape=(1,), dtype=np.float32)
        n = len(OBSERVATION_FIELDS)
        self.observation_space = spaces.Box(-np.inf, np.inf, shape=(n,), dtype=np.float64)
        self._backend: Any = None
        self._thread: threading.Thread | None = None
        self._bridge: _Bridge | None = None
        self._oracle: dict[int, float | None] = {}
        self._trial: Any = None
        self._result: dict[str, Any] = {}

    # -- trials -------------------------------------------------------------------------------------------
    def _scenario_for(self, seed: int) -> tuple[Any, Any]:
        from twin.evaluation.suite import build_scenario, generate_trials

        trial = generate_trials(replace(self.suite, seed=int(seed), trials=1))[0]
        return trial, build_scenario(trial, suite_name=self.suite.name)

    def _oracle_ratio(self, seed: int, trial: Any, scenario: Any) -> float | None:
        """The oracle's median grip over the least force that holds, on this trial (cached)."""
        if not self.reference:
            return None
        if seed not in self._oracle:
            from twin.evaluation.execute import _run
            from twin.evaluation.metrics import trial_metrics
            from twin.evaluation.suite import ORACLE_CONTROLLER

            res = _run(scenario, self.estimator, ORACLE_CONTROLLER, trial.seed)
            ratio = trial_metrics(res.rows, res.summary, trial).get("grip_ratio_median")
            self._oracle[seed] = float(ratio) if ratio is not None and math.isfinite(ratio) else None
        return self._oracle[seed]

    # -- the loop's thread -----------------------------------------------------------------------------
    def _stop_episode(self) -> None:
        if self._thread is None or self._bridge is None:
            return
        while self._thread.is_alive():
            try:
                self._bridge.actions.put_nowait(_STOP)
            except queue.Full:
                pass
            try:
                self._bridge.observations.get(timeout=0.05)
            except queue.Empty:
                pass
            self._thread.join(timeout=0.05)
        self._thread = None

    def _run_episode(self, scenario: Any, seed: int, bridge: _Bridge) -> None:
        from twin.estimators import register_controller, unregister_controller
        from twin.runner import Runner

        name = f"_gym_{id(self)}"
        register_controller(name, lambda sc, cfg: PolicyController(cfg, bridge))
        try:
            runner = Runner(self._backend, scenario, estimator=self.estimator, controller=name, seed=seed)
            result = runner.run()
            bridge.observations.put(("done", result))
        except _EpisodeStopped:
            pass
        except BaseException as e:  # handed to the agent's thread
            bridge.observations.put(("error", e))
        finally:
            unregister_controller(name)

    def _next(self) -> tuple[str, Any]:
        assert self._bridge is not None
        kind, value = self._bridge.observations.get()
        if kind == "error":
            self._thread = None
            raise TwinError(f"{ENV_ID}: the episode's loop failed: {type(value).__name__}: {value}") from None
        return kind, value

    # -- gymnasium ------------------------------------------------------------------------------------------
    def reset(
        self, *, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[np.ndarray, dict[str, Any]]:
        super().reset(seed=seed)
        self._stop_episode()
        trial_seed = int(self.np_random.integers(0, 2**31 - 1)) if seed is None else int(seed)
        trial, scenario = self._scenario_for(trial_seed)
        oracle = self._oracle_ratio(trial_seed, trial, scenario)
        from twin.backend import LifecycleState, make_backend
        from twin.scenario import backend_config

        if self._backend is None or self._backend.state is LifecycleState.FINALIZED:
            self._backend = make_backend("sim")
        config = backend_config(scenario, seed=trial.seed, headless=True)
        config["update_arm_ik"] = False
        self._backend.configure(config)
        self._trial, self._oracle_now = trial, oracle
        self._bridge = _Bridge()
        self._thread = threading.Thread(target=self._run_episode, args=(scenario, trial.seed, self._bridge),
                                        name="GentleGrasp-v0 loop", daemon=True)  # fmt: skip
        self._thread.start()
        kind, obs = self._next()
        if kind != "obs":
            raise TwinError(f"{ENV_ID}: the trial ended before its first tick")
        self._obs = obs
        self._result = {}
        return obs.copy(), self._info(truth=None)

    def _info(self, truth: Any) -> dict[str, Any]:
        return {
            "trial": self._trial.as_row(),
            "oracle_grip_ratio": self._oracle_now,
            "observation_fields": OBSERVATION_FIELDS,
            "held": getattr(truth, "held", None),
            "dropped": getattr(truth, "dropped", None),
            **self._result,
        }

    def step(self, action: Any) -> tuple[np.ndarray, float, bool, bool, dict]:
        if self._thread is None or self._bridge is None:
            raise TwinError(f"{ENV_ID}: call reset() before step() (and after an episode ends)")
        a = float(np.asarray(action, dtype=np.float64).reshape(-1)[0])
        self._bridge.actions.put(a)
        kind, value = self._next()
        truth = self._backend.ground_truth()  # the loop waits for the next action: the twin is still
        obs = value if kind == "obs" else self._obs  # what the tick after the action shows
        reward = 0.0
        if self._phase(obs) in _HOLDING:
            if not truth.held:  # lost (slid out, or never lifted): as bad as a drop within a second
                reward -= self.drop_penalty / 30.0
            else:
                reward += self.hold_reward
                need = truth.min_normal_force_n
                fn = float(obs[OBSERVATION_FIELDS.index("normal_force_n")])
                if self._oracle_now and need and need > 0 and fn > 0:
                    reward -= self.force_penalty * max(0.0, (fn / need) / self._oracle_now - 1.0)
        terminated = bool(truth.dropped)
        if terminated:
            reward -= self.drop_penalty
        if kind == "done":
            self._thread = None
            self._result = {"summary": value.summary}
            return self._obs.copy(), reward, terminated, not terminated, self._info(truth)
        self._obs = value
        if terminated:
            self._stop_episode()
        return value.copy(), reward, terminated, False, self._info(truth)

    @staticmethod
    def _phase(obs: np.ndarray) -> str | None:
        from controllers.policy import PHASES

        k = len(OBSERVATION_FIELDS) - len(PHASES)
        hot = np.flatnonzero(obs[k:] > 0.5)
        return PHASES[int(hot[0])].value if hot.size else None

    def close(self) -> None:
        self._stop_episode()
        if self._backend is not None:
            self._backend.close()
            self._backend = None
        super().close()


if ENV_ID not in gym.registry:
    gym.register(id=ENV_ID, entry_point="twin.gym_env:GentleGraspEnv")
