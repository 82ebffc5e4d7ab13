"""The two clocks agree: one policy, one seed, real time and simulated time."""

from __future__ import annotations

import pytest

from reachlab.analysis.agreement import compare, make_policy


@pytest.mark.realtime
def test_fingertip_paths_and_returns_agree_between_the_clocks() -> None:
    agreement = compare(episodes=1, seed=3, policy="jacobian")
    # Measured on a quiet machine: ~1 mm and < 1 % (docs/simulated-time.md). Real time
    # does not repeat itself exactly (a busy machine shifts which packet a command
    # rides), so each episode's bound adds how far two real-time runs of it differ: the
    # clocks must agree as closely as real time agrees with itself, within 5 mm and 3 %.
    assert agreement.real_repeatability is not None
    paths_again, returns_again = agreement.real_repeatability
    for between_clocks, real_again in zip(agreement.path_difference_m, paths_again, strict=True):
        assert between_clocks < 0.005 + real_again, agreement.report()
    for between_clocks, real_again in zip(
        agreement.return_difference, returns_again, strict=True
    ):
        assert between_clocks < 0.03 + real_again, agreement.report()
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
