"""Independent learners: each drives one UAV slot of a shared session (agent views).

The paper trains one PPO learner per UAV. Here each learner is its own process with its own
`AgentView` of one session: it attaches to its UAV index, then resets and steps with only its
own UAV's actions ``[A, D]``. The server applies a round (a reset or a step of every arena) once
every UAV slot's learner has sent its call, and gives each learner its UAV's slice of the result
(protocol: ``AttachAgent`` in proto/uav_env/v1/uav_env.proto).

A learner that vanishes never hangs the others: after the session's barrier deadline they get
`DeadlineExceeded` naming the missing UAVs (``on_missing="fail"``), or the round goes ahead with
the missing UAVs hovering (``on_missing="hover"``).

    sid, spec = create_shared_session(conn, num_arenas=8, barrier_timeout_s=60)
    view = AgentView(conn, sid, uav=2)        # in learner process 2
    obs, active = view.reset()                # [A, O], [A]
    r = view.step(actions)                    # actions [A, D]

`uav_env.sb3.AgentVecEnv` wraps a view as a stable-baselines3 VecEnv.
"""

from __future__ import annotations

import json
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from gymnasium import spaces

from . import tensors
from ._proto import spec_pb2, tensor_pb2, uav_env_pb2
from .connection import Connection
from .results import EpisodeEnd, episode_end, override_flags
from .spaces import action_space, observation_space

ON_MISSING = {
    "fail": uav_env_pb2.MISSING_AGENT_POLICY_FAIL,
    "hover": uav_env_pb2.MISSING_AGENT_POLICY_HOVER,
}


def create_shared_session(
    connection: Connection,
    *,
    preset: str = "paper-crossing",
    overrides: Mapping[str, Any] | None = None,
    num_arenas: int = 1,
    seed: int = 0,
    barrier_timeout_s: float = 10.0,
    on_missing: str = "fail",
) -> tuple[str, spec_pb2.EnvSpec]:
    """Creates a session for independent learners (RESPAWN, SAME_STEP): (session id, spec)."""
    if on_missing not in ON_MISSING:
        raise ValueError(f"on_missing must be one of {sorted(ON_MISSING)}, got {on_missing!r}")
    request = uav_env_pb2.CreateSessionRequest(
        preset=preset,
        config_json=json.dumps(dict(overrides)) if overrides else "",
        num_arenas=num_arenas,
        seed=seed,
        autoreset_mode=spec_pb2.AUTORESET_MODE_SAME_STEP,
        agent_done_mode=spec_pb2.AGENT_DONE_MODE_RESPAWN,
        agent_barrier=uav_env_pb2.AgentBarrier(
            timeout_ms=max(1, round(barrier_timeout_s * 1000)),
            on_missing=ON_MISSING[on_missing],
        ),
    )
    response = connection.call("CreateSession", request)
    return response.session_id, response.spec


@dataclass(frozen=True)
class AgentStepResult:
    """One UAV's slice of a round's step, over the A arenas."""

    obs: np.ndarray
    """float32 [A, O]."""
    reward: np.ndarray
    """float32 [A]."""
    terminated: np.ndarray
    """bool [A]."""
    truncated: np.ndarray
    """bool [A]."""
    active: np.ndarray
    """bool [A]."""
    episode_start: np.ndarray
    """bool [A]."""
    arena_done: np.ndarray
    """bool [A]."""
    safety_override: np.ndarray
    """bool [A]: the safety layer flagged this UAV's command on this step, per arena
    (AgentStepResponse.safety_overrides; see `uav_env.results.StepResult.safety_override`)."""
    episode_ends: list[EpisodeEnd] = field(default_factory=list)
    """This UAV's episodes that ended on this step, by arena."""
    hovered: tuple[int, ...] = ()
    """UAV slots that hovered in this round for want of a learner."""
    step_index: int = 0


class AgentView:
    """One learner's attachment to UAV slot `uav` of session `session_id`.

    Each call waits for the other learners' calls of the same round, up to the session's
    barrier deadline, so its gRPC deadline is that plus the connection's timeout.
    """

    def __init__(
        self,
        connection: Connection,
        session_id: str,
        uav: int,
        *,
        barrier_timeout_s: float = 10.0,
    ) -> None:
        self.connection = connection
        self.session_id = session_id
        self.uav = uav
        self._timeout = barrier_timeout_s + connection.timeout
        response = connection.call(
            "AttachAgent", uav_env_pb2.AttachAgentRequest(session_id=session_id, uav=uav)
        )
        self.attachment_id = response.attachment_id
        self.spec = response.spec
        self.num_arenas = int(self.spec.num_arenas)
        #: Space of this UAV's observation and of its action (one arena).
        self.observation_space: spaces.Box = observation_space(self.spec)
        self.action_space: spaces.Box = action_space(self.spec)
        self._detached = False

    def reset(self) -> tuple[np.ndarray, np.ndarray]:
        """Joins a reset of every arena: (obs [A, O], active [A])."""
        r = self.connection.call(
            "AgentReset",
            uav_env_pb2.AgentResetRequest(
                session_id=self.session_id, attachment_id=self.attachment_id
            ),
            timeout=self._timeout,
        )
        return tensors.decode(r.observations), tensors.decode_bool(r.active)

    def step(self, actions: np.ndarray) -> AgentStepResult:
        """Joins the next step with this UAV's actions [A, D]."""
        actions = np.ascontiguousarray(actions, dtype="<f4").reshape(self.num_arenas, -1)
        request = uav_env_pb2.AgentStepRequest(
            session_id=self.session_id,
            attachment_id=self.attachment_id,
            actions=tensor_pb2.Tensor(
                dtype=tensor_pb2.DTYPE_FLOAT32, shape=actions.shape, data=actions.tobytes()
            ),
        )
        r = self.connection.call("AgentStep", request, timeout=self._timeout)
        return AgentStepResult(
            obs=tensors.decode(r.observations),
            reward=tensors.decode(r.rewards),
            terminated=tensors.decode_bool(r.terminated),
            truncated=tensors.decode_bool(r.truncated),
            active=tensors.decode_bool(r.active),
            episode_start=tensors.decode_bool(r.episode_start),
            arena_done=tensors.decode_bool(r.arena_done),
            safety_override=override_flags(r.safety_overrides, (self.num_arenas,)),
            episode_ends=[episode_end(e) for e in r.episode_ends],
            hovered=tuple(r.hovered_uavs),
            step_index=int(r.step_index),
        )

    def detach(self) -> None:
        """Ends the attachment (idempotent): rounds stop waiting for this UAV, which hovers."""
        if self._detached:
            return
        self._detached = True
        self.connection.call(
            "DetachAgent",
            uav_env_pb2.DetachAgentRequest(
                session_id=self.session_id, attachment_id=self.attachment_id
            ),
        )


__all__ = ["AgentStepResult", "AgentView", "create_shared_session"]
