"""Running statistics for PPO: observation normalization and return scaling, as SB3's
`VecNormalize` computes them, with an optional merge over data-parallel ranks.

Every update draws the moments (count, mean, population variance) of one batch and merges them
into the running ones (Chan et al.). Under data-parallel training each rank sees only its own
arenas; a `Moments` merger (`uav_env_train.distributed.Ranks.merge_moments`) first combines the
ranks' batch moments into those of the union, so every rank keeps the same statistics, equal
(to float rounding) to one process's over the whole batch.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import numpy as np

#: (count, mean, population variance) of one batch, per feature.
Moments = tuple[float, np.ndarray, np.ndarray]
#: Combines this process's moments of several batches with the other ranks' moments of theirs,
#: batch by batch, in one exchange: [this rank's moments] -> [moments of the union].
MomentsMerger = Callable[[list[Moments]], list[Moments]]


def merge_moments(parts: list[Moments]) -> Moments:
    """The moments of the union of batches whose moments are `parts` (exact, not running):
    n = Σ nᵢ, mean = Σ nᵢ·meanᵢ / n, var = Σ nᵢ·(varᵢ + (meanᵢ − mean)²) / n."""
    n = float(sum(p[0] for p in parts))
    if n == 0:
        return parts[0]
    mean = sum(p[0] * np.asarray(p[1], dtype=np.float64) for p in parts) / n
    var = sum(p[0] * (np.asarray(p[2]) + (np.asarray(p[1]) - mean) ** 2) for p in parts) / n
    return n, np.asarray(mean), np.asarray(var)


def moments(batch: np.ndarray) -> Moments:
    """(count, mean, population variance) of `batch` along its first axis."""
    return float(len(batch)), batch.mean(axis=0), batch.var(axis=0)


class RunningMeanVar:
    """Running per-feature mean and (population) variance, merged batch by batch (Chan et al.),
    starting from a unit-variance prior of weight 1e-4 as SB3's RunningMeanStd."""

    def __init__(self, dim: int | tuple[()] = (), merger: MomentsMerger | None = None) -> None:
        self.mean, self.var, self.count = np.zeros(dim), np.ones(dim), 1e-4
        self.merger = merger

    def update(self, batch: np.ndarray) -> None:
        update_together([(self, batch)], self.merger)

    def add(self, batch_moments: Moments) -> None:
        """Merges the moments of one more batch into the running ones."""
        n, m, v = batch_moments
        total = self.count + n
        delta = m - self.mean
        self.mean = self.mean + delta * n / total
        self.var = (self.var * self.count + v * n + delta**2 * self.count * n / total) / total
        self.count = total

    def state(self) -> dict[str, Any]:
        return {
            "mean": np.asarray(self.mean).tolist(),
            "var": np.asarray(self.var).tolist(),
            "count": self.count,
        }

    def load(self, state: dict[str, Any]) -> None:
        self.mean, self.var = np.asarray(state["mean"]), np.asarray(state["var"])
        self.count = float(state["count"])


def update_together(
    batches: list[tuple[RunningMeanVar, np.ndarray]], merger: MomentsMerger | None
) -> None:
    """Updates each statistic with its batch; with a `merger`, the moments of all of them are
    merged over the ranks in one exchange (a collective every rank joins, even with none)."""
    local = [moments(batch) for _, batch in batches]
    merged = merger(local) if merger is not None else local
    for (stats, _), m in zip(batches, merged, strict=True):
        stats.add(m)


class ReturnScaler:
    """Divides rewards by the running standard deviation of the discounted return, as SB3's
    `VecNormalize(norm_reward=True)` does (the `normalize_reward` hyperparameter): the critic
    then regresses targets of order 1 whatever the reward's scale.

    ``scaler(reward, done)`` is one step; `accumulate` then `scale` are the same step split, so
    that the returns' batch can join other statistics' in one merge (`update_together`)."""

    def __init__(
        self,
        gamma: float,
        shape: tuple[int, ...],
        clip: float = 10.0,
        merger: MomentsMerger | None = None,
    ) -> None:
        self.gamma, self.clip = gamma, clip
        self.returns = np.zeros(shape)
        self.stats = RunningMeanVar(merger=merger)

    def __call__(self, reward: np.ndarray, done: np.ndarray) -> np.ndarray:
        self.stats.update(self.accumulate(reward))
        return self.scale(reward, done)

    def accumulate(self, reward: np.ndarray) -> np.ndarray:
        """Adds this step's rewards to the discounted returns; the batch to update stats with."""
        self.returns = self.returns * self.gamma + reward
        return self.returns.ravel()

    def scale(self, reward: np.ndarray, done: np.ndarray) -> np.ndarray:
        """Ends the step: the scaled rewards; the returns of ended episodes start again."""
        self.returns[done] = 0.0
        scaled = reward / np.sqrt(self.stats.var + 1e-8)
        return np.clip(scaled, -self.clip, self.clip).astype(np.float32)


class ObsNormalizer:
    """Running per-feature mean and variance of the observations, applied as (obs − mean) / std
    clipped to ±10, as SB3's `VecNormalize(norm_obs=True)` (the `normalize_obs` hyperparameter).
    The statistics are saved with the actor, which applies them at evaluation."""

    def __init__(self, dim: int, clip: float = 10.0, merger: MomentsMerger | None = None) -> None:
        self.clip = clip
        self.stats = RunningMeanVar(dim, merger=merger)

    def update(self, obs: np.ndarray) -> None:
        self.stats.update(self.rows(obs))

    def rows(self, obs: np.ndarray) -> np.ndarray:
        """`obs` [..., dim] as the [N, dim] batch the statistics are updated with."""
        return obs.reshape(-1, self.stats.mean.size)

    def __call__(self, obs: np.ndarray) -> np.ndarray:
        out = (obs - self.stats.mean) / np.sqrt(self.stats.var + 1e-8)
        return np.clip(out, -self.clip, self.clip).astype(np.float32)

    def state(self) -> dict[str, Any]:
        return self.stats.state()

    def load(self, state: dict[str, Any]) -> None:
        self.stats.load(state)


__all__ = [
    "Moments",
    "MomentsMerger",
    "ObsNormalizer",
    "ReturnScaler",
    "RunningMeanVar",
    "merge_moments",
    "moments",
    "update_together",
]
