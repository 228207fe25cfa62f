"""VecEnv wrappers between `UavVecEnv` and SB3.

`SyncedArenas` restarts an arena once every UAV in it has finished an episode, as
`uav_env.restarts.ArenaRestarts` explains (why, and how the UAVs still flying are cut off).

`EpisodeInfo` fills the Monitor keys SB3 logs from (see `callbacks`).
"""

from __future__ import annotations

import time

import numpy as np
from stable_baselines3.common.vec_env import VecEnvWrapper
from uav_env.restarts import ArenaRestarts
from uav_env.sb3 import UavVecEnv


class SyncedArenas(VecEnvWrapper):
    """Resets an arena of the wrapped `UavVecEnv` once each of its UAVs has ended an episode."""

    def __init__(self, venv: UavVecEnv, seed: int = 0) -> None:
        super().__init__(venv)
        self.uav_env = venv
        self.uavs = venv.uavs_per_arena
        limit = venv.client.spec.max_episode_steps
        self.schedule = ArenaRestarts(venv.num_arenas, self.uavs, limit, seed)

    @property
    def restarts(self) -> int:
        """Arena restarts so far."""
        return self.schedule.restarts

    def reset(self):
        self.schedule.start()
        return self.venv.reset()

    def step_wait(self):
        obs, rewards, dones, infos = self.venv.step_wait()
        restart = self.schedule.update(dones)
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
