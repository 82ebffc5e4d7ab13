"""Gaussian policy with a learned, state-dependent standard deviation, for SB3's TRPO/PPO.

The study trains TRPO with "a Gaussian policy whose mean and standard deviation are both
neural networks" (Mahmood et al. 2018), which is rllab's ``GaussianMLPPolicy`` with
``adaptive_std=True``. "Both networks" means two separate MLPs on the observation
features:

* the **mean network**: ``net_arch["pi"]`` (default two hidden layers of 64, tanh),
  then a linear layer to one mean per action dimension (SB3's ``mlp_extractor`` policy
  branch and ``action_net``);
* the **std network** (:class:`StdNetwork`, attribute ``std_net``): its own hidden layers
  ``std_net_arch`` (default two of 64, tanh), then a linear layer to one log standard
  deviation per action dimension, clamped to [:data:`LOG_STD_MIN`, :data:`LOG_STD_MAX`].

The critic is a third MLP, ``net_arch["vf"]`` (default two hidden layers of 64, tanh).
The std network's last layer starts with zero weights and bias ``log_std_init`` (default
0), so the initial std is ``exp(log_std_init)`` (= 1) for every state; it becomes state
dependent once training moves those weights. (rllab's adaptive std starts with random
output weights and a zero bias instead, so its initial std is only about 1 and already
varies a little with the state.)

Why a std network: rllab lets the exploration noise adapt per state, e.g. large far from
the target and small near it, and the study uses that form. The state-independent
alternative is SB3's stock ``MlpPolicy`` (``ActorCriticPolicy``), whose std is one
learned ``log_std`` parameter per action dimension, the same in every state.

Use: ``TRPO(GaussianMLPPolicy, env, policy_kwargs={"std_net_arch": [64, 64]})`` (sb3-contrib)
or ``PPO(GaussianMLPPolicy, env)``. The distribution is SB3's ``DiagGaussianDistribution``,
so TRPO's KL divergence, line search and PPO's entropy work unchanged. None of the std
network's parameter names contains "value": TRPO skips such parameters when it builds the
actor's natural gradient, and the std network belongs to the actor (its parameters get a KL
gradient, are moved by the line search and are left alone by the critic's updates).
"""

from __future__ import annotations

import math
from functools import partial
from typing import Any

import numpy as np
import torch as th
from gymnasium import spaces
from stable_baselines3.common.distributions import DiagGaussianDistribution
from stable_baselines3.common.policies import ActorCriticPolicy, BaseModel
from stable_baselines3.common.torch_layers import BaseFeaturesExtractor, FlattenExtractor
from stable_baselines3.common.type_aliases import PyTorchObs, Schedule
from torch import nn

__all__ = [
    "DEFAULT_STD_NET_ARCH",
    "LOG_STD_MAX",
    "LOG_STD_MIN",
    "GaussianMLPPolicy",
    "StdNetwork",
]

LOG_STD_MIN = -20.0
"""Lower clamp of the log std (std ≈ 2e-9): keeps the Gaussian's scale positive."""
LOG_STD_MAX = 2.0
"""Upper clamp of the log std (std ≈ 7.4): far above any action bound of the task."""
DEFAULT_STD_NET_ARCH = (64, 64)
"""Hidden layers of the std network when ``std_net_arch`` is not given."""


class StdNetwork(nn.Module):
    """Features -> log std per action dimension: an MLP, then a linear head, clamped.

    The head starts with zero weights and bias ``log_std_init``, so the initial log std
    is ``log_std_init`` for every input.

    :param features_dim: size of the input features
    :param action_dim: number of action dimensions (outputs)
    :param net_arch: widths of the hidden layers (may be empty: linear in the features)
    :param activation_fn: activation after each hidden layer
    :param log_std_init: initial log std (the head's bias)
    """

    def __init__(
        self,
        features_dim: int,
        action_dim: int,
        net_arch: list[int],
        activation_fn: type[nn.Module],
        log_std_init: float,
    ) -> None:
        super().__init__()
        layers: list[nn.Module] = []
        last = features_dim
        for width in net_arch:
            layers += [nn.Linear(last, width), activation_fn()]
            last = width
        self.hidden = nn.Sequential(*layers)
        self.head = nn.Linear(last, action_dim)
        self.reset_head(log_std_init)

    def reset_head(self, log_std_init: float) -> None:
        """Zero the head's weights and set its bias: log std = ``log_std_init`` everywhere."""
        with th.no_grad():
            self.head.weight.zero_()
            self.head.bias.fill_(log_std_init)

    def forward(self, features: th.Tensor) -> th.Tensor:
        return th.clamp(self.head(self.hidden(features)), LOG_STD_MIN, LOG_STD_MAX)


class GaussianMLPPolicy(ActorCriticPolicy):
    """Actor-critic policy whose Gaussian has a mean network and a std network.

    Takes everything :class:`~stable_baselines3.common.policies.ActorCriticPolicy` takes,
    plus the std network's options. Only ``Box`` action spaces; no gSDE, no squashing.

    :param std_net_arch: hidden layers of the std network; None means ``[64, 64]``
    :param std_activation_fn: activation of the std network's hidden layers (tanh, as
        rllab's ``std_hidden_nonlinearity``), independent of ``activation_fn``
    :param log_std_init: initial log std, the same for every state (default 0: std 1)
    :param use_sde: not supported (must be False)
    :param squash_output: not supported (must be False)
    :param full_std: gSDE only; accepted for SB3's save/load and ignored
    :param use_expln: gSDE only; accepted for SB3's save/load and ignored
    """

    std_net: StdNetwork

    def __init__(
        self,
        observation_space: spaces.Space,
        action_space: spaces.Space,
        lr_schedule: Schedule,
        net_arch: list[int] | dict[str, list[int]] | None = None,
        activation_fn: type[nn.Module] = nn.Tanh,
        ortho_init: bool = True,
        use_sde: bool = False,
        log_std_init: float = 0.0,
        full_std: bool | None = True,
        use_expln: bool | None = False,
        squash_output: bool | None = False,
        features_extractor_class: type[BaseFeaturesExtractor] = FlattenExtractor,
        features_extractor_kwargs: dict[str, Any] | None = None,
        share_features_extractor: bool = True,
        normalize_images: bool = True,
        optimizer_class: type[th.optim.Optimizer] = th.optim.Adam,
        optimizer_kwargs: dict[str, Any] | None = None,
        std_net_arch: list[int] | None = None,
        std_activation_fn: type[nn.Module] = nn.Tanh,
    ) -> None:
        unsupported = [
            name
            for name, value in (("use_sde", use_sde), ("squash_output", squash_output))
            if value
        ]
        if unsupported:
            raise ValueError(
                f"GaussianMLPPolicy does not support {' and '.join(unsupported)}: "
                "its std comes from the std network (use MlpPolicy for gSDE)"
            )
        if not isinstance(action_space, spaces.Box):
            raise ValueError(
                f"GaussianMLPPolicy needs a Box action space, got {type(action_space).__name__}"
            )
        if not (math.isfinite(log_std_init) and LOG_STD_MIN <= log_std_init <= LOG_STD_MAX):
            raise ValueError(
                f"log_std_init must lie in [{LOG_STD_MIN}, {LOG_STD_MAX}], got {log_std_init}"
            )
        arch = list(DEFAULT_STD_NET_ARCH if std_net_arch is None else std_net_arch)
        if not all(isinstance(width, int) and width > 0 for width in arch):
            raise ValueError(f"std_net_arch must be positive layer widths, got {std_net_arch}")
        # Read by _build, which ActorCriticPolicy.__init__ calls.
        self.std_net_arch = arch
        self.std_activation_fn = std_activation_fn
        super().__init__(
            observation_space,
            action_space,
            lr_schedule,
            net_arch=net_arch,
            activation_fn=activation_fn,
            ortho_init=ortho_init,
            use_sde=False,
            log_std_init=float(log_std_init),
            features_extractor_class=features_extractor_class,
            features_extractor_kwargs=features_extractor_kwargs,
            share_features_extractor=share_features_extractor,
            normalize_images=normalize_images,
            optimizer_class=optimizer_class,
            optimizer_kwargs=optimizer_kwargs,
        )

    def _get_constructor_parameters(self) -> dict[str, Any]:
        data = super()._get_constructor_parameters()
        data.update(
            std_net_arch=list(self.std_net_arch),
            std_activation_fn=self.std_activation_fn,
            share_features_extractor=self.share_features_extractor,
        )
        return data

    def _build(self, lr_schedule: Schedule) -> None:
        """Create the mean, std and value networks and the optimizer (over all of them)."""
        self._build_mlp_extractor()
        action_dim = self.action_dist.action_dim
        self.action_net = nn.Linear(self.mlp_extractor.latent_dim_pi, action_dim)
        self.std_net = StdNetwork(
            self.pi_features_extractor.features_dim,
            action_dim,
            self.std_net_arch,
            self.std_activation_fn,
            self.log_std_init,
        )
        self.value_net = nn.Linear(self.mlp_extractor.latent_dim_vf, 1)
        if self.ortho_init:
            # SB3's gains for the features extractor, mean network and critic; the std
            # network's hidden layers get the mean network's gain. Its head keeps the
            # zero weights that make the initial std state independent.
            module_gains: dict[nn.Module, float] = {
                self.mlp_extractor: np.sqrt(2),
                self.action_net: 0.01,
                self.value_net: 1.0,
                self.std_net.hidden: np.sqrt(2),
            }
            if self.share_features_extractor:
                module_gains[self.features_extractor] = np.sqrt(2)
            else:
                module_gains[self.pi_features_extractor] = np.sqrt(2)
                module_gains[self.vf_features_extractor] = np.sqrt(2)
            for module, gain in module_gains.items():
                module.apply(partial(self.init_weights, gain=gain))
        self.optimizer = self.optimizer_class(  # type: ignore[call-arg]
            self.parameters(), lr=lr_schedule(1), **self.optimizer_kwargs
        )

    def _latents(self, obs: PyTorchObs) -> tuple[th.Tensor, th.Tensor, th.Tensor]:
        """Actor features (the std network's input), actor latent and critic latent."""
        features = self.extract_features(obs)
        if self.share_features_extractor:
            assert isinstance(features, th.Tensor)
            latent_pi, latent_vf = self.mlp_extractor(features)
            return features, latent_pi, latent_vf
        pi_features, vf_features = features
        return (
            pi_features,
            self.mlp_extractor.forward_actor(pi_features),
            self.mlp_extractor.forward_critic(vf_features),
        )

    def _pi_features(self, obs: PyTorchObs) -> th.Tensor:
        return BaseModel.extract_features(self, obs, self.pi_features_extractor)

    def _get_action_dist_from_latent(  # type: ignore[override]
        self, latent_pi: th.Tensor, pi_features: th.Tensor | None = None
    ) -> DiagGaussianDistribution:
        """The Gaussian: mean from the actor latent, log std from the std network.

        Unlike SB3's, it needs the actor's features too, and it returns a new
        distribution object on every call (SB3 refills one shared object).
        """
        if pi_features is None:
            raise TypeError("GaussianMLPPolicy's distribution needs the actor's features")
        mean_actions = self.action_net(latent_pi)
        log_std = self.std_net(pi_features)
        return DiagGaussianDistribution(self.action_dist.action_dim).proba_distribution(
            mean_actions, log_std
        )

    def forward(
        self, obs: th.Tensor, deterministic: bool = False
    ) -> tuple[th.Tensor, th.Tensor, th.Tensor]:
        pi_features, latent_pi, latent_vf = self._latents(obs)
        values = self.value_net(latent_vf)
        distribution = self._get_action_dist_from_latent(latent_pi, pi_features)
        actions = distribution.get_actions(deterministic=deterministic)
        log_prob = distribution.log_prob(actions)
        actions = actions.reshape((-1, *self.action_space.shape))  # type: ignore[misc]
        return actions, values, log_prob

    def evaluate_actions(
        self, obs: PyTorchObs, actions: th.Tensor
    ) -> tuple[th.Tensor, th.Tensor, th.Tensor | None]:
        pi_features, latent_pi, latent_vf = self._latents(obs)
        distribution = self._get_action_dist_from_latent(latent_pi, pi_features)
        log_prob = distribution.log_prob(actions)
        values = self.value_net(latent_vf)
        return values, log_prob, distribution.entropy()

    def get_distribution(self, obs: PyTorchObs) -> DiagGaussianDistribution:
        pi_features = self._pi_features(obs)
        latent_pi = self.mlp_extractor.forward_actor(pi_features)
        return self._get_action_dist_from_latent(latent_pi, pi_features)

    def get_log_std(self, obs: PyTorchObs) -> th.Tensor:
        """The (clamped) log std per action dimension, shape (batch, action_dim)."""
        return self.std_net(self._pi_features(obs))
