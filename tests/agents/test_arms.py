"""Batched collection: simulated arms side by side for an on-policy batch."""

from __future__ import annotations

import csv
import json
from pathlib import Path

import numpy as np
import pytest

from reachlab.agents.arms import SimulatedArms, arm_seed
from reachlab.agents.training import TrainConfig, train
from reachlab.env import UR5ReacherEnv
from reachlab.setup import Setup

HOST_TIME = ("wall_s", "update_before_s", "slack_share_max")


def rows(run: Path) -> list[dict[str, str]]:
    with (run / "episodes.csv").open() as file:
        return [{k: v for k, v in r.items() if k not in HOST_TIME} for r in csv.DictReader(file)]


def test_arms_draw_the_trials_targets_in_episode_order() -> None:
    arms = SimulatedArms.build(4, Setup.from_options(reset_motion="place"), 3)
    one = UR5ReacherEnv(seed=3, reset_motion="place")
    try:
        arms.reset()  # arm j's first episode is episode j
        batched = [env.unwrapped.runtime.target.copy() for env in arms.envs]
        single = []
        for _ in range(4):
            one.reset()
            single.append(one.runtime.target.copy())
        assert all(np.array_equal(a, b) for a, b in zip(batched, single, strict=True))
        # Each arm has its own delay and latency streams; arm 0 the trial seed's.
        assert arm_seed(3, 0) == 3 and len({arm_seed(3, j) for j in range(20)}) == 20
    finally:
        arms.close()
        one.close()


def test_a_batched_run_is_deterministic_and_logs_episodes_in_order(tmp_path: Path) -> None:
    config = TrainConfig.from_options(
        steps=1200, batch_episodes=4, checkpoint_episodes=4, std="parameter"
    )
    assert config.batched and config.arms == 4
    first = train(config, tmp_path / "a")
    train(config, tmp_path / "b")
    assert rows(tmp_path / "a") == rows(tmp_path / "b")
    logged = rows(tmp_path / "a")
    assert [int(r["episode"]) for r in logged] == list(range(12))
    assert [int(r["steps"]) for r in logged] == [100 * (i + 1) for i in range(12)]
    assert first.steps == 1200
    saved = json.loads((tmp_path / "a" / "config.json").read_text())
    assert saved["learner"]["collection"] == "auto"
    # As on one arm, only a batch's first episode starts after the update's pause; the
    # others start right after their reset's last packet, so their steps fall the
    # packet-visible latency plus one agent step (p99 4.5 ms) after a packet. Were every
    # arm paused, those would fall at the pause's phase (6.5 ms here before the fix), and
    # about one action in five would miss the packet after its observation.
    after_reset = [float(r["observation_age_ms_p50"]) for r in logged if int(r["episode"]) % 4]
    assert max(after_reset) < 5.0, after_reset


def test_the_update_pauses_only_the_arm_whose_episode_follows_it_on_one_arm() -> None:
    arms = SimulatedArms.build(3, Setup.from_options(reset_motion="place"), 0)
    try:
        arms.reset()
        clocks = [env.unwrapped.runtime.port.now_ns() for env in arms.envs]
        arms.pause_for_update()
        after = [env.unwrapped.runtime.port.now_ns() for env in arms.envs]
        assert after[0] > clocks[0] and after[1:] == clocks[1:]
    finally:
        arms.close()


def test_one_arm_remains_for_real_time_sac_and_on_request() -> None:
    assert not TrainConfig.from_options(clock="real").batched
    assert not TrainConfig.from_options(learner="sac").batched
    assert TrainConfig.from_options(collection="sequential").arms == 1
    with pytest.raises(ValueError, match="collection: 'batched' needs an on-policy learner"):
        TrainConfig.from_options(clock="real", collection="batched")
    with pytest.raises(ValueError, match="collection: must be one of"):
        TrainConfig.from_options(collection="parallel")


def test_a_run_written_before_batched_collection_resumes_with_one_arm() -> None:
    settings = TrainConfig().to_options()  # the flat layout of config.json then
    del settings["collection"]
    assert TrainConfig.from_json(json.dumps(settings)).learner.collection == "sequential"
