"""Gymnasium adapters over `VectorClient`.

- `UavEnv`: a `gymnasium.Env` for a one-UAV scenario (one arena, one UAV; the scenario's UAV
  count defaults to 1). Also registered as ``"uav_env/Uav-v0"`` for `gymnasium.make`.
- `UavVectorEnv`: a `gymnasium.vector.VectorEnv` with one sub-environment per UAV slot
  (A arenas × U UAVs = num_envs), honouring ``metadata["autoreset_mode"]``.
"""

from __future__ import annotations

import copy
from collections.abc import Sequence
from typing import Any, ClassVar

import gymnasium
import numpy as np
from gymnasium.vector import AutoresetMode, VectorEnv
from gymnasium.vector.utils import batch_space

from .config import load_config
from .errors import InvalidArgument
from .infos import end_infos
from .options import ClientOptions
from .render import RENDER_MODES, check_render_mode
from .render import render as render_arena_of
from .vector import Address, VectorClient


def _render_fps(client: VectorClient) -> int:
    return max(1, round(1.0 / client.spec.dt_s)) if client.spec.dt_s > 0 else 10


class UavEnv(gymnasium.Env):
    """One UAV in one arena, as a plain Gymnasium environment.

    The scenario is `preset` with `config` overrides; unless the overrides set `uav.count`, it
    is set to 1. Episodes end with terminated (target reached or fatal collision) or truncated
    (step limit); `step` after the end needs `reset`. `info["metrics"]` holds the episode's
    EpisodeMetrics on the step that ends it; every step's `info["safety_override"]` says whether
    the scenario's safety layer flagged the UAV's command (`StepResult.safety_override`).

    Client options (`preset`, `config`, `seed`, `num_arenas`, `token`, ...): `options=` and
    keyword arguments, see `uav_env.options`.
    """

    metadata: ClassVar[dict[str, Any]] = {"render_modes": RENDER_MODES, "render_fps": 10}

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
        opts = ClientOptions.merge(options, address, **client_options).one_arena("UavEnv")
        config_preset, overrides = load_config(opts.config)
        overrides = copy.deepcopy(overrides)
        uav = overrides.setdefault("uav", {})
        if isinstance(uav, dict):
            uav.setdefault("count", 1)
        self.client = opts.client(
            preset=config_preset or opts.preset,
            config=overrides,
            autoreset="disabled",
            done_mode="wait",
        )
        if self.client.uavs_per_arena != 1:
            count = self.client.uavs_per_arena
            self.client.close()
            raise ValueError(
                f"UavEnv needs a one-UAV scenario, this one has {count} UAVs; use "
                "uav_env.gym.UavVectorEnv or uav_env.pettingzoo.UavParallelEnv"
            )
        self.observation_space = self.client.observation_space
        self.action_space = self.client.action_space
        self.render_mode = render_mode
        self.render_width = render_width
        self.metadata = {**type(self).metadata, "render_fps": _render_fps(self.client)}

    @property
    def layout(self):
        """Named slices of the observation vector (see `uav_env.spaces.ObservationLayout`)."""
        return self.client.layout

    def reset(
        self, *, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[np.ndarray, dict[str, Any]]:
        super().reset(seed=seed)
        obs, _ = self.client.reset(seeds=None if seed is None else {0: seed})
        return np.array(obs[0, 0]), {}

    def step(self, action: np.ndarray) -> tuple[np.ndarray, float, bool, bool, dict[str, Any]]:
        action = np.asarray(action, dtype=np.float32)
        if action.shape != self.action_space.shape:
            raise InvalidArgument(
                message=f"action.shape: expected {self.action_space.shape}, got {action.shape}"
            )
        result = self.client.step(action.reshape(1, 1, -1))
        info = {"safety_override": bool(result.safety_override[0, 0])}
        info.update(end_infos(result.episode_ends, lambda e: 0, "metrics").get(0, {}))
        return (
            np.array(result.obs[0, 0]),
            float(result.reward[0, 0]),
            bool(result.terminated[0, 0]),
            bool(result.truncated[0, 0]),
            info,
        )

    def render(self) -> np.ndarray | None:
        if self.render_mode != "rgb_array":
            return None
        return render_arena_of(self.client, 0, width=self.render_width)

    def close(self) -> None:
        self.client.close()
        super().close()


class UavVectorEnv(VectorEnv):
    """A arenas × U UAVs as a Gymnasium vector env of num_envs = A·U slots (slot = a·U + u).

    autoreset_mode (gymnasium's `AutoresetMode` or its value) is implemented by the server:
    - NEXT_STEP (default) and SAME_STEP run in RESPAWN mode: every slot is an endless stream of
      its own UAV episodes, exactly Gymnasium's semantics for independent sub-environments.
      SAME_STEP puts the ended episode's observation in ``infos["final_obs"]`` and its metrics
      in ``infos["final_info"]["metrics"]`` (masks ``_final_obs``, ``_final_info``).
    - DISABLED runs in WAIT mode, whose episode unit is the arena: a done UAV leaves the world
      and reports reward 0 and no flags until its arena is reset with
      ``reset(options={"reset_mask": mask})``; an arena is reset if any of its slots is
      selected, and must be once ``infos["arena_done"]`` is set for it.
    Every step's ``infos["active"]`` says which slots acted and ``infos["safety_override"]``
    which ones the scenario's safety layer flagged; ``infos["metrics"]`` holds
    EpisodeMetrics fields for slots whose episode ended.

    Seeds: ``reset(seed=s)`` seeds arena a with s + a; a list gives one seed per arena.
    `render()` returns one frame per arena.

    Client options (`preset`, `config`, `seed`, `num_arenas`, `token`, ...): `options=` and
    keyword arguments, see `uav_env.options`.
    """

    metadata: ClassVar[dict[str, Any]] = {
        "render_modes": RENDER_MODES,
        "render_fps": 10,
        "autoreset_mode": AutoresetMode.NEXT_STEP,
    }

    def __init__(
        self,
        address: Address | Sequence[Address] = None,
        *,
        autoreset_mode: AutoresetMode | str = AutoresetMode.NEXT_STEP,
        render_mode: str | None = None,
        render_width: int = 512,
        options: ClientOptions | None = None,
        **client_options: Any,
    ) -> None:
        check_render_mode(render_mode)
        mode = (
            autoreset_mode
            if isinstance(autoreset_mode, AutoresetMode)
            else AutoresetMode(autoreset_mode)
        )
        self.autoreset_mode = mode
        opts = ClientOptions.merge(options, address, **client_options)
        self.client = opts.client(
            autoreset={
                AutoresetMode.NEXT_STEP: "next_step",
                AutoresetMode.SAME_STEP: "same_step",
                AutoresetMode.DISABLED: "disabled",
            }[mode],
            done_mode="wait" if mode == AutoresetMode.DISABLED else "respawn",
        )
        self.num_arenas = self.client.num_arenas
        self.uavs_per_arena = self.client.uavs_per_arena
        self.num_envs = self.num_arenas * self.uavs_per_arena
        self.single_observation_space = self.client.observation_space
        self.single_action_space = self.client.action_space
        self.observation_space = batch_space(self.single_observation_space, self.num_envs)
        self.action_space = batch_space(self.single_action_space, self.num_envs)
        self.render_mode = render_mode
        self.render_width = render_width
        self.metadata = {
            **type(self).metadata,
            "render_fps": _render_fps(self.client),
            "autoreset_mode": mode,
        }

    @property
    def layout(self):
        """Named slices of the observation vector (see `uav_env.spaces.ObservationLayout`)."""
        return self.client.layout

    def reset(
        self,
        *,
        seed: int | Sequence[int | None] | None = None,
        options: dict[str, Any] | None = None,
    ) -> tuple[np.ndarray, dict[str, Any]]:
        super().reset(seed=seed if isinstance(seed, (int, np.integer)) else None)
        mask = None
        if options and options.get("reset_mask") is not None:
            slots = np.asarray(options["reset_mask"], dtype=bool)
            if slots.shape != (self.num_envs,):
                raise InvalidArgument(
                    message=f"reset_mask: expected shape ({self.num_envs},), got {slots.shape}"
                )
            mask = slots.reshape(self.num_arenas, self.uavs_per_arena).any(axis=1)
        obs, active = self.client.reset(mask=mask, seeds=seed)
        infos = {"active": active.reshape(-1).copy(), "_active": np.ones(self.num_envs, bool)}
        return obs.reshape(self.num_envs, -1).copy(), infos

    def step(
        self, actions: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, dict[str, Any]]:
        actions = np.asarray(actions, dtype=np.float32)
        if actions.shape != self.action_space.shape:
            raise InvalidArgument(
                message=f"actions.shape: expected {self.action_space.shape}, got {actions.shape}"
            )
        r = self.client.step(actions.reshape(self.num_arenas, self.uavs_per_arena, -1))
        n = self.num_envs
        infos: dict[str, Any] = {
            "active": r.active.reshape(n).copy(),
            "_active": np.ones(n, dtype=bool),
            "safety_override": r.safety_override.reshape(n).copy(),
            "_safety_override": np.ones(n, dtype=bool),
        }
        if self.autoreset_mode == AutoresetMode.DISABLED:
            infos["arena_done"] = np.repeat(r.arena_done, self.uavs_per_arena)
            infos["_arena_done"] = np.ones(n, dtype=bool)
        style = "final" if self.autoreset_mode == AutoresetMode.SAME_STEP else "metrics"
        u = self.uavs_per_arena
        for slot, info in end_infos(r.episode_ends, lambda e: e.arena * u + e.uav, style).items():
            infos = self._add_info(infos, info, slot)
        return (
            r.obs.reshape(n, -1).copy(),
            r.reward.reshape(n).astype(np.float64),
            r.terminated.reshape(n).copy(),
            r.truncated.reshape(n).copy(),
            infos,
        )

    def render(self) -> tuple[np.ndarray, ...] | None:
        if self.render_mode != "rgb_array":
            return None
        return tuple(
            render_arena_of(self.client, a, width=self.render_width) for a in range(self.num_arenas)
        )

    def close_extras(self, **kwargs: Any) -> None:
        self.client.close()


#: Id of `UavEnv` in Gymnasium's registry.
ENV_ID = "uav_env/Uav-v0"
if ENV_ID not in gymnasium.registry:
    gymnasium.register(id=ENV_ID, entry_point="uav_env.gym:UavEnv")
