"""Failover: what a ``failover=True`` `VectorClient` reports when it loses a server.

The lost server's arenas are recreated on the others (`VectorClient` does that); the helpers
here decide which failures are such losses, and build what the step that found the loss
returns for those arenas: every episode that was running there, cut off (`lost_episodes`),
and the first observation of the new ones (`fresh_episodes`).
"""

from __future__ import annotations

import logging
from collections.abc import Sequence
from collections.abc import Set as AbstractSet
from dataclasses import dataclass
from typing import Any

import numpy as np

from . import tensors
from ._proto import uav_env_pb2
from .connection import Connection
from .errors import DeadlineExceeded, NotFound, ServerUnavailable, UavEnvError
from .outcome import Outcome
from .results import EpisodeEnd
from .shard import Shard

log = logging.getLogger(__name__)

#: Errors that mean a server (or its session) is gone, which `failover=True` survives.
SERVER_LOSS = (ServerUnavailable, DeadlineExceeded, NotFound)


@dataclass(frozen=True)
class Failover:
    """Arenas moved off a lost server by a ``failover=True`` client."""

    address: str
    """The server that was lost."""
    arenas: range
    """The global arenas it held, now on `to`."""
    to: list[str]
    """The servers that took them over."""
    error: UavEnvError
    """What the lost server's call failed with."""


def lost_servers(
    shards: Sequence[Shard], outcomes: Sequence[Outcome[Any]], failover: bool
) -> set[str]:
    """Addresses of the servers whose call failed; raises the first error unless `failover`
    covers every failure."""
    for outcome in outcomes:
        if outcome.error is not None and not (failover and isinstance(outcome.error, SERVER_LOSS)):
            raise outcome.error
    return {s.connection.address for s, o in zip(shards, outcomes, strict=True) if not o.ok}


def surviving_connections(shards: Sequence[Shard], dead: AbstractSet[str]) -> list[Connection]:
    """The connections of `shards` to servers not in `dead`, each once, in shard order."""
    survivors: list[Connection] = []
    for s in shards:
        if s.connection.address not in dead and s.connection not in survivors:
            survivors.append(s.connection)
    return survivors


def record_failover(lost: Shard, new: Sequence[Shard], error: UavEnvError) -> Failover:
    """The `Failover` of `lost`'s arenas, recreated as `new`, logged as a warning."""
    record = Failover(
        lost.connection.address,
        range(lost.offset, lost.offset + lost.count),
        [s.connection.address for s in new],
        error,
    )
    log.warning(
        "uav-env: lost server %s (%s); arenas %d..%d recreated on %s",
        record.address,
        error.code.name,
        record.arenas.start,
        record.arenas.stop - 1,
        ", ".join(record.to),
    )
    return record


def lost_episodes(lost: Shard) -> list[EpisodeEnd]:
    """The episodes running on `lost`'s arenas, cut off (truncated, no metrics)."""
    assert lost.obs is not None and lost.active is not None
    return [
        EpisodeEnd(
            arena=lost.offset + a,
            uav=u,
            terminated=False,
            truncated=True,
            final_observation=np.array(lost.obs[a, u]),
            metrics=None,
            lost=True,
        )
        for a, u in zip(*np.nonzero(lost.active), strict=True)
    ]


def fresh_episodes(new: Shard, lost: Shard, wait: bool) -> uav_env_pb2.StepResponse:
    """The step response of `new`'s arenas, just reset in place of those of `lost` (`wait`:
    the batch runs in WAIT mode, whose arenas report done)."""
    assert new.obs is not None and new.active is not None and lost.active is not None
    start = new.offset - lost.offset
    shape = new.active.shape
    return uav_env_pb2.StepResponse(
        observations=tensors.encode(new.obs),
        rewards=tensors.encode(np.zeros(shape, dtype=np.float32)),
        terminated=tensors.encode(np.zeros(shape, dtype=bool)),
        truncated=tensors.encode(lost.active[start : start + new.count]),
        active=tensors.encode(new.active),
        episode_start=tensors.encode(np.ones(shape, dtype=bool)),
        arena_done=tensors.encode(np.full(new.count, wait)),
        states=None if new.states is None else tensors.encode(new.states),
    )
