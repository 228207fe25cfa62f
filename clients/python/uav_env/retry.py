"""Which calls are retried, and how: gRPC's own retry policy, given as the channel's service
config.

Calls that change nothing on the server (GetServerInfo, GetSpec, ListSessions, GetArenaState)
and those idempotent by contract (CloseSession, DetachAgent) are retried while the server
answers UNAVAILABLE (not started yet, restarting, connection refused), with exponential
backoff, within the call's deadline. Reset, CreateSession and the other state-changing calls
are never retried: repeating one would reseed or duplicate state. gRPC, not this module, makes
the attempts; `service_config` only says which methods and how often. Steps are retried by the
transports instead (`uav_env.transport`), after DEADLINE_EXCEEDED too, and only because each
names the step index it advances from, so that the server applies it exactly once.
"""

from __future__ import annotations

import json
from typing import Any

from ._proto import uav_env_pb2

#: The service every method below belongs to ("uav_env.v1.UavEnv").
SERVICE = uav_env_pb2.DESCRIPTOR.services_by_name["UavEnv"].full_name
#: RPCs that may be repeated safely after UNAVAILABLE.
IDEMPOTENT_METHODS = frozenset(
    {"GetServerInfo", "GetSpec", "ListSessions", "GetArenaState", "CloseSession", "DetachAgent"}
)
#: The most retries gRPC makes (its retry design caps maxAttempts at 5, so 4 after the first).
MAX_RETRIES = 4
#: Retries of an idempotent call unless the connection is given another count.
DEFAULT_RETRIES = MAX_RETRIES
#: Backoff before the first retry (gRPC draws each wait at random below the current backoff),
#: doubling per retry up to `MAX_BACKOFF_S`.
INITIAL_BACKOFF_S = 0.1
MAX_BACKOFF_S = 1.0


def service_config(max_retries: int = DEFAULT_RETRIES) -> str:
    """The `grpc.service_config` JSON that retries `IDEMPOTENT_METHODS` on UNAVAILABLE up to
    `max_retries` times (0: no call is retried)."""
    if not 0 <= max_retries <= MAX_RETRIES:
        raise ValueError(
            f"max_retries: {max_retries} is outside 0..{MAX_RETRIES} "
            f"(gRPC's retry policy makes at most {MAX_RETRIES + 1} attempts)"
        )
    if max_retries == 0:
        return json.dumps({"methodConfig": []})
    policy: dict[str, Any] = {
        "maxAttempts": max_retries + 1,
        "initialBackoff": f"{INITIAL_BACKOFF_S}s",
        "maxBackoff": f"{MAX_BACKOFF_S}s",
        "backoffMultiplier": 2,
        "retryableStatusCodes": ["UNAVAILABLE"],
    }
    names = [{"service": SERVICE, "method": m} for m in sorted(IDEMPOTENT_METHODS)]
    return json.dumps({"methodConfig": [{"name": names, "retryPolicy": policy}]})


def channel_options(max_retries: int = DEFAULT_RETRIES) -> list[tuple[str, Any]]:
    """Channel options that turn gRPC's retries on with `service_config(max_retries)`."""
    return [
        ("grpc.enable_retries", 1),
        ("grpc.service_config", service_config(max_retries)),
    ]


__all__ = [
    "DEFAULT_RETRIES",
    "IDEMPOTENT_METHODS",
    "MAX_RETRIES",
    "SERVICE",
    "channel_options",
    "service_config",
]
