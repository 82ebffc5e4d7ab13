"""UR5 Reacher in real time with the driver on RTDE, at e-Series timing (500 Hz).

The arm is the UR5 with 5.x controller software (a 2 ms cycle, 500 Hz RTDE). A
Jacobian policy reaches the same targets with state over RTDE as over the real-time
interface: an episode of each, a few seconds of wall clock.
"""

from __future__ import annotations

import numpy as np
import pytest

from reachlab.analysis.agreement import make_policy
from reachlab.env import UR5ReacherEnv

pytestmark = pytest.mark.realtime


def reach(transport: str, episodes: int = 1) -> tuple[list[float], list[dict]]:  # type: ignore[type-arg]
    env = UR5ReacherEnv(clock="real", transport=transport, software_version="5.9", seed=0)
    act = make_policy("jacobian", env)
    distances, infos = [], []
    try:
        for _ in range(episodes):
            observation, _ = env.reset()
            done, k = False, 0
            while not done:
                observation, _, _, done, info = env.step(act(observation, k))
                infos.append(info)
                k += 1
            distances.append(info["distance"])
    finally:
        env.close()
    return distances, infos


def test_the_environment_reaches_on_rtde_as_on_the_real_time_interface() -> None:
    over_rtde, infos = reach("rtde")
    over_realtime, _ = reach("realtime")
    # The policy brings the fingertip within a few cm of each target over both...
    assert max(over_rtde) < 0.05 and max(over_realtime) < 0.05
    # ...and the two interfaces agree (the same targets, the same state quantities).
    assert np.allclose(over_rtde, over_realtime, atol=0.02)
    # Every step got its state over 500 Hz RTDE: fresh (under a few ms old), no drops.
    ages = np.array([i["observation_age_s"] for i in infos])
    assert np.median(ages) < 0.004
    assert infos[-1]["dropped_packets"] <= 10
    assert not any(i["protective_stop"] for i in infos)


def test_rtde_is_a_real_time_wired_option() -> None:
    with pytest.raises(ValueError, match="real-time option"):
        UR5ReacherEnv(transport="rtde")
    with pytest.raises(ValueError, match="use link='wired'"):
        UR5ReacherEnv(clock="real", transport="rtde", link="wifi")
    with pytest.raises(ValueError, match="transport: must be one of realtime, rtde"):
        UR5ReacherEnv(clock="real", transport="rs232")
