"""Wall time of a training run, split into environment, policy inference and updates.

Runs ``reachlab.agents.training.train`` (TRPO, UR5 Reacher 2D, simulated time: the
README's main job) and times, with wrappers around the methods the learner calls:

- environment: ``UR5ReacherEnv.step`` and ``reset`` (the simulated UR5, events, task);
- policy inference: the policy's forward pass during rollouts and the value estimate
  at each rollout's end;
- learning updates: the learner's ``train()``;
- the rest: Stable-Baselines3's rollout buffer and bookkeeping, our callback (the
  episode CSV, TensorBoard), checkpoints.

    .venv/bin/python benchmarks/bench_train.py [--steps 150000] [--learner trpo]
"""

from __future__ import annotations

import argparse
import tempfile
import time
from collections import defaultdict
from collections.abc import Callable
from typing import Any

from reachlab.agents.training import TrainConfig, train
from reachlab.env import UR5ReacherEnv

spent: defaultdict[str, float] = defaultdict(float)
active: list[str] = []  # the buckets being timed: an inner call is not counted twice


def timed(owner: Any, name: str, bucket: str) -> None:
    original: Callable[..., Any] = getattr(owner, name)

    def wrapper(*args: Any, **kwargs: Any) -> Any:
        if active:  # e.g. the critic's value estimates inside an update
            return original(*args, **kwargs)
        active.append(bucket)
        started = time.perf_counter()
        try:
            return original(*args, **kwargs)
        finally:
            spent[bucket] += time.perf_counter() - started
            active.pop()

    setattr(owner, name, wrapper)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--steps", type=int, default=150_000)
    parser.add_argument("--learner", default="trpo", choices=["trpo", "ppo", "sac"])
    args = parser.parse_args()
    from sb3_contrib import TRPO
    from stable_baselines3 import PPO, SAC
    from stable_baselines3.common.policies import BasePolicy

    from reachlab.agents.policies import GaussianMLPPolicy

    timed(UR5ReacherEnv, "step", "environment")
    timed(UR5ReacherEnv, "reset", "environment")
    for policy in (GaussianMLPPolicy, *BasePolicy.__subclasses__()):
        if "forward" in vars(policy):
            timed(policy, "forward", "policy inference")
        if "predict_values" in vars(policy):
            timed(policy, "predict_values", "policy inference")
    for algorithm in (TRPO, PPO, SAC):
        timed(algorithm, "train", "learning updates")
    with tempfile.TemporaryDirectory() as run:
        started = time.perf_counter()
        result = train(TrainConfig(steps=args.steps, learner=args.learner), f"{run}/run")
        wall = time.perf_counter() - started
    print(f"{args.learner.upper()}, UR5 Reacher 2D, 40 ms, simulated time, {result.steps} steps:")
    print(f"  {'total':20s} {wall:8.1f} s  100.0 %")
    accounted = 0.0
    for bucket in ("environment", "policy inference", "learning updates"):
        accounted += spent[bucket]
        print(f"  {bucket:20s} {spent[bucket]:8.1f} s  {100 * spent[bucket] / wall:5.1f} %")
    rest = wall - accounted
    print(f"  {'the rest':20s} {rest:8.1f} s  {100 * rest / wall:5.1f} %")
    print(f"  last-20 average return {result.summary['last_20_average_return']:.2f}")


if __name__ == "__main__":
    main()
