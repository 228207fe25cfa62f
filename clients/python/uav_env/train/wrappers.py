"""VecEnv wrappers between `UavVecEnv` and SB3.

`SyncedArenas` restarts an arena once every UAV in it has finished an episode. `UavVecEnv`
runs RESPAWN mode, so an arena that is never reset keeps the obstacles of its first episode
forever, and its UAVs drift out of step until the synchronized crossing that evaluation tests
(every UAV starting at once, all paths crossing at the centre) no longer happens. With the
wrapper, each arena episode has new obstacles and starts all its UAVs together, the way an
evaluation episode does. A UAV that has respawned and is still flying when its arena restarts
has its episode cut off as a time-limit truncation (``done`` with ``TimeLimit.truncated`` and
its last observation as ``terminal_observation``), so PPO bootstraps it instead of treating it
as a terminal state. Started together, the arenas would stay in step with each other and every
rollout would hold one phase of the episodes only (all starts, or all timeouts); so the first
episode of arena k is cut off at a random step in [1, max_episode_steps], which spreads the
arenas over the episode once and for all.

`EpisodeInfo` fills the Monitor keys SB3 logs from (see `callbacks`).
"""

from __future__ import annotations

import time

import numpy as np
from stable_baselines3.common.vec_env import VecEnvWrapper

from ..sb3 import UavVecEnv


class SyncedArenas(VecEnvWrapper):
    """Resets an arena of the wrapped `UavVecEnv` once each of its UAVs has ended an episode."""

    def __init__(self, venv: UavVecEnv, seed: int = 0) -> None:
        super().__init__(venv)
        self.uav_env = venv
        self.arenas, self.uavs = venv.num_arenas, venv.uavs_per_arena
        self._ended = np.zeros((self.arenas, self.uavs), dtype=bool)
        self._rng = np.random.default_rng(seed)
        self._countdown = np.zeros(self.arenas, dtype=int)
        #: Arena restarts so far.
        self.restarts = 0

    def reset(self):
        self._ended[:] = False
        limit = max(int(self.uav_env.client.spec.max_episode_steps), 1)
        self._countdown = self._rng.integers(1, limit + 1, size=self.arenas)
        return self.venv.reset()

    def step_wait(self):
        obs, rewards, dones, infos = self.venv.step_wait()
        self._ended |= dones.reshape(self.arenas, self.uavs)
        self._countdown -= 1
        restart = self._ended.all(axis=1) | (self._countdown == 0)
        if not restart.any():
            return obs, rewards, dones, infos
        obs = np.array(obs)
        dones = np.array(dones)
        for arena in np.flatnonzero(restart):
            for slot in range(arena * self.uavs, (arena + 1) * self.uavs):
                if not dones[slot]:  # flying a respawned episode: cut it off
                    dones[slot] = True
                    infos[slot] = {
                        **infos[slot],
                        "terminal_observation": obs[slot].copy(),
                        "TimeLimit.truncated": True,
                    }
        fresh, _ = self.uav_env.client.reset(mask=restart)
        rows = np.repeat(restart, self.uavs)
        obs[rows] = fresh[restart].reshape(-1, obs.shape[1])
        self._ended[restart] = False
        self.restarts += int(restart.sum())
        return obs, rewards, dones, infos


class EpisodeInfo(VecEnvWrapper):
    """Adds Monitor's ``"episode"`` and ``"is_success"`` info keys from ``infos[i]["metrics"]``."""

    def __init__(self, venv) -> None:
        super().__init__(venv)
        self._started = time.monotonic()

    def reset(self):
        return self.venv.reset()

    def step_wait(self):
        obs, rewards, dones, infos = self.venv.step_wait()
        for info in infos:
            metrics = info.get("metrics")
            if metrics is not None:
                info["episode"] = {
                    "r": float(metrics["episode_return"]),
                    "l": int(metrics["length"]),
                    "t": round(time.monotonic() - self._started, 6),
                }
                info["is_success"] = bool(metrics["reached"])
        return obs, rewards, dones, infos
