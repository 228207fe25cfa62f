"""`VectorClient`: A arenas of U UAVs each, on one or several servers, stepped as one batch.

This is the single core every adapter (Gymnasium, PettingZoo, SB3, TorchRL) wraps. Arrays go in
and out as numpy: observations [A, U, O] float32, per-UAV flags [A, U] bool, actions [A, U, D].

Several servers (a list of addresses, and/or `dns:///name:port` targets that resolve to many,
such as a Kubernetes headless Service): the A arenas are split as evenly as possible (the first
servers take one extra arena each), server k holding the global arenas
[offset_k, offset_k + n_k) in a session seeded with seed + offset_k. The server seeds arena i
of a session with session seed + i, so every arena gets the same seed, and therefore the same
episodes, as if one server held them all. Each step issues one RPC per server, all in flight at
once (unary calls on a small thread pool, or one StepStream per server), and concatenates the
responses in server order. Each server's session is pinned to that server's own channel:
session state lives on the server that created it, so no load balancer may spread one
session's calls.

Failover (``failover=True``): when a server is lost (UNAVAILABLE, DEADLINE_EXCEEDED, or
NOT_FOUND for its session, as after a restart), its arenas are recreated on the remaining
servers, split as evenly as they are at creation and seeded as they were (arena i: seed + i),
and the batch goes on. The step that found the loss returns, for those arenas, the first
observation of new episodes (``episode_start`` set, whatever the autoreset mode) and reports
every UAV episode that was running there as truncated, in `StepResult.episode_ends` with
``lost=True`` and ``metrics=None`` (the server that knew them is gone). `VectorClient.failovers`
records each one. Without it, or when no server is left, the error is raised.

Returned arrays are read-only views of the received bytes (or of their concatenation): copy
before writing into them.
"""

from __future__ import annotations

import ipaddress
import json
import logging
import os
import sys
from collections.abc import Callable, Mapping, Sequence
from concurrent.futures import Future, ThreadPoolExecutor
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

import grpc
import numpy as np

from . import tensors
from ._proto import spec_pb2, tensor_pb2, uav_env_pb2
from .connection import (
    DEFAULT_TIMEOUT,
    Connection,
    Credentials,
    Pem,
    StepStream,
    _credentials,
    connect,
    connect_all,
)
from .errors import (
    DeadlineExceeded,
    InvalidArgument,
    NotFound,
    ServerUnavailable,
    UavEnvError,
)
from .shm import Doorbell, SharedMemory
from .spaces import ObservationLayout, action_space, observation_space

AUTORESET_MODES = {
    "next_step": spec_pb2.AUTORESET_MODE_NEXT_STEP,
    "same_step": spec_pb2.AUTORESET_MODE_SAME_STEP,
    "disabled": spec_pb2.AUTORESET_MODE_DISABLED,
}
DONE_MODES = {"wait": spec_pb2.AGENT_DONE_MODE_WAIT, "respawn": spec_pb2.AGENT_DONE_MODE_RESPAWN}
_U64 = 1 << 64
#: Errors that mean a server (or its session) is gone, which `failover=True` survives.
SERVER_LOSS = (ServerUnavailable, DeadlineExceeded, NotFound)
log = logging.getLogger(__name__)

Address = str | Connection | None
Config = Mapping[str, Any] | str | os.PathLike[str] | None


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
    reached). None when the episode was lost with its server (`lost`)."""
    lost: bool = False
    """The episode was cut off by the loss of its server (failover): truncated, no metrics."""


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
    episode_ends: list[EpisodeEnd] = field(default_factory=list)
    """One entry per UAV episode that ended on this step, ordered by (arena, uav)."""


def load_config(config: Config) -> tuple[str | None, dict[str, Any]]:
    """Reads scenario overrides: a dict, a JSON object text, or a .json/.toml file.

    Returns (preset named inside it under the key "preset" or None, remaining overrides).
    """
    if config is None:
        return None, {}
    if isinstance(config, Mapping):
        data = dict(config)
    else:
        text = os.fspath(config)
        if isinstance(config, str) and text.lstrip().startswith("{"):
            data = json.loads(text)
        else:
            path = Path(text)
            if path.suffix == ".toml":
                if sys.version_info >= (3, 11):
                    import tomllib
                else:  # pragma: no cover
                    import tomli as tomllib
                data = tomllib.loads(path.read_text())
            elif path.suffix == ".json":
                data = json.loads(path.read_text())
            else:
                raise ValueError(f"config file must end in .json or .toml: {path}")
    if not isinstance(data, dict):
        raise ValueError(f"config must be a JSON/TOML object, got {type(data).__name__}")
    preset = data.pop("preset", None)
    return preset, data


def split_arenas(num_arenas: int, num_servers: int) -> list[int]:
    """Arena counts per server: as even as possible, the first servers taking the extra ones."""
    base, extra = divmod(num_arenas, num_servers)
    return [base + (1 if k < extra else 0) for k in range(num_servers)]


#: (name, has presence) of every EpisodeMetrics field, read once rather than per episode end.
_METRIC_FIELDS = tuple(
    (f.name, f.has_presence) for f in uav_env_pb2.EpisodeMetrics.DESCRIPTOR.fields
)
#: CollisionKind numbers as lower-case names ("uav", "obstacle", "wall"); unspecified as None.
_COLLISION_KINDS = {
    v.number: None if v.number == 0 else v.name.removeprefix("COLLISION_KIND_").lower()
    for v in uav_env_pb2.CollisionKind.DESCRIPTOR.values
}


def metrics_to_dict(metrics: uav_env_pb2.EpisodeMetrics) -> dict[str, Any]:
    """EpisodeMetrics as a plain dict (unset optional fields as None, enums as lower-case names)."""
    out = {
        name: getattr(metrics, name) if not presence or metrics.HasField(name) else None
        for name, presence in _METRIC_FIELDS
    }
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


@dataclass
class _Part:
    """The share of the batch held by one server: global arenas [offset, offset + count)."""

    connection: Connection
    session_id: str
    offset: int
    count: int
    spec: spec_pb2.EnvSpec
    stream: StepStream | None = None
    #: The session's mapped shared-memory file, when the server shares this host.
    shm: SharedMemory | None = None
    #: The session's doorbell socket, which steps it without a gRPC call.
    doorbell: Doorbell | None = None
    obs: np.ndarray | None = None
    active: np.ndarray | None = None

    def close_channels(self) -> None:
        """Closes the part's StepStream, doorbell and shared-memory file (not its session)."""
        if self.stream is not None:
            self.stream.close()
        if self.doorbell is not None:
            self.doorbell.close()
        if self.shm is not None:
            self.shm.close()


class VectorClient:
    """A batch of `num_arenas` arenas on one or several servers, with numpy in and out.

    address: None (start an embedded LocalServer), "host:port", "dns:///name:port" (every
        address the name resolves to), a Connection, or a list of those, to spread the arenas
        over several servers.
    preset / config: the scenario: a preset name, and overrides as a dict, JSON text or a
        .json/.toml file (a "preset" key inside the overrides names the base preset).
    seed: arena i (global index) is seeded with seed + i.
    autoreset: "same_step", "next_step" or "disabled" (see AutoresetMode in spec.proto).
    done_mode: "wait" (a done UAV leaves the world until its arena resets) or "respawn".
    stream: step over one StepStream per server instead of unary Step calls.
    shared_memory: step the sessions of servers reached over loopback (localhost, 127.0.0.1,
        ::1) through a file both map (MapSharedMemory): the Step messages then carry no
        tensors. Other servers, servers without the capability, and a loopback address that
        leads elsewhere (a container's published port: the file does not open here) keep
        in-message tensors; `shared_memory_servers` lists the servers that use it. False:
        always in-message tensors.
    doorbell: with shared memory, step those sessions by a byte on a Unix socket next to the
        file instead of a gRPC call (when every server of the batch has one): several times
        less client CPU per step than grpcio (BENCHMARKS.md). False: gRPC calls (unary or
        `stream`).
    timeout: deadline in seconds of every call.
    failover: survive the loss of a server by recreating its arenas on the others (see the
        module docstring); False raises the error (`ServerUnavailable` for a killed server).
    tls_ca / token / credentials: security of the connections this client opens (see
        `uav_env.connection.Credentials`; by default from the UAV_ENV_* environment variables).
    """

    def __init__(
        self,
        address: Address | Sequence[Address] = None,
        *,
        preset: str | None = "paper-crossing",
        config: Config = None,
        num_arenas: int = 1,
        seed: int = 0,
        autoreset: str = "same_step",
        done_mode: str = "wait",
        stream: bool = False,
        shared_memory: bool = True,
        doorbell: bool = True,
        timeout: float = DEFAULT_TIMEOUT,
        failover: bool = False,
        tls_ca: Pem | None = None,
        token: str | None = None,
        credentials: Credentials | None = None,
    ) -> None:
        if num_arenas < 1:
            raise ValueError(f"num_arenas must be at least 1, got {num_arenas}")
        try:
            autoreset_mode = AUTORESET_MODES[autoreset.lower()]
        except KeyError:
            raise ValueError(f"autoreset must be one of {list(AUTORESET_MODES)}") from None
        try:
            done = DONE_MODES[done_mode.lower()]
        except KeyError:
            raise ValueError(f"done_mode must be one of {list(DONE_MODES)}") from None
        config_preset, overrides = load_config(config)
        preset = config_preset or preset or ""
        self.autoreset = autoreset.lower()
        self.done_mode = done_mode.lower()
        self.stream = stream
        self.shared_memory = shared_memory
        self.doorbell = doorbell
        self.seed = seed
        self.failover = failover
        #: Every failover so far, oldest first.
        self.failovers: list[Failover] = []
        self._num_arenas = num_arenas
        self._parts: list[_Part] = []
        self._owned: list[Connection] = []
        self._closed = False
        self._pool: ThreadPoolExecutor | None = None
        self._pool_size = 0
        #: The parts, in-flight calls and their kind of a step_async() not yet collected.
        self._pending: tuple[list[_Part], list[Any], str] | None = None
        #: Each server's GetServerInfo capabilities, asked once.
        self._server_capabilities: dict[Connection, frozenset[str]] = {}
        try:
            connections = self._open_connections(
                address, timeout, _credentials(credentials, tls_ca, token)
            )
            # An idempotent call first: it waits (with retries) for a server still starting.
            for c in connections:
                if stream and "step_stream" not in self._capabilities(c):
                    raise UavEnvError(
                        grpc.StatusCode.UNIMPLEMENTED,
                        f"server {c.address} does not offer StepStream",
                    )
            self._create_request = uav_env_pb2.CreateSessionRequest(
                preset=preset,
                config_json=json.dumps(overrides) if overrides else "",
                autoreset_mode=autoreset_mode,
                agent_done_mode=done,
            )
            self._parts = self._create_parts(connections, 0, num_arenas)
            self._spec = self._merge_specs()
        except BaseException:
            self.close()
            raise
        self.layout = ObservationLayout(self._spec)
        #: Space of one UAV's observation.
        self.observation_space = observation_space(self._spec)
        #: Space of one UAV's action.
        self.action_space = action_space(self._spec)

    def _create_parts(self, connections: list[Connection], offset: int, count: int) -> list[_Part]:
        """Sessions for global arenas [offset, offset + count) split over `connections`."""
        parts = []
        for connection, n in zip(connections, split_arenas(count, len(connections)), strict=True):
            if n == 0:
                continue
            request = uav_env_pb2.CreateSessionRequest()
            request.CopyFrom(self._create_request)
            request.num_arenas = n
            request.seed = (self.seed + offset) % _U64
            response = connection.call("CreateSession", request)
            part = _Part(connection, response.session_id, offset, n, response.spec)
            parts.append(part)
            if self.shared_memory:
                self._map_shared_memory(part)
            offset += n
        return parts

    def _capabilities(self, connection: Connection) -> frozenset[str]:
        """The capabilities `connection`'s server lists in GetServerInfo (asked once)."""
        if connection not in self._server_capabilities:
            info = connection.server_info()
            self._server_capabilities[connection] = frozenset(info.capabilities)
        return self._server_capabilities[connection]

    def _map_shared_memory(self, part: _Part) -> None:
        """Maps the part's session's shared memory and connects its doorbell, if its server is
        reached over loopback, offers them, and turns out to share this host; else leaves the
        part on in-message tensors."""
        connection = part.connection
        if not _is_loopback(connection.address) or (
            "shared_memory" not in self._capabilities(connection)
        ):
            return
        request = uav_env_pb2.MapSharedMemoryRequest(
            session_id=part.session_id, doorbell=self.doorbell
        )
        try:
            response = connection.call("MapSharedMemory", request)
            part.shm = SharedMemory.open(response)
        except (UavEnvError, ValueError) as e:
            # The server could not make the file (e.g. a full /dev/shm), or described it oddly:
            # the session still works over in-message tensors.
            log.warning("uav-env: no shared memory with %s (%s)", connection.address, e)
            return
        if part.shm is not None and response.doorbell_path:
            try:
                part.doorbell = Doorbell(response.doorbell_path, connection.timeout)
            except OSError as e:
                log.warning("uav-env: no doorbell with %s (%s)", connection.address, e)

    def _open_connections(
        self, address: Any, timeout: float, credentials: Credentials
    ) -> list[Connection]:
        items = list(address) if isinstance(address, (list, tuple)) else [address]
        if not items:
            raise ValueError("at least one address is needed")
        connections = []
        for item in items:
            if isinstance(item, Connection):
                connections.append(item)
                continue
            if item is None:
                opened = [connect(None, timeout=timeout, credentials=credentials)]
            else:
                opened = connect_all(item, timeout=timeout, credentials=credentials)
            self._owned.extend(opened)
            connections.extend(opened)
        return connections

    def _merge_specs(self) -> spec_pb2.EnvSpec:
        first = self._parts[0].spec
        for part in self._parts[1:]:
            s = part.spec
            if (s.uavs_per_arena, s.obs_dim, s.act_dim) != (
                first.uavs_per_arena,
                first.obs_dim,
                first.act_dim,
            ) or s.scenario_json != first.scenario_json:
                raise UavEnvError(
                    grpc.StatusCode.FAILED_PRECONDITION,
                    f"server {part.connection.address} runs a different scenario than "
                    f"{self._parts[0].connection.address}",
                )
        spec = spec_pb2.EnvSpec()
        spec.CopyFrom(first)
        spec.num_arenas = self._num_arenas
        spec.seed = self.seed % _U64
        return spec

    # -- description ---------------------------------------------------------------------------

    @property
    def spec(self) -> spec_pb2.EnvSpec:
        """The batch's EnvSpec (num_arenas is the total over all servers)."""
        return self._spec

    @property
    def num_arenas(self) -> int:
        """A: number of arenas in the batch."""
        return self._num_arenas

    @property
    def uavs_per_arena(self) -> int:
        """U: UAV slots per arena."""
        return self._spec.uavs_per_arena

    @property
    def obs_dim(self) -> int:
        """O: length of one UAV's observation."""
        return self._spec.obs_dim

    @property
    def act_dim(self) -> int:
        """D: length of one UAV's action."""
        return self._spec.act_dim

    @property
    def session_ids(self) -> list[str]:
        """Session id on each server, in server order."""
        return [p.session_id for p in self._parts]

    @property
    def connections(self) -> list[Connection]:
        """The connection to each server holding arenas, in server order."""
        return [p.connection for p in self._parts]

    @property
    def shared_memory_servers(self) -> list[str]:
        """Addresses of the servers whose sessions step through shared memory."""
        return [p.connection.address for p in self._parts if p.shm is not None]

    @property
    def arena_offsets(self) -> list[int]:
        """Global index of the first arena on each server."""
        return [p.offset for p in self._parts]

    # -- reset ---------------------------------------------------------------------------------

    def reset(
        self,
        mask: Sequence[bool] | np.ndarray | None = None,
        seeds: int | Sequence[int | None] | Mapping[int, int] | None = None,
    ) -> tuple[np.ndarray, np.ndarray]:
        """Starts new episodes and returns (obs [A, U, O] float32, active [A, U] bool).

        mask: bool [A] selecting the arenas to reset; None resets every arena. Arenas not
            selected keep their state, and their rows are the observations last returned.
        seeds: new seeds for reset arenas: an int s (arena i gets s + i), a sequence of A
            entries (None keeps an arena's own random stream), or {arena: seed}.
        """
        self._check_open()
        self._check_not_pending("reset")
        selected = self._arena_mask(mask)
        seed_of = self._arena_seeds(seeds, selected)
        calls = []
        for part in self._parts:
            local = selected[part.offset : part.offset + part.count]
            if not local.any():
                if part.obs is None:
                    raise InvalidArgument(
                        message=f"arena_mask: arenas {part.offset}..{part.offset + part.count - 1}"
                        " were never reset; select them in the first reset"
                    )
                continue
            request = uav_env_pb2.ResetRequest(session_id=part.session_id)
            if not local.all():
                request.arena_mask.extend(local.tolist())
            for arena, seed in seed_of.items():
                if part.offset <= arena < part.offset + part.count:
                    request.seeds.add(arena=arena - part.offset, seed=seed % _U64)
            calls.append((part, request))
        outcomes = self._outcomes("Reset", calls)
        dead = self._lost_servers([p for p, _ in calls], outcomes)
        for (part, _), outcome in zip(calls, outcomes, strict=True):
            if isinstance(outcome, UavEnvError):
                # Recreated elsewhere and reset there with the seeds asked for.
                self._replace(part, outcome, dead, reset_seeds=seed_of)
                continue
            part.obs = tensors.decode(outcome.observations)
            part.active = tensors.decode_bool(outcome.active)
        return (
            _concat([p.obs for p in self._parts]),  # type: ignore[misc]
            _concat([p.active for p in self._parts]),  # type: ignore[misc]
        )

    def _arena_mask(self, mask: Any) -> np.ndarray:
        if mask is None:
            return np.ones(self._num_arenas, dtype=bool)
        selected = np.asarray(mask, dtype=bool)
        if selected.shape != (self._num_arenas,):
            raise InvalidArgument(
                message=f"arena_mask: expected {self._num_arenas} entries, got shape "
                f"{list(selected.shape)}"
            )
        return selected

    def _arena_seeds(self, seeds: Any, selected: np.ndarray) -> dict[int, int]:
        if seeds is None:
            return {}
        if isinstance(seeds, (int, np.integer)):
            return {int(i): int(seeds) + int(i) for i in np.flatnonzero(selected)}
        if isinstance(seeds, Mapping):
            seed_of = {int(a): int(s) for a, s in seeds.items()}
        else:
            seeds = list(seeds)
            if len(seeds) != self._num_arenas:
                raise InvalidArgument(
                    message=f"seeds: expected {self._num_arenas} entries, got {len(seeds)}"
                )
            seed_of = {i: int(s) for i, s in enumerate(seeds) if s is not None}
        for arena in seed_of:
            if not 0 <= arena < self._num_arenas:
                raise InvalidArgument(
                    message=f"seeds: arena {arena} out of range 0..{self._num_arenas - 1}"
                )
            if not selected[arena]:
                raise InvalidArgument(message=f"seeds: arena {arena} is not selected by the mask")
        return seed_of

    # -- step ----------------------------------------------------------------------------------

    def step(self, actions: np.ndarray) -> StepResult:
        """Applies actions [A, U, D] (float32; inactive UAVs' rows are ignored but must be
        finite) to every arena and advances the batch by one step."""
        requests = self._step_requests(actions)
        parts = list(self._parts)
        if requests is None:
            outcomes = _doorbell_receive(parts, _doorbell_send(parts))
        elif self.stream:
            outcomes = self._stream_outcomes(requests)
        else:
            outcomes = self._outcomes("Step", list(zip(parts, requests, strict=True)))
        return self._step_result(parts, outcomes)

    def step_async(self, actions: np.ndarray) -> None:
        """Sends a step's actions (as `step` takes them) and returns without waiting;
        `step_wait` returns its result. The caller can work in between, e.g. compute the
        actions of another VectorClient's arenas while the servers step these (the
        asynchronous stepping of EnvPool: two half batches keep client and servers busy at
        once). One step may be pending at a time; `step` waits for its own."""
        self._check_not_pending("step_async")
        requests = self._step_requests(actions)
        parts = list(self._parts)
        if requests is None:
            kind, handles = "doorbell", _doorbell_send(parts)
        elif self.stream:
            kind, handles = "stream", self._stream_send(requests)
        else:
            pool = self._calls_pool(len(parts))
            kind, handles = (
                "unary",
                [
                    pool.submit(p.connection.call, "Step", r)
                    for p, r in zip(parts, requests, strict=True)
                ],
            )
        self._pending = (parts, handles, kind)

    def step_wait(self) -> StepResult:
        """The result of the step `step_async` sent (errors as `step` raises them)."""
        if self._pending is None:
            raise UavEnvError(
                grpc.StatusCode.FAILED_PRECONDITION, "step_wait: no step_async() is pending"
            )
        parts, handles, kind = self._pending
        self._pending = None
        if kind == "doorbell":
            outcomes = _doorbell_receive(parts, handles)
        elif kind == "stream":
            outcomes = self._stream_receive(parts, handles)
        else:
            outcomes = [_result(f) for f in handles]
        return self._step_result(parts, outcomes)

    def _step_requests(self, actions: np.ndarray) -> list[uav_env_pb2.StepRequest] | None:
        """Checks `actions`, writes the shared-memory parts' share into their files and returns
        each part's StepRequest, or None when every part steps over its doorbell (no request
        is sent then)."""
        self._check_open()
        self._check_not_pending("step")
        actions = np.ascontiguousarray(actions, dtype="<f4")
        expected = (self._num_arenas, self.uavs_per_arena, self.act_dim)
        if actions.shape != expected:
            a, u, d = expected  # the server's wording, so both checks read alike
            raise InvalidArgument(
                message=f"actions.shape: is {list(actions.shape)}, "
                f"expected [A={a}, U={u}, act_dim={d}]"
            )
        doorbells = _doorbells(self._parts)
        requests = []
        for part in self._parts:
            chunk = actions[part.offset : part.offset + part.count]
            if part.shm is not None:
                part.shm.write_actions(chunk)
                if not doorbells:
                    requests.append(
                        uav_env_pb2.StepRequest(session_id=part.session_id, shared_memory=True)
                    )
                continue
            tensor = tensor_pb2.Tensor(
                dtype=tensor_pb2.DTYPE_FLOAT32, shape=chunk.shape, data=chunk.tobytes()
            )
            requests.append(uav_env_pb2.StepRequest(session_id=part.session_id, actions=tensor))
        return None if doorbells else requests

    def _step_result(self, parts: list[_Part], outcomes: list[Any]) -> StepResult:
        """Combines the parts' step outcomes, failing over lost servers if asked to."""
        dead = self._lost_servers(parts, outcomes)
        if not dead:
            return self._combine(outcomes)
        responses: list[uav_env_pb2.StepResponse] = []
        ended: list[EpisodeEnd] = []
        for part, outcome in zip(parts, outcomes, strict=True):
            if not isinstance(outcome, UavEnvError):
                responses.append(outcome)
                continue
            ended += [
                EpisodeEnd(
                    arena=part.offset + a,
                    uav=u,
                    terminated=False,
                    truncated=True,
                    final_observation=np.array(part.obs[a, u]),  # type: ignore[index]
                    metrics=None,
                    lost=True,
                )
                for a, u in zip(*np.nonzero(part.active), strict=True)
            ]
            for new in self._replace(part, outcome, dead, reset_seeds={}):
                responses.append(self._fresh_episodes(new, part))
        result = self._combine(responses)
        ends = sorted([*result.episode_ends, *ended], key=lambda e: (e.arena, e.uav))
        return replace(result, episode_ends=ends)

    def _fresh_episodes(self, new: _Part, lost: _Part) -> uav_env_pb2.StepResponse:
        """The step response of `new`'s arenas, just reset in place of those of `lost`."""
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
            arena_done=tensors.encode(np.full(new.count, self.done_mode == "wait")),
        )

    # -- failover ------------------------------------------------------------------------------

    def _lost_servers(self, parts: list[_Part], outcomes: list[Any]) -> set[str]:
        """Addresses of the servers whose call failed; raises the first error unless failover
        covers every failure."""
        for outcome in outcomes:
            if isinstance(outcome, UavEnvError) and not (
                self.failover and isinstance(outcome, SERVER_LOSS)
            ):
                raise outcome
        return {
            p.connection.address
            for p, o in zip(parts, outcomes, strict=True)
            if isinstance(o, UavEnvError)
        }

    def _replace(
        self,
        lost: _Part,
        error: UavEnvError,
        dead: set[str],
        *,
        reset_seeds: Mapping[int, int],
    ) -> list[_Part]:
        """Recreates `lost`'s arenas on servers not in `dead` (nor lost before), resets them,
        puts them in its place in the batch and returns them."""
        dead = dead | {f.address for f in self.failovers}
        survivors: list[Connection] = []
        for p in self._parts:
            if p.connection.address not in dead and p.connection not in survivors:
                survivors.append(p.connection)
        if not survivors:
            raise ServerUnavailable(
                message=f"lost server {lost.connection.address} ({error.code.name}: "
                f"{error.message}) and no server is left to take over its arenas"
            )
        new_parts = self._create_parts(survivors, lost.offset, lost.count)
        for new in new_parts:
            request = uav_env_pb2.ResetRequest(session_id=new.session_id)
            for arena, seed in reset_seeds.items():
                if new.offset <= arena < new.offset + new.count:
                    request.seeds.add(arena=arena - new.offset, seed=seed % _U64)
            response = new.connection.call("Reset", request)
            new.obs = tensors.decode(response.observations)
            new.active = tensors.decode_bool(response.active)
        index = next(i for i, p in enumerate(self._parts) if p is lost)
        self._parts[index : index + 1] = new_parts
        lost.close_channels()
        record = Failover(
            lost.connection.address,
            range(lost.offset, lost.offset + lost.count),
            [p.connection.address for p in new_parts],
            error,
        )
        self.failovers.append(record)
        log.warning(
            "uav-env: lost server %s (%s); arenas %d..%d recreated on %s",
            record.address,
            error.code.name,
            record.arenas.start,
            record.arenas.stop - 1,
            ", ".join(record.to),
        )
        return new_parts

    def _combine(self, responses: list[uav_env_pb2.StepResponse]) -> StepResult:
        obs, reward, terminated, truncated, active, start, arena_done = ([] for _ in range(7))
        ends: list[EpisodeEnd] = []
        for part, r in zip(self._parts, responses, strict=True):
            out = _outputs(part, r)
            part.obs = out["observations"]
            part.active = out["active"]
            obs.append(part.obs)
            active.append(part.active)
            reward.append(out["rewards"])
            terminated.append(out["terminated"])
            truncated.append(out["truncated"])
            start.append(out["episode_start"])
            arena_done.append(out["arena_done"])
            ends.extend(episode_end(e, part.offset) for e in r.episode_ends)
        return StepResult(
            obs=_concat(obs),
            reward=_concat(reward),
            terminated=_concat(terminated),
            truncated=_concat(truncated),
            active=_concat(active),
            episode_start=_concat(start),
            arena_done=_concat(arena_done),
            episode_ends=ends,
        )

    def _outcomes(self, method: str, calls: list[tuple[_Part, Any]]) -> list[Any]:
        """One unary call per (part, request), all in flight at once; in call order, each
        call's response or the `UavEnvError` it failed with.

        The last call runs on this thread and the others on a small pool: a blocking gRPC call
        releases the GIL while it waits, and measured on 2 cores this beats gRPC's own futures
        (whose completion goes through an extra polling thread) by 20-35% at A = 256.
        """
        if not calls:
            return []
        *others, (last_part, last_request) = calls
        futures = []
        if others:
            pool = self._calls_pool(len(others))
            futures = [pool.submit(p.connection.call, method, r) for p, r in others]
        try:
            last: Any = last_part.connection.call(method, last_request)
        except UavEnvError as e:
            last = e
        # Wait for every call, even after a failure.
        return [*(_result(f) for f in futures), last]

    def _calls_pool(self, calls: int) -> ThreadPoolExecutor:
        """The pool for `calls` concurrent unary calls (grown when a failover adds parts)."""
        if self._pool is None or self._pool_size < calls:
            if self._pool is not None:
                self._pool.shutdown(wait=False)
            self._pool_size = calls
            self._pool = ThreadPoolExecutor(max_workers=calls, thread_name_prefix="uav-env-rpc")
        return self._pool

    def _stream_outcomes(self, requests: list[uav_env_pb2.StepRequest]) -> list[Any]:
        """Sends each part's request on its StepStream, then collects responses or errors.

        Streams that did answer stay usable; failed ones reopen on the next step.
        """
        return self._stream_receive(list(self._parts), self._stream_send(requests))

    def _stream_send(self, requests: list[uav_env_pb2.StepRequest]) -> list[Any]:
        """Sends each part's request; per part None (sent) or the error sending raised."""
        sent: list[Any] = [None] * len(requests)
        for i, (part, request) in enumerate(zip(self._parts, requests, strict=True)):
            try:
                if part.stream is None or part.stream.broken:
                    part.stream = part.connection.step_stream()
                part.stream.send(request)
            except UavEnvError as e:
                sent[i] = e
        return sent

    def _stream_receive(self, parts: list[_Part], sent: list[Any]) -> list[Any]:
        """Each part's response, or the error sending or receiving it raised."""
        return _receive(parts, sent, lambda p: p.stream)

    # -- inspection ----------------------------------------------------------------------------

    def arena_state(
        self, arena: int, trails: bool = False, max_trail_points: int = 0
    ) -> uav_env_pb2.GetArenaStateResponse:
        """The physical state of global arena `arena` (GetArenaState), e.g. for rendering."""
        self._check_open()
        if not 0 <= arena < self._num_arenas:
            raise InvalidArgument(message=f"arena: {arena} out of range 0..{self._num_arenas - 1}")
        part = next(p for p in self._parts if p.offset <= arena < p.offset + p.count)
        state = part.connection.arena_state(
            part.session_id, arena - part.offset, trails=trails, max_trail_points=max_trail_points
        )
        state.arena = arena
        return state

    # -- lifetime ------------------------------------------------------------------------------

    def _check_not_pending(self, call: str) -> None:
        if self._pending is not None:
            raise UavEnvError(
                grpc.StatusCode.FAILED_PRECONDITION,
                f"{call}: a step_async() is pending; call step_wait() first",
            )

    def _check_open(self) -> None:
        if self._closed:
            raise UavEnvError(grpc.StatusCode.FAILED_PRECONDITION, "VectorClient is closed")

    @property
    def closed(self) -> bool:
        """True once close() ran."""
        return self._closed

    def close(self) -> None:
        """Closes the sessions and the connections (and embedded servers) this client opened."""
        if self._closed:
            return
        self._closed = True
        for part in self._parts:
            part.close_channels()
            try:
                part.connection.close_session(part.session_id)
            except UavEnvError:
                pass  # the server is gone or already reaped the session: nothing left to free
        if self._pool is not None:
            self._pool.shutdown(wait=True)
            self._pool = None
        for connection in self._owned:
            connection.close()
        self._owned.clear()

    def __enter__(self) -> VectorClient:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def __repr__(self) -> str:
        servers = ", ".join(p.connection.address for p in self._parts)
        return (
            f"VectorClient(A={self._num_arenas}, U={self.uavs_per_arena}, "
            f"O={self.obs_dim}, D={self.act_dim}, servers=[{servers}])"
        )


def _doorbells(parts: list[_Part]) -> bool:
    """Whether every part steps over a working doorbell (else the step goes over gRPC, with
    shared memory where a part has it)."""
    return all(p.doorbell is not None and not p.doorbell.broken for p in parts)


def _doorbell_send(parts: list[_Part]) -> list[Any]:
    """Rings each part's doorbell; per part None (rung) or the error ringing raised."""
    sent: list[Any] = []
    for part in parts:
        assert part.doorbell is not None
        try:
            part.doorbell.send()
            sent.append(None)
        except UavEnvError as e:
            sent.append(e)
    return sent


def _doorbell_receive(parts: list[_Part], sent: list[Any]) -> list[Any]:
    """Each rung part's StepResponse, or the error ringing or the Step raised."""
    return _receive(parts, sent, lambda p: p.doorbell)


def _receive(parts: list[_Part], sent: list[Any], via: Callable[[_Part], Any]) -> list[Any]:
    """Per part the error sending raised (`sent`), else what `via(part).receive()` returns or
    raises; `via` picks what the part was sent on (its StepStream or its doorbell)."""
    outcomes = list(sent)
    for i, part in enumerate(parts):
        if outcomes[i] is None:
            try:
                outcomes[i] = via(part).receive()
            except UavEnvError as e:
                outcomes[i] = e
    return outcomes


def _is_loopback(address: str) -> bool:
    """Whether `address` ("host:port") names this machine through a loopback address."""
    host = address.rsplit(":", 1)[0].strip("[]").lower()
    if host == "localhost":
        return True
    try:
        return ipaddress.ip_address(host).is_loopback
    except ValueError:
        return False


_FLAGS = ("terminated", "truncated", "active", "episode_start", "arena_done")


def _outputs(part: _Part, r: uav_env_pb2.StepResponse) -> dict[str, np.ndarray]:
    """A part's dense step outputs by field name: from its shared memory when the response
    says they are there, else decoded from the message."""
    if r.shared_memory:
        if part.shm is None:
            raise UavEnvError(
                grpc.StatusCode.INTERNAL, "a Step was answered in shared memory never mapped"
            )
        return {name: part.shm.read(name) for name in ("observations", "rewards", *_FLAGS)}
    out = {name: tensors.decode_bool(getattr(r, name)) for name in _FLAGS}
    out["observations"] = tensors.decode(r.observations)
    out["rewards"] = tensors.decode(r.rewards)
    return out


def _result(future: Future) -> Any:
    """A call's response, or the `UavEnvError` it failed with."""
    try:
        return future.result()
    except UavEnvError as e:
        return e


def _concat(arrays: list[np.ndarray]) -> np.ndarray:
    """Arrays of consecutive arena ranges as one read-only batch (no copy for one server)."""
    if len(arrays) == 1:
        return arrays[0]
    out = np.concatenate(arrays, axis=0)
    out.flags.writeable = False
    return out
