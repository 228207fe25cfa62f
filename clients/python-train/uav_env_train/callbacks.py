"""SB3 pieces that turn the server's per-episode metrics into TensorBoard curves.

`UavVecEnv` reports every ended UAV episode's `EpisodeMetrics` in ``infos[i]["metrics"]``.
`uav_env_train.wrappers.EpisodeInfo` copies return and length into ``infos[i]["episode"]`` (and
success into ``"is_success"``), the keys SB3 fills its own ``rollout/ep_rew_mean``,
``ep_len_mean`` and ``success_rate`` from, as Monitor would. `EpisodeMetricsCallback` logs the
rest, averaged over the UAV episodes that ended during each rollout, under ``episode/``. SB3
itself logs the losses, ``train/explained_variance``, the clip fraction and KL.
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Mapping
from typing import Any

import numpy as np
from stable_baselines3.common.callbacks import BaseCallback


def summarize(episodes: Iterable[Mapping[str, Any]]) -> dict[str, float]:
    """Means over UAV-episode metric dicts (NaN where nothing qualifies).

    success_rate, collision_rate (episodes with a collision), collisions_per_episode (collision
    steps per UAV episode), return_mean, length_mean, path_efficiency (over reached episodes),
    min_separation_m and min_clearance_m (over episodes where they are finite), per-kind
    collision rates, and the safety layer's interventions_per_episode and
    intervention_steps_per_episode (0 without a `safety` section). When the scenario maps
    (the episodes carry EpisodeMetrics.mapping), also exploration_rate (of each UAV's fused
    map), team_exploration_rate and overlap, means over the UAV episodes that carry them;
    absent otherwise, so no curve is logged for them.
    """
    items = list(episodes)
    if not items:
        return {}

    def mean(values: Iterable[float]) -> float:
        v = [x for x in values if x is not None and math.isfinite(x)]
        return float(np.mean(v)) if v else math.nan

    reached = [m for m in items if m["reached"]]
    out = {
        "episodes": float(len(items)),
        "success_rate": mean(float(m["reached"]) for m in items),
        "collision_rate": mean(float(m["collided"]) for m in items),
        "collisions_per_episode": mean(float(m["collisions"]) for m in items),
        "return_mean": mean(m["episode_return"] for m in items),
        "length_mean": mean(float(m["length"]) for m in items),
        "path_efficiency": mean(m["path_efficiency"] for m in reached),
        "min_separation_m": mean(m["min_separation_m"] for m in items),
        "min_clearance_m": mean(m["min_clearance_m"] for m in items),
        "interventions_per_episode": mean(float(m.get("interventions", 0)) for m in items),
        "intervention_steps_per_episode": mean(
            float(m.get("intervention_steps", 0)) for m in items
        ),
    }
    for kind in ("uav", "obstacle", "wall"):
        out[f"collided_{kind}_rate"] = mean(float(m["collision_kind"] == kind) for m in items)
    mapped = [m for m in items if "exploration_rate" in m]
    if mapped:
        for key in MAPPING_KEYS:
            out[key] = mean(m[key] for m in mapped)
    return out


#: The mapping metrics `summarize` averages when the episodes carry them.
MAPPING_KEYS = ("exploration_rate", "team_exploration_rate", "overlap")


class EpisodeMetricsCallback(BaseCallback):
    """Logs `summarize` of the UAV episodes ended in each rollout under ``episode/``.

    `history` keeps one row per rollout (with the agent-step count), for the run summary.
    """

    def __init__(self, verbose: int = 0) -> None:
        super().__init__(verbose)
        self._window: list[Mapping[str, Any]] = []
        self.history: list[dict[str, float]] = []

    def _on_step(self) -> bool:
        for info in self.locals.get("infos", ()):
            metrics = info.get("metrics")
            if metrics is not None:
                self._window.append(metrics)
        return True

    def _on_rollout_end(self) -> None:
        stats = summarize(self._window)
        self._window = []
        if not stats:
            return
        for key, value in stats.items():
            if math.isfinite(value):
                self.logger.record(f"episode/{key}", value)
        self.history.append({"timesteps": float(self.num_timesteps), **stats})


class UpdateCheckpoint(BaseCallback):
    """Saves ``model_<steps>_steps.zip`` (and ``model_vecnormalize_<steps>_steps.pkl``) every
    `every` agent steps, *after* the PPO update of the rollout that crossed the mark.

    SB3's CheckpointCallback saves from the step callback, between collecting a rollout and
    training on it, so a run resumed from its checkpoint would redo that rollout without the
    update made from it. Saving when the next rollout starts means a checkpoint holds every
    update made from the steps it counts: a resumed run makes exactly the updates an
    uninterrupted one makes.
    """

    def __init__(self, every: int, directory: str, save_vecnormalize: bool = False) -> None:
        super().__init__()
        self.every = every
        self.directory = directory
        self.save_vecnormalize = save_vecnormalize
        self._next = every

    def _init_callback(self) -> None:
        import os

        os.makedirs(self.directory, exist_ok=True)
        # A resumed run continues the schedule from its step count.
        self._next = (self.num_timesteps // self.every + 1) * self.every

    def _on_rollout_start(self) -> None:
        if self.num_timesteps >= self._next:
            self.save()

    def _on_training_end(self) -> None:
        # The final update has been made too by the time learn() returns.
        if self.num_timesteps >= self._next:
            self.save()

    def save(self) -> None:
        import os

        from .run import save_atomically

        steps = self.num_timesteps
        # The statistics first: a model checkpoint on disk always has its statistics.
        env = self.model.get_vec_normalize_env()
        if self.save_vecnormalize and env is not None:
            stats = os.path.join(self.directory, f"model_vecnormalize_{steps}_steps.pkl")
            save_atomically(stats, env.save)
        save_atomically(os.path.join(self.directory, f"model_{steps}_steps.zip"), self.model.save)
        self._next = (steps // self.every + 1) * self.every

    def _on_step(self) -> bool:
        return True
