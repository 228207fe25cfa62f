"""Sharding: a batch's arenas split over servers, one `Shard` (a session) per server.

Server k holds the global arenas [offset_k, offset_k + n_k), split as evenly as possible
(`split_arenas`); the helpers here check and split per-arena arguments and join the shards'
step outputs back into one batch.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import grpc
import numpy as np

from . import tensors
from ._proto import spec_pb2, uav_env_pb2
from .connection import Connection
from .errors import InvalidArgument, UavEnvError
from .results import (
    EpisodeEnd,
    StepResult,
    concat,
    decode_states,
    episode_end,
    override_flags,
)
from .transport import Transport

U64 = 1 << 64

#: Per-arena seeds as `VectorClient.reset` takes them.
Seeds = int | Sequence[int | None] | Mapping[int, int] | None


def split_arenas(num_arenas: int, num_servers: int) -> list[int]:
    """Arena counts per server: as even as possible, the first servers taking the extra ones."""
    base, extra = divmod(num_arenas, num_servers)
    return [base + (1 if k < extra else 0) for k in range(num_servers)]


@dataclass
class Shard:
    """The share of the batch held by one server: global arenas [offset, offset + count)."""

    connection: Connection
    session_id: str
    offset: int
    count: int
    spec: spec_pb2.EnvSpec
    #: How the session is stepped (unary, StepStream or doorbell; see `uav_env.transport`).
    transport: Transport
    #: The observations [count, U, O] and active flags [count, U] last returned.
    obs: np.ndarray | None = None
    active: np.ndarray | None = None
    #: The global states [count, S] last returned (None when the scenario has none).
    states: np.ndarray | None = None

    def take_reset(self, response: uav_env_pb2.ResetResponse) -> None:
        """Keeps what a Reset of this shard returned: observations, active flags, states."""
        self.obs = tensors.decode(response.observations)
        self.active = tensors.decode_bool(response.active)
        self.states = decode_states(response, self.count, self.spec.state_dim)

    def holds(self, arena: int) -> bool:
        """Whether global arena `arena` is one of this shard's."""
        return self.offset <= arena < self.offset + self.count

    def reset_request(
        self, seeds: Mapping[int, int], mask: np.ndarray | None = None
    ) -> uav_env_pb2.ResetRequest:
        """The ResetRequest of this shard's share of global `seeds` ({arena: seed}) and of
        `mask` (bool [count], None for every arena)."""
        request = uav_env_pb2.ResetRequest(session_id=self.session_id)
        if mask is not None and not mask.all():
            request.arena_mask.extend(mask.tolist())
        for arena, seed in seeds.items():
            if self.holds(arena):
                request.seeds.add(arena=arena - self.offset, seed=seed % U64)
        return request


def merge_specs(shards: list[Shard], num_arenas: int, seed: int) -> spec_pb2.EnvSpec:
    """The batch's EnvSpec; raises FAILED_PRECONDITION when the servers run different
    scenarios."""
    first = shards[0].spec
    for shard in shards[1:]:
        s = shard.spec
        if (s.uavs_per_arena, s.obs_dim, s.act_dim, s.state_dim) != (
            first.uavs_per_arena,
            first.obs_dim,
            first.act_dim,
            first.state_dim,
        ) or s.scenario_json != first.scenario_json:
            raise UavEnvError(
                grpc.StatusCode.FAILED_PRECONDITION,
                f"server {shard.connection.address} runs a different scenario than "
                f"{shards[0].connection.address}",
            )
    spec = spec_pb2.EnvSpec()
    spec.CopyFrom(first)
    spec.num_arenas = num_arenas
    spec.seed = seed % U64
    return spec


def combine(shards: list[Shard], responses: list[uav_env_pb2.StepResponse]) -> StepResult:
    """The batch's StepResult from each shard's StepResponse (in shard order); records each
    shard's new observations and active flags."""
    obs, reward, terminated, truncated, active, start, arena_done, flagged, states = (
        [] for _ in range(9)
    )
    ends: list[EpisodeEnd] = []
    for shard, r in zip(shards, responses, strict=True):
        out = shard.transport.outputs(r)
        shard.obs = out["observations"]
        shard.active = out["active"]
        obs.append(shard.obs)
        active.append(shard.active)
        reward.append(out["rewards"])
        terminated.append(out["terminated"])
        truncated.append(out["truncated"])
        start.append(out["episode_start"])
        arena_done.append(out["arena_done"])
        flagged.append(override_flags(r.safety_overrides, shard.active.shape))
        shard.states = decode_states(r, shard.count, shard.spec.state_dim)
        states.append(shard.states)
        ends.extend(episode_end(e, shard.offset) for e in r.episode_ends)
    return StepResult(
        obs=concat(obs),
        reward=concat(reward),
        terminated=concat(terminated),
        truncated=concat(truncated),
        active=concat(active),
        episode_start=concat(start),
        arena_done=concat(arena_done),
        safety_override=concat(flagged),
        episode_ends=ends,
        states=None if states[0] is None else concat(states),
    )


def arena_mask(mask: Any, num_arenas: int) -> np.ndarray:
    """`mask` (None: every arena) as bool [num_arenas]."""
    if mask is None:
        return np.ones(num_arenas, dtype=bool)
    selected = np.asarray(mask, dtype=bool)
    if selected.shape != (num_arenas,):
        raise InvalidArgument(
            message=f"arena_mask: expected {num_arenas} entries, got shape {list(selected.shape)}"
        )
    return selected


def arena_seeds(seeds: Seeds, selected: np.ndarray) -> dict[int, int]:
    """`seeds` (see `VectorClient.reset`) as {global arena: seed}, checked against the
    arenas `selected` for reset."""
    num_arenas = len(selected)
    if seeds is None:
        return {}
    if isinstance(seeds, (int, np.integer)):
        return {int(i): int(seeds) + int(i) for i in np.flatnonzero(selected)}
    if isinstance(seeds, Mapping):
        seed_of = {int(a): int(s) for a, s in seeds.items()}
    else:
        seeds = list(seeds)
        if len(seeds) != num_arenas:
            raise InvalidArgument(message=f"seeds: expected {num_arenas} entries, got {len(seeds)}")
        seed_of = {i: int(s) for i, s in enumerate(seeds) if s is not None}
    for arena in seed_of:
        if not 0 <= arena < num_arenas:
            raise InvalidArgument(message=f"seeds: arena {arena} out of range 0..{num_arenas - 1}")
        if not selected[arena]:
            raise InvalidArgument(message=f"seeds: arena {arena} is not selected by the mask")
    return seed_of
