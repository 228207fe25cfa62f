"""Channels to uav-env servers: deadlines, message sizes, retries, security and error mapping.

`connect(address)` returns a `Connection` (`connect([a, b])` a list of them; `connect(None)`
starts an embedded `LocalServer` that the connection owns and stops on close). A
`dns:///name:port` target names every address `name` resolves to (e.g. every pod behind a
Kubernetes headless Service): `resolve` expands it, `connect_all` and `connect([...])` open one
connection per address. Each connection is one channel pinned to one server, since a session
lives on the server that created it.

Security: see `uav_env.credentials` (TLS, bearer tokens, the UAV_ENV_* environment variables).
Every call has a deadline (`timeout`, 30 s by default). Idempotent calls are retried on
UNAVAILABLE by gRPC itself, within their deadline, as the channel's service config says
(`uav_env.retry`); Reset, CreateSession and the other state-changing calls never are, and
Steps are retried by the transports with the step index they advance from
(`uav_env.transport`), so that each is applied exactly once.
Every gRPC error leaves this module as a `UavEnvError` (see `errors`).
"""

from __future__ import annotations

import ipaddress
import socket
from collections.abc import Sequence
from typing import Any, overload

import grpc

from ._proto import spec_pb2, uav_env_pb2, uav_env_pb2_grpc
from .credentials import BearerToken, Credentials, Pem, effective_credentials, ssl_credentials
from .errors import ServerUnavailable, from_rpc_error
from .retry import DEFAULT_RETRIES, IDEMPOTENT_METHODS, channel_options
from .server import LocalServer
from .stepstream import StepStream

#: Deadline in seconds of every call unless the caller gives another.
DEFAULT_TIMEOUT = 30.0
#: Largest message the client sends or accepts (the server enforces its own limit, 64 MiB by
#: default, and reports it in ServerLimits.max_message_bytes).
MAX_MESSAGE_BYTES = 256 << 20

CHANNEL_OPTIONS: tuple[tuple[str, Any], ...] = (
    ("grpc.max_send_message_length", MAX_MESSAGE_BYTES),
    ("grpc.max_receive_message_length", MAX_MESSAGE_BYTES),
    # Reconnect quickly after a server (re)start so retried calls find it within their deadline.
    ("grpc.initial_reconnect_backoff_ms", 100),
    ("grpc.min_reconnect_backoff_ms", 100),
    ("grpc.max_reconnect_backoff_ms", 2000),
)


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
        max_retries: int = DEFAULT_RETRIES,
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
        options = [*CHANNEL_OPTIONS, *channel_options(max_retries)]
        self._server = server
        self.credentials = effective_credentials(credentials, tls_ca, token)
        c = self.credentials
        if c.tls:
            if c.tls_server_name:
                options.append(("grpc.ssl_target_name_override", c.tls_server_name))
            self.channel = grpc.secure_channel(address, ssl_credentials(c), options=options)
        else:
            self.channel = grpc.insecure_channel(address, options=options)
        channel = self.channel
        if c.token:
            channel = grpc.intercept_channel(channel, BearerToken(c.token))
        self.stub = uav_env_pb2_grpc.UavEnvStub(channel)

    # -- call policy ---------------------------------------------------------------------------

    def call(self, method: str, request: Any, *, timeout: float | None = None) -> Any:
        """Calls unary RPC `method` with a deadline (`timeout`, default the connection's),
        within which gRPC retries UNAVAILABLE iff `method` is idempotent (`uav_env.retry`)."""
        rpc = getattr(self.stub, method)
        try:
            return rpc(request, timeout=self.timeout if timeout is None else timeout)
        except grpc.RpcError as e:
            raise from_rpc_error(e) from None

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


#: A server as `open_connections` (and `VectorClient`) take it: None (start an embedded
#: LocalServer), "host:port", "dns:///name:port" (every address the name resolves to), or an
#: open Connection.
Address = str | Connection | None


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
    creds = effective_credentials(credentials, tls_ca, token)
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
    creds = effective_credentials(credentials, tls_ca, token)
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


def open_connections(
    address: Address | Sequence[Address], *, timeout: float, credentials: Credentials
) -> tuple[list[Connection], list[Connection]]:
    """The connections to every server `address` names, in order, and those of them opened
    here (the caller closes these; a Connection passed in stays the caller's)."""
    items = list(address) if isinstance(address, (list, tuple)) else [address]
    if not items:
        raise ValueError("at least one address is needed")
    connections: list[Connection] = []
    opened: list[Connection] = []
    try:
        for item in items:
            if isinstance(item, Connection):
                connections.append(item)
                continue
            if item is None:
                new = [connect(None, timeout=timeout, credentials=credentials)]
            else:
                new = connect_all(item, timeout=timeout, credentials=credentials)
            opened.extend(new)
            connections.extend(new)
    except BaseException:
        for c in opened:
            c.close()
        raise
    return connections, opened


__all__ = [
    "CHANNEL_OPTIONS",
    "DEFAULT_TIMEOUT",
    "IDEMPOTENT_METHODS",
    "MAX_MESSAGE_BYTES",
    "Address",
    "Connection",
    "Credentials",
    "Pem",
    "StepStream",
    "connect",
    "connect_all",
    "dns_name",
    "open_connections",
    "resolve",
]
