"""Train Stable-Baselines3's TRPO (sb3-contrib) directly on UR5 Reacher 2D, in real time.

    .venv/bin/python examples/sb3_ur5reacher.py [--steps 2000] [--host HOST] [--clock sim]

This shows the environment with an off-the-shelf learner and nothing else of
reachlab; `reachlab train` (docs/training.md) does the same with the study's
settings, results files, checkpoints and resume.

Without --host the environment starts reachlab's simulated UR5 in its own process
(and stops it at the end); with --host it drives that controller: a real UR5 moves,
read docs/driver.md first. The batch is a whole number of episodes (100 steps of
40 ms each), so every learning update falls between episodes, while the arm is held
still and no time is counted as experience.
"""

from __future__ import annotations

import argparse

import gymnasium as gym
import numpy as np
import torch
from sb3_contrib import TRPO

import reachlab  # noqa: F401  (registers reachlab/UR5Reacher2D-v0 and 6D-v0)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--steps", type=int, default=2000, help="agent steps (40 ms each)")
    parser.add_argument("--host", default=None, help="a UR controller; default: simulated UR5")
    parser.add_argument(
        "--clock",
        default="real",
        choices=["real", "sim"],
        help="sim: the simulated UR5 in simulated time (no --host)",
    )
    args = parser.parse_args()
    torch.set_num_threads(1)  # the agent must not starve the environment thread
    robot = {"robot": "host", "host": args.host} if args.host else {"robot": "sim"}
    env = gym.make("reachlab/UR5Reacher2D-v0", cycle_s=0.04, seed=0, clock=args.clock, **robot)
    episode_steps = env.unwrapped.max_steps
    model = TRPO(
        "MlpPolicy",
        env,
        n_steps=10 * episode_steps,  # 10 episodes per update here (the study uses 20)
        batch_size=10 * episode_steps,
        gamma=0.995,
        target_kl=0.04,
        policy_kwargs={"net_arch": {"pi": [64, 64], "vf": [64, 64]}},
        seed=0,
        verbose=1,
    )
    try:
        model.learn(total_timesteps=args.steps)
        returns = []
        for episode in range(3):
            observation, _ = env.reset()
            total, done = 0.0, False
            while not done:
                action, _ = model.predict(observation, deterministic=True)
                observation, reward, terminated, truncated, info = env.step(action)
                total += reward
                done = terminated or truncated
            returns.append(total)
            print(
                f"evaluation episode {episode}: return {total:.2f}, final distance "
                f"{info['distance'] * 100:.1f} cm"
            )
        print(f"mean evaluation return {np.mean(returns):.2f}")
    finally:
        env.close()


if __name__ == "__main__":
    main()
