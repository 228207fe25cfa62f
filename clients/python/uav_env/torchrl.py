"""TorchRL adapter: `UavTorchRLEnv`, an `EnvBase` of batch size [A] with the agent group "uav".

Every per-agent entry lives under the group, shaped [A, U, ...]:
``("uav", "observation")`` [A, U, O], ``("uav", "action")`` [A, U, D], ``("uav", "reward")``,
``("uav", "done")``, ``("uav", "terminated")`` and ``("uav", "truncated")`` [A, U, 1], and
``("uav", "safety_override")`` [A, U, 1] bool: the scenario's safety layer flagged the agent's
command on this step (`uav_env.results.StepResult.safety_override`; False after a reset).
When the scenario sets ``observation.global_state``, ``("uav", "state")`` [A, U, S] holds the
arena's global state (`uav_env.vector.VectorClient.states`), the same row for every UAV of an
arena, for a centralized critic: no policy should read it (the trainer's actors do not). On a
step it is the state the step left (before any arena restart), beside the observations it
returns.

The arenas run in RESPAWN mode with SAME_STEP autoreset, which maps onto TorchRL's per-agent
partial resets without extra round trips: a step on which an agent's episode ends returns that
episode's final observation with done set, while the server has already started the agent's
next episode; the ``("uav", "_reset")`` that TorchRL then issues for the agent (in
`step_and_maybe_reset`, collectors and rollouts) is answered locally with the new episode's
first observation. A reset of agents whose episode has not ended resets their whole arenas on
the server, so it must select every agent of those arenas; a reset without ``_reset`` resets
every arena.

With ``sync_arenas=True`` (for training) an arena is also restarted on the server once each of
its UAVs has ended an episode (`uav_env.restarts.ArenaRestarts`): on that step the UAVs still
flying a respawned episode come back done and truncated with their last observation, and the
``_reset`` that follows hands every UAV of the arena the first observation of the arena's new
episode.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np
import torch
from tensordict import TensorDict, TensorDictBase
from torchrl.data import Bounded, Categorical, Composite, Unbounded
from torchrl.envs import EnvBase

from .options import ClientOptions
from .restarts import ArenaRestarts
from .vector import Address


class UavTorchRLEnv(EnvBase):
    """A arenas × U UAVs as a TorchRL environment (see the module docstring).

    Client options (`preset`, `config`, `seed`, `num_arenas`, `token`, ...): `options=` and
    keyword arguments, see `uav_env.options`.
    """

    def __init__(
        self,
        address: Address | Sequence[Address] = None,
        *,
        group: str = "uav",
        device: torch.device | str = "cpu",
        sync_arenas: bool = False,
        options: ClientOptions | None = None,
        **client_options: Any,
    ) -> None:
        opts = ClientOptions.merge(options, address, **client_options)
        self.client = opts.client(autoreset="same_step", done_mode="respawn")
        super().__init__(batch_size=torch.Size([self.client.num_arenas]), device=device)
        self.group = group
        a, u = self.client.num_arenas, self.client.uavs_per_arena
        self.num_arenas, self.uavs_per_arena = a, u
        self._make_specs()
        # The observation the server holds for each agent now: after a step that ended an
        # agent's episode, the first observation of its next episode.
        self._server_obs = np.zeros((a, u, self.client.obs_dim), dtype=np.float32)
        # The global states [A, S] the server holds now (None when the scenario has none).
        self._server_states: np.ndarray | None = None
        # Agents whose new episode has started on the server but not yet been handed out.
        self._respawned = np.zeros((a, u), dtype=bool)
        self._seed: int | None = None
        self.restarts: ArenaRestarts | None = None
        if sync_arenas:
            limit = self.client.spec.max_episode_steps
            self.restarts = ArenaRestarts(a, u, limit, opts.seed)

    def _make_specs(self) -> None:
        a, u = self.num_arenas, self.uavs_per_arena
        agent_shape = (a, u)

        def box(space, dtype=torch.float32):
            low = torch.as_tensor(space.low, dtype=dtype).expand(*agent_shape, *space.shape)
            high = torch.as_tensor(space.high, dtype=dtype).expand(*agent_shape, *space.shape)
            shape = (*agent_shape, *space.shape)
            if torch.isfinite(low).all() and torch.isfinite(high).all():
                return Bounded(low=low, high=high, shape=shape, dtype=dtype, device=self.device)
            return Unbounded(shape=shape, dtype=dtype, device=self.device)

        def group(**leaves):
            return Composite(
                {self.group: Composite(leaves, shape=agent_shape, device=self.device)},
                shape=(a,),
                device=self.device,
            )

        flag = Categorical(n=2, shape=(*agent_shape, 1), dtype=torch.bool, device=self.device)
        observed = {
            "observation": box(self.client.observation_space),
            "safety_override": flag.clone(),
        }
        if self.client.state_space is not None:
            observed["state"] = box(self.client.state_space)
        self.observation_spec = group(**observed)
        self.action_spec = group(action=box(self.client.action_space))
        self.reward_spec = group(reward=Unbounded(shape=(*agent_shape, 1), device=self.device))
        self.done_spec = group(done=flag.clone(), terminated=flag.clone(), truncated=flag.clone())

    @property
    def layout(self):
        """Named slices of the observation vector (see `uav_env.spaces.ObservationLayout`)."""
        return self.client.layout

    def _agent_td(self, **entries: np.ndarray) -> TensorDictBase:
        tensors = {k: torch.from_numpy(v) for k, v in entries.items()}
        agents = TensorDict(tensors, batch_size=(self.num_arenas, self.uavs_per_arena))
        return TensorDict({self.group: agents}, batch_size=self.batch_size).to(self.device)

    def _reset(self, tensordict: TensorDictBase | None = None, **kwargs) -> TensorDictBase:
        requested = None
        if tensordict is not None:
            requested = tensordict.get((self.group, "_reset"), None)
        if requested is None:
            arenas = np.ones(self.num_arenas, dtype=bool)
            if self.restarts is not None:
                self.restarts.start()
        else:
            wanted = requested.reshape(self.num_arenas, self.uavs_per_arena).cpu().numpy()
            # Requested agents without a new episode waiting need their arena reset.
            arenas = (wanted & ~self._respawned).any(axis=1)
            if not wanted[arenas].all():
                raise ValueError(
                    "agents whose episode has not ended can only be reset with every agent of "
                    "their arena (the server resets whole arenas)"
                )
            self._respawned &= ~wanted
        if arenas.any():
            seeds = None
            if self._seed is not None:
                seeds = {int(i): self._seed + int(i) for i in np.flatnonzero(arenas)}
                self._seed = None
            obs, _ = self.client.reset(mask=arenas, seeds=seeds)
            self._server_obs = np.array(obs)
            self._server_states = self._client_states()
            self._respawned[arenas] = False
        shape = (self.num_arenas, self.uavs_per_arena, 1)
        no = np.zeros(shape, dtype=bool)
        return self._agent_td(
            observation=self._server_obs.copy(),
            safety_override=no.copy(),
            done=no,
            terminated=no.copy(),
            truncated=no.copy(),
            **self._state_entry(self._server_states),
        )

    def _client_states(self) -> np.ndarray | None:
        states = self.client.states
        return None if states is None else np.array(states)

    def _state_entry(self, states: np.ndarray | None) -> dict[str, np.ndarray]:
        """``{"state": [A, U, S]}`` (each arena's row for each of its UAVs), or nothing when
        the scenario has no global state."""
        if states is None:
            return {}
        u = self.uavs_per_arena
        return {"state": np.repeat(states[:, None, :], u, axis=1)}

    def _step(self, tensordict: TensorDictBase) -> TensorDictBase:
        actions = tensordict.get((self.group, "action")).detach().cpu().numpy()
        r = self.client.step(actions)
        self._server_obs = np.array(r.obs)
        states = None if r.states is None else np.array(r.states)
        self._server_states = states
        obs = np.array(r.obs)
        for end in r.episode_ends:
            obs[end.arena, end.uav] = end.final_observation
        truncated = np.array(r.truncated)
        done = r.terminated | truncated
        if self.restarts is not None:
            restart = self.restarts.update(done)
            if restart.any():
                # Cut off the episodes still flying in these arenas, then restart them.
                truncated[restart] |= ~done[restart]
                done[restart] = True
                fresh, _ = self.client.reset(mask=restart)
                self._server_obs[restart] = fresh[restart]
                self._server_states = self._client_states()
        self._respawned |= done
        return self._agent_td(
            observation=obs,
            safety_override=r.safety_override[..., None].copy(),
            reward=r.reward[..., None].copy(),
            done=done[..., None].copy(),
            terminated=r.terminated[..., None].copy(),
            truncated=truncated[..., None],
            **self._state_entry(states),
        )

    def _set_seed(self, seed: int | None) -> None:
        """Seeds the next full reset: arena i gets seed + i."""
        self._seed = seed

    def close(self, *, raise_if_closed: bool = True) -> None:
        self.client.close()
        super().close(raise_if_closed=raise_if_closed)
