"""Channels to uav-env servers: deadlines, message sizes, retries, security and error mapping.

`connect(address)` returns a `Connection` (`connect([a, b])` a list of them; `connect(None)`
starts an embedded `LocalServer` that the connection owns and stops on close). A
`dns:///name:port` target names every address `name` resolves to (e.g. every pod behind a
Kubernetes headless Service): `resolve` expands it, `connect_all` and `connect([...])` open one
connection per address. Each connection is one channel pinned to one server, since a session
lives on the server that created it.

Security (see `Credentials`): `tls_ca` verifies the server over TLS, `tls_cert`/`tls_key` add a
client certificate for mutual TLS, `token` sends `authorization: Bearer <token>` on every call.
Left unset, they are read from the environment (`UAV_ENV_TLS_CA`, `UAV_ENV_TLS_CERT`,
`UAV_ENV_TLS_KEY`, `UAV_ENV_TLS_SERVER_NAME`, `UAV_ENV_TOKEN` or `UAV_ENV_TOKEN_FILE`), so tools
built on this module (the training CLI) work against secured servers unchanged.

Every call has a deadline (`timeout`, 30 s by default). Calls that change nothing on the server
(GetServerInfo, GetSpec, ListSessions, GetArenaState) and CloseSession (idempotent by contract)
are retried with exponential backoff while the server answers UNAVAILABLE, within their deadline.
Step, Reset and CreateSession are never retried: repeating one would advance, reseed or
duplicate state. Every gRPC error leaves this module as a `UavEnvError` (see `errors`).
"""

from __future__ import annotations

import collections
import dataclasses
import ipaddress
import os
import queue
import socket
import threading
import time
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any, NamedTuple, overload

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
    {"GetServerInfo", "GetSpec", "ListSessions", "GetArenaState", "CloseSession", "DetachAgent"}
)

CHANNEL_OPTIONS: tuple[tuple[str, Any], ...] = (
    ("grpc.max_send_message_length", MAX_MESSAGE_BYTES),
    ("grpc.max_receive_message_length", MAX_MESSAGE_BYTES),
    # Reconnect quickly after a server (re)start so retried calls find it within their deadline.
    ("grpc.initial_reconnect_backoff_ms", 100),
    ("grpc.min_reconnect_backoff_ms", 100),
    ("grpc.max_reconnect_backoff_ms", 2000),
)


Pem = bytes | str | os.PathLike[str]


def _pem(value: Pem | None) -> bytes | None:
    """PEM bytes from bytes, PEM text, or a file path."""
    if value is None:
        return None
    if isinstance(value, bytes):
        return value
    text = os.fspath(value)
    if text.lstrip().startswith("-----BEGIN"):
        return text.encode()
    return Path(text).read_bytes()


@dataclasses.dataclass(frozen=True)
class Credentials:
    """How to authenticate to servers: TLS (verify the server with `tls_ca`; present
    `tls_cert`/`tls_key` for mutual TLS) and a bearer `token`. Each PEM field takes bytes, PEM
    text or a file path. `tls_server_name` overrides the name checked in the server's
    certificate (default: the host of the address; for `dns:///name:port` targets, `name`)."""

    tls_ca: Pem | None = None
    tls_cert: Pem | None = None
    tls_key: Pem | None = None
    tls_server_name: str | None = None
    token: str | None = None

    @property
    def tls(self) -> bool:
        """True when connections use TLS."""
        return self.tls_ca is not None or self.tls_cert is not None

    @classmethod
    def from_env(cls, environ: Mapping[str, str] | None = None) -> Credentials:
        """Credentials from UAV_ENV_TLS_CA/_TLS_CERT/_TLS_KEY/_TLS_SERVER_NAME (paths, a name)
        and UAV_ENV_TOKEN or UAV_ENV_TOKEN_FILE (the first token line of a file)."""
        env = os.environ if environ is None else environ
        token = env.get("UAV_ENV_TOKEN") or None
        token_file = env.get("UAV_ENV_TOKEN_FILE")
        if token is None and token_file:
            lines = Path(token_file).read_text().splitlines()
            token = next((t.strip() for t in lines if t.strip() and not t.startswith("#")), None)
        return cls(
            tls_ca=env.get("UAV_ENV_TLS_CA") or None,
            tls_cert=env.get("UAV_ENV_TLS_CERT") or None,
            tls_key=env.get("UAV_ENV_TLS_KEY") or None,
            tls_server_name=env.get("UAV_ENV_TLS_SERVER_NAME") or None,
            token=token,
        )

    def with_server_name(self, name: str | None) -> Credentials:
        """These credentials, checking `name` in server certificates unless a name is set."""
        if name is None or self.tls_server_name is not None or not self.tls:
            return self
        return dataclasses.replace(self, tls_server_name=name)


def _credentials(
    credentials: Credentials | None, tls_ca: Pem | None, token: str | None
) -> Credentials:
    """Explicit credentials, updated by the tls_ca/token shortcuts; the environment's when none
    of them is given."""
    if credentials is None and tls_ca is None and token is None:
        return Credentials.from_env()
    base = credentials or Credentials()
    updates: dict[str, Any] = {}
    if tls_ca is not None:
        updates["tls_ca"] = tls_ca
    if token is not None:
        updates["token"] = token
    return dataclasses.replace(base, **updates) if updates else base


class _CallDetails(NamedTuple):
    method: str
    timeout: float | None
    metadata: Any
    credentials: Any
    wait_for_ready: Any
    compression: Any


class _ClientCallDetails(_CallDetails, grpc.ClientCallDetails):
    pass


class _BearerToken(
    grpc.UnaryUnaryClientInterceptor,
    grpc.UnaryStreamClientInterceptor,
    grpc.StreamUnaryClientInterceptor,
    grpc.StreamStreamClientInterceptor,
):
    """Adds `authorization: Bearer <token>` to every call (on plaintext channels too, where
    gRPC's call credentials are refused)."""

    def __init__(self, token: str) -> None:
        self._header = ("authorization", f"Bearer {token.strip()}")

    def _details(self, d: grpc.ClientCallDetails) -> grpc.ClientCallDetails:
        metadata = [*(d.metadata or ()), self._header]
        return _ClientCallDetails(
            d.method,
            d.timeout,
            metadata,
            d.credentials,
            getattr(d, "wait_for_ready", None),
            getattr(d, "compression", None),
        )

    def intercept_unary_unary(self, continuation, details, request):
        return continuation(self._details(details), request)

    def intercept_unary_stream(self, continuation, details, request):
        return continuation(self._details(details), request)

    def intercept_stream_unary(self, continuation, details, requests):
        return continuation(self._details(details), requests)

    def intercept_stream_stream(self, continuation, details, requests):
        return continuation(self._details(details), requests)


def _format_address(host: str, port: int | str) -> str:
    return f"[{host}]:{port}" if ":" in host else f"{host}:{port}"


def dns_name(target: str) -> str | None:
    """The host of a `dns:///host:port` target, or None for any other target."""
    if not target.startswith("dns:///"):
        return None
    host = target[len("dns:///") :].rpartition(":")[0]
    return host.strip("[]") or None


def resolve(target: str) -> list[str]:
    """The server addresses `target` names: `dns:///name:port` gives "ip:port" for every
    address `name` resolves to (sorted, without duplicates, so every client of one name sees the
    same order); any other target is one address, returned as it is."""
    if not target.startswith("dns:"):
        return [target]
    if not target.startswith("dns:///"):
        raise ValueError(
            f"{target!r}: expected dns:///name:port (a DNS server authority is not supported)"
        )
    host, _, port = target[len("dns:///") :].rpartition(":")
    host = host.strip("[]")
    if not host or not port.isdigit():
        raise ValueError(f"{target!r}: expected dns:///name:port with a numeric port")
    try:
        infos = socket.getaddrinfo(host, int(port), type=socket.SOCK_STREAM)
    except socket.gaierror as e:
        raise ServerUnavailable(message=f"cannot resolve {target}: {e}") from None
    addresses = sorted(
        {(int(info[0]), str(info[4][0])) for info in infos},
        key=lambda a: (a[0], ipaddress.ip_address(a[1])),
    )
    if not addresses:
        raise ServerUnavailable(message=f"{target} resolves to no address")
    return [_format_address(ip, port) for _, ip in addresses]


class Connection:
    """One channel to one server, with the stub and the call policy of this module.

    tls_ca / token: shortcuts for the fields of `credentials` (see `Credentials`); when none
    of the three is given, credentials come from the environment (`Credentials.from_env`).
    """

    def __init__(
        self,
        address: str,
        *,
        timeout: float = DEFAULT_TIMEOUT,
        max_retries: int = 5,
        server: LocalServer | None = None,
        tls_ca: Pem | None = None,
        token: str | None = None,
        credentials: Credentials | None = None,
    ) -> None:
        if address.startswith("dns:"):
            raise ValueError(
                f"{address!r} may name many servers: use connect_all() or connect([...])"
            )
        self.address = address
        self.timeout = timeout
        self.max_retries = max_retries
        self._server = server
        self.credentials = _credentials(credentials, tls_ca, token)
        c = self.credentials
        options = list(CHANNEL_OPTIONS)
        if c.tls:
            if c.tls_server_name:
                options.append(("grpc.ssl_target_name_override", c.tls_server_name))
            ssl = grpc.ssl_channel_credentials(
                root_certificates=_pem(c.tls_ca),
                private_key=_pem(c.tls_key),
                certificate_chain=_pem(c.tls_cert),
            )
            self.channel = grpc.secure_channel(address, ssl, options=options)
        else:
            self.channel = grpc.insecure_channel(address, options=options)
        channel = self.channel
        if c.token:
            channel = grpc.intercept_channel(channel, _BearerToken(c.token))
        self.stub = uav_env_pb2_grpc.UavEnvStub(channel)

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
def connect(
    address: str | None = None,
    *,
    timeout: float = ...,
    tls_ca: Pem | None = ...,
    token: str | None = ...,
    credentials: Credentials | None = ...,
) -> Connection: ...
@overload
def connect(
    address: Sequence[str],
    *,
    timeout: float = ...,
    tls_ca: Pem | None = ...,
    token: str | None = ...,
    credentials: Credentials | None = ...,
) -> list[Connection]: ...


def connect(
    address: str | Sequence[str] | None = None,
    *,
    timeout: float = DEFAULT_TIMEOUT,
    tls_ca: Pem | None = None,
    token: str | None = None,
    credentials: Credentials | None = None,
) -> Connection | list[Connection]:
    """Opens connections: `None` starts an embedded LocalServer, a string connects to that
    "host:port", a list gives a list of connections in the same order, each `dns:///name:port`
    in it expanded to every address of `name` (a lone dns: string needs `connect_all`, since it
    may name many servers). Security as in `Connection`."""
    creds = _credentials(credentials, tls_ca, token)
    if address is None:
        server = LocalServer()
        try:
            return Connection(server.address, timeout=timeout, server=server, credentials=creds)
        except BaseException:
            server.close()
            raise
    if isinstance(address, str):
        return Connection(address, timeout=timeout, credentials=creds)
    return connect_all(address, timeout=timeout, credentials=creds)


def connect_all(
    targets: str | Sequence[str],
    *,
    timeout: float = DEFAULT_TIMEOUT,
    tls_ca: Pem | None = None,
    token: str | None = None,
    credentials: Credentials | None = None,
) -> list[Connection]:
    """One connection per server that `targets` name, in order ("host:port" or
    `dns:///name:port`, see `resolve`). With TLS, servers found through `dns:///name` are
    verified against `name` unless `tls_server_name` is set."""
    items = [targets] if isinstance(targets, str) else list(targets)
    if not items:
        raise ValueError("connect() needs at least one address")
    if not all(isinstance(a, str) for a in items):
        raise TypeError(f"addresses must be strings, got {items!r}")
    creds = _credentials(credentials, tls_ca, token)
    connections: list[Connection] = []
    try:
        for target in items:
            named = creds.with_server_name(dns_name(target))
            for address in resolve(target):
                connections.append(Connection(address, timeout=timeout, credentials=named))
    except BaseException:
        for c in connections:
            c.close()
        raise
    return connections


__all__ = [
    "CHANNEL_OPTIONS",
    "DEFAULT_TIMEOUT",
    "IDEMPOTENT_METHODS",
    "MAX_MESSAGE_BYTES",
    "Connection",
    "Credentials",
    "StepStream",
    "connect",
    "connect_all",
    "dns_name",
    "resolve",
]
