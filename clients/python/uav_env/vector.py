"""`VectorClient`: A arenas of U UAVs each, on one or several servers, stepped as one batch.

This is the single core every adapter (Gymnasium, PettingZoo, SB3, TorchRL) wraps. Arrays go in
and out as numpy: observations [A, U, O] float32, per-UAV flags [A, U] bool, actions [A, U, D].

Several servers (a list of addresses, and/or `dns:///name:port` targets that resolve to many,
such as a Kubernetes headless Service): the A arenas are split as evenly as possible (the first
servers take one extra arena each), server k holding the global arenas
[offset_k, offset_k + n_k) in a session seeded with seed + offset_k. The server seeds arena i
of a session with session seed + i, so every arena gets the same seed, and therefore the same
episodes, as if one server held them all (`uav_env.shard`). Each step sends every server its
share at once, each through the `uav_env.transport.Transport` chosen for its session when it
was created (unary Step calls on a small thread pool, a StepStream, or a shared-memory
doorbell), and concatenates the responses in server order. Each server's session is pinned to
that server's own channel: session state lives on the server that created it, so no load
balancer may spread one session's calls.

Failover (``failover=True``): when a server is lost (UNAVAILABLE, DEADLINE_EXCEEDED, or
NOT_FOUND for its session, as after a restart), its arenas are recreated on the remaining
servers, split as evenly as they are at creation and seeded as they were (arena i: seed + i),
and the batch goes on. The step that found the loss returns, for those arenas, the first
observation of new episodes (``episode_start`` set, whatever the autoreset mode) and reports
every UAV episode that was running there as truncated, in `StepResult.episode_ends` with
``lost=True`` and ``metrics=None`` (the server that knew them is gone). `VectorClient.failovers`
records each one (`uav_env.failover`). Without it, or when no server is left, the error is
raised.

Returned arrays are read-only views of the received bytes (or of their concatenation): copy
before writing into them.
"""

from __future__ import annotations

import json
from collections.abc import Mapping, Sequence
from dataclasses import replace
from functools import partial
from typing import Any

import grpc
import numpy as np

from ._proto import spec_pb2, uav_env_pb2
from .calls import CallPool
from .config import Config, load_config
from .connection import DEFAULT_TIMEOUT, Address, Connection, open_connections
from .credentials import Credentials, Pem, effective_credentials
from .errors import InvalidArgument, ServerUnavailable, UavEnvError
from .failover import (
    SERVER_LOSS,
    Failover,
    fresh_episodes,
    lost_episodes,
    lost_servers,
    record_failover,
    surviving_connections,
)
from .maps import ArenaMaps, arena_maps
from .outcome import Outcome
from .results import EpisodeEnd, StepResult, concat, episode_end, metrics_to_dict
from .shard import U64, Seeds, Shard, arena_mask, arena_seeds, combine, merge_specs, split_arenas
from .spaces import ObservationLayout, StateLayout, action_space, observation_space, state_space
from .transport import open_transport

__all__ = [
    "AUTORESET_MODES",
    "DONE_MODES",
    "SERVER_LOSS",
    "Address",
    "Config",
    "EpisodeEnd",
    "Failover",
    "StepResult",
    "VectorClient",
    "episode_end",
    "load_config",
    "metrics_to_dict",
    "split_arenas",
]

AUTORESET_MODES = {
    "next_step": spec_pb2.AUTORESET_MODE_NEXT_STEP,
    "same_step": spec_pb2.AUTORESET_MODE_SAME_STEP,
    "disabled": spec_pb2.AUTORESET_MODE_DISABLED,
}
DONE_MODES = {"wait": spec_pb2.AGENT_DONE_MODE_WAIT, "respawn": spec_pb2.AGENT_DONE_MODE_RESPAWN}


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
        file instead of a gRPC call (on each server that offers one): several times less
        client CPU per step than grpcio (BENCHMARKS.md). False: gRPC calls (unary or
        `stream`). `transports` lists the path each server's session takes.
    timeout: deadline in seconds of every call.
    failover: survive the loss of a server by recreating its arenas on the others (see the
        module docstring); False raises the error (`ServerUnavailable` for a killed server).
    tls_ca / token / credentials: security of the connections this client opens (see
        `uav_env.credentials.Credentials`; by default from the UAV_ENV_* environment variables).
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
        self._shards: list[Shard] = []
        self._owned: list[Connection] = []
        self._closed = False
        #: Threads for one call per server at once.
        self._calls = CallPool(lambda: len(self._shards))
        #: The shards and their sends of a step_async() not yet collected.
        self._pending: tuple[list[Shard], list[Outcome[None]]] | None = None
        #: Each server's GetServerInfo capabilities, asked once.
        self._server_capabilities: dict[Connection, frozenset[str]] = {}
        try:
            connections, self._owned = open_connections(
                address,
                timeout=timeout,
                credentials=effective_credentials(credentials, tls_ca, token),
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
            self._shards = self._create_shards(connections, 0, num_arenas)
            self._spec = merge_specs(self._shards, num_arenas, seed)
        except BaseException:
            self.close()
            raise
        self.layout = ObservationLayout(self._spec)
        #: Named slices of an arena's global state (empty when the scenario has none).
        self.state_layout = StateLayout(self._spec)
        #: Space of one arena's global state; None when the scenario has none.
        self.state_space = state_space(self._spec)
        #: Space of one UAV's observation.
        self.observation_space = observation_space(self._spec)
        #: Space of one UAV's action.
        self.action_space = action_space(self._spec)

    def _create_shards(self, connections: list[Connection], offset: int, count: int) -> list[Shard]:
        """Sessions for global arenas [offset, offset + count) split over `connections`."""
        shards = []
        for connection, n in zip(connections, split_arenas(count, len(connections)), strict=True):
            if n == 0:
                continue
            request = uav_env_pb2.CreateSessionRequest()
            request.CopyFrom(self._create_request)
            request.num_arenas = n
            request.seed = (self.seed + offset) % U64
            response = connection.call("CreateSession", request)
            transport = open_transport(
                connection,
                response.session_id,
                capabilities=partial(self._capabilities, connection),
                stream=self.stream,
                shared_memory=self.shared_memory,
                doorbell=self.doorbell,
                submit=self._calls.submit,
            )
            shards.append(
                Shard(connection, response.session_id, offset, n, response.spec, transport)
            )
            offset += n
        return shards

    def _capabilities(self, connection: Connection) -> frozenset[str]:
        """The capabilities `connection`'s server lists in GetServerInfo (asked once)."""
        if connection not in self._server_capabilities:
            info = connection.server_info()
            self._server_capabilities[connection] = frozenset(info.capabilities)
        return self._server_capabilities[connection]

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
    def state_dim(self) -> int:
        """S: length of one arena's global state; 0 unless the scenario sets
        ``observation.global_state`` (see `states`)."""
        return self._spec.state_dim

    @property
    def states(self) -> np.ndarray | None:
        """float32 [A, S]: every arena's global state as the last reset or step returned it
        (`StepResult.states`): every UAV's position, velocity, target and presence and every
        obstacle's position, velocity and size, normalized as `state_layout` describes. For
        training centralized critics only: it is never part of an observation, and no
        adapter hands it to a policy. None when the scenario has none (``state_dim`` 0) or
        before the first reset."""
        if self._spec.state_dim == 0 or any(p.states is None for p in self._shards):
            return None
        return concat([p.states for p in self._shards])  # type: ignore[misc]

    @property
    def session_ids(self) -> list[str]:
        """Session id on each server, in server order."""
        return [p.session_id for p in self._shards]

    @property
    def connections(self) -> list[Connection]:
        """The connection to each server holding arenas, in server order."""
        return [p.connection for p in self._shards]

    @property
    def shared_memory_servers(self) -> list[str]:
        """Addresses of the servers whose sessions step through shared memory."""
        return [p.connection.address for p in self._shards if p.transport.shm is not None]

    @property
    def transports(self) -> list[str]:
        """How each server's session is stepped, in server order: "unary", "stream" or
        "doorbell" (see `uav_env.transport`)."""
        return [p.transport.name for p in self._shards]

    @property
    def arena_offsets(self) -> list[int]:
        """Global index of the first arena on each server."""
        return [p.offset for p in self._shards]

    # -- reset ---------------------------------------------------------------------------------

    def reset(
        self,
        mask: Sequence[bool] | np.ndarray | None = None,
        seeds: Seeds = None,
    ) -> tuple[np.ndarray, np.ndarray]:
        """Starts new episodes and returns (obs [A, U, O] float32, active [A, U] bool).

        mask: bool [A] selecting the arenas to reset; None resets every arena. Arenas not
            selected keep their state, and their rows are the observations last returned.
        seeds: new seeds for reset arenas: an int s (arena i gets s + i), a sequence of A
            entries (None keeps an arena's own random stream), or {arena: seed}.
        """
        self._check_open()
        self._check_not_pending("reset")
        selected = arena_mask(mask, self._num_arenas)
        seed_of = arena_seeds(seeds, selected)
        calls = []
        for shard in self._shards:
            local = selected[shard.offset : shard.offset + shard.count]
            if not local.any():
                if shard.obs is None:
                    last = shard.offset + shard.count - 1
                    raise InvalidArgument(
                        message=f"arena_mask: arenas {shard.offset}..{last}"
                        " were never reset; select them in the first reset"
                    )
                continue
            calls.append((shard, shard.reset_request(seed_of, local)))
        outcomes = self._calls.run_all([partial(p.transport.reset, r) for p, r in calls])
        dead = lost_servers([p for p, _ in calls], outcomes, self.failover)
        for (shard, _), outcome in zip(calls, outcomes, strict=True):
            if outcome.error is not None:
                # Recreated elsewhere and reset there with the seeds asked for.
                self._replace(shard, outcome.error, dead, reset_seeds=seed_of)
                continue
            shard.take_reset(outcome.get())
        return (
            concat([p.obs for p in self._shards]),  # type: ignore[misc]
            concat([p.active for p in self._shards]),  # type: ignore[misc]
        )

    # -- step ----------------------------------------------------------------------------------

    def step(self, actions: np.ndarray) -> StepResult:
        """Applies actions [A, U, D] (float32; inactive UAVs' rows are ignored but must be
        finite) to every arena and advances the batch by one step: `step_async` then
        `step_wait`, the last server's unary call made on this thread."""
        self._check_open()
        self._check_not_pending("step")
        self._send(actions, defer_last=True)
        return self.step_wait()

    def step_async(self, actions: np.ndarray) -> None:
        """Sends a step's actions (as `step` takes them) and returns without waiting;
        `step_wait` returns its result. The caller can work in between, e.g. compute the
        actions of another VectorClient's arenas while the servers step these (the
        asynchronous stepping of EnvPool: two half batches keep client and servers busy at
        once). One step may be pending at a time; `step` waits for its own."""
        self._check_not_pending("step_async")
        self._check_open()
        self._send(actions, defer_last=False)

    def step_wait(self) -> StepResult:
        """The result of the step `step_async` sent (errors as `step` raises them)."""
        if self._pending is None:
            raise UavEnvError(
                grpc.StatusCode.FAILED_PRECONDITION, "step_wait: no step_async() is pending"
            )
        shards, sent = self._pending
        self._pending = None
        outcomes = list(sent)
        # The last server first: `step` defers its unary call to this thread, to be made
        # while the other servers' calls are in flight.
        for i in reversed(range(len(shards))):
            if outcomes[i].ok:
                outcomes[i] = Outcome.of(shards[i].transport.receive)
        return self._step_result(shards, outcomes)

    def _send(self, actions: np.ndarray, *, defer_last: bool) -> None:
        """Checks `actions` and sends each server its share; the sends become the pending
        step (a send that failed is kept as that server's outcome)."""
        actions = np.ascontiguousarray(actions, dtype="<f4")
        expected = (self._num_arenas, self.uavs_per_arena, self.act_dim)
        if actions.shape != expected:
            a, u, d = expected  # the server's wording, so both checks read alike
            raise InvalidArgument(
                message=f"actions.shape: is {list(actions.shape)}, "
                f"expected [A={a}, U={u}, act_dim={d}]"
            )
        shards = list(self._shards)
        last = len(shards) - 1
        sent: list[Outcome[Any]] = [
            Outcome.of(
                p.transport.send,
                actions[p.offset : p.offset + p.count],
                defer=defer_last and i == last,
            )
            for i, p in enumerate(shards)
        ]
        self._pending = (shards, sent)

    def _step_result(
        self, shards: list[Shard], outcomes: list[Outcome[uav_env_pb2.StepResponse]]
    ) -> StepResult:
        """Combines the shards' step outcomes, failing over lost servers if asked to."""
        dead = lost_servers(shards, outcomes, self.failover)
        if not dead:
            return combine(self._shards, [o.get() for o in outcomes])
        responses: list[uav_env_pb2.StepResponse] = []
        ended: list[EpisodeEnd] = []
        for shard, outcome in zip(shards, outcomes, strict=True):
            if outcome.error is None:
                responses.append(outcome.get())
                continue
            ended += lost_episodes(shard)
            for new in self._replace(shard, outcome.error, dead, reset_seeds={}):
                responses.append(fresh_episodes(new, shard, self.done_mode == "wait"))
        result = combine(self._shards, responses)
        ends = sorted([*result.episode_ends, *ended], key=lambda e: (e.arena, e.uav))
        return replace(result, episode_ends=ends)

    # -- failover ------------------------------------------------------------------------------

    def _replace(
        self,
        lost: Shard,
        error: UavEnvError,
        dead: set[str],
        *,
        reset_seeds: Mapping[int, int],
    ) -> list[Shard]:
        """Recreates `lost`'s arenas on servers not in `dead` (nor lost before), resets them,
        puts them in its place in the batch and returns them."""
        survivors = surviving_connections(self._shards, dead | {f.address for f in self.failovers})
        if not survivors:
            raise ServerUnavailable(
                message=f"lost server {lost.connection.address} ({error.code.name}: "
                f"{error.message}) and no server is left to take over its arenas"
            )
        new_shards = self._create_shards(survivors, lost.offset, lost.count)
        for new in new_shards:
            new.take_reset(new.transport.reset(new.reset_request(reset_seeds)))
        index = next(i for i, p in enumerate(self._shards) if p is lost)
        self._shards[index : index + 1] = new_shards
        lost.transport.close()
        self.failovers.append(record_failover(lost, new_shards, error))
        return new_shards

    # -- inspection ----------------------------------------------------------------------------

    def arena_state(
        self, arena: int, trails: bool = False, max_trail_points: int = 0
    ) -> uav_env_pb2.GetArenaStateResponse:
        """The physical state of global arena `arena` (GetArenaState), e.g. for rendering."""
        self._check_open()
        if not 0 <= arena < self._num_arenas:
            raise InvalidArgument(message=f"arena: {arena} out of range 0..{self._num_arenas - 1}")
        shard = next(p for p in self._shards if p.holds(arena))
        state = shard.connection.arena_state(
            shard.session_id, arena - shard.offset, trails=trails, max_trail_points=max_trail_points
        )
        state.arena = arena
        return state

    def arena_maps(self, arena: int) -> ArenaMaps | None:
        """Every UAV's fused map of global arena `arena` as numpy arrays (GetArenaState's
        `maps`); None when the scenario's mapping is off."""
        return arena_maps(self.arena_state(arena))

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
        for shard in self._shards:
            shard.transport.close()
            try:
                shard.connection.close_session(shard.session_id)
            except UavEnvError:
                pass  # the server is gone or already reaped the session: nothing left to free
        self._calls.close()
        for connection in self._owned:
            connection.close()
        self._owned.clear()

    def __enter__(self) -> VectorClient:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def __repr__(self) -> str:
        servers = ", ".join(p.connection.address for p in self._shards)
        return (
            f"VectorClient(A={self._num_arenas}, U={self.uavs_per_arena}, "
            f"O={self.obs_dim}, D={self.act_dim}, servers=[{servers}])"
        )
