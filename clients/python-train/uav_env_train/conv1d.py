"""The `conv1d` family's encoder: Long et al.'s (ICRA 2018) convolution over the last K LiDAR
scans, as a plain torch module that either trainer wraps (SB3: `LidarFeatures`; TorchRL:
`torchrl_nets.Encoded`).

The scans of the K frames are the channels of one 1-D signal over the rays: frame h's ``lidar``
segment (``lidar`` for the newest, ``t-h/lidar`` for frame h ≥ 1) is channel h. With
``observation.range_rate`` each frame's ``lidar_rate`` (the rays' range rates) is a channel too,
after that frame's scan. Two convolutions (32
filters, kernel 5, stride 2; then 32, kernel 3, stride 2), ReLU after each, then a fully connected
layer of 256 with ReLU. Everything in the observation that is not a scan (the target's direction
and distance, the velocity, the last action, of every frame, and any optional segment) is passed
on unchanged beside it, and the policy's and value's heads (``net_arch``) read both: Long et al.
concatenate the goal and the velocity after the scans' fully connected layer.

Two differences from the paper, both because our scan is 360° (theirs covered 180°): the
convolutions pad circularly (ray 0 and ray n−1 are neighbours), and the padding keeps ``k // 2``
rays on either side, so every output of a layer sees a full kernel. The circular pad is written
as slices and a concatenation, which every ONNX runtime runs (opset 18's ``Pad`` has no wrap
mode).
"""

from __future__ import annotations

from collections.abc import Sequence

import torch
from torch import nn

#: Long et al.'s sizes: `LidarEncoder`'s defaults and the ``conv_*`` hyperparameters'.
FILTERS = (32, 32)
KERNELS = (5, 3)
STRIDES = (2, 2)
FC = 256


class CircularConv1d(nn.Module):
    """`nn.Conv1d` over a ring of rays: pads ``kernel // 2`` rays from the other end each side."""

    def __init__(self, channels: int, filters: int, kernel: int, stride: int) -> None:
        super().__init__()
        self.pad = kernel // 2
        self.conv = nn.Conv1d(channels, filters, kernel, stride=stride)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        if self.pad:
            x = torch.cat([x[..., -self.pad :], x, x[..., : self.pad]], dim=-1)
        return self.conv(x)


class LidarEncoder(nn.Module):
    """obs ``[B, O]`` → ``[B, fc + len(rest)]``: the scans through the convolutions, beside the
    rest of the observation.

    `scans` holds each channel's ``(offset, rays)`` (`split_layout`: per frame, newest first,
    the scan, then its range rates if observed); `rest` the indices of every other element, in
    observation order.
    """

    def __init__(
        self,
        scans: Sequence[tuple[int, int]],
        rest: Sequence[int],
        filters: Sequence[int] = FILTERS,
        kernels: Sequence[int] = KERNELS,
        strides: Sequence[int] = STRIDES,
        fc: int = FC,
    ) -> None:
        super().__init__()
        if not scans:
            raise ValueError("LidarEncoder: no LiDAR frame in the observation")
        rays = {n for _, n in scans}
        if len(rays) != 1:
            raise ValueError(f"LidarEncoder: channels of different ray counts {sorted(rays)}")
        if not len(filters) == len(kernels) == len(strides) > 0:
            raise ValueError(
                "hparams conv_filters, conv_kernels and conv_strides must be lists of the same "
                f"non-zero length, got {list(filters)}, {list(kernels)}, {list(strides)}"
            )
        self.channels, self.rays = len(scans), rays.pop()
        scan_index = [o + r for o, n in scans for r in range(n)]
        self.register_buffer("scan_index", torch.tensor(scan_index, dtype=torch.long))
        self.register_buffer("rest_index", torch.tensor(list(rest), dtype=torch.long))
        layers: list[nn.Module] = []
        channels = self.channels
        for f, k, s in zip(filters, kernels, strides, strict=True):
            layers += [CircularConv1d(channels, int(f), int(k), int(s)), nn.ReLU()]
            channels = int(f)
        self.convs = nn.Sequential(*layers, nn.Flatten())
        with torch.no_grad():
            flat = self.convs(torch.zeros(1, self.channels, self.rays)).shape[1]
        self.fc = nn.Sequential(nn.Linear(flat, int(fc)), nn.ReLU())
        self.out_dim = int(fc) + len(rest)

    def forward(self, obs: torch.Tensor) -> torch.Tensor:
        """``[..., O]`` → ``[..., out_dim]``, any leading dimensions (TorchRL: ``[..., U, O]``)."""
        lead = obs.shape[:-1]
        scans = obs.index_select(-1, self.scan_index).reshape(-1, self.channels, self.rays)
        encoded = self.fc(self.convs(scans)).reshape(*lead, -1)
        return torch.cat([encoded, obs.index_select(-1, self.rest_index)], dim=-1)


#: The per-ray segments that are the encoder's channels, in each frame's order.
RAY_SEGMENTS = ("lidar", "lidar_rate")


def split_layout(layout) -> tuple[list[tuple[int, int]], list[int]]:
    """(each channel's ``(offset, rays)``: per frame, newest first, its scan then its range
    rates when the layout has them; the other elements' indices) of an
    `uav_env.spaces.ObservationLayout`."""

    def base(s) -> str:
        return s.name.rsplit("/", 1)[-1]

    rays = [s for s in layout if base(s) in RAY_SEGMENTS]
    rays.sort(key=lambda s: (s.frame, RAY_SEGMENTS.index(base(s))))
    scans = [(s.offset, s.length) for s in rays]
    in_scan = {o + r for o, n in scans for r in range(n)}
    return scans, [i for i in range(layout.obs_dim) if i not in in_scan]


__all__ = ["FC", "FILTERS", "KERNELS", "RAY_SEGMENTS", "STRIDES", "LidarEncoder", "split_layout"]
