"""A policy on the Gymnasium environment GentleGrasp-v0: tune the gain of a proportional cf policy by
its return on a few training trials, report the best gain's return on trials it was not tuned on, and
show how the same policy runs as a controller on any backend.

    python examples/gym_policy.py

The environment (twin/gym_env.py) is the ordinary closed loop on the twin, with the policy in place of
the controller's law; an episode is one randomized trial of the `smoke` suite, `reset(seed=k)` the same
trial every time. A learning method (PPO, SAC, ...) plugs in where the gain search is.
"""

from __future__ import annotations

import gymnasium as gym
import numpy as np

import twin.gym_env  # noqa: F401  (registers GentleGrasp-v0)
from controllers.policy import CfPolicy

TRAIN, TEST = (0, 1), (100, 101)


def episode(env: gym.Env, policy: CfPolicy, seed: int) -> tuple[float, bool]:
    obs, info = env.reset(seed=seed)
    total, done = 0.0, False
    while not done:
        obs, reward, terminated, truncated, info = env.step(np.array([policy(obs)], dtype=np.float32))
        total += reward
        done = terminated or truncated
    return total, bool(info["dropped"])


def main() -> None:
    env = gym.make("GentleGrasp-v0", suite="smoke")
    scores = {}
    for kp in (0.5, 2.0, 6.0):
        returns = [episode(env, CfPolicy(kp_mm=kp), s)[0] for s in TRAIN]
        scores[kp] = float(np.mean(returns))
        print(f"kp {kp:4.1f} mm: mean return {scores[kp]:7.3f} on the training trials {TRAIN}")
    best = max(scores, key=scores.__getitem__)
    held_out = [episode(env, CfPolicy(kp_mm=best), s) for s in TEST]
    ret = np.mean([r for r, _ in held_out])
    print(f"best kp {best} mm: mean return {ret:.3f} on held-out trials {TEST}, "
          f"{sum(d for _, d in held_out)} dropped")  # fmt: skip
    env.close()
    print("as a controller: python -m twin run --controller policy:controllers.policy:cf_policy")


if __name__ == "__main__":
    main()
