"""GaussianMLPPolicy: a mean network and a std network, trained by SB3's TRPO and PPO."""

from __future__ import annotations

import copy

import gymnasium as gym
import numpy as np
import pytest
import torch as th
from gymnasium import spaces
from sb3_contrib import TRPO
from stable_baselines3 import PPO
from stable_baselines3.common.distributions import DiagGaussianDistribution, kl_divergence

from reachlab.agents.learners import quiet_logger
from reachlab.agents.policies import LOG_STD_MAX, LOG_STD_MIN, GaussianMLPPolicy

OBS_DIM = 8
ACT_DIM = 2
ACT_BOUND = 0.3


class TinyReach(gym.Env):
    """8-dim observations, 2-dim actions in [-0.3, 0.3]: reward for matching a target."""

    observation_space = spaces.Box(-1.0, 1.0, (OBS_DIM,), np.float32)
    action_space = spaces.Box(-ACT_BOUND, ACT_BOUND, (ACT_DIM,), np.float32)

    def __init__(self, episode_steps: int = 32) -> None:
        self.episode_steps = episode_steps
        self._obs = np.zeros(OBS_DIM, np.float32)
        self._t = 0

    def _draw(self) -> np.ndarray:
        self._obs = self.np_random.uniform(-1.0, 1.0, OBS_DIM).astype(np.float32)
        return self._obs

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        self._t = 0
        return self._draw(), {}

    def step(self, action):
        target = ACT_BOUND * self._obs[:ACT_DIM]
        reward = -float(np.sum((np.asarray(action) - target) ** 2))
        self._t += 1
        return self._draw(), reward, False, self._t >= self.episode_steps, {}


def make_policy(**kwargs) -> GaussianMLPPolicy:
    return GaussianMLPPolicy(
        TinyReach.observation_space, TinyReach.action_space, lambda _: 1e-3, **kwargs
    )


def random_obs(n: int = 16, seed: int = 0) -> th.Tensor:
    rng = np.random.default_rng(seed)
    return th.as_tensor(rng.uniform(-1.0, 1.0, (n, OBS_DIM)), dtype=th.float32)


def std_net_state(policy: GaussianMLPPolicy) -> dict[str, th.Tensor]:
    return {k: v.detach().clone() for k, v in policy.std_net.state_dict().items()}


def make_trpo(seed: int = 3, **policy_kwargs) -> TRPO:
    model = TRPO(
        GaussianMLPPolicy,
        TinyReach(),
        n_steps=256,
        batch_size=64,
        n_critic_updates=2,
        policy_kwargs=policy_kwargs or None,
        seed=seed,
        device="cpu",
    )
    model.set_logger(quiet_logger())
    return model


@pytest.mark.parametrize("log_std_init", [0.0, -0.7])
def test_initial_std_is_exp_log_std_init_in_every_state(log_std_init):
    policy = make_policy(log_std_init=log_std_init)
    with th.no_grad():
        std = policy.get_distribution(random_obs(64)).distribution.stddev
    assert std.shape == (64, ACT_DIM)
    np.testing.assert_allclose(std.numpy(), np.exp(log_std_init), rtol=1e-6)


def test_default_architecture():
    policy = make_policy()
    widths = lambda seq: [m.out_features for m in seq if isinstance(m, th.nn.Linear)]  # noqa: E731
    assert widths(policy.mlp_extractor.policy_net) == [64, 64]
    assert widths(policy.mlp_extractor.value_net) == [64, 64]
    assert widths(policy.std_net.hidden) == [64, 64]
    assert all(isinstance(m, th.nn.Tanh) for m in policy.std_net.hidden[1::2])
    assert policy.std_net.head.out_features == ACT_DIM
    assert not hasattr(policy, "log_std")  # no state-independent std parameter
    assert isinstance(policy.get_distribution(random_obs(2)), DiagGaussianDistribution)


def test_std_comes_from_the_std_network():
    policy = make_policy(std_net_arch=[16])
    with th.no_grad():
        policy.std_net.head.weight.normal_(0.0, 0.2)
        obs = random_obs(32)
        std = policy.get_distribution(obs).distribution.stddev
        raw_log_std = policy.std_net.head(policy.std_net.hidden(obs))
    assert raw_log_std.abs().max() < LOG_STD_MAX  # inside the clamp
    expected = raw_log_std.exp()
    np.testing.assert_allclose(std.numpy(), expected.numpy(), rtol=1e-5)
    assert std[:, 0].std() > 1e-3  # differs between observations


def test_log_std_is_clamped():
    policy = make_policy()
    obs = random_obs(4)
    with th.no_grad():
        policy.std_net.head.bias.fill_(100.0)
        np.testing.assert_allclose(policy.get_log_std(obs).numpy(), LOG_STD_MAX)
        policy.std_net.head.bias.fill_(-100.0)
        np.testing.assert_allclose(policy.get_log_std(obs).numpy(), LOG_STD_MIN)
        log_prob = policy.get_distribution(obs).log_prob(th.zeros(4, ACT_DIM))
    assert th.isfinite(log_prob).all()


def test_deterministic_predict_returns_the_mean():
    policy = make_policy()
    obs = random_obs(8)
    with th.no_grad():
        policy.action_net.bias.fill_(0.05)  # a mean well inside the bounds, away from 0
        mean = policy.get_distribution(obs).distribution.mean.numpy()
    action, _ = policy.predict(obs.numpy(), deterministic=True)
    np.testing.assert_allclose(action, mean, rtol=1e-6)
    sampled, _ = policy.predict(obs.numpy(), deterministic=False)
    assert not np.allclose(sampled, mean)


def test_forward_evaluate_and_values_agree():
    policy = make_policy()
    obs = random_obs(8)
    with th.no_grad():
        actions, values, log_prob = policy(obs)
        values2, log_prob2, entropy = policy.evaluate_actions(obs, actions)
    assert actions.shape == (8, ACT_DIM)
    np.testing.assert_allclose(log_prob2.numpy(), log_prob.numpy(), rtol=1e-6)
    np.testing.assert_allclose(values2.numpy(), values.numpy(), rtol=1e-6)
    np.testing.assert_allclose(policy.predict_values(obs).detach().numpy(), values.numpy())
    # Entropy of a 2-dim Gaussian with std 1: 2 * (0.5 + 0.5 log 2π).
    np.testing.assert_allclose(entropy.numpy(), ACT_DIM * (0.5 + 0.5 * np.log(2 * np.pi)))


def test_separate_features_extractors_work():
    policy = make_policy(share_features_extractor=False)
    obs = random_obs(4)
    actions, _, _ = policy(obs)
    policy.evaluate_actions(obs, actions)
    assert policy.get_log_std(obs).shape == (4, ACT_DIM)


def test_std_net_is_actor_for_trpo():
    model = make_trpo()
    policy = model.policy
    std_names = [name for name, _ in policy.named_parameters() if name.startswith("std_net.")]
    assert len(std_names) == 6
    assert not any("value" in name for name in std_names)
    # TRPO's own selection of actor parameters includes every std-network parameter.
    obs = random_obs(32)
    with th.no_grad():
        old = copy.copy(policy.get_distribution(obs))
    distribution = policy.get_distribution(obs)
    kl = kl_divergence(distribution, old).mean()
    objective = distribution.log_prob(th.zeros(32, ACT_DIM)).mean()
    actor_params, *_ = model._compute_actor_grad(kl, objective)
    actor_ids = {id(p) for p in actor_params}
    assert all(id(p) in actor_ids for p in policy.std_net.parameters())
    assert not any(id(p) in actor_ids for p in policy.value_net.parameters())


def test_trpo_learns_and_moves_the_std_network():
    model = make_trpo()
    before = std_net_state(model.policy)
    model.learn(512)
    after = std_net_state(model.policy)
    assert model.logger.name_to_value["train/is_line_search_success"] > 0
    for name, value in before.items():
        assert not th.equal(value, after[name]), f"std_net.{name} unchanged"
    with th.no_grad():
        std = model.policy.get_distribution(random_obs(64)).distribution.stddev
    assert th.isfinite(std).all()
    assert std[:, 0].std() > 0  # state dependent after training


def test_ppo_works_with_the_policy():
    model = PPO(
        GaussianMLPPolicy,
        TinyReach(),
        n_steps=128,
        batch_size=64,
        n_epochs=2,
        seed=0,
        device="cpu",
    )
    model.set_logger(quiet_logger())
    before = std_net_state(model.policy)
    model.learn(256)
    after = std_net_state(model.policy)
    assert not th.equal(before["head.weight"], after["head.weight"])


def test_seeded_construction_is_reproducible():
    first, second = make_trpo(seed=3).policy.state_dict(), make_trpo(seed=3).policy.state_dict()
    assert first.keys() == second.keys()
    for name in first:
        assert th.equal(first[name], second[name]), name
    other = make_trpo(seed=4).policy.state_dict()
    assert not th.equal(first["std_net.hidden.0.weight"], other["std_net.hidden.0.weight"])


def test_save_load_round_trip(tmp_path):
    model = make_trpo(std_net_arch=[32], log_std_init=-0.5)
    model.learn(256)
    obs = random_obs(16).numpy()
    path = tmp_path / "trpo_gaussian_mlp"
    model.save(path)
    loaded = TRPO.load(path, device="cpu")
    assert isinstance(loaded.policy, GaussianMLPPolicy)
    assert loaded.policy.std_net_arch == [32]
    assert loaded.policy.log_std_init == -0.5
    for name, value in model.policy.state_dict().items():
        assert th.equal(value, loaded.policy.state_dict()[name]), name
    np.testing.assert_array_equal(
        loaded.predict(obs, deterministic=True)[0], model.predict(obs, deterministic=True)[0]
    )
    with th.no_grad():
        np.testing.assert_array_equal(
            loaded.policy.get_log_std(th.as_tensor(obs)).numpy(),
            model.policy.get_log_std(th.as_tensor(obs)).numpy(),
        )
    loaded.set_env(TinyReach())
    loaded.set_logger(quiet_logger())
    loaded.learn(256, reset_num_timesteps=False)  # and it keeps training


@pytest.mark.parametrize("option", ["use_sde", "squash_output"])
def test_unsupported_options_are_refused(option):
    with pytest.raises(ValueError, match=option):
        make_policy(**{option: True})


def test_discrete_actions_and_bad_arguments_are_refused():
    with pytest.raises(ValueError, match="Box"):
        GaussianMLPPolicy(TinyReach.observation_space, spaces.Discrete(3), lambda _: 1e-3)
    with pytest.raises(ValueError, match="log_std_init"):
        make_policy(log_std_init=5.0)
    with pytest.raises(ValueError, match="std_net_arch"):
        make_policy(std_net_arch=[64, 0])


def test_without_ortho_init_the_initial_std_is_still_uniform():
    policy = make_policy(ortho_init=False, log_std_init=-1.0)
    with th.no_grad():
        np.testing.assert_allclose(policy.get_log_std(random_obs(8)).numpy(), -1.0)
