"""Errors raised by the uav_env client.

Every failed RPC surfaces as a `UavEnvError` carrying the gRPC status code and the server's
message (which names the offending field, e.g. `actions.shape: expected [4, 4, 2] ...`).
`from_rpc_error` is the one place that maps gRPC status codes to these classes. An episode
ending is never an error: it is reported through the terminated/truncated flags.
"""

from __future__ import annotations

import grpc


class UavEnvError(Exception):
    """Base error of the uav_env client: a gRPC status `code` and a human-readable `message`."""

    #: The status code instances of this class carry when built without an explicit one.
    default_code: grpc.StatusCode = grpc.StatusCode.UNKNOWN

    def __init__(self, code: grpc.StatusCode | None = None, message: str = "") -> None:
        self.code = code if code is not None else self.default_code
        self.message = message
        super().__init__(f"{self.code.name}: {message}" if message else self.code.name)


class NotFound(UavEnvError):
    """Unknown session id, or the session was closed (explicitly or by idle timeout)."""

    default_code = grpc.StatusCode.NOT_FOUND


class InvalidArgument(UavEnvError):
    """A malformed request: bad tensor shape or dtype, non-finite action, bad configuration."""

    default_code = grpc.StatusCode.INVALID_ARGUMENT


class ResourceExhausted(UavEnvError):
    """A server limit would be exceeded (sessions, arenas, UAVs, rays, message size)."""

    default_code = grpc.StatusCode.RESOURCE_EXHAUSTED


class ServerUnavailable(UavEnvError):
    """The server cannot be reached (not started, gone, or shutting down)."""

    default_code = grpc.StatusCode.UNAVAILABLE


class DeadlineExceeded(UavEnvError):
    """The call did not complete within its deadline."""

    default_code = grpc.StatusCode.DEADLINE_EXCEEDED


class FailedPrecondition(UavEnvError):
    """The session is not in a state for the call, e.g. Step before Reset."""

    default_code = grpc.StatusCode.FAILED_PRECONDITION


class Unauthenticated(UavEnvError):
    """The server requires a bearer token (`--auth-token-file`) and got none or a wrong one."""

    default_code = grpc.StatusCode.UNAUTHENTICATED


_BY_CODE: dict[grpc.StatusCode, type[UavEnvError]] = {
    cls.default_code: cls
    for cls in (
        NotFound,
        InvalidArgument,
        ResourceExhausted,
        ServerUnavailable,
        DeadlineExceeded,
        FailedPrecondition,
        Unauthenticated,
    )
}


def from_rpc_error(error: grpc.RpcError) -> UavEnvError:
    """Maps a failed RPC to the matching `UavEnvError` subclass (the base class for other codes)."""
    code = error.code() if hasattr(error, "code") else grpc.StatusCode.UNKNOWN
    details = error.details() if hasattr(error, "details") else str(error)
    if code is None:
        code = grpc.StatusCode.UNKNOWN
    return _BY_CODE.get(code, UavEnvError)(code, details or "")


_CODES = {c.value[0]: c for c in grpc.StatusCode}


def from_status(code: int, message: str) -> UavEnvError:
    """The `UavEnvError` of a status received outside gRPC (a doorbell Step's error), by its
    numeric code."""
    status = _CODES.get(code, grpc.StatusCode.UNKNOWN)
    return _BY_CODE.get(status, UavEnvError)(status, message)
