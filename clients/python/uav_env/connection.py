"""Channels to uav-env servers: deadlines, message sizes, retries and error mapping.

`connect(address)` returns a `Connection` (`connect([a, b])` a list of them; `connect(None)`
starts an embedded `LocalServer` that the connection owns and stops on close).

Every call has a deadline (`timeout`, 30 s by default). Calls that change nothing on the server
(GetServerInfo, GetSpec, ListSessions, GetArenaState) and CloseSession (idempotent by contract)
are retried with exponential backoff while the server answers UNAVAILABLE, within their deadline.
Step, Reset and CreateSession are never retried: repeating one would advance, reseed or
duplicate state. Every gRPC error leaves this module as a `UavEnvError` (see `errors`).
"""

from __future__ import annotations

import collections
import queue
import threading
import time
from collections.abc import Sequence
from typing import Any, overload

import grpc

from ._proto import spec_pb2, uav_env_pb2, uav_env_pb2_grpc
from .errors import DeadlineExceeded, ServerUnavailable, from_rpc_error
from .server import LocalServer

#: Deadline in seconds of every call unless the caller gives another.
DEFAULT_TIMEOUT = 30.0
#: Largest message the client sends or accepts (the server enforces its own limit, 64 MiB by
#: default, and reports it in ServerLimits.max_message_bytes).
MAX_MESSAGE_BYTES = 256 << 20
#: RPCs that may be repeated safely after UNAVAILABLE.
IDEMPOTENT_METHODS = frozenset(
    {"GetServerInfo", "GetSpec", "ListSessions", "GetArenaState", "CloseSession"}
)

CHANNEL_OPTIONS: tuple[tuple[str, Any], ...] = (
    ("grpc.max_send_message_length", MAX_MESSAGE_BYTES),
    ("grpc.max_receive_message_length", MAX_MESSAGE_BYTES),
    # Reconnect quickly after a server (re)start so retried calls find it within their deadline.
    ("grpc.initial_reconnect_backoff_ms", 100),
    ("grpc.min_reconnect_backoff_ms", 100),
    ("grpc.max_reconnect_backoff_ms", 2000),
)


class Connection:
    """One channel to one server, with the stub and the call policy of this module."""

    def __init__(
        self,
        address: str,
        *,
        timeout: float = DEFAULT_TIMEOUT,
        max_retries: int = 5,
        server: LocalServer | None = None,
    ) -> None:
        self.address = address
        self.timeout = timeout
        self.max_retries = max_retries
        self._server = server
        self.channel = grpc.insecure_channel(address, options=CHANNEL_OPTIONS)
        self.stub = uav_env_pb2_grpc.UavEnvStub(self.channel)

    # -- call policy ---------------------------------------------------------------------------

    def call(self, method: str, request: Any, *, timeout: float | None = None) -> Any:
        """Calls unary RPC `method` with a deadline, retrying UNAVAILABLE iff it is idempotent."""
        rpc = getattr(self.stub, method)
        timeout = self.timeout if timeout is None else timeout
        if method not in IDEMPOTENT_METHODS:
            try:
                return rpc(request, timeout=timeout)
            except grpc.RpcError as e:
                raise from_rpc_error(e) from None
        deadline = time.monotonic() + timeout
        backoff = 0.05
        for attempt in range(self.max_retries + 1):
            remaining = deadline - time.monotonic()
            try:
                return rpc(request, timeout=max(remaining, 0.001))
            except grpc.RpcError as e:
                error = from_rpc_error(e)
            remaining = deadline - time.monotonic()
            if not isinstance(error, ServerUnavailable) or attempt == self.max_retries:
                raise error
            if remaining <= backoff:
                raise error
            time.sleep(backoff)
            backoff = min(backoff * 2, 1.0)
        raise AssertionError("unreachable")

    # -- typed helpers -------------------------------------------------------------------------

    def server_info(self) -> uav_env_pb2.GetServerInfoResponse:
        """Versions, limits, capabilities and presets of the server."""
        return self.call("GetServerInfo", uav_env_pb2.GetServerInfoRequest())

    def get_spec(self, session_id: str) -> spec_pb2.EnvSpec:
        """The spec of an open session."""
        return self.call("GetSpec", uav_env_pb2.GetSpecRequest(session_id=session_id)).spec

    def list_sessions(self) -> list[uav_env_pb2.SessionInfo]:
        """The open sessions (ids redacted by the server)."""
        return list(self.call("ListSessions", uav_env_pb2.ListSessionsRequest()).sessions)

    def close_session(self, session_id: str) -> None:
        """Closes a session (succeeds if it was already closed)."""
        self.call("CloseSession", uav_env_pb2.CloseSessionRequest(session_id=session_id))

    def arena_state(
        self, session_id: str, arena: int, *, trails: bool = False, max_trail_points: int = 0
    ) -> uav_env_pb2.GetArenaStateResponse:
        """The physical state of one arena of a session."""
        request = uav_env_pb2.GetArenaStateRequest(
            session_id=session_id,
            arena=arena,
            include_trails=trails,
            max_trail_points=max_trail_points,
        )
        return self.call("GetArenaState", request)

    def step_stream(self) -> StepStream:
        """Opens a StepStream on this channel."""
        return StepStream(self.stub, timeout=self.timeout)

    # -- lifetime ------------------------------------------------------------------------------

    @property
    def server(self) -> LocalServer | None:
        """The embedded server this connection started, if any."""
        return self._server

    def close(self) -> None:
        """Closes the channel, and stops the embedded server if this connection owns one."""
        self.channel.close()
        if self._server is not None:
            self._server.close()
            self._server = None

    def __enter__(self) -> Connection:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def __repr__(self) -> str:
        return f"Connection({self.address!r})"


class StepStream:
    """One StepStream call: requests go in through a queue, responses come back in order.

    gRPC streams have one deadline for their whole life, which would cut off a long training
    run, so each request instead gets `timeout` seconds for its response: a watchdog thread
    cancels the stream when the oldest unanswered request is older than that, and `receive`
    then raises DeadlineExceeded. After any error the stream is finished (`broken`).
    """

    _END = object()

    def __init__(self, stub: uav_env_pb2_grpc.UavEnvStub, *, timeout: float) -> None:
        self.timeout = timeout
        self._requests: queue.SimpleQueue[Any] = queue.SimpleQueue()
        self._call = stub.StepStream(iter(self._requests.get, self._END))
        self._sent_at: collections.deque[float] = collections.deque()
        self._closed = threading.Event()
        self._timed_out = False
        self.broken = False
        self._watchdog = threading.Thread(
            target=self._watch, name="uav-env-stepstream-watchdog", daemon=True
        )
        self._watchdog.start()

    def _watch(self) -> None:
        period = min(max(self.timeout / 4, 0.01), 0.5)
        while not self._closed.wait(period):
            sent = self._sent_at
            if sent and time.monotonic() - sent[0] > self.timeout:
                self._timed_out = True
                self._call.cancel()
                return

    def send(self, request: uav_env_pb2.StepRequest) -> None:
        """Queues one StepRequest."""
        if self.broken:
            raise ServerUnavailable(message="StepStream is closed")
        self._sent_at.append(time.monotonic())
        self._requests.put(request)

    def receive(self) -> uav_env_pb2.StepResponse:
        """Waits for the response to the oldest unanswered request."""
        try:
            response = next(self._call)
        except StopIteration:
            self._fail()
            raise ServerUnavailable(message="StepStream ended by the server") from None
        except grpc.RpcError as e:
            self._fail()
            if self._timed_out:
                raise DeadlineExceeded(
                    message=f"no StepStream response within {self.timeout} s"
                ) from None
            raise from_rpc_error(e) from None
        self._sent_at.popleft()
        return response

    def _fail(self) -> None:
        self.broken = True
        self._closed.set()
        self._sent_at.clear()

    def close(self) -> None:
        """Half-closes the stream and lets the server finish it."""
        if not self._closed.is_set():
            self._closed.set()
            self._requests.put(self._END)
        if not self.broken:
            self.broken = True
            self._call.cancel()


@overload
def connect(address: str | None = None, *, timeout: float = ...) -> Connection: ...
@overload
def connect(address: Sequence[str], *, timeout: float = ...) -> list[Connection]: ...


def connect(
    address: str | Sequence[str] | None = None, *, timeout: float = DEFAULT_TIMEOUT
) -> Connection | list[Connection]:
    """Opens connections: `None` starts an embedded LocalServer, a string connects to that
    "host:port", a list of strings gives a list of connections in the same order."""
    if address is None:
        server = LocalServer()
        try:
            return Connection(server.address, timeout=timeout, server=server)
        except BaseException:
            server.close()
            raise
    if isinstance(address, str):
        return Connection(address, timeout=timeout)
    addresses = list(address)
    if not addresses:
        raise ValueError("connect() needs at least one address")
    if not all(isinstance(a, str) for a in addresses):
        raise TypeError(f"addresses must be strings, got {addresses!r}")
    return [Connection(a, timeout=timeout) for a in addresses]


__all__ = [
    "CHANNEL_OPTIONS",
    "DEFAULT_TIMEOUT",
    "IDEMPOTENT_METHODS",
    "MAX_MESSAGE_BYTES",
    "Connection",
    "StepStream",
    "connect",
]
