"""`ScenarioMix`: several scenarios trained at once by one shared policy (``uav-env-train
--mix``), Long et al.'s (ICRA 2018) idea of one policy over many scenarios, as an SB3 VecEnv.

Each scenario is its own `UavVecEnv` (its own session, its own arenas); the mix concatenates
their slots in order, so every PPO rollout holds experience from every scenario in proportion
to its arenas. The scenarios must give the same per-UAV observation and action spaces (a
planar 64-ray scenario and ``city-3d`` cannot mix); the number of UAVs per arena may differ.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np
from stable_baselines3.common.vec_env import VecEnv
from stable_baselines3.common.vec_env.base_vec_env import VecEnvIndices


def split_arenas(total: int, parts: int) -> list[int]:
    """`total` arenas over `parts` scenarios as evenly as possible, the first ones taking the
    remainder; ValueError when a scenario would get none."""
    if parts < 1 or total < parts:
        raise ValueError(f"{total} arenas cannot give each of {parts} scenarios one")
    base, extra = divmod(total, parts)
    return [base + (1 if k < extra else 0) for k in range(parts)]


class ScenarioMix(VecEnv):
    """The slots of `venvs` (one per scenario, same spaces) as one VecEnv, in order."""

    def __init__(self, venvs: Sequence[VecEnv], names: Sequence[str]) -> None:
        first = venvs[0]
        for venv, name in zip(venvs[1:], names[1:], strict=True):
            for what in ("observation_space", "action_space"):
                a, b = getattr(first, what), getattr(venv, what)
                if a != b:
                    raise ValueError(
                        f"--mix: {name} has {what} {b}, {names[0]} has {a}: scenarios trained "
                        "together must give their UAVs the same observations and actions"
                    )
        self.venvs = list(venvs)
        self.names = list(names)
        self.bounds = np.cumsum([0] + [v.num_envs for v in venvs]).tolist()
        super().__init__(int(self.bounds[-1]), first.observation_space, first.action_space)

    def _parts(self, values: np.ndarray) -> list[np.ndarray]:
        return [values[lo:hi] for lo, hi in zip(self.bounds, self.bounds[1:], strict=False)]

    def reset(self):
        return np.concatenate([v.reset() for v in self.venvs])

    def step_async(self, actions: np.ndarray) -> None:
        for venv, part in zip(self.venvs, self._parts(np.asarray(actions)), strict=True):
            venv.step_async(part)

    def step_wait(self):
        results = [v.step_wait() for v in self.venvs]
        obs = np.concatenate([r[0] for r in results])
        rewards = np.concatenate([r[1] for r in results])
        dones = np.concatenate([r[2] for r in results])
        infos = [info for r in results for info in r[3]]
        return obs, rewards, dones, infos

    def close(self) -> None:
        for venv in self.venvs:
            venv.close()

    def _owners(self, indices: VecEnvIndices) -> list[tuple[VecEnv, int]]:
        """(venv, its own index) of each mixed slot index."""
        owners = []
        for i in self._get_indices(indices):
            k = int(np.searchsorted(self.bounds, i, side="right")) - 1
            owners.append((self.venvs[k], i - self.bounds[k]))
        return owners

    def get_attr(self, attr_name: str, indices: VecEnvIndices = None) -> list[Any]:
        return [v.get_attr(attr_name, [i])[0] for v, i in self._owners(indices)]

    def set_attr(self, attr_name: str, value: Any, indices: VecEnvIndices = None) -> None:
        for v, i in self._owners(indices):
            v.set_attr(attr_name, value, [i])

    def env_method(
        self, method_name: str, *method_args, indices: VecEnvIndices = None, **method_kwargs
    ) -> list[Any]:
        return [
            v.env_method(method_name, *method_args, indices=[i], **method_kwargs)[0]
            for v, i in self._owners(indices)
        ]

    def env_is_wrapped(self, wrapper_class: type, indices: VecEnvIndices = None) -> list[bool]:
        return [v.env_is_wrapped(wrapper_class, [i])[0] for v, i in self._owners(indices)]

    def get_images(self) -> Sequence[np.ndarray | None]:
        return [image for v in self.venvs for image in v.get_images()]
