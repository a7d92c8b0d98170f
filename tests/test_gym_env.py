"""GentleGrasp-v0: Gymnasium's own checker passes, a seed reproduces its trial, the reward tells holding
gently from dropping, and the same policy runs as a controller from the command line, on the twin and on
hardware in the loop (the rig's code path)."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

gym = pytest.importorskip("gymnasium")

import twin.gym_env  # noqa: E402,F401  (registers GentleGrasp-v0)
from controllers.policy import OBSERVATION_FIELDS, CfPolicy  # noqa: E402
from twin.cli import main  # noqa: E402

SHORT = """\
name: short
seed: 1
trials: 1
methods:
  - {estimator: field, controller: catch}
  - {estimator: field, controller: oracle}
base: [pick_cup]
objects: [cup]
wet: {probability: 0.0}
mass_step: {probability: 0.0}
shake: {probability: 0.0}
event_time_s: [3.0, 3.5]
hold_s: 2.0
duration_s: 10
figures: []
"""


@pytest.fixture(scope="module")
def suite(tmp_path_factory: pytest.TempPathFactory) -> str:
    p = tmp_path_factory.mktemp("gym") / "short.yaml"
    p.write_text(SHORT)
    return str(p)


def _episode(env, policy, seed: int) -> tuple[list[np.ndarray], list[float], dict, bool]:
    obs, info = env.reset(seed=seed)
    seen, rewards, done, terminated = [obs], [], False, False
    while not done:
        obs, r, terminated, truncated, info = env.step(np.array([policy(obs)], dtype=np.float32))
        seen.append(obs)
        rewards.append(r)
        done = terminated or truncated
    return seen, rewards, info, terminated


def test_gymnasiums_checker_passes(suite: str) -> None:
    from gymnasium.utils.env_checker import check_env

    env = gym.make("GentleGrasp-v0", suite=suite)
    try:
        check_env(env.unwrapped, skip_render_check=True)
    finally:
        env.close()


def test_a_seed_reproduces_its_trial_and_the_reward_tells_gentle_from_dropped(suite: str) -> None:
    env = gym.make("GentleGrasp-v0", suite=suite)
    try:
        a_obs, a_rew, a_info, a_term = _episode(env, CfPolicy(opens=False), 4)
        b_obs, b_rew, _, _ = _episode(env, CfPolicy(opens=False), 4)
        assert len(a_obs) == len(b_obs)
        assert all(np.array_equal(x, y) for x, y in zip(a_obs, b_obs, strict=True))
        assert a_rew == b_rew
        # put down and let go at the end, never dropped
        assert not a_term and a_info["dropped"] is False and a_info["oracle_grip_ratio"] > 0
        assert a_info["trial"]["trial_seed"] == env.unwrapped._trial.seed
        # a policy that squeezes to 2 N holds too, and scores lower
        fn, gentle = OBSERVATION_FIELDS.index("normal_force_n"), CfPolicy(opens=False)
        _, f_rew, _, f_term = _episode(env, lambda o: 0.5 if 0.0 < o[fn] < 2.0 else gentle(o), 4)
        assert not f_term and sum(f_rew) < sum(a_rew) - 0.5
        # open as soon as the object is up: it drops, the episode ends, and the return says so
        hold, keep = OBSERVATION_FIELDS.index("phase_hold"), CfPolicy(opens=False)
        d_obs, d_rew, d_info, d_term = _episode(env, lambda o: -1e3 if o[hold] > 0.5 else keep(o), 4)
        assert d_term and d_info["dropped"] and sum(d_rew) < sum(a_rew) - 5.0
        assert len(d_obs) < len(a_obs)
    finally:
        env.close()


def test_the_policy_runs_as_a_controller_on_the_twin_and_on_the_rig(tmp_path: Path) -> None:
    spec = "policy:controllers.policy:cf_policy"
    out = tmp_path / "twin.json"
    assert main(["run", "--scenario", "pick_cup", "--fast", "--headless", "--controller", spec, "--summary",
                 str(out), "-q"]) == 0  # fmt: skip
    s = json.loads(out.read_text())
    assert s["controller"] == spec and s["held"]
    hil = tmp_path / "hil.json"
    assert main(["hil", "--scenario", "pick_cup", "--controller", spec, "--summary", str(hil), "-q"]) == 0
    h = json.loads(hil.read_text())
    assert h["backend"] == "hil" and h["controller"] == spec and h["held"]


def test_a_policy_that_is_not_one_is_refused_when_the_command_is_parsed(capsys) -> None:
    for spec in ("policy:no_such_module_xyz:act", "policy:controllers.policy:OBSERVATION_FIELDS", "policy:x"):
        assert main(["run", "--scenario", "pick_cup", "--controller", spec, "-q"]) == 2
        err = capsys.readouterr().err.strip().splitlines()[-1]
        assert "controller" in err and len(err) < 300
