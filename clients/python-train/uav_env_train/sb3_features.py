"""`LidarFeatures`: the conv1d family's encoder (`uav_env_train.conv1d.LidarEncoder`) as SB3's
features extractor, so `MlpPolicy` and `MlpLstmPolicy` heads read its output."""

from __future__ import annotations

from collections.abc import Sequence

import torch
from gymnasium import spaces
from stable_baselines3.common.torch_layers import BaseFeaturesExtractor

from .conv1d import FC, FILTERS, KERNELS, STRIDES, LidarEncoder


class LidarFeatures(BaseFeaturesExtractor):
    """The last K scans through Long et al.'s convolutions, beside the rest of the observation
    (`LidarEncoder`); its arguments are plain lists, so SB3 saves them with the model."""

    def __init__(
        self,
        observation_space: spaces.Box,
        scans: Sequence[tuple[int, int]],
        rest: Sequence[int],
        filters: Sequence[int] = FILTERS,
        kernels: Sequence[int] = KERNELS,
        strides: Sequence[int] = STRIDES,
        fc: int = FC,
    ) -> None:
        encoder = LidarEncoder(scans, rest, filters, kernels, strides, fc)
        super().__init__(observation_space, features_dim=encoder.out_dim)
        self.encoder = encoder

    def forward(self, observations: torch.Tensor) -> torch.Tensor:
        return self.encoder(observations)


__all__ = ["LidarFeatures"]
