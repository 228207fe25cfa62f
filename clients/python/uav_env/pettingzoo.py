"""PettingZoo adapter: `UavParallelEnv`, one arena whose UAVs are the agents ``uav_0`` … .

The arena runs in WAIT mode without autoreset: an agent whose episode ends (target reached,
fatal collision, or the step limit) leaves the world and `agents`; the episode is over when
`agents` is empty, and `reset` starts the next one. Infos of an agent on its last step hold its
EpisodeMetrics under ``"metrics"``; every step's ``"safety_override"`` says whether the
scenario's safety layer flagged the agent's command (`uav_env.results.StepResult`).

`state()` and `state_space` are the server's global state of the arena when the scenario sets
``observation.global_state`` (true positions and velocities of every UAV and obstacle), and
the concatenated observations of every UAV otherwise.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any, ClassVar

import numpy as np
from gymnasium import spaces
from pettingzoo import ParallelEnv

from .infos import end_infos
from .options import ClientOptions
from .render import RENDER_MODES, check_render_mode
from .render import render as render_arena_of
from .vector import Address


class UavParallelEnv(ParallelEnv):
    """The UAVs of one arena as a PettingZoo `ParallelEnv` (see the module docstring).

    Client options (`preset`, `config`, `seed`, `num_arenas`, `token`, ...): `options=` and
    keyword arguments, see `uav_env.options`.
    """

    metadata: ClassVar[dict[str, Any]] = {
        "name": "uav_env_v0",
        "render_modes": RENDER_MODES,
        "render_fps": 10,
        "is_parallelizable": True,
    }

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
        opts = ClientOptions.merge(options, address, **client_options).one_arena("UavParallelEnv")
        self.client = opts.client(autoreset="disabled", done_mode="wait")
        u = self.client.uavs_per_arena
        self.possible_agents = [f"uav_{i}" for i in range(u)]
        self._index = {agent: i for i, agent in enumerate(self.possible_agents)}
        self.agents: list[str] = []
        self.observation_spaces = {a: self.client.observation_space for a in self.possible_agents}
        self.action_spaces = {a: self.client.action_space for a in self.possible_agents}
        self.render_mode = render_mode
        self.render_width = render_width
        dt = self.client.spec.dt_s
        self.metadata = {**type(self).metadata, "render_fps": max(1, round(1 / dt)) if dt else 10}
        self._zero_actions = np.zeros((1, u, self.client.act_dim), dtype=np.float32)
        self._last_obs: np.ndarray | None = None
        obs_space = self.client.observation_space
        #: The arena's global state (the server's, see `state`), or every UAV's observation
        #: concatenated when the scenario has none.
        self.state_space = self.client.state_space or spaces.Box(
            low=np.tile(obs_space.low, u), high=np.tile(obs_space.high, u), dtype=np.float32
        )

    def observation_space(self, agent: str):
        return self.observation_spaces[agent]

    def action_space(self, agent: str):
        return self.action_spaces[agent]

    @property
    def layout(self):
        """Named slices of the observation vector (see `uav_env.spaces.ObservationLayout`)."""
        return self.client.layout

    def reset(
        self, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[dict[str, np.ndarray], dict[str, dict[str, Any]]]:
        obs, active = self.client.reset(seeds=None if seed is None else {0: seed})
        self._last_obs = obs[0]
        self.agents = [a for a in self.possible_agents if active[0, self._index[a]]]
        return (
            {a: np.array(obs[0, self._index[a]]) for a in self.agents},
            {a: {} for a in self.agents},
        )

    def step(self, actions: dict[str, np.ndarray]) -> tuple[dict, dict, dict, dict, dict]:
        missing = [a for a in self.agents if a not in actions]
        if missing:
            raise ValueError(f"no action for live agents {missing}")
        batch = self._zero_actions.copy()
        for agent in self.agents:
            batch[0, self._index[agent]] = actions[agent]
        r = self.client.step(batch)
        self._last_obs = r.obs[0]
        live = self.agents
        obs, rewards, terminations, truncations, infos = {}, {}, {}, {}, {}
        for agent in live:
            i = self._index[agent]
            obs[agent] = np.array(r.obs[0, i])
            rewards[agent] = float(r.reward[0, i])
            terminations[agent] = bool(r.terminated[0, i])
            truncations[agent] = bool(r.truncated[0, i])
            infos[agent] = {"safety_override": bool(r.safety_override[0, i])}
        for uav, info in end_infos(r.episode_ends, lambda e: e.uav, "metrics").items():
            agent = self.possible_agents[uav]
            if agent in infos:
                infos[agent].update(info)
        self.agents = [a for a in live if not (terminations[a] or truncations[a])]
        return obs, rewards, terminations, truncations, infos

    def render(self) -> np.ndarray | None:
        if self.render_mode != "rgb_array":
            return None
        return render_arena_of(self.client, 0, width=self.render_width)

    def state(self) -> np.ndarray:
        """The arena's global state, for a centralized critic.

        With ``observation.global_state`` in the scenario, the server's [S] vector after the
        last reset or step: every UAV's position, velocity, target and presence, then every
        obstacle's position, velocity and size (`uav_env.spaces.StateLayout`, the
        `state_layout` property). Without it, every UAV's current observation concatenated
        in slot order [U · O]. Either way `state_space` describes it."""
        if self._last_obs is None:
            raise RuntimeError("call reset() before state()")
        states = self.client.states
        if states is not None:
            return np.array(states[0])
        return np.array(self._last_obs.reshape(-1))

    @property
    def state_layout(self):
        """Named slices of `state` when the server sends it (see
        `uav_env.spaces.StateLayout`; empty otherwise)."""
        return self.client.state_layout

    def close(self) -> None:
        self.client.close()
