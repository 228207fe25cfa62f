"""Stable-Baselines3 adapter: `UavVecEnv`, one VecEnv slot per UAV (A arenas × U UAVs).

The arenas run in RESPAWN mode with SAME_STEP autoreset, which is SB3's own VecEnv contract:
when a slot's episode ends, `step_wait` already returns the next episode's first observation,
``done`` is True, and the ended episode's last observation is in
``infos[i]["terminal_observation"]``, with ``infos[i]["TimeLimit.truncated"]`` telling a
step-limit cut-off from a true terminal state (``infos[i]["metrics"]`` holds EpisodeMetrics).
Every step's ``infos[i]["safety_override"]`` says whether the scenario's safety layer flagged
the slot's command (`uav_env.results.StepResult.safety_override`).

SB3 calls `get_attr`, `set_attr` and `env_method` on individual sub-environments. Here the slots
share one remote batch, so each slot is represented by a small `UavSlot` object carrying its
indices, spaces and `render()`; attributes set with `set_attr` live on those objects.
"""

from __future__ import annotations

from collections.abc import Iterable, Sequence
from typing import Any

import numpy as np
from stable_baselines3.common.vec_env.base_vec_env import VecEnv, VecEnvIndices

from .agents import AgentView
from .infos import end_infos
from .options import ClientOptions
from .render import check_render_mode
from .render import render as render_arena_of
from .results import StepResult
from .vector import Address


class UavSlot:
    """Stand-in for sub-environment `index` (arena `arena`, UAV `uav`) of a `UavVecEnv`."""

    def __init__(self, venv: UavVecEnv, index: int) -> None:
        self._venv = venv
        self.index = index
        self.arena, self.uav = divmod(index, venv.uavs_per_arena)
        self.observation_space = venv.observation_space
        self.action_space = venv.action_space
        self.render_mode = venv.render_mode_requested
        self.metadata = {"render_modes": ["rgb_array"]}

    def render(self) -> np.ndarray | None:
        """A frame of this slot's arena (rgb_array mode), else None."""
        if self.render_mode != "rgb_array":
            return None
        return render_arena_of(self._venv.client, self.arena, width=self._venv.render_width)

    def __repr__(self) -> str:
        return f"UavSlot(index={self.index}, arena={self.arena}, uav={self.uav})"


class UavVecEnv(VecEnv):
    """A·U UAV slots of `VectorClient` arenas as an SB3 VecEnv (slot i = arena i // U, UAV i % U).

    `seed(s)` gives slot i the seed s + i for the next reset, as SB3 does; an arena takes the
    seed of its first slot.

    Client options (`preset`, `config`, `seed`, `num_arenas`, `token`, ...): `options=` and
    keyword arguments, see `uav_env.options`.
    """

    def __init__(
        self,
        address: Address | Sequence[Address] = None,
        *,
        render_mode: str | None = None,
        render_width: int = 512,
        options: ClientOptions | None = None,
        **client_options: Any,
    ) -> None:
        check_render_mode(render_mode)
        opts = ClientOptions.merge(options, address, **client_options)
        self.client = opts.client(autoreset="same_step", done_mode="respawn")
        self.num_arenas = self.client.num_arenas
        self.uavs_per_arena = self.client.uavs_per_arena
        self.render_mode_requested = render_mode
        self.render_width = render_width
        n = self.num_arenas * self.uavs_per_arena
        # The base class reads sub-environment attributes, so the spaces and slots come first.
        self.observation_space = self.client.observation_space
        self.action_space = self.client.action_space
        self.slots = [UavSlot(self, i) for i in range(n)]
        super().__init__(n, self.client.observation_space, self.client.action_space)
        self._waiting = False

    @property
    def layout(self):
        """Named slices of the observation vector (see `uav_env.spaces.ObservationLayout`)."""
        return self.client.layout

    def reset(self) -> np.ndarray:
        seeds = [self._seeds[a * self.uavs_per_arena] for a in range(self.num_arenas)]
        obs, _ = self.client.reset(seeds=None if all(s is None for s in seeds) else seeds)
        self._reset_seeds()
        self._reset_options()
        self.reset_infos = [{} for _ in range(self.num_envs)]
        return np.array(obs.reshape(self.num_envs, -1))

    def step(self, actions: np.ndarray):
        """`step_async` then `step_wait`, as one `VectorClient.step` (whose last server's
        unary call runs on this thread rather than the pool)."""
        if self._waiting:
            raise RuntimeError("step() while a step_async() is pending")
        return self._result(self.client.step(self._batch(actions)))

    def step_async(self, actions: np.ndarray) -> None:
        """Sends the actions to the servers (`VectorClient.step_async`) and returns at once:
        the caller may work until `step_wait`."""
        self.client.step_async(self._batch(actions))
        self._waiting = True

    def step_wait(self):
        if not self._waiting:
            raise RuntimeError("step_wait() without step_async()")
        self._waiting = False
        return self._result(self.client.step_wait())

    def _batch(self, actions: np.ndarray) -> np.ndarray:
        """Slot actions [A·U, D] as the client's [A, U, D]."""
        return np.asarray(actions, dtype=np.float32).reshape(
            self.num_arenas, self.uavs_per_arena, -1
        )

    def _result(self, r: StepResult):
        """SB3's (obs, rewards, dones, infos) of the batch's step."""
        n = self.num_envs
        dones = (r.terminated | r.truncated).reshape(n)
        infos: list[dict[str, Any]] = [
            {"safety_override": flagged} for flagged in r.safety_override.reshape(n).tolist()
        ]
        u = self.uavs_per_arena
        for slot, info in end_infos(r.episode_ends, lambda e: e.arena * u + e.uav, "sb3").items():
            infos[slot].update(info)
        return np.array(r.obs.reshape(n, -1)), r.reward.reshape(n).copy(), dones, infos

    def close(self) -> None:
        self.client.close()

    # -- per-slot access -----------------------------------------------------------------------

    def _slots(self, indices: VecEnvIndices) -> list[UavSlot]:
        picked: Iterable[int] = self._get_indices(indices)
        return [self.slots[i] for i in picked]

    def get_attr(self, attr_name: str, indices: VecEnvIndices = None) -> list[Any]:
        return [getattr(slot, attr_name) for slot in self._slots(indices)]

    def set_attr(self, attr_name: str, value: Any, indices: VecEnvIndices = None) -> None:
        for slot in self._slots(indices):
            setattr(slot, attr_name, value)

    def env_method(
        self, method_name: str, *method_args, indices: VecEnvIndices = None, **method_kwargs
    ) -> list[Any]:
        return [
            getattr(slot, method_name)(*method_args, **method_kwargs)
            for slot in self._slots(indices)
        ]

    def env_is_wrapped(self, wrapper_class: type, indices: VecEnvIndices = None) -> list[bool]:
        return [False for _ in self._slots(indices)]

    def get_images(self) -> list[np.ndarray | None]:
        """One frame per slot (slots of one arena share their arena's frame)."""
        frames: dict[int, np.ndarray | None] = {}
        out = []
        for slot in self.slots:
            if slot.arena not in frames:
                frames[slot.arena] = slot.render()
            out.append(frames[slot.arena])
        return out


class AgentVecEnv(VecEnv):
    """One learner's `AgentView` as a stable-baselines3 VecEnv: one slot per arena.

    Same contract as `uav_env.sb3.UavVecEnv` (SAME_STEP: ``terminal_observation``,
    ``TimeLimit.truncated`` and ``metrics`` in infos), for UAV `view.uav` only.
    """

    def __init__(self, view: AgentView) -> None:
        self.view = view
        self.render_mode = None
        super().__init__(view.num_arenas, view.observation_space, view.action_space)
        self._actions: np.ndarray | None = None

    def reset(self) -> np.ndarray:
        obs, _ = self.view.reset()
        self.reset_infos = [{} for _ in range(self.num_envs)]
        return np.array(obs)

    def step_async(self, actions: np.ndarray) -> None:
        self._actions = np.asarray(actions, dtype=np.float32)

    def step_wait(self):
        if self._actions is None:
            raise RuntimeError("step_wait() without step_async()")
        r = self.view.step(self._actions)
        self._actions = None
        infos: list[dict[str, Any]] = [
            {"safety_override": flagged} for flagged in r.safety_override.tolist()
        ]
        for slot, info in end_infos(r.episode_ends, lambda e: e.arena, "sb3").items():
            infos[slot].update(info)
        return np.array(r.obs), r.reward.copy(), r.terminated | r.truncated, infos

    def close(self) -> None:
        try:
            self.view.detach()
        except Exception:  # the server may be gone; nothing is left to free
            pass

    def get_attr(self, attr_name: str, indices: Any = None) -> list[Any]:
        return [getattr(self, attr_name) for _ in self._get_indices(indices)]

    def set_attr(self, attr_name: str, value: Any, indices: Any = None) -> None:
        setattr(self, attr_name, value)

    def env_method(self, method_name: str, *args: Any, indices: Any = None, **kwargs: Any):
        return [getattr(self, method_name)(*args, **kwargs) for _ in self._get_indices(indices)]

    def env_is_wrapped(self, wrapper_class: type, indices: Any = None) -> list[bool]:
        return [False for _ in self._get_indices(indices)]

    def _get_indices(self, indices: Any) -> Sequence[int]:
        if indices is None:
            return range(self.num_envs)
        if isinstance(indices, int):
            return [indices]
        return list(indices)
