"""Saved policies as `Controller`s: SB3 ``.zip`` models, TorchRL ``.pt`` actors and exported
``.onnx`` policies.

Each acts on each UAV's own observation, normalized with the statistics saved beside the model
when training normalized observations, deterministically (the mean action) unless made with
``stochastic=True`` (``uav-env-eval --stochastic``): then the action is sampled from the
policy's distribution with the noise of `uav_env_train.sampling.EpisodeNoise`, one stream per
evaluation episode. A recurrent policy (the lstm family) keeps one state per UAV, zeroed when
the UAV's episode starts (`episodes_started`).
"""

from __future__ import annotations

from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from .sampling import EpisodeNoise

if TYPE_CHECKING:
    from uav_env.vector import VectorClient


class Sb3Controller:
    """An SB3 PPO or RecurrentPPO model from `uav_env_train.sb3_train` (with its VecNormalize
    statistics)."""

    uses_state = False

    def __init__(self, path: Path, name: str = "ppo", *, stochastic: bool = False) -> None:
        from .sb3_train import load_policy

        self.name = name
        self.path = path
        self.model, self.stats = load_policy(path)
        self.recurrent = hasattr(self.model.policy, "lstm_actor")
        self.stochastic = stochastic
        self.noise: EpisodeNoise | None = None
        self.state = None
        self.starts = np.ones(0, dtype=bool)

    def bind(self, client: VectorClient) -> None:
        expected = self.model.observation_space.shape
        if expected != client.observation_space.shape:
            raise ValueError(
                f"{self.path} expects observations of shape {expected}, the scenario gives "
                f"{client.observation_space.shape}: evaluate on the scenario it was trained on"
            )
        self.uavs = client.uavs_per_arena
        self.state = None
        self.starts = np.ones(client.num_arenas * self.uavs, dtype=bool)
        if self.stochastic:
            dims = self.model.action_space.shape[0]
            self.noise = EpisodeNoise(client.num_arenas, self.uavs, dims)

    def episodes_started(self, arenas: list[int], seeds: list[int]) -> None:
        """Arenas `arenas` start the episodes of `seeds`: their UAVs' states are zeroed on the
        next step, their noise streams restart."""
        for arena in arenas:
            self.starts[arena * self.uavs : (arena + 1) * self.uavs] = True
        if self.noise is not None:
            self.noise.start(arenas, seeds)

    def act(self, obs: np.ndarray, active: np.ndarray, client: VectorClient) -> np.ndarray:
        a, u, o = obs.shape
        flat = np.asarray(obs, dtype=np.float32).reshape(a * u, o)
        if self.stats is not None and self.stats.norm_obs:
            flat = self.stats.normalize_obs(flat)
        if self.noise is None:
            actions, self.state = self.model.predict(
                flat, state=self.state, episode_start=self.starts, deterministic=True
            )
        else:
            mean, std = self._distribution(flat)
            space = self.model.action_space
            eps = self.noise.draw().reshape(a * u, -1)
            actions = np.clip(mean + std * eps, space.low, space.high)
        self.starts[:] = False
        return np.asarray(actions, dtype=np.float32).reshape(a, u, -1)

    def _distribution(self, flat: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """The policy's Gaussian (mean, std) per row; a recurrent policy's state moves on."""
        import torch

        policy = self.model.policy
        obs, _ = policy.obs_to_tensor(flat)
        with torch.no_grad():
            if self.recurrent:
                if self.state is None:
                    shape = policy.lstm_hidden_state_shape
                    zeros = np.zeros((shape[0], flat.shape[0], shape[2]), dtype=np.float32)
                    self.state = (zeros, zeros.copy())
                states = tuple(torch.as_tensor(s, device=policy.device) for s in self.state)
                starts = torch.as_tensor(self.starts, dtype=torch.float32, device=policy.device)
                dist, states = policy.get_distribution(obs, states, starts)
                self.state = tuple(s.cpu().numpy() for s in states)
            else:
                dist = policy.get_distribution(obs)
            gaussian = dist.distribution
            return gaussian.mean.cpu().numpy(), gaussian.stddev.cpu().numpy()


class TorchRLController:
    """An actor saved by `uav_env_train.torchrl_train` (``final_model.pt``, `torchrl_nets`)."""

    uses_state = False

    def __init__(self, path: Path, name: str = "ppo-torchrl", *, stochastic: bool = False) -> None:
        from .torchrl_nets import load_actor

        self.name = name
        self.path = path
        self.actor, self.meta = load_actor(path)
        self.stochastic = stochastic
        self.noise: EpisodeNoise | None = None

    def bind(self, client: VectorClient) -> None:
        if self.meta["obs_dim"] != client.obs_dim:
            raise ValueError(
                f"{self.path} expects obs_dim {self.meta['obs_dim']}, the scenario gives "
                f"{client.obs_dim}: evaluate on the scenario it was trained on"
            )
        if self.stochastic:
            uavs = client.uavs_per_arena
            self.noise = EpisodeNoise(client.num_arenas, uavs, self.meta["act_dim"])

    def episodes_started(self, arenas: list[int], seeds: list[int]) -> None:
        """Arenas `arenas` start the episodes of `seeds`: their noise streams restart."""
        if self.noise is not None:
            self.noise.start(arenas, seeds)

    def act(self, obs: np.ndarray, active: np.ndarray, client: VectorClient) -> np.ndarray:
        import torch

        x = torch.from_numpy(np.array(obs, dtype=np.float32))
        with torch.no_grad():
            if self.noise is None:
                out = self.actor(x)
            else:  # TanhNormal on [-1, 1], as training samples
                loc, scale = self.actor.distribution(x)
                out = torch.tanh(loc + scale * torch.from_numpy(self.noise.draw()))
        return out.numpy().astype(np.float32)


class IndependentController:
    """The per-UAV PPO models of an independent run (``independent.json``): UAV slot k acts
    with learner k's model on its own observation."""

    uses_state = False

    def __init__(self, manifest: Path, name: str = "ppo-independent") -> None:
        import json

        self.name = name
        self.path = manifest
        spec = json.loads(manifest.read_text())
        self.controllers = [Sb3Controller(manifest.parent / m) for m in spec["models"]]

    def bind(self, client: VectorClient) -> None:
        if len(self.controllers) != client.uavs_per_arena:
            raise ValueError(
                f"{self.path} holds {len(self.controllers)} learners, the scenario has "
                f"{client.uavs_per_arena} UAVs per arena"
            )
        for c in self.controllers:
            c.bind(client)

    def act(self, obs: np.ndarray, active: np.ndarray, client: VectorClient) -> np.ndarray:
        columns = [
            c.act(obs[:, k : k + 1], active[:, k : k + 1], client)
            for k, c in enumerate(self.controllers)
        ]
        return np.concatenate(columns, axis=1)


class OnnxController:
    """A policy exported by ``uav-env-export`` (``.onnx``), run with onnxruntime on each UAV's
    own observation; a scenario whose layout or action bounds differ from the metadata's is
    refused. A recurrent export's state (``uav_env.state``) is fed back step to step, a UAV's
    column zeroed when its episode starts."""

    uses_state = False

    def __init__(self, path: Path, name: str = "ppo-onnx") -> None:
        import onnxruntime

        from .export import INPUT, OUTPUT, STATE_INPUTS, STATE_OUTPUTS

        self.name = name
        self.path = path
        self.session = onnxruntime.InferenceSession(str(path), providers=["CPUExecutionProvider"])
        self.metadata = self.session.get_modelmeta().custom_metadata_map
        self.io = (INPUT, OUTPUT)
        self.state_io = (STATE_INPUTS, STATE_OUTPUTS)
        shape = self.metadata.get("uav_env.state_shape")
        self.state_shape = tuple(int(v) for v in shape.split(",")) if shape else None
        self.state: list[np.ndarray] = []

    def bind(self, client: VectorClient) -> None:
        from .export import check_metadata

        check_metadata(self.metadata, client.spec, source=str(self.path))
        self.uavs = client.uavs_per_arena
        if self.state_shape is not None:
            layers, hidden = self.state_shape
            rows = client.num_arenas * self.uavs
            self.state = [np.zeros((layers, rows, hidden), np.float32) for _ in range(2)]

    def episodes_started(self, arenas: list[int], seeds: list[int]) -> None:
        """Arenas `arenas` start episodes: their UAVs' states are zeroed."""
        for s in self.state:
            for arena in arenas:
                s[:, arena * self.uavs : (arena + 1) * self.uavs] = 0.0

    def act(self, obs: np.ndarray, active: np.ndarray, client: VectorClient) -> np.ndarray:
        a, u, o = obs.shape
        flat = np.ascontiguousarray(obs, dtype=np.float32).reshape(a * u, o)
        feeds = {self.io[0]: flat}
        if not self.state:
            (actions,) = self.session.run([self.io[1]], feeds)
        else:
            feeds.update(zip(self.state_io[0], self.state, strict=True))
            actions, *self.state = self.session.run([self.io[1], *self.state_io[1]], feeds)
        return np.asarray(actions, dtype=np.float32).reshape(a, u, -1)


def load_controller(path: Path, name: str | None = None, *, stochastic: bool = False):
    """The controller for a saved model: ``.zip`` → SB3, ``.pt`` → TorchRL, an independent
    run's ``independent.json`` → one SB3 model per UAV, ``.onnx`` → an exported policy.
    `stochastic` samples actions (SB3 and TorchRL models; ValueError for the others)."""
    path = Path(path)
    if not path.exists():
        raise FileNotFoundError(f"no model at {path}")
    if stochastic and path.suffix in (".onnx", ".json"):
        kind = {
            ".onnx": "an exported .onnx policy holds only its mean action",
            ".json": "independent learners are flown by their mean actions",
        }[path.suffix]
        raise ValueError(f"--stochastic samples an SB3 or TorchRL model's actions; {kind}")
    if path.suffix == ".onnx":
        return OnnxController(path, name or "ppo-onnx")
    if path.suffix == ".json":
        return IndependentController(path, name or "ppo-independent")
    if path.suffix == ".pt":
        return TorchRLController(path, name or "ppo-torchrl", stochastic=stochastic)
    return Sb3Controller(path, name or "ppo", stochastic=stochastic)
