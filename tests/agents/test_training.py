"""Training runs: seeds, the episode log, checkpoints and resume, evaluation, real time."""

from __future__ import annotations

import csv
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import torch
from stable_baselines3.common.vec_env import DummyVecEnv

from reachlab.agents.learners import LearnerSettings, make_learner
from reachlab.agents.training import (
    EPISODE_COLUMNS,
    EpisodeLog,
    TrainConfig,
    evaluate,
    train,
)
from reachlab.env import UR5ReacherEnv

SMALL = {"batch_episodes": 2, "checkpoint_episodes": 2, "std": "parameter"}
WALL_CLOCK_COLUMNS = ("wall_s", "update_before_s")


def episode_rows(run: Path) -> list[dict[str, str]]:
    with (run / "episodes.csv").open() as file:
        rows = list(csv.DictReader(file))
    return [{k: v for k, v in row.items() if k not in WALL_CLOCK_COLUMNS} for row in rows]


def learner_for(seed: int, **env_options: object):  # type: ignore[no-untyped-def]
    env = UR5ReacherEnv(seed=seed, **env_options)  # type: ignore[arg-type]
    episode_steps = env.max_steps
    settings = LearnerSettings(seed=seed, episode_steps=episode_steps)
    model = make_learner(settings, DummyVecEnv([lambda: env]))
    return model, env


# --- seeds ----------------------------------------------------------------------------


def test_initial_networks_and_exploration_are_the_same_across_setups_not_seeds() -> None:
    setups = [{}, {"cycle_s": 0.08}, {"control": "position"}, {"action_delay": "exponential:0.08"}]
    weights, draws = [], []
    observation = torch.zeros((1, 8))
    for options in setups:
        model, env = learner_for(3, **options)
        weights.append({k: v.clone() for k, v in model.policy.state_dict().items()})
        with torch.no_grad():
            draws.append(model.policy.get_distribution(observation).sample())
        env.close()
    for other in weights[1:]:
        assert other.keys() == weights[0].keys()
        assert all(torch.equal(other[k], weights[0][k]) for k in other)
    for other in draws[1:]:
        assert torch.equal(other, draws[0])
    model, env = learner_for(4)
    env.close()
    assert not all(torch.equal(model.policy.state_dict()[k], weights[0][k]) for k in weights[0])


# --- configuration and the episode log ------------------------------------------------


def test_train_config_round_trips_and_validates() -> None:
    config = TrainConfig.from_minutes(10, cycle_s=0.08, learner="ppo", seed=2)
    assert config.budget.steps == 8000  # 7,500 rounded up to whole PPO batches (1,000 steps)
    assert TrainConfig.from_json(config.to_json()) == config
    with pytest.raises(ValueError, match="learner: must be one of trpo, ppo, sac"):
        TrainConfig.from_options(learner="dqn")
    with pytest.raises(ValueError, match="steps: must be a positive int"):
        TrainConfig.from_options(steps=0)
    with pytest.raises(ValueError, match="colour: not a training option"):
        TrainConfig.from_json('{"steps": 5, "colour": "blue"}')
    with pytest.raises(ValueError, match=r"setup\.task\.colour: not a setup field"):
        TrainConfig.from_json('{"format": 2, "setup": {"task": {"colour": "blue"}}}')


def test_the_episode_log_keeps_whole_rows_and_drops_the_rest_on_resume(tmp_path: Path) -> None:
    path = tmp_path / "episodes.csv"
    log = EpisodeLog(path)
    for i in range(5):
        log.append({name: i for name in EPISODE_COLUMNS})
    log.close()
    with path.open("a") as file:
        file.write("5,500,20.0")  # a kill mid-write
    resumed = EpisodeLog(path, keep_rows=3)
    resumed.append({name: 9 for name in EPISODE_COLUMNS})
    resumed.close()
    with path.open() as file:
        rows = list(csv.reader(file))
    assert rows[0] == list(EPISODE_COLUMNS)
    assert [row[0] for row in rows[1:]] == ["0", "1", "2", "9"]


def test_a_run_folder_is_never_overwritten(tmp_path: Path) -> None:
    config = TrainConfig.from_options(steps=200, **SMALL)
    train(config, tmp_path / "run")
    with pytest.raises(FileExistsError, match="already holds a training run"):
        train(config, tmp_path / "run")
    with pytest.raises(FileNotFoundError, match="no training run to resume"):
        train(config, tmp_path / "nothing", resume=True)


# --- a run, its results, resume --------------------------------------------------------


def test_a_run_writes_episodes_summary_curve_and_model_and_evaluates(tmp_path: Path) -> None:
    run = tmp_path / "run"
    progress = []
    result = train(
        TrainConfig.from_options(steps=1000, **SMALL), run, progress=lambda *a: progress.append(a)
    )
    assert result.episodes == 10 and result.steps == 1000
    assert len(progress) == 10 and progress[-1][0] == 1000
    rows = episode_rows(run)
    assert [int(r["episode"]) for r in rows] == list(range(10))
    assert all(float(r["achieved_cycle_ms_max"]) == pytest.approx(40.0) for r in rows)
    for name in ("summary.json", "learning-curve.png", "model.zip", "config.json"):
        assert (run / name).stat().st_size > 0
    assert any((run / "tensorboard").rglob("events.out.tfevents*"))
    assert len(list((run / "checkpoints").iterdir())) == 2  # the last two are kept
    evaluation = evaluate(run, episodes=2)
    assert len(evaluation.returns) == 2 and evaluation.mean_final_distance_cm > 0
    assert "mean final distance" in evaluation.report()


def _cli(*args: str) -> list[str]:
    return [sys.executable, "-m", "reachlab", *args]


# A run killed by SIGKILL, also in the middle of writing a checkpoint, resumes to the
# same result as an uninterrupted one: tests/faults/test_kills.py.


def test_cli_errors_are_clear() -> None:
    done = subprocess.run(_cli("train", "--learner", "dqn"), capture_output=True, text=True)
    assert done.returncode == 2 and "learner: must be one of trpo, ppo, sac" in done.stderr
    done = subprocess.run(_cli("evaluate", "/nonexistent-run"), capture_output=True, text=True)
    assert done.returncode == 2 and "no training run" in done.stderr


def test_sac_updates_run_in_the_slack_of_each_step(tmp_path: Path) -> None:
    config = TrainConfig.from_options(learner="sac", steps=1500, checkpoint_episodes=5)
    train(config, tmp_path / "sac")
    rows = episode_rows(tmp_path / "sac")
    # SAC starts learning after 1,000 random steps; from then one update per step.
    assert int(rows[-1]["slack_updates"]) == 100
    assert int(rows[0]["slack_updates"]) == 0
    assert float(rows[-1]["slack_share_max"]) > 0


# --- real time ------------------------------------------------------------------------


@pytest.mark.realtime
def test_a_short_real_time_run_records_its_timing_and_updates_never_cut_an_episode(
    tmp_path: Path,
) -> None:
    config = TrainConfig.from_options(
        clock="real", steps=400, batch_episodes=2, checkpoint_episodes=2
    )
    result = train(config, tmp_path / "real")
    with (tmp_path / "real" / "episodes.csv").open() as file:
        rows = list(csv.DictReader(file))
    # Updates run between episodes, never inside one: every episode is whole, unless the
    # runtime ended it because a loaded machine stalled the simulator past the staleness
    # bound (its end_reason says so; docs/reliability.md). An overrun (more than a cycle
    # late) could only come from the machine descheduling the process, which a shared CI
    # machine may do once.
    whole = [r for r in rows if r["end_reason"] != "stale_observation"]
    assert result.episodes == len(rows) and len(whole) >= 3
    assert all(int(r["length"]) == 100 for r in whole)
    assert sum(int(r["overruns"]) for r in rows) <= 1
    # The update after the first batch of 2 happened before the next episode started.
    assert float(rows[2]["update_before_s"]) > 0.0
    assert all(float(r["achieved_cycle_ms_max"]) < 48.0 for r in whole), rows
    assert np.isfinite([float(r["return"]) for r in rows]).all()


def test_sac_resumes_from_its_checkpoint_bit_exactly(tmp_path: Path) -> None:
    import shutil

    from stable_baselines3 import SAC

    config = TrainConfig.from_options(learner="sac", steps=1500, checkpoint_episodes=5)
    whole, resumed = tmp_path / "whole", tmp_path / "resumed"
    train(config, whole)
    # What a run killed after its episode-10 checkpoint leaves: the checkpoint (the
    # replay buffer as arrays, the world, the state), its config and its episodes.
    checkpoint = whole / "checkpoints" / "episode-0000010"
    assert (checkpoint / "replay_buffer.npz").exists() and (checkpoint / "state.json").exists()
    resumed.mkdir()
    shutil.copytree(checkpoint, resumed / "checkpoints" / checkpoint.name)
    for name in ("config.json", "episodes.csv"):
        shutil.copy(whole / name, resumed / name)
    train(config, resumed, resume=True)

    def simulated(run: Path) -> list[dict[str, str]]:  # the update's share is wall time
        return [{k: v for k, v in r.items() if k != "slack_share_max"} for r in episode_rows(run)]

    assert simulated(resumed) == simulated(whole)
    a = SAC.load(whole / "model.zip").policy.state_dict()
    b = SAC.load(resumed / "model.zip").policy.state_dict()
    assert all(torch.equal(a[k], b[k]) for k in a)


# --- the setup's new settings -------------------------------------------------------------


def test_speedj_t_program_timing_and_networks_reach_the_environment_and_learner() -> None:
    config = TrainConfig.from_options(
        speedj_t_s=0.016, program_timing={"compile_time_s": 0.002}, hidden=[128, 128],
        agent_latency="constant:0.001", update_latency="constant:0.5",
    )  # fmt: skip
    assert config.learner.hidden == (128, 128)
    assert TrainConfig.from_json(config.to_json()) == config
    env = UR5ReacherEnv(config.setup, seed=config.seed)
    try:
        assert env.task.config.speedj_t_s == 0.016
        assert env.transform.command([0.1, 0.1], env.task.start_q, np.zeros(6)).t == (
            pytest.approx(0.016)
        )
        port = env.runtime.port
        assert port.controller.config.timing.compile_time_s == 0.002  # type: ignore[attr-defined]
        assert str(port.config.latencies.agent) == "constant:0.001"  # type: ignore[attr-defined]
    finally:
        env.close()
    assert config.learner_settings().hidden == (128, 128)


@pytest.mark.parametrize(
    ("options", "field"),
    [
        ({"hidden": []}, "hidden"),
        ({"hidden": [64, 0]}, "hidden"),
        ({"program_timing": {"compile": 1}}, "program_timing"),
        ({"program_timing": {"same_cycle": "oldest"}}, "same_cycle"),
        ({"agent_latency": "soon"}, "agent_latency"),
        ({"agent_latency": "constant:0.001", "clock": "real"}, "agent_latency"),
    ],
)
def test_bad_new_settings_are_refused_naming_the_field(options: dict, field: str) -> None:
    with pytest.raises(ValueError, match=field):
        TrainConfig.from_options(**options)


def test_a_run_written_before_these_settings_resumes_as_it_ran() -> None:
    old = (
        '{"dims": 2, "robot": "sim", "host": "127.0.0.1", "clock": null, "cycle_s": 0.04, '
        '"control": "velocity", "reward": "linear", "runtime": "concurrent", '
        '"action_delay": "none", "actuation_delay": "exponential:0.002", "link": "wired", '
        '"transport": "realtime", "software_version": null, "episode_s": 4.0, '
        '"learner": "trpo", "std": "network", "seed": 0, "steps": 150000, '
        '"batch_episodes": 20, "checkpoint_episodes": 20}'
    )
    config = TrainConfig.from_json(old)
    setup = config.setup
    assert setup.action.speedj_t_s == 0.016  # what VelocityControl sent then
    assert str(setup.delays.actuation) == "sleep:exponential:0.002"  # slept before sends
    assert str(setup.latencies.agent) == "constant:0.0004"
    assert str(setup.latencies.update) == "none"
    assert config.learner.collection == "sequential"  # one arm, as every run then
    # Today's defaults: the authors' speedj, the measured agent.
    today = TrainConfig().setup
    assert today.action.speedj_t_s == 0.008
    assert str(today.latencies.agent) == "measured:trpo-agent-step"
    # Written again, the run's settings are the nested layout, meaning the same.
    assert TrainConfig.from_json(config.to_json()) == config
