"""The TorchRL trainer's networks, built and initialized as SB3's `MlpPolicy` builds its policy
and value networks, and the deterministic actor `uav-env-eval` loads from a saved run.

The conv1d family puts `conv1d.LidarEncoder` in front of each head (`Encoded`), as SB3's
`LidarFeatures` does, with one difference: SB3 shares one encoder between the policy and the
value heads (its default ``share_features_extractor``), while here the actor and the critic
each have their own, because this trainer keeps the two apart (their gradients are clipped
separately, and MAPPO's critic reads every UAV's encoding at once)."""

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


class Encoded(nn.Module):
    """``[..., U, O]`` → `head` (a `MultiAgentMLP`) over each UAV's `encoder` output."""

    def __init__(self, encoder: nn.Module, head: nn.Module) -> None:
        super().__init__()
        self.encoder = encoder
        self.head = head

    def forward(self, obs: torch.Tensor) -> torch.Tensor:
        return self.head(self.encoder(obs))


def _encoder(split: dict[str, Any], h: dict[str, Any]) -> nn.Module:
    """The conv1d family's encoder for a layout's `split` (``scans``, ``rest``), its linear
    layer initialized as SB3 initializes a features extractor (orthogonal, gain √2; SB3 leaves
    1-D convolutions at torch's default)."""
    from .conv1d import LidarEncoder

    encoder = LidarEncoder(
        [tuple(s) for s in split["scans"]],
        split["rest"],
        filters=h["conv_filters"],
        kernels=h["conv_kernels"],
        strides=h["conv_strides"],
        fc=h["conv_fc"],
    )
    with torch.no_grad():
        for m in encoder.modules():
            if isinstance(m, nn.Linear):
                nn.init.orthogonal_(m.weight, gain=math.sqrt(2))
                nn.init.zeros_(m.bias)
    return encoder


class StateCritic(nn.Module):
    """MAPPO's critic over the server's global state: ``(obs [..., U, O], state [..., U, S])``
    → value [..., U, 1], one MLP shared by every UAV over the arena's global state (the same
    row for each UAV of an arena) concatenated with the UAV's own observation (after its
    `encoder`, for the conv1d family). The own observation is what tells the UAVs apart, so
    each gets its own value (its own progress and reward) from the one state; a one-hot of
    the slot would say which UAV but not what it sees, and the state's tiles already carry
    every slot's position and target."""

    def __init__(self, head: nn.Module, encoder: nn.Module | None = None) -> None:
        super().__init__()
        self.head = head
        self.encoder = encoder

    def forward(self, obs: torch.Tensor, state: torch.Tensor) -> torch.Tensor:
        own = obs if self.encoder is None else self.encoder(obs)
        return self.head(torch.cat([state, own], dim=-1))


#: The MAPPO critic's inputs (``--critic``): every UAV's observation of the arena
#: concatenated (`MultiAgentMLP(centralized=True)`), or the server's global state with the
#: UAV's own observation (`StateCritic`).
CRITIC_INPUTS = ("obs", "state")


def networks(
    obs_dim: int,
    act_dim: int,
    uavs: int,
    h: dict[str, Any],
    mappo: bool,
    split: dict[str, Any] | None = None,
    critic_input: str = "obs",
    state_dim: int = 0,
):
    """The actor (a `GaussianHead` over a `MultiAgentMLP`) and the critic, built and
    initialized as SB3's `MlpPolicy` builds its policy and value networks; with `split` (the
    conv1d family: `conv1d.split_layout` of the observation as ``scans``/``rest``), each over
    its own `LidarEncoder`. With `mappo` and ``critic_input="state"`` the critic is a
    `StateCritic` over the arena's global state of `state_dim` elements; the actor is the
    same whatever the critic (it reads one UAV's observation, never the state)."""
    from torchrl.modules import MultiAgentMLP

    if critic_input not in CRITIC_INPUTS:
        raise ValueError(f"critic input must be one of {list(CRITIC_INPUTS)}, got {critic_input!r}")
    state_critic = mappo and critic_input == "state"
    if state_critic and state_dim < 1:
        raise ValueError("a global-state critic needs the scenario's global state (state_dim 0)")

    if split is not None:
        # Built first, so the heads take the same random numbers whichever comes after.
        encoders = (_encoder(split, h), _encoder(split, h))
        obs_dim = encoders[0].out_dim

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
    if state_critic:
        # Each UAV's value from (state, own observation): decentralized over the agents, the
        # arena-wide part being the state itself.
        critic = MultiAgentMLP(
            n_agent_inputs=state_dim + obs_dim, n_agent_outputs=1, centralized=False, **common
        )
    else:
        critic = MultiAgentMLP(
            n_agent_inputs=obs_dim, n_agent_outputs=1, centralized=mappo, **common
        )
    _orthogonal_init(critic, out_gain=1.0)
    if state_critic:
        critic = StateCritic(critic, encoders[1] if split is not None else None)
        if split is not None:
            mean = Encoded(encoders[0], mean)
    elif split is not None:
        mean, critic = Encoded(encoders[0], mean), Encoded(encoders[1], critic)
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
        meta["obs_dim"],
        meta["act_dim"],
        meta["uavs"],
        meta["hparams"],
        meta["mappo"],
        meta.get("split"),
        meta.get("critic", "obs"),
        meta.get("state_dim", 0),
    )
    actor.load_state_dict(saved["actor"])
    actor.eval()
    return DeterministicActor(actor, saved.get("obs_norm")), meta
