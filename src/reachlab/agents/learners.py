"""The learners and their settings: TRPO as in the study, PPO and SAC as alternatives.

:func:`make_learner` builds a Stable-Baselines3 / sb3-contrib algorithm on a
vectorised UR5 Reacher environment with documented defaults:

- ``trpo`` (the study's method, docs/study.md "The protocol"): discount 0.995, a batch of 20 whole
  episodes for any action cycle time (``n_steps`` = 20 × steps per episode, so the
  update always falls between episodes), max KL 0.04, a Gaussian policy whose mean
  and standard deviation are both networks of two hidden layers of 64 (tanh), a
  critic of two hidden layers of 64. GAE λ 0.97 and 10 critic epochs of 16
  minibatches (125 steps at 40 ms) at learning rate 1e-3 (sb3-contrib's critic
  settings; the study names no value for them). ``std="parameter"`` swaps in a
  state-independent standard deviation (SB3's stock ``MlpPolicy``).
- ``ppo``: the same batch, discount and networks; clip 0.2, 10 epochs of 32 minibatches
  (62 steps at 40 ms), learning rate 3e-4 (SB3's defaults).
- ``sac``: discount 0.995, a replay buffer of 10^6, 1,000 random steps first, one
  gradient step per agent step (in real time in the cycle's slack, see
  :mod:`reachlab.agents.training`), networks [64, 64], learning rate 3e-4.

Seeds (docs/study.md, "The protocol"): trial seed i fixes the initial networks, from
``derive_seed(i, "networks")`` (identical across every setup with the same
observation and action sizes, because they are built before anything else draws),
and the exploration, from ``derive_seed(i, "exploration")`` (torch's generator,
reseeded once the networks are built, and the action space's generator). The
target sequence comes from ``derive_seed(i, "targets")`` inside the environment.
Torch runs on one CPU thread: the networks are small, the machines have two cores,
and the robot's processes need the other.
"""

from __future__ import annotations

import random
from dataclasses import dataclass
from enum import StrEnum
from typing import Any

import numpy as np
import torch

from reachlab.seeds import derive_seed


class Learner(StrEnum):
    TRPO = "trpo"
    """The study's method (sb3-contrib)."""
    PPO = "ppo"
    SAC = "sac"
    """Off-policy: updates every step, in the step's slack in real time."""


class Std(StrEnum):
    """The policy's standard deviation."""

    NETWORK = "network"
    """State-dependent: a network of its own."""
    PARAMETER = "parameter"
    """State-independent: one parameter per action."""


LEARNERS = tuple(Learner)
STD_KINDS = tuple(Std)


@dataclass(frozen=True)
class LearnerSettings:
    """What :func:`make_learner` needs besides the environment."""

    name: Learner = Learner.TRPO
    seed: int = 0
    episode_steps: int = 100
    """Agent steps per episode (episode time / action cycle)."""
    batch_episodes: int = 20
    """Episodes per batch of the on-policy learners."""
    std: Std = Std.NETWORK
    """``network``: state-dependent standard deviation; ``parameter``: state-independent."""
    gamma: float = 0.995
    max_kl: float = 0.04
    hidden: tuple[int, ...] = (64, 64)

    def __post_init__(self) -> None:
        if self.name not in LEARNERS:
            raise ValueError(f"learner must be one of {LEARNERS}, got {self.name!r}")
        if self.std not in STD_KINDS:
            raise ValueError(f"std must be one of {STD_KINDS}, got {self.std!r}")
        object.__setattr__(self, "name", Learner(self.name))
        object.__setattr__(self, "std", Std(self.std))
        if self.std == "network" and self.name == "sac":
            raise ValueError("SAC's policy has its own state-dependent std; use std='parameter'")
        for name in ("episode_steps", "batch_episodes"):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, int) or value < 1:
                raise ValueError(f"LearnerSettings.{name} must be a positive int, got {value!r}")
        if not 0.0 < self.gamma <= 1.0:
            raise ValueError(f"LearnerSettings.gamma must be in (0, 1], got {self.gamma}")
        if not self.max_kl > 0:
            raise ValueError(f"LearnerSettings.max_kl must be > 0, got {self.max_kl}")

    @property
    def batch_steps(self) -> int:
        return self.batch_episodes * self.episode_steps


def seed_int(seed: int, purpose: str) -> int:
    """A 32-bit integer seed for one purpose of trial ``seed`` (for torch and SB3)."""
    return int(derive_seed(seed, purpose).generate_state(1)[0])


def seed_exploration(model: Any, seed: int) -> None:
    """Reseed every generator that exploration draws from (after the networks exist)."""
    exploration = seed_int(seed, "exploration")
    torch.manual_seed(exploration)
    # SB3's rollout buffer shuffles minibatches with numpy's global generator.
    np.random.seed(exploration)  # noqa: NPY002
    random.seed(exploration)
    model.action_space.seed(exploration)


def make_learner(settings: LearnerSettings, env: Any, tensorboard_log: str | None = None) -> Any:
    """The algorithm for ``settings`` on ``env`` (a VecEnv), networks seeded, exploration
    seeded; nothing has been drawn from the exploration streams yet."""
    from sb3_contrib import TRPO
    from stable_baselines3 import PPO, SAC

    torch.set_num_threads(1)
    # Seeded here rather than through SB3's ``seed=``, which would also reseed the
    # environment and so change its trial (its target sequence).
    net_seed = seed_int(settings.seed, "networks")
    torch.manual_seed(net_seed)
    np.random.seed(net_seed)  # noqa: NPY002  (SB3 draws from the global generators)
    random.seed(net_seed)
    hidden = list(settings.hidden)
    # One arm collects the whole batch, or each of several simulated arms one share
    # of it (reachlab.agents.arms): the batch, and so its minibatches, are the same.
    arms = env.num_envs
    if settings.batch_steps % arms:
        raise ValueError(
            f"a batch of {settings.batch_steps} steps does not split over {arms} arms"
        )
    common: dict[str, Any] = {
        "env": env,
        "gamma": settings.gamma,
        "tensorboard_log": tensorboard_log,
        "device": "cpu",
        "verbose": 0,
    }
    if settings.name == "sac":
        model = SAC(
            "MlpPolicy",
            buffer_size=1_000_000,
            learning_starts=1000,
            learning_rate=3e-4,
            batch_size=256,
            train_freq=1,
            gradient_steps=1,
            policy_kwargs={"net_arch": hidden},
            **common,
        )
    else:
        policy: Any
        policy_kwargs: dict[str, Any] = {
            "net_arch": {"pi": hidden, "vf": hidden},
            "activation_fn": torch.nn.Tanh,
        }
        if settings.std == "network":
            from reachlab.agents.policies import GaussianMLPPolicy

            policy = GaussianMLPPolicy
            policy_kwargs["std_net_arch"] = hidden
        else:
            policy = "MlpPolicy"
        if settings.name == "trpo":
            model = TRPO(
                policy,
                n_steps=settings.batch_steps // arms,
                batch_size=_minibatch(settings.batch_steps, 16),
                target_kl=settings.max_kl,
                gae_lambda=0.97,
                learning_rate=1e-3,
                n_critic_updates=10,
                policy_kwargs=policy_kwargs,
                **common,
            )
        else:
            model = PPO(
                policy,
                n_steps=settings.batch_steps // arms,
                batch_size=_minibatch(settings.batch_steps, 32),
                n_epochs=10,
                gae_lambda=0.97,
                learning_rate=3e-4,
                clip_range=0.2,
                policy_kwargs=policy_kwargs,
                **common,
            )
    seed_exploration(model, settings.seed)
    if tensorboard_log is None:
        model.set_logger(quiet_logger())
    return model


def quiet_logger() -> Any:
    """An SB3 logger that records values and writes nowhere. Without one, SB3's ``learn``
    makes an empty ``SB3-<date>`` folder in the temporary directory on every call."""
    from stable_baselines3.common.logger import Logger

    return Logger(folder=None, output_formats=[])


def _minibatch(batch_steps: int, minibatches: int) -> int:
    """A minibatch size dividing the batch into ``minibatches`` equal parts (or close)."""
    size = max(1, batch_steps // minibatches)
    while batch_steps % size:
        size -= 1
    return size


def learner_class(name: str) -> Any:
    """The algorithm class of a learner name (for loading a saved model)."""
    from sb3_contrib import TRPO
    from stable_baselines3 import PPO, SAC

    classes = {"trpo": TRPO, "ppo": PPO, "sac": SAC}
    if name not in classes:
        raise ValueError(f"learner must be one of {LEARNERS}, got {name!r}")
    return classes[name]


__all__ = [
    "LEARNERS",
    "STD_KINDS",
    "Learner",
    "LearnerSettings",
    "Std",
    "learner_class",
    "make_learner",
    "quiet_logger",
    "seed_exploration",
    "seed_int",
]
