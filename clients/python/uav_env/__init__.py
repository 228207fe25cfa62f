"""Python client of uav-env: batched multi-UAV collision-avoidance arenas over gRPC.

Layers, bottom up:

- `errors`: `UavEnvError` and its subclasses, one per gRPC status the server uses.
- `server.LocalServer`: a `uav-env-server` child process, the default when no address is given.
- `connect`: channels with deadlines, on which gRPC retries UNAVAILABLE for idempotent calls
  (`retry`; a lost Step is sent again by its transport, with the step index it advances from,
  and applied once: `transport`); TLS and bearer tokens (`credentials.Credentials`);
  `connect_all` / `resolve` for `dns:///name:port` targets; `StepStream` (`stepstream`).
- `spaces`: EnvSpec → Gymnasium Box spaces and the named `ObservationLayout`.
- `VectorClient`: the numpy core (several servers, unary or streaming), wrapped by the adapters
  `uav_env.gym`, `uav_env.pettingzoo`, `uav_env.sb3` and `uav_env.torchrl` (imported on demand).
- `render`: top-down RGB frames drawn from GetArenaState.

    import uav_env
    with uav_env.VectorClient(num_arenas=8, seed=1) as env:   # starts a local server
        obs, active = env.reset()
        result = env.step(np.zeros((8, env.uavs_per_arena, env.act_dim), np.float32))
"""

from .connection import Connection, Credentials, StepStream, connect, connect_all, resolve
from .errors import (
    DeadlineExceeded,
    FailedPrecondition,
    InvalidArgument,
    NotFound,
    ResourceExhausted,
    ServerUnavailable,
    UavEnvError,
    Unauthenticated,
    from_rpc_error,
)
from .maps import ArenaMaps, arena_maps
from .options import ClientOptions
from .server import LocalServer, find_server_binary
from .spaces import ObservationLayout, Segment, action_space, observation_space
from .vector import EpisodeEnd, StepResult, VectorClient, load_config

__version__ = "0.1.0"

__all__ = [
    "ArenaMaps",
    "ClientOptions",
    "Connection",
    "Credentials",
    "DeadlineExceeded",
    "EpisodeEnd",
    "FailedPrecondition",
    "InvalidArgument",
    "LocalServer",
    "NotFound",
    "ObservationLayout",
    "ResourceExhausted",
    "Segment",
    "ServerUnavailable",
    "StepResult",
    "StepStream",
    "UavEnvError",
    "Unauthenticated",
    "VectorClient",
    "__version__",
    "action_space",
    "arena_maps",
    "connect",
    "connect_all",
    "find_server_binary",
    "from_rpc_error",
    "load_config",
    "observation_space",
    "resolve",
]
