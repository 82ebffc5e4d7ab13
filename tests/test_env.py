"""The Gymnasium environments on the simulated UR5, in both clocks.

Real-time tests (marked ``realtime``; the simulator runs in its own process, started
per environment) take a few tens of seconds each, with bounds generous for a shared
2-core machine; exact figures come from benchmarks/bench_env.py. The same checks in
simulated time take a fraction of a second; tests of what only the wall clock has
(an agent that stops stepping) run in real time only, and the long random-action
checks in simulated time only.
"""

from __future__ import annotations

from collections.abc import Iterator

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

import reachlab
from reachlab.env import UR5ReacherEnv

REAL = pytest.param("real", marks=pytest.mark.realtime)
BOTH_CLOCKS = pytest.mark.parametrize("clock", ["sim", REAL])

BOUNDARY_MARGIN_M = 0.05
"""How far outside the fingertip boundary random actions may carry it (docs/task.md)."""
JOINT_MARGIN_RAD = 0.05


@pytest.fixture
def env2d(clock: str) -> Iterator[UR5ReacherEnv]:
    env = gym.make("reachlab/UR5Reacher2D-v0", clock=clock)
    try:
        yield env.unwrapped  # type: ignore[misc]
    finally:
        env.close()


@BOTH_CLOCKS
@pytest.mark.parametrize("env_id", reachlab.ENVIRONMENT_IDS)
def test_check_env_passes(env_id: str, clock: str) -> None:
    env = gym.make(env_id, clock=clock)
    try:
        check_env(env.unwrapped, skip_render_check=True)
        observation, _ = env.reset(seed=1)
        assert env.observation_space.contains(observation)
        assert observation.shape == ((8,) if "2D" in env_id else (21,))
    finally:
        env.close()


def q6_of(env: UR5ReacherEnv, observation: np.ndarray) -> np.ndarray:
    q6 = np.array(env.task.start_q)
    q6[list(env.task.active_joints)] = observation[: env.task.n]
    return q6


def jacobian_policy(env: UR5ReacherEnv, observation: np.ndarray, gain: float = 2.0) -> np.ndarray:
    """A scripted reaching controller: joint speeds along J⁺ (target − fingertip)."""
    n = env.task.n
    error = -observation[2 * n : 2 * n + len(env.task.boundary_size)]  # target − fingertip
    jacobian = env.task.coords_jacobian(q6_of(env, observation))
    return np.linalg.pinv(jacobian) @ (gain * error)


def run_episode(env: UR5ReacherEnv, policy, seed: int | None = None) -> tuple[float, dict]:  # type: ignore[no-untyped-def]
    observation, _ = env.reset(seed=seed)
    total, done, info = 0.0, False, {}
    while not done:
        action = np.clip(policy(observation), env.action_space.low, env.action_space.high)
        observation, reward, terminated, truncated, info = env.step(action)
        total += reward
        done = terminated or truncated
    return total, info


@BOTH_CLOCKS
def test_scripted_reaching_beats_random_and_reaches_within_2_cm(env2d: UR5ReacherEnv) -> None:
    # An episode the runtime ended because the machine stalled the simulator (its newest
    # packet older than the staleness bound: seen at a load of 5 on this 2-core machine)
    # says nothing about reaching; it is replaced, up to six times. Real time, at about
    # 5 s of wall clock an episode, gets four; simulated time six.
    wanted, within_2_cm = (6, 4) if env2d.clock == "sim" else (4, 3)
    scripted: list[tuple[float, dict]] = []
    stalled: list[dict] = []
    while len(scripted) < wanted and len(stalled) < 6:
        seed = 7 if not scripted and not stalled else None
        result = run_episode(env2d, lambda o: jacobian_policy(env2d, o), seed=seed)
        if result[1].get("end_reason") == "stale_observation":
            stalled.append(result[1])
        else:
            scripted.append(result)
    assert len(scripted) == wanted, [info["stale_reason"] for info in stalled]
    assert env2d.clock == "real" or not stalled  # simulated time never stalls
    rng = np.random.default_rng(0)
    random = [run_episode(env2d, lambda o: rng.uniform(-0.3, 0.3, 2)) for _ in range(wanted // 3)]
    final_cm = [info["distance"] * 100 for _, info in scripted]
    assert sum(d < 2.0 for d in final_cm) >= within_2_cm, final_cm
    scripted_return = np.mean([r for r, _ in scripted])
    random_return = np.mean([r for r, _ in random])
    assert scripted_return > random_return + 0.3 * abs(random_return), (
        scripted_return,
        random_return,
    )
    cycles = [info["achieved_cycle_s"] for _, info in scripted]
    assert max(abs(c - 0.04) for c in cycles) < 0.005  # generous; bench_env prints p99
    # An overrun is the agent coming back more than a cycle late; this agent never is,
    # but a shared CI machine can deschedule the process for that long once.
    assert sum(info["overruns"] for _, info in scripted) <= 1


@pytest.mark.parametrize("clock", ["sim"])
def test_random_actions_for_60_s_stay_inside_the_boundaries(env2d: UR5ReacherEnv) -> None:
    task = env2d.task
    worst_outside_m, worst_joint_rad, steps = 0.0, 0.0, 0
    while steps < 1500:  # 60 s of agent time at 40 ms
        observation, _ = env2d.reset()
        done = False
        while not done:
            observation, _, _, truncated, info = env2d.step(env2d.action_space.sample())
            done = truncated
            steps += 1
            assert not info["protective_stop"]
            q6 = q6_of(env2d, observation)
            coords = task.fingertip(q6)
            outside = np.maximum(task.boundary_low - coords, coords - task.boundary_high)
            worst_outside_m = max(worst_outside_m, float(np.max(outside)))
            active = q6[list(task.active_joints)]
            beyond = np.maximum(task.q_min - active, active - task.q_max)
            worst_joint_rad = max(worst_joint_rad, float(np.max(beyond)))
    assert worst_outside_m < BOUNDARY_MARGIN_M, worst_outside_m
    assert worst_joint_rad < JOINT_MARGIN_RAD, worst_joint_rad


def test_smoothed_position_control_with_random_actions_never_protective_stops() -> None:
    env = gym.make("reachlab/UR5Reacher2D-v0", control="position", clock="sim")
    try:
        for _ in range(40):
            env.reset()
            done = False
            while not done:
                _, _, _, truncated, info = env.step(env.action_space.sample())
                assert not info["protective_stop"]
                done = truncated
    finally:
        env.close()


@BOTH_CLOCKS
def test_direct_servoj_with_random_set_points_protective_stops_and_the_env_recovers(
    clock: str,
) -> None:
    env = gym.make("reachlab/UR5Reacher2D-v0", control="direct_position", clock=clock)
    try:
        env.reset(seed=3)
        stopped = False
        for _ in range(100):
            _, _, _, truncated, info = env.step(env.action_space.sample())
            if info["protective_stop"]:
                stopped = True
                break
            if truncated:
                env.reset()
        assert stopped, "random direct set-points never protective-stopped"
        assert truncated
        observation, _ = env.reset()  # waits 5 s, unlocks, moves to the start
        assert env.observation_space.contains(observation)
        _, _, _, _, info = env.step(np.asarray(env.unwrapped.task.start_q)[[1, 2]])
        assert not info["protective_stop"]
    finally:
        env.close()


@BOTH_CLOCKS
def test_sequential_runtime_and_action_delay_runtime_both_reach(clock: str) -> None:
    for options in ({"runtime": "sequential"}, {"action_delay": "exponential:0.08"}):
        env = gym.make("reachlab/UR5Reacher2D-v0", clock=clock, **options)
        try:
            unwrapped = env.unwrapped
            _, info = run_episode(unwrapped, lambda o, e=unwrapped: jacobian_policy(e, o), seed=5)
            assert info["distance"] < 0.05, (options, info["distance"])
        finally:
            env.close()


def test_target_sequence_is_the_same_across_setups_and_clocks() -> None:
    sequences = []
    for options in (
        {},
        {"cycle_s": 0.08},
        {"runtime": "sequential"},
        {"link": "wifi"},
        {"control": "position"},
        {"action_delay": "exponential:0.08", "actuation_delay": "sleep:exponential:0.002"},
        {"actuation_delay": "queue:exponential:0.002", "speedj_t_s": 0.016},
    ):
        env = gym.make("reachlab/UR5Reacher2D-v0", seed=11, **options)
        try:
            sequences.append([env.reset()[1]["target"] for _ in range(3)])
        finally:
            env.close()
    for sequence in sequences[1:]:
        np.testing.assert_array_equal(np.array(sequence), np.array(sequences[0]))


@pytest.mark.realtime
def test_target_sequence_is_the_same_in_both_clocks() -> None:
    sequences = []
    for clock in ("sim", "real"):
        env = gym.make("reachlab/UR5Reacher2D-v0", seed=11, clock=clock)
        try:
            sequences.append([env.reset()[1]["target"] for _ in range(2)])
        finally:
            env.close()
    np.testing.assert_array_equal(np.array(sequences[0]), np.array(sequences[1]))


def test_options_are_validated() -> None:
    with pytest.raises(ValueError, match="robot"):
        UR5ReacherEnv(robot="moon")
    with pytest.raises(ValueError, match="runtime"):
        UR5ReacherEnv(runtime="parallel")
    with pytest.raises(ValueError, match="control"):
        UR5ReacherEnv(control="torque")


@pytest.mark.parametrize("clock", [REAL])
def test_the_arm_is_held_still_while_the_agent_is_not_stepping(env2d: UR5ReacherEnv) -> None:
    import time

    observation, _ = env2d.reset(seed=2)
    for _ in range(10):
        observation, *_ = env2d.step(np.array([0.3, -0.3]))
    assert np.all(np.abs(observation[2:4]) > 0.2)  # moving
    time.sleep(1.0)  # a long "update" in the middle of an episode
    observation, _, _, _, info = env2d.step(np.array([0.3, -0.3]))
    assert info["overruns"] == 1  # counted once, and the schedule restarted
    # While the agent was away the arm was brought to rest: the step after the pause
    # starts again from (nearly) zero speed.
    assert np.all(np.abs(observation[2:4]) < 0.2)
    done = False
    while not done:
        _, _, _, done, _ = env2d.step(np.zeros(2))
    time.sleep(1.0)  # a learning update between episodes
    state = env2d._runtime.latest_state()
    assert np.all(np.abs(state.qd_actual) < 1e-3)
    env2d.reset()
    _, _, _, _, info = env2d.step(np.zeros(2))
    assert info["overruns"] == 0  # the gap between episodes is never an overrun


def _threads(pid: int) -> dict[int, tuple[int, int]]:
    """Each thread of process ``pid``: its scheduling policy (0 normal, 1 SCHED_FIFO) and
    the CPU it has used (clock ticks), from ``/proc/<pid>/task/<tid>/stat``."""
    from pathlib import Path

    threads = {}
    for task in Path(f"/proc/{pid}/task").iterdir():
        # Fields counted from 1; the text after the name's ")" starts at field 3.
        fields = (task / "stat").read_text().rsplit(")", 1)[1].split()
        used = int(fields[14 - 3]) + int(fields[15 - 3])
        threads[int(task.name)] = (int(fields[41 - 3]), used)
    return threads


def _policy(pid: int) -> dict[int, int]:
    return {tid: policy for tid, (policy, _) in _threads(pid).items()}


def _working_threads_on_fifo(pid: int) -> bool:
    """Every thread of ``pid`` that has done any work runs with SCHED_FIFO (the idle
    ones are pools the libraries start at import, before the priority is set)."""
    import os

    threads = _threads(pid)
    working = [policy for policy, used in threads.values() if used > 0]
    return len(working) >= 2 and set(working) == {os.SCHED_FIFO} and (
        threads[pid][0] == os.SCHED_FIFO
    )


@pytest.mark.realtime
def test_realtime_priority_puts_the_8_ms_path_on_sched_fifo_and_the_update_off_it() -> None:
    import os
    import threading

    from reachlab import pacing

    probe: dict[str, str] = {}

    def try_fifo() -> None:
        probe["refused"] = pacing.apply_scheduling(realtime_priority=5)

    thread = threading.Thread(target=try_fifo)
    thread.start()
    thread.join()
    if probe["refused"]:
        pytest.skip(f"this machine refuses SCHED_FIFO ({probe['refused']})")
    env = UR5ReacherEnv(clock="real", realtime_priority=5, seed=0)
    try:
        env.reset(seed=0)
        for _ in range(5):
            env.step(env.action_space.sample())
        factory = env.factory
        simulator = factory.simulator._process.pid  # type: ignore[union-attr]
        driver = factory.driver._process.pid  # type: ignore[union-attr]
        assert _working_threads_on_fifo(simulator), _threads(simulator)  # the whole robot
        assert _working_threads_on_fifo(driver), _threads(driver)
        ours = _policy(os.getpid())
        environment = next(t for t in threading.enumerate() if t.name == "environment")
        assert ours[environment.native_id] == os.SCHED_FIFO
        assert ours[threading.get_native_id()] == os.SCHED_FIFO  # the agent, stepping
        env.pause_for_update()
        assert _policy(os.getpid())[threading.get_native_id()] == os.SCHED_OTHER
        env.step(env.action_space.sample())  # back on the robot's clock
        assert _policy(os.getpid())[threading.get_native_id()] == os.SCHED_FIFO
    finally:
        env.close()
    assert _policy(os.getpid())[threading.get_native_id()] == os.SCHED_OTHER


def test_realtime_priority_is_validated_and_changes_nothing_in_simulated_time() -> None:
    from reachlab.setup import SetupError

    for wrong in (0, 100, 2.5, True):
        with pytest.raises(SetupError, match="realtime_priority"):
            UR5ReacherEnv(realtime_priority=wrong)
    runs = []
    for priority in (None, 20):
        env = UR5ReacherEnv(realtime_priority=priority, seed=3)
        try:
            observation, _ = env.reset(seed=3)
            trace = [observation]
            for _ in range(50):
                trace.append(env.step(np.full(2, 0.7, dtype=np.float32))[0])
        finally:
            env.close()
        runs.append(np.stack(trace))
    assert np.array_equal(runs[0], runs[1])
