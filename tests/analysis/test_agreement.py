"""The two clocks agree: one policy, one seed, real time and simulated time."""

from __future__ import annotations

import pytest

from reachlab.analysis.agreement import compare, make_policy


@pytest.mark.realtime
def test_fingertip_paths_and_returns_agree_between_the_clocks() -> None:
    agreement = compare(episodes=2, seed=3, policy="jacobian")
    # Measured on a quiet machine: ~1 mm and < 1 %; bounds leave room for a busy one.
    assert max(agreement.path_difference_m) < 0.005, agreement.report()
    assert max(agreement.return_difference) < 0.03, agreement.report()
    assert agreement.measured_latencies_s["actuator_latency"] < 0.005
    report = agreement.report()
    assert "Δfingertip" in report and "observation age" in report


def test_policies_are_deterministic_and_named() -> None:
    from reachlab.env import UR5ReacherEnv

    env = UR5ReacherEnv()
    try:
        observation, _ = env.reset()
        for name in ("jacobian", "sine"):
            policy = make_policy(name, env)
            assert (policy(observation, 3) == policy(observation, 3)).all()
            assert env.action_space.contains(policy(observation, 3))
        with pytest.raises(ValueError, match="policy must be one of"):
            make_policy("telepathy", env)
    finally:
        env.close()
