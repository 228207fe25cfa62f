"""`LidarFeatures`: the conv1d family's encoder (`uav_env_train.conv1d.LidarEncoder`) as SB3's
features extractor, so `MlpPolicy` and `MlpLstmPolicy` heads read its output."""

from __future__ import annotations

from typing import Any

import torch
from gymnasium import spaces
from stable_baselines3.common.torch_layers import BaseFeaturesExtractor

from .conv1d import LidarEncoder


class LidarFeatures(BaseFeaturesExtractor):
    """The last K scans through Long et al.'s convolutions, beside the rest of the observation:
    `LidarEncoder` built from `encoder` (its arguments, plain lists, so SB3 saves them with the
    model)."""

    def __init__(self, observation_space: spaces.Box, **encoder: Any) -> None:
        net = LidarEncoder(**encoder)
        super().__init__(observation_space, features_dim=net.out_dim)
        self.encoder = net

    def forward(self, observations: torch.Tensor) -> torch.Tensor:
        return self.encoder(observations)


__all__ = ["LidarFeatures"]
