"""SIGKILL of each of reachlab's processes, and the promise that must hold afterwards.

- the simulator: the driver sees the link lost, reconnects to a simulator that comes
  back on the same ports, and never replays a motion command older than its watchdog
  (the arm stays still);
- the RL process (a real-time environment's owner): its driver and its simulator
  exit, none is left behind (tests/driver checks that the driver stops the arm first);
- a trainer, also in the middle of writing a checkpoint: the resumed run ends
  identical to an uninterrupted one, episode for episode and weight for weight;
- a study: no worker is left, and the study run again resumes to the same trials.
The trainer and the study run in simulated time: their kills wait on files, not on the
wall clock, so they share the machine with the other deterministic tests.
(tests/faults/test_reproductions.py kills a simulator under a real-time environment:
the episode ends with the reason.)
"""

from __future__ import annotations

import csv
import json
import os
import signal
import socket
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import numpy as np
import pytest
import torch
from fault_harness import (
    LAYOUT,
    connect,
    descendants,
    process_alive,
    read_packet,
    start_sim_command,
    wait_for,
)
from typer.testing import CliRunner

from reachlab.cli import app
from reachlab.driver.buffers import LinkState
from reachlab.driver.process import DriverConfig, RobotDriver
from reachlab.sim.server import Service
from reachlab.ur import urscript

HOST_TIME_COLUMNS = ("wall_s", "update_before_s", "slack_share_max")


def _cli(*args: str) -> list[str]:
    return [sys.executable, "-m", "reachlab", *args]


def _rows(path: Path) -> list[dict[str, str]]:
    with path.open() as file:
        return [
            {k: v for k, v in row.items() if k not in HOST_TIME_COLUMNS}
            for row in csv.DictReader(file)
        ]


def _tensorboard_steps(run: Path, tag: str = "episode/return") -> list[int]:
    """The steps of ``tag`` as TensorBoard shows them (a restarted run's purged)."""
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

    [folder] = (run / "tensorboard").iterdir()
    events = EventAccumulator(str(folder))
    events.Reload()
    return [event.step for event in events.Scalars(tag)]


def _free_port() -> int:
    with socket.socket() as sock:
        sock.bind(("127.0.0.1", 0))
        return sock.getsockname()[1]


# --- the simulator ----------------------------------------------------------------------


@pytest.mark.realtime  # a real-time driver and simulator
def test_a_killed_simulator_is_reconnected_and_no_stale_motion_is_replayed() -> None:
    ports = {service: _free_port() for service in Service}
    first = start_sim_command(ports)
    config = DriverConfig(
        realtime_port=ports[Service.REALTIME], dashboard_port=ports[Service.DASHBOARD],
        reconnect_max_s=0.2, watchdog_timeout_s=0.5,
    )  # fmt: skip
    second = None
    try:
        with RobotDriver(config) as driver:
            for _ in range(25):  # the arm moving, commanded every packet
                driver.wait_packet(1.0)
                driver.send(urscript.SpeedJ([0.0, 0.2, 0.0, 0.0, 0.0, 0.0], 1.4, 0.008))
            first.kill()
            wait_for(lambda: driver.status().link_state is not LinkState.CONNECTED, 3.0,
                     "the driver to see the link lost")  # fmt: skip
            time.sleep(0.6)  # the RL side wrote nothing since: its command is stale
            second = start_sim_command(ports)
            wait_for(lambda: driver.status().link_state is LinkState.CONNECTED, 10.0,
                     "the driver to reconnect")  # fmt: skip
            assert driver.status().reconnects >= 1
            with connect(second.ports[Service.REALTIME_READONLY]) as watcher:
                speeds = [
                    np.abs(LAYOUT.unpack(read_packet(watcher))["qd_actual"]).max()
                    for _ in range(100)
                ]
            assert max(speeds) < 1e-3, "a stale motion command was sent after reconnecting"
    finally:
        first.kill()
        if second is not None:
            second.stop()


# --- the RL process ---------------------------------------------------------------------

RL_PROCESS = textwrap.dedent(
    """
    import numpy as np
    from reachlab.env import UR5ReacherEnv
    if __name__ == "__main__":
        env = UR5ReacherEnv(clock="real", seed=0)
        env.reset()
        print(env.factory.driver.pid, env.factory.simulator._process.pid, flush=True)
        while True:
            _, _, _, truncated, _ = env.step(np.array([0.2, -0.2]))
            if truncated:
                env.reset()
    """
)


@pytest.mark.realtime  # a real-time environment's processes
def test_a_killed_rl_process_leaves_no_driver_and_no_simulator(tmp_path: Path) -> None:
    script = tmp_path / "rl_process.py"
    script.write_text(RL_PROCESS)
    parent = subprocess.Popen([sys.executable, str(script)], stdout=subprocess.PIPE, text=True)
    try:
        assert parent.stdout is not None
        driver_pid, simulator_pid = (int(x) for x in parent.stdout.readline().split())
        time.sleep(0.5)  # stepping
        children = descendants(parent.pid)
        assert {driver_pid, simulator_pid} <= set(children)
        os.kill(parent.pid, signal.SIGKILL)
        parent.wait(5)
        wait_for(lambda: not any(process_alive(pid) for pid in children), 5.0,
                 "the driver and the simulator to exit")  # fmt: skip
    finally:
        if parent.poll() is None:
            parent.kill()


# --- a trainer, killed while it writes a checkpoint ------------------------------------

KILL_IN_CHECKPOINT = textwrap.dedent(
    """
    import os, signal, sys
    import reachlab.agents.training as training
    from reachlab.cli import app

    write_state = training.save_training_state

    def killed_midway(directory, state):
        # model.zip is written; the state goes half way: the arrays, not the JSON,
        # and the checkpoint is not yet marked complete nor renamed into place.
        if state["episodes"] == int(os.environ["KILL_AT_EPISODE"]):
            import numpy as np
            np.savez(directory / "state.npz", torch_rng=state["torch_rng"].numpy())
            os.kill(os.getpid(), signal.SIGKILL)
        write_state(directory, state)

    training.save_training_state = killed_midway
    app(sys.argv[1:], prog_name="reachlab")
    """
)
TRAIN_OPTIONS = ["--steps", "1200", "--batch-episodes", "2", "--checkpoint-episodes", "2",
                 "--std", "parameter"]  # fmt: skip


def test_a_trainer_killed_while_writing_a_checkpoint_resumes_identically(tmp_path: Path) -> None:
    from reachlab.agents.training import TrainConfig, train

    script = tmp_path / "kill_in_checkpoint.py"
    script.write_text(KILL_IN_CHECKPOINT)
    killed = tmp_path / "killed"
    done = subprocess.run(
        [sys.executable, str(script), "train", *TRAIN_OPTIONS, "--out", str(killed)],
        env={**os.environ, "KILL_AT_EPISODE": "6"}, capture_output=True,
    )  # fmt: skip
    assert done.returncode == -signal.SIGKILL
    checkpoints = sorted(p.name for p in (killed / "checkpoints").iterdir())
    # The interrupted checkpoint is a temporary folder; the one before it is whole.
    assert checkpoints == [".tmp-episode-0000006", "episode-0000002", "episode-0000004"]
    resumed = CliRunner().invoke(app, ["train", "--resume", "--out", str(killed)])
    assert resumed.exit_code == 0, resumed.output
    whole = tmp_path / "whole"
    train(TrainConfig.from_json((killed / "config.json").read_text()), whole)
    assert _rows(killed / "episodes.csv") == _rows(whole / "episodes.csv")
    assert len(_rows(whole / "episodes.csv")) == 12
    # The wall time goes on from the checkpoint, and TensorBoard shows every step once
    # (the killed run had logged episodes 5 and 6 after its last whole checkpoint).
    with (killed / "episodes.csv").open() as file:
        walls = [float(row["wall_s"]) for row in csv.DictReader(file)]
    assert walls == sorted(walls)
    assert json.loads((killed / "summary.json").read_text())["wall_s"] >= walls[-1]
    assert _tensorboard_steps(killed) == _tensorboard_steps(whole) == list(range(100, 1300, 100))
    from sb3_contrib import TRPO

    a = TRPO.load(whole / "model.zip").policy.state_dict()
    b = TRPO.load(killed / "model.zip").policy.state_dict()
    assert all(torch.equal(a[k], b[k]) for k in a)
    assert not any(p.name.startswith(".tmp") for p in (killed / "checkpoints").iterdir())


# --- a study ----------------------------------------------------------------------------


def test_a_killed_study_leaves_no_worker_and_resumes_to_the_same_trial(tmp_path: Path) -> None:
    from reachlab.agents.training import TrainConfig, train

    study = tmp_path / "study"
    options = ["experiment", "baseline", "--trials", "1", "--workers", "1", "--steps", "2200",
               "--batch-episodes", "2", "--out", str(study)]  # fmt: skip
    process = subprocess.Popen(_cli(*options), stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    trial = study / "baseline" / "trial-0"

    def past_a_checkpoint() -> bool:
        assert process.poll() is None, "the study ended before it could be killed"
        return (trial / "checkpoints" / "episode-0000020").exists()

    wait_for(past_a_checkpoint, 180.0, "the trial's first checkpoint", poll_s=0.05)
    workers = descendants(process.pid)
    os.kill(process.pid, signal.SIGKILL)
    process.wait()
    wait_for(lambda: not any(process_alive(pid) for pid in workers), 10.0,
             "the workers to exit")  # fmt: skip
    assert not (trial / "summary.json").exists()
    again = CliRunner().invoke(app, options)  # the same command: it resumes the trial
    assert again.exit_code == 0, again.output
    config = TrainConfig.from_json((trial / "config.json").read_text())
    train(config, tmp_path / "uninterrupted")
    assert _rows(trial / "episodes.csv") == _rows(tmp_path / "uninterrupted" / "episodes.csv")
    assert json.loads((trial / "summary.json").read_text())["episodes"] == 22
