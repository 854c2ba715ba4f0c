"""The DDPG pursuit policy of Table 8 for SB3: 400×300 MLPs, ReLU hidden layers, tanh actor output,
batch normalisation on the hidden layers (a switch), and a fixed observation transform.

SB3's ``TD3Policy`` (which DDPG uses) has no batch-norm switch, so the actor and critic are
rebuilt here with named layers. SB3 already puts the online networks in train mode for gradient
steps and in eval mode for acting, keeps the targets in eval mode and copies their BN running
statistics (``running_*``) after each update.

The observation transform runs inside the networks (features extractor), so the env stays in
physical units and the 702 recorded activations are what the actor computes after it.
"""
from __future__ import annotations

from collections import OrderedDict
from dataclasses import dataclass, field
from typing import Any

import gymnasium as gym
import numpy as np
import torch as th
from stable_baselines3.common.torch_layers import BaseFeaturesExtractor
from stable_baselines3.td3.policies import Actor, TD3Policy
from stable_baselines3.common.policies import ContinuousCritic
from torch import nn

from stages.schemas import POLICY_ACTIVATION_DIM as ACTIVATION_DIM
from stages.simulate.games import OBS_LAYOUT, ObsLayout

# Hooked layers of the actor: 400 + 300 post-ReLU, 2 post-tanh = ACTIVATION_DIM activations (Figure 15).
ACTIVATION_LAYERS = ("mu.relu1", "mu.relu2", "mu.tanh")

# Physical scales for the network's inputs (m, m/s, m²).
POS_SCALE, SPEED_SCALE, RANGE_SCALE = 1200.0, 8.0, 1000.0


@dataclass(frozen=True)
class ResidualLayout(ObsLayout):
    """The residual variant's observation (stages.train.ddpg.ResidualEnv): the full layout plus the
    guidance law's command (accel, φ) at ``command``."""

    command: slice = field(default_factory=lambda: slice(18, 20))


RESIDUAL_LAYOUT = ResidualLayout(20, target=OBS_LAYOUT["full"].target, cov=OBS_LAYOUT["full"].cov,
                                 pursuer=OBS_LAYOUT["full"].pursuer)


class PursuitFeatures(BaseFeaturesExtractor):
    """Fixed (parameter-free) transform of the physical observation.

    ``egocentric`` (observations with velocities: full, no_covariance): the target's position and
    velocity relative to the pursuer in the pursuer's heading frame (heading = direction of its
    estimated velocity), the unit line-of-sight vector in that frame, the pursuer's speed, the
    range (8 features), then the 10 covariance entries on a signed log scale where the observation
    has them (full: 18 features).
    ``scaled``: the raw observation divided by fixed physical scales (covariance on a signed log
    scale).
    Either way the residual variant's law command (accel, φ; 20-d observations) comes last,
    divided by ``command_scale`` (the action's half-range: max_accel, ω·dt), so it lies in [-1, 1].
    """

    def __init__(self, observation_space: gym.spaces.Box, transform: str = "egocentric",
                 command_scale: tuple[float, float] | None = None):
        obs_dim = observation_space.shape[0]
        layouts = {layout.dim: layout for layout in (*OBS_LAYOUT.values(), RESIDUAL_LAYOUT)}
        if obs_dim not in layouts:
            raise ValueError(f"no observation kind has {obs_dim} columns (known: {sorted(layouts)})")
        layout = layouts[obs_dim]
        if transform not in ("egocentric", "scaled"):
            raise ValueError(f"transform must be 'egocentric' or 'scaled', got {transform!r}")
        if transform == "egocentric" and not layout.has_velocity:
            raise ValueError(f"the egocentric transform needs velocities in the observation, got {obs_dim}-d")
        self.command = getattr(layout, "command", None)
        if self.command is not None and command_scale is None:
            raise ValueError(f"{obs_dim}-d observations hold a law's command: give its command_scale")
        n_cov = 0 if layout.cov is None else 10
        n_command = 0 if self.command is None else 2
        super().__init__(observation_space, features_dim=(8 + n_cov + n_command) if transform == "egocentric"
                         else obs_dim)
        self.transform = transform
        self.layout = layout
        self.command_scale = None if command_scale is None else tuple(float(x) for x in command_scale)

    @staticmethod
    def _signed_log(x: th.Tensor) -> th.Tensor:
        return th.sign(x) * th.log1p(x.abs()) / 10.0

    def _scaled_state(self, part: th.Tensor) -> list[th.Tensor]:
        out = [part[:, :2] / POS_SCALE]
        if part.shape[1] == 4:
            out.append(part[:, 2:4] / SPEED_SCALE)
        return out

    def forward(self, obs: th.Tensor) -> th.Tensor:
        lay = self.layout
        target, pursuer = obs[:, lay.target], obs[:, lay.pursuer]
        cov = [] if lay.cov is None else [self._signed_log(obs[:, lay.cov])]
        command = [] if self.command is None else \
            [obs[:, self.command] / th.as_tensor(self.command_scale, dtype=obs.dtype)]
        if self.transform == "scaled":
            return th.cat([*self._scaled_state(target), *cov, *self._scaled_state(pursuer), *command], dim=1)
        rel = target[:, :2] - pursuer[:, :2]
        u = pursuer[:, 2:4]
        speed = th.linalg.vector_norm(u, dim=1, keepdim=True)
        c, s = (u / speed.clamp_min(1e-6)).unbind(1)
        c = th.where(speed[:, 0] > 1e-6, c, th.ones_like(c))
        s = th.where(speed[:, 0] > 1e-6, s, th.zeros_like(s))

        def body(v: th.Tensor) -> th.Tensor:  # rotate world → pursuer heading frame
            return th.stack([c * v[:, 0] + s * v[:, 1], -s * v[:, 0] + c * v[:, 1]], dim=1)

        rng = th.linalg.vector_norm(rel, dim=1, keepdim=True)
        rel_body = body(rel)
        los = rel_body / rng.clamp_min(1e-6)  # the target's direction off the nose (cos, sin)
        return th.cat([rel_body / RANGE_SCALE, los, body(target[:, 2:4]) / SPEED_SCALE, speed / 2.0,
                       rng / RANGE_SCALE, *cov, *command], dim=1)


def mlp(in_dim: int, out_dim: int, hidden: tuple[int, int], batch_norm: bool, squash: bool) -> nn.Sequential:
    """Linear–[BN]–ReLU–Linear–[BN]–ReLU–Linear[–tanh] with named layers (hooks address them)."""
    h1, h2 = hidden
    layers: list[tuple[str, nn.Module]] = [
        ("fc1", nn.Linear(in_dim, h1)), ("bn1", nn.BatchNorm1d(h1) if batch_norm else nn.Identity()),
        ("relu1", nn.ReLU()),
        ("fc2", nn.Linear(h1, h2)), ("bn2", nn.BatchNorm1d(h2) if batch_norm else nn.Identity()),
        ("relu2", nn.ReLU()),
        ("out", nn.Linear(h2, out_dim)),
    ]
    if squash:
        layers.append(("tanh", nn.Tanh()))
    return nn.Sequential(OrderedDict(layers))


class PursuitActor(Actor):
    """SB3 Actor whose ``mu`` is :func:`mlp` (optionally batch-normalised)."""

    def __init__(self, *args: Any, batch_norm: bool = True, **kwargs: Any):
        super().__init__(*args, **kwargs)
        self.batch_norm = batch_norm
        hidden = tuple(self.net_arch)
        self.mu = mlp(self.features_dim, int(np.prod(self.action_space.shape)), hidden, batch_norm, squash=True)

    def _get_constructor_parameters(self) -> dict[str, Any]:
        return {**super()._get_constructor_parameters(), "batch_norm": self.batch_norm}


class PursuitCritic(ContinuousCritic):
    """SB3 ContinuousCritic whose Q-networks are :func:`mlp` on [features, action]."""

    def __init__(self, *args: Any, batch_norm: bool = True, **kwargs: Any):
        super().__init__(*args, **kwargs)
        net_arch = kwargs.get("net_arch", args[2] if len(args) > 2 else None)
        features_dim = kwargs.get("features_dim", args[4] if len(args) > 4 else None)
        action_dim = int(np.prod(self.action_space.shape))
        self.q_networks = []
        for idx in range(self.n_critics):
            q_net = mlp(features_dim + action_dim, 1, tuple(net_arch), batch_norm, squash=False)
            self.add_module(f"qf{idx}", q_net)
            self.q_networks.append(q_net)


class PursuitPolicy(TD3Policy):
    """TD3Policy (used by SB3's DDPG) with the BN-switchable actor and critic above."""

    def __init__(self, *args: Any, batch_norm: bool = True, **kwargs: Any):
        self.batch_norm = batch_norm
        super().__init__(*args, **kwargs)

    def make_actor(self, features_extractor: BaseFeaturesExtractor | None = None) -> PursuitActor:
        kwargs = self._update_features_extractor(self.actor_kwargs, features_extractor)
        return PursuitActor(**kwargs, batch_norm=self.batch_norm).to(self.device)

    def make_critic(self, features_extractor: BaseFeaturesExtractor | None = None) -> PursuitCritic:
        kwargs = self._update_features_extractor(self.critic_kwargs, features_extractor)
        return PursuitCritic(**kwargs, batch_norm=self.batch_norm).to(self.device)

    def _get_constructor_parameters(self) -> dict[str, Any]:
        return {**super()._get_constructor_parameters(), "batch_norm": self.batch_norm}


def actor_inputs(obs: np.ndarray, transform: str = "egocentric",
                 command_scale: tuple[float, float] | None = None) -> np.ndarray:
    """What the actor's first layer sees for physical observations (N, obs_dim): the fixed
    :class:`PursuitFeatures` transform, as float32 (N, features)."""
    obs = np.asarray(obs)
    space = gym.spaces.Box(-np.inf, np.inf, (obs.shape[1],), dtype=np.float32)
    with th.no_grad():
        return PursuitFeatures(space, transform, command_scale)(th.as_tensor(obs, dtype=th.float32)).numpy()
