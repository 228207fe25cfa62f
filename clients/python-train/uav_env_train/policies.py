"""Saved policies as `Controller`s: SB3 ``.zip`` models, TorchRL ``.pt`` actors and exported
``.onnx`` policies.

Both act deterministically (the mean action) on each UAV's own observation, normalized with the
statistics saved beside the model when training normalized observations.
"""

from __future__ import annotations

from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

if TYPE_CHECKING:
    from uav_env.vector import VectorClient


class Sb3Controller:
    """An SB3 PPO model from `uav_env_train.sb3_train` (with its VecNormalize statistics)."""

    uses_state = False

    def __init__(self, path: Path, name: str = "ppo") -> None:
        from .sb3_train import load_policy

        self.name = name
        self.path = path
        self.model, self.stats = load_policy(path)

    def bind(self, client: VectorClient) -> None:
        expected = self.model.observation_space.shape
        if expected != client.observation_space.shape:
            raise ValueError(
                f"{self.path} expects observations of shape {expected}, the scenario gives "
                f"{client.observation_space.shape}: evaluate on the scenario it was trained on"
            )

    def act(self, obs: np.ndarray, active: np.ndarray, client: VectorClient) -> np.ndarray:
        a, u, o = obs.shape
        flat = np.asarray(obs, dtype=np.float32).reshape(a * u, o)
        if self.stats is not None and self.stats.norm_obs:
            flat = self.stats.normalize_obs(flat)
        actions, _ = self.model.predict(flat, deterministic=True)
        return np.asarray(actions, dtype=np.float32).reshape(a, u, -1)


class TorchRLController:
    """An actor saved by `uav_env_train.torchrl_train` (``final_model.pt``, `torchrl_nets`)."""

    uses_state = False

    def __init__(self, path: Path, name: str = "ppo-torchrl") -> None:
        from .torchrl_nets import load_actor

        self.name = name
        self.path = path
        self.actor, self.meta = load_actor(path)

    def bind(self, client: VectorClient) -> None:
        if self.meta["obs_dim"] != client.obs_dim:
            raise ValueError(
                f"{self.path} expects obs_dim {self.meta['obs_dim']}, the scenario gives "
                f"{client.obs_dim}: evaluate on the scenario it was trained on"
            )

    def act(self, obs: np.ndarray, active: np.ndarray, client: VectorClient) -> np.ndarray:
        import torch

        with torch.no_grad():
            out = self.actor(torch.from_numpy(np.array(obs, dtype=np.float32)))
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
    refused."""

    uses_state = False

    def __init__(self, path: Path, name: str = "ppo-onnx") -> None:
        import onnxruntime

        from .export import INPUT, OUTPUT

        self.name = name
        self.path = path
        self.session = onnxruntime.InferenceSession(str(path), providers=["CPUExecutionProvider"])
        self.metadata = self.session.get_modelmeta().custom_metadata_map
        self.io = (INPUT, OUTPUT)

    def bind(self, client: VectorClient) -> None:
        from .export import check_metadata

        check_metadata(self.metadata, client.spec, source=str(self.path))

    def act(self, obs: np.ndarray, active: np.ndarray, client: VectorClient) -> np.ndarray:
        a, u, o = obs.shape
        flat = np.ascontiguousarray(obs, dtype=np.float32).reshape(a * u, o)
        (actions,) = self.session.run([self.io[1]], {self.io[0]: flat})
        return np.asarray(actions, dtype=np.float32).reshape(a, u, -1)


def load_controller(path: Path, name: str | None = None):
    """The controller for a saved model: ``.zip`` → SB3, ``.pt`` → TorchRL, an independent
    run's ``independent.json`` → one SB3 model per UAV, ``.onnx`` → an exported policy."""
    path = Path(path)
    if not path.exists():
        raise FileNotFoundError(f"no model at {path}")
    if path.suffix == ".onnx":
        return OnnxController(path, name or "ppo-onnx")
    if path.suffix == ".json":
        return IndependentController(path, name or "ppo-independent")
    if path.suffix == ".pt":
        return TorchRLController(path, name or "ppo-torchrl")
    return Sb3Controller(path, name or "ppo")
