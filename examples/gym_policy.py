"""A policy on the Gymnasium environment GentleGrasp-v0: choose among proportional cf policies by their
return on a few training trials, report the chosen one's return on trials it was not chosen on, and show
how the same policy runs as a controller on any backend.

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

TRAIN, TEST = (0, 1, 2), (100, 101, 102)


def episode(env: gym.Env, policy: CfPolicy, seed: int) -> tuple[float, bool]:
    obs, info = env.reset(seed=seed)
    total, done = 0.0, False
    while not done:
        obs, reward, terminated, truncated, info = env.step(np.array([policy(obs)], dtype=np.float32))
        total += reward
        done = terminated or truncated
    return total, bool(info["dropped"])


CANDIDATES = {
    "opens and closes, kp 2 mm": CfPolicy(kp_mm=2.0),
    "closes only, cf target 0.25": CfPolicy(opens=False),
    "closes only, cf target 0.5": CfPolicy(cf_target=0.5, opens=False),
}


def main() -> None:
    env = gym.make("GentleGrasp-v0", suite="smoke")
    scores = {}
    for name, policy in CANDIDATES.items():
        runs = [episode(env, policy, s) for s in TRAIN]
        scores[name] = float(np.mean([r for r, _ in runs]))
        print(f"{name:28s}: mean return {scores[name]:7.3f} on the training trials {TRAIN}, "
              f"{sum(d for _, d in runs)} dropped")  # fmt: skip
    best = max(scores, key=scores.__getitem__)
    held_out = [episode(env, CANDIDATES[best], s) for s in TEST]
    ret = np.mean([r for r, _ in held_out])
    print(f"chosen: {best}: mean return {ret:.3f} on held-out trials {TEST}, "
          f"{sum(d for _, d in held_out)} dropped")  # fmt: skip
    env.close()
    print("as a controller: python -m twin run --controller policy:controllers.policy:cf_policy")


if __name__ == "__main__":
    main()
