"""How a client authenticates to servers: TLS and bearer tokens (`Credentials`).

`tls_ca` verifies the server over TLS, `tls_cert`/`tls_key` add a client certificate for mutual
TLS, `token` sends `authorization: Bearer <token>` on every call (`BearerToken`, an interceptor,
since gRPC refuses call credentials on plaintext channels). Left unset, they are read from the
environment (`UAV_ENV_TLS_CA`, `UAV_ENV_TLS_CERT`, `UAV_ENV_TLS_KEY`, `UAV_ENV_TLS_SERVER_NAME`,
`UAV_ENV_TOKEN` or `UAV_ENV_TOKEN_FILE`), so tools built on the client (the training CLI) work
against secured servers unchanged.
"""

from __future__ import annotations

import dataclasses
import os
from collections.abc import Mapping
from pathlib import Path
from typing import Any, NamedTuple

import grpc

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


def effective_credentials(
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


class BearerToken(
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


def ssl_credentials(c: Credentials) -> grpc.ChannelCredentials:
    """gRPC channel credentials for TLS `c` (`c.tls` must be true)."""
    return grpc.ssl_channel_credentials(
        root_certificates=_pem(c.tls_ca),
        private_key=_pem(c.tls_key),
        certificate_chain=_pem(c.tls_cert),
    )


__all__ = ["BearerToken", "Credentials", "Pem", "effective_credentials", "ssl_credentials"]
