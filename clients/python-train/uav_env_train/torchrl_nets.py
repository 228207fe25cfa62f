"""The TorchRL trainer's networks, built and initialized as SB3's `MlpPolicy` builds its policy
and value networks, and the deterministic actor `uav-env-eval` loads from a saved run."""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any

import torch
from torch import nn

from .normalization import ObsNormalizer
from .presets import activation_class


class GaussianHead(nn.Module):
    """obs → (loc, scale): the mean from `net`, the scale from one learned log-std per action
    dimension, independent of the state (SB3's `DiagGaussianDistribution`)."""

    def __init__(self, net: nn.Module, act_dim: int, log_std_init: float) -> None:
        super().__init__()
        self.net = net
        self.log_std = nn.Parameter(torch.full((act_dim,), float(log_std_init)))

    def forward(self, obs: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        loc = self.net(obs)
        return loc, self.log_std.exp().expand_as(loc)


def _orthogonal_init(net: nn.Module, out_gain: float) -> None:
    """SB3's initialization: orthogonal weights (gain √2 in hidden layers, `out_gain` in the
    output layer), zero biases. `MultiAgentMLP` keeps its layers' parameters in ``params``."""
    layers = sorted({key[0] for key in net.params.keys(True, True)}, key=int)
    with torch.no_grad():
        for layer in layers:
            gain = out_gain if layer == layers[-1] else math.sqrt(2)
            nn.init.orthogonal_(net.params[layer, "weight"], gain=gain)
            nn.init.zeros_(net.params[layer, "bias"])


def networks(obs_dim: int, act_dim: int, uavs: int, h: dict[str, Any], mappo: bool):
    """The actor (a `GaussianHead` over a `MultiAgentMLP`) and the critic, built and
    initialized as SB3's `MlpPolicy` builds its policy and value networks."""
    from torchrl.modules import MultiAgentMLP

    common = {
        "n_agents": uavs,
        "share_params": True,
        "depth": len(h["net_arch"]),
        "num_cells": list(h["net_arch"]),
        "activation_class": activation_class(h["activation"]),
    }
    mean = MultiAgentMLP(
        n_agent_inputs=obs_dim, n_agent_outputs=act_dim, centralized=False, **common
    )
    _orthogonal_init(mean, out_gain=0.01)
    critic = MultiAgentMLP(n_agent_inputs=obs_dim, n_agent_outputs=1, centralized=mappo, **common)
    _orthogonal_init(critic, out_gain=1.0)
    return GaussianHead(mean, act_dim, h["log_std_init"]), critic


class DeterministicActor(nn.Module):
    """obs [..., U, O] → the policy's mean action tanh(loc) [..., U, D], after the training
    run's observation normalization when it had one."""

    def __init__(self, net: nn.Module, obs_norm: dict[str, Any] | None = None) -> None:
        super().__init__()
        self.net = net
        self.normalizer = None
        if obs_norm is not None:
            self.normalizer = ObsNormalizer(len(obs_norm["mean"]))
            self.normalizer.load(obs_norm)

    def distribution(self, obs: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """(loc, scale) of the policy's TanhNormal for `obs`, after the normalization."""
        if self.normalizer is not None:
            obs = torch.from_numpy(self.normalizer(obs.numpy()))
        return self.net(obs)

    def forward(self, obs: torch.Tensor) -> torch.Tensor:
        loc, _ = self.distribution(obs)
        return torch.tanh(loc)


def load_actor(path: Path) -> tuple[DeterministicActor, dict[str, Any]]:
    """The deterministic actor and metadata saved by `train` (final model or checkpoint)."""
    saved = torch.load(path, map_location="cpu", weights_only=False)
    meta = saved["meta"]
    actor, _ = networks(
        meta["obs_dim"], meta["act_dim"], meta["uavs"], meta["hparams"], meta["mappo"]
    )
    actor.load_state_dict(saved["actor"])
    actor.eval()
    return DeterministicActor(actor, saved.get("obs_norm")), meta
