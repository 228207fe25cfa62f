"""What a step returns: `StepResult` and `EpisodeEnd`, and their decoding from the wire."""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any

import grpc
import numpy as np

from . import tensors
from ._proto import uav_env_pb2
from .errors import UavEnvError


@dataclass(frozen=True)
class EpisodeEnd:
    """The end of one UAV episode, as reported by the step that ended it."""

    arena: int
    """Global arena index, 0 .. num_arenas-1."""
    uav: int
    """UAV slot within the arena."""
    terminated: bool
    truncated: bool
    final_observation: np.ndarray
    """float32 [O]: the episode's last observation (under SAME_STEP not in StepResult.obs)."""
    metrics: dict[str, Any] | None
    """EpisodeMetrics as a dict: episode_return, length, reached, collided, collision_kind
    ("uav", "obstacle", "wall" or None), collisions, min_separation_m, min_clearance_m,
    path_length_m, straight_line_m, path_efficiency, energy, time_to_goal_s (None unless
    reached), the safety layer's interventions, intervention_steps and min_time_to_collision_s,
    and, only when the scenario's mapping is on, exploration_rate, team_exploration_rate,
    overlap and map_accuracy (EpisodeMetrics.mapping). None when the episode was lost with its
    server (`lost`)."""
    lost: bool = False
    """The episode was cut off by the loss of its server (failover): truncated, no metrics."""


@dataclass(frozen=True)
class StepResult:
    """Everything one step returns for the whole batch (A arenas, U UAV slots)."""

    obs: np.ndarray
    """float32 [A, U, O]."""
    reward: np.ndarray
    """float32 [A, U]; 0 where the UAV was not active."""
    terminated: np.ndarray
    """bool [A, U]."""
    truncated: np.ndarray
    """bool [A, U]."""
    active: np.ndarray
    """bool [A, U]: the UAV's action was applied during this step."""
    episode_start: np.ndarray
    """bool [A, U]: obs[a, u] is the first observation of an episode started by this step."""
    arena_done: np.ndarray
    """bool [A]: the arena's episode ended on this step (WAIT mode only)."""
    safety_override: np.ndarray
    """bool [A, U]: the scenario's safety layer flagged the UAV's command on this step
    (StepResponse.safety_overrides): under safety.mode "shield" the UAV flew the nearest safe
    velocity instead of its action, under "monitor" it would have. All False when it is off."""
    episode_ends: list[EpisodeEnd] = field(default_factory=list)
    """One entry per UAV episode that ended on this step, ordered by (arena, uav)."""
    states: np.ndarray | None = None
    """float32 [A, S]: every arena's global state after this step (StepResponse.states, laid
    out as `uav_env.spaces.StateLayout` says), read when the observations are (after
    autoresets): for training critics only, never part of an observation. None when the
    scenario has none (``observation.global_state`` off, the default)."""


#: The boolean dense outputs of a step, by StepResponse field name.
FLAGS = ("terminated", "truncated", "active", "episode_start", "arena_done")
#: Every dense output of a step, by StepResponse field name.
OUTPUTS = ("observations", "rewards", *FLAGS)

#: (name, has presence) of every scalar EpisodeMetrics field, read once rather than per episode
#: end. Sub-messages (`mapping`) are flattened into the dict by `metrics_to_dict`.
_METRIC_FIELDS = tuple(
    (f.name, f.has_presence)
    for f in uav_env_pb2.EpisodeMetrics.DESCRIPTOR.fields
    if f.message_type is None
)
#: The MappingMetrics fields, which an episode's dict carries only when mapping is on.
MAPPING_METRICS = tuple(f.name for f in uav_env_pb2.MappingMetrics.DESCRIPTOR.fields)
#: CollisionKind numbers as lower-case names ("uav", "obstacle", "wall"); unspecified as None.
_COLLISION_KINDS = {
    v.number: None if v.number == 0 else v.name.removeprefix("COLLISION_KIND_").lower()
    for v in uav_env_pb2.CollisionKind.DESCRIPTOR.values
}


def metrics_to_dict(metrics: uav_env_pb2.EpisodeMetrics) -> dict[str, Any]:
    """EpisodeMetrics as a plain dict (unset optional fields as None, enums as lower-case names,
    the mapping metrics at top level and only when `mapping` is present)."""
    out = {
        name: getattr(metrics, name) if not presence or metrics.HasField(name) else None
        for name, presence in _METRIC_FIELDS
    }
    if metrics.HasField("mapping"):
        out.update((name, getattr(metrics.mapping, name)) for name in MAPPING_METRICS)
    kind = out.get("collision_kind")
    if kind is not None:
        out["collision_kind"] = _COLLISION_KINDS.get(kind, str(kind))
    return out


def episode_end(e: uav_env_pb2.EpisodeEnd, arena_offset: int = 0) -> EpisodeEnd:
    """An `EpisodeEnd` of the wire, its arena index shifted by `arena_offset`."""
    return EpisodeEnd(
        arena=e.arena + arena_offset,
        uav=e.uav,
        terminated=e.terminated,
        truncated=e.truncated,
        final_observation=tensors.decode(e.final_observation),
        metrics=metrics_to_dict(e.metrics),
    )


def decode_outputs(r: uav_env_pb2.StepResponse) -> dict[str, np.ndarray]:
    """A StepResponse's dense outputs (its in-message tensors) by field name."""
    out = {name: tensors.decode_bool(getattr(r, name)) for name in FLAGS}
    out["observations"] = tensors.decode(r.observations)
    out["rewards"] = tensors.decode(r.rewards)
    return out


def decode_states(r: Any, count: int, state_dim: int) -> np.ndarray | None:
    """The [count, S] global states of a Reset or Step response, None when the scenario has
    none (state_dim 0); a missing tensor when it has is the server's bug (INTERNAL)."""
    if state_dim == 0:
        return None
    if not r.HasField("states"):
        raise UavEnvError(
            grpc.StatusCode.INTERNAL,
            f"the spec has state_dim {state_dim} but the response carries no states",
        )
    states = tensors.decode(r.states)
    if states.shape != (count, state_dim):
        raise UavEnvError(
            grpc.StatusCode.INTERNAL,
            f"states have shape {list(states.shape)}, expected [{count}, {state_dim}]",
        )
    return states


def override_flags(indices: Sequence[int], shape: tuple[int, ...]) -> np.ndarray:
    """Read-only bool flags of `shape` set at the flat `indices` of a response's
    safety_overrides (StepResponse: arena * U + uav into [A, U]; AgentStepResponse: arenas
    into [A]); an index outside `shape` is the server's bug (INTERNAL)."""
    flags = np.zeros(int(np.prod(shape)), dtype=bool)
    flat = np.asarray(indices, dtype=np.int64)
    if flat.size and (flat.min() < 0 or flat.max() >= flags.size):
        raise UavEnvError(
            grpc.StatusCode.INTERNAL,
            f"safety_overrides lists {flat.max()}, beyond the {flags.size} entries"
            f" of {list(shape)}",
        )
    flags[flat] = True
    flags = flags.reshape(shape)
    flags.flags.writeable = False
    return flags


def concat(arrays: list[np.ndarray]) -> np.ndarray:
    """Arrays of consecutive arena ranges as one read-only batch (no copy for one server)."""
    if len(arrays) == 1:
        return arrays[0]
    out = np.concatenate(arrays, axis=0)
    out.flags.writeable = False
    return out
