"""`EpisodeNoise`: the noise of sampled-action evaluation (``uav-env-eval --stochastic``), one
stream per evaluation episode, drawn from that episode's seed.

Sampling from torch's (or SB3's) global generator would make an episode's actions depend on
which arena flies it and on how many arenas step together: the draws of all arenas interleave in
one stream. Here the arena that starts episode k restarts its stream at ``(KEY, seed + k)``, and
each step draws the same ``[U, D]`` standard normals from it whatever the other arenas do. An
episode's sampled actions are then a function of its seed alone (and of the policy), as the
deterministic ones are, so the same seeds give the same episodes at any arena count.
"""

from __future__ import annotations

import numpy as np

#: Mixed into every stream's seed, apart from the streams the server draws from episode seeds.
KEY = 0x5EED_A1


class EpisodeNoise:
    """Standard normal draws ``[A, U, D]``, arena a's row from the stream of its episode."""

    def __init__(self, arenas: int, uavs: int, dims: int) -> None:
        self.shape = (uavs, dims)
        self.streams = [np.random.default_rng([KEY, 0]) for _ in range(arenas)]

    def start(self, arenas: list[int], seeds: list[int]) -> None:
        """Arenas `arenas` begin the episodes of `seeds`: their streams restart there."""
        for arena, seed in zip(arenas, seeds, strict=True):
            self.streams[arena] = np.random.default_rng([KEY, int(seed)])

    def draw(self) -> np.ndarray:
        """The next step's draws of every arena."""
        return np.stack(
            [s.standard_normal(self.shape, dtype=np.float32) for s in self.streams], axis=0
        )


__all__ = ["KEY", "EpisodeNoise"]
