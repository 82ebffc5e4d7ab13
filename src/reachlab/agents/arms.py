"""Simulated arms side by side: one batch of an on-policy learner collected at once.

An on-policy learner (TRPO, PPO) collects a batch of whole episodes with a policy that
stays fixed until the batch's update. In simulated time those episodes need not run one
after another on one arm: :class:`SimulatedArms` runs one simulated UR5 per episode of
the batch (20 for the study's TRPO), each on its own simulated clock, and the policy is
called once per step for all of them. The learner sees the same kind of batch — 20
whole episodes of the same policy — while its per-step costs (observation to tensor,
the forward pass, the action's distribution, the rollout buffer) are paid once per 20
agent steps instead of once per step. See ``docs/training.md`` ("Batched collection").

What stays as in one-arm collection:

- the **initial networks** (seeded before anything else draws, from the trial seed);
- the **target sequence**: every arm draws from the trial's one target stream, in
  arm order at each reset, so episode ``20 b + j`` (arm ``j`` of batch ``b``) gets the
  same target as episode ``20 b + j`` of one arm run; ``episodes.csv`` lists the
  episodes in that order;
- every setup element (delays, link, program timing, agent latency) on every arm, and
  the learning update's pause where one arm has it: before the batch's first episode
  (arm 0's), see :meth:`SimulatedArms.pause_for_update`; arm 0 draws its delay,
  latency and current-noise streams from the trial seed, as one arm does, arm ``j``
  from ``derive_seed(trial seed, "arm j")``.

What differs: the exploration noise is drawn for 20 arms at a time (so arm ``j``'s
noise is not what episode ``20 b + j`` drew on one arm), and each arm's episodes start
from its own previous episode rather than from the one before in the batch. Results are
therefore not bit-for-bit those of one-arm collection, but equal in distribution; the
comparison is ``benchmarks/bench_collection.py``. Batched collection is itself
bit-for-bit deterministic per seed, and resumes exactly from a checkpoint.

Real time keeps one arm: there is one robot.
"""

from __future__ import annotations

import pickle
from collections.abc import Sequence
from typing import Any

from stable_baselines3.common.vec_env import DummyVecEnv

from reachlab.env import UR5ReacherEnv
from reachlab.seeds import derive_seed
from reachlab.setup import Setup


def arm_seed(trial_seed: int, arm: int) -> int:
    """The seed of arm ``arm``'s own streams: the trial seed for arm 0 (as one arm),
    else a 32-bit integer derived from the trial seed by the arm's index."""
    if arm == 0:
        return trial_seed
    return int(derive_seed(trial_seed, f"arm {arm}").generate_state(1)[0])


class SimulatedArms(DummyVecEnv):
    """``arms`` UR5 Reacher environments in simulated time as one Stable-Baselines3
    VecEnv, sharing the trial's target sequence (see the module docstring)."""

    clock = "sim"

    def __init__(self, envs: Sequence[UR5ReacherEnv]) -> None:
        if not envs or any(env.clock != "sim" for env in envs):
            raise ValueError("SimulatedArms needs one or more environments in simulated time")
        envs = list(envs)
        super().__init__([lambda env=env: env for env in envs])  # type: ignore[misc]

    @classmethod
    def build(cls, arms: int, setup: Setup, trial_seed: int) -> SimulatedArms:
        """``arms`` environments of ``setup`` for trial ``trial_seed``, all drawing targets
        from arm 0's sequence."""
        if arms < 1:
            raise ValueError(f"arms must be at least 1, got {arms}")
        envs = [UR5ReacherEnv(setup, seed=arm_seed(trial_seed, j)) for j in range(arms)]
        targets = envs[0].runtime.targets
        for env in envs[1:]:
            env.runtime.targets = targets
        return cls(envs)

    # --- what training asks of its environment ----------------------------------------

    def pause_for_update(self) -> None:
        """The learning update holds arm 0 only, for its draw of the modelled update time.

        On one arm the update falls between a batch's last episode and the next batch's
        first, so of the 20 episodes of a batch only the first (episode ``20 b``, arm 0's
        here) starts after it; the other 19 start right after their own reset. Pausing
        every arm would start every episode after a pause: each arm's step schedule would
        then fall at the pause's phase against the 8 ms packets rather than just after
        its reset's last packet, and about one action in five would miss the packet
        after its observation (2 % on one arm), an extra 8 ms no one-arm run has
        (docs/training.md, "Batched collection")."""
        self.envs[0].unwrapped.pause_for_update()  # type: ignore[attr-defined]

    def snapshot(self) -> bytes:
        """Every arm, their shared target sequence included, as bytes."""
        return pickle.dumps([env.unwrapped for env in self.envs], protocol=pickle.HIGHEST_PROTOCOL)

    @classmethod
    def restore(cls, snapshot: bytes) -> SimulatedArms:
        """The arms a :meth:`snapshot` was taken of, read by the same allow-list as a
        single environment's (:mod:`reachlab.snapshots`): nothing in it is ever run."""
        from reachlab.snapshots import load_snapshot

        envs = load_snapshot(snapshot)
        if not isinstance(envs, list) or not all(isinstance(e, UR5ReacherEnv) for e in envs):
            raise TypeError("not a SimulatedArms snapshot")
        return cls(envs)

    # --- the VecEnv step, without DummyVecEnv's deep copy of every info -----------------

    def step_wait(self) -> Any:
        # Each environment returns a fresh info dict per step, so the deep copy
        # DummyVecEnv makes (to protect a reused dict) is not needed.
        observations = self.buf_obs[None]
        rewards, dones, infos = self.buf_rews, self.buf_dones, self.buf_infos
        for index, env in enumerate(self.envs):
            observation, reward, terminated, truncated, info = env.step(self.actions[index])
            rewards[index] = reward
            done = terminated or truncated
            dones[index] = done
            info["TimeLimit.truncated"] = truncated and not terminated
            if done:
                info["terminal_observation"] = observation
                observation, self.reset_infos[index] = env.reset()
            observations[index] = observation
            infos[index] = info
        return observations.copy(), rewards.copy(), dones.copy(), list(infos)


__all__ = ["SimulatedArms", "arm_seed"]
