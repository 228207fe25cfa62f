"""The retry policy: gRPC itself retries UNAVAILABLE for idempotent calls, and only for them.

Each test runs a tiny in-process gRPC server for the UavEnv service whose methods fail with a
chosen status a given number of times before answering, and counts the attempts that reach it.
"""

from __future__ import annotations

import json
import threading
import time
from concurrent import futures

import grpc
import pytest

from uav_env import errors, retry
from uav_env._proto import uav_env_pb2
from uav_env.connection import Connection

SERVICE = uav_env_pb2.DESCRIPTOR.services_by_name["UavEnv"]
#: Every unary method of the service (StepStream, a stream, is never retried either).
UNARY = sorted(m.name for m in SERVICE.methods if not (m.client_streaming or m.server_streaming))
STATE_CHANGING = [m for m in UNARY if m not in retry.IDEMPOTENT_METHODS]


class FlakyServer:
    """Answers every unary method with an empty response after `failures` attempts failed
    with `code`; `attempts[method]` counts the attempts that arrived."""

    def __init__(
        self,
        failures: int,
        code: grpc.StatusCode = grpc.StatusCode.UNAVAILABLE,
        port: int = 0,
    ) -> None:
        self.failures = failures
        self.code = code
        self.attempts: dict[str, int] = {}
        self._lock = threading.Lock()
        handlers = {
            name: grpc.unary_unary_rpc_method_handler(
                self._handler(name),
                request_deserializer=lambda b: b,
                response_serializer=lambda b: b,
            )
            for name in UNARY
        }
        self._server = grpc.server(futures.ThreadPoolExecutor(max_workers=4))
        self._server.add_generic_rpc_handlers(
            (grpc.method_handlers_generic_handler(SERVICE.full_name, handlers),)
        )
        self.port = self._server.add_insecure_port(f"127.0.0.1:{port}")
        self._server.start()

    def _handler(self, name: str):
        def handle(request: bytes, context: grpc.ServicerContext) -> bytes:
            with self._lock:
                self.attempts[name] = self.attempts.get(name, 0) + 1
                attempt = self.attempts[name]
            if attempt <= self.failures:
                context.abort(self.code, f"attempt {attempt} refused")
            return b""  # an empty message parses as every response type

        return handle

    def __enter__(self) -> FlakyServer:
        return self

    def __exit__(self, *exc: object) -> None:
        self._server.stop(None)


def request_of(method: str):
    """An empty request of `method`'s input type."""
    return getattr(uav_env_pb2, SERVICE.methods_by_name[method].input_type.name)()


def test_idempotent_methods_are_the_read_only_and_idempotent_calls():
    assert set(retry.IDEMPOTENT_METHODS) == {
        "GetServerInfo", "GetSpec", "ListSessions", "GetArenaState", "CloseSession", "DetachAgent"
    }  # fmt: skip
    assert retry.IDEMPOTENT_METHODS <= set(UNARY)
    assert {"Step", "Reset", "CreateSession", "AgentStep", "MapSharedMemory"} <= set(STATE_CHANGING)


@pytest.mark.parametrize("method", sorted(retry.IDEMPOTENT_METHODS))
def test_idempotent_calls_are_retried_after_unavailable(method):
    with FlakyServer(failures=2) as server, Connection(f"127.0.0.1:{server.port}") as c:
        c.call(method, request_of(method))
        assert server.attempts == {method: 3}


@pytest.mark.parametrize("method", STATE_CHANGING)
def test_state_changing_calls_are_never_retried(method):
    with FlakyServer(failures=1) as server, Connection(f"127.0.0.1:{server.port}") as c:
        with pytest.raises(errors.ServerUnavailable, match="attempt 1 refused"):
            c.call(method, request_of(method))
        assert server.attempts == {method: 1}
        c.call(method, request_of(method))  # the server answers the next call
        assert server.attempts == {method: 2}


@pytest.mark.parametrize("max_retries", [0, 2, retry.MAX_RETRIES])
def test_retries_stop_after_max_retries(max_retries):
    with (
        FlakyServer(failures=100) as server,
        Connection(f"127.0.0.1:{server.port}", max_retries=max_retries) as c,
    ):
        with pytest.raises(errors.ServerUnavailable):
            c.call("GetSpec", request_of("GetSpec"))
        assert server.attempts == {"GetSpec": max_retries + 1}


def test_other_errors_are_not_retried():
    code = grpc.StatusCode.NOT_FOUND
    with FlakyServer(failures=1, code=code) as server, Connection(f"127.0.0.1:{server.port}") as c:
        with pytest.raises(errors.NotFound):
            c.call("GetSpec", request_of("GetSpec"))
        assert server.attempts == {"GetSpec": 1}


def test_retries_end_at_the_deadline():
    """The call's deadline bounds all its attempts together, backoff included."""
    with FlakyServer(failures=100) as server, Connection(f"127.0.0.1:{server.port}") as c:
        start = time.monotonic()
        with pytest.raises((errors.ServerUnavailable, errors.DeadlineExceeded)):
            c.call("GetSpec", request_of("GetSpec"), timeout=0.15)
        assert time.monotonic() - start < 1.0
        assert 1 <= server.attempts["GetSpec"] <= retry.MAX_RETRIES + 1


def test_a_server_that_starts_late_is_found_by_the_retries():
    """The retries cover a server still starting: refused at first, found once it listens."""
    with FlakyServer(failures=0) as probe:
        port = probe.port  # a free port: nothing listens once the probe stops
    with Connection(f"127.0.0.1:{port}", max_retries=0) as c:
        with pytest.raises(errors.ServerUnavailable):
            c.call("GetServerInfo", request_of("GetServerInfo"))
    servers: list[FlakyServer] = []
    late = threading.Timer(0.1, lambda: servers.append(FlakyServer(failures=0, port=port)))
    with Connection(f"127.0.0.1:{port}") as c:
        late.start()
        try:
            c.call("GetServerInfo", request_of("GetServerInfo"))
        finally:
            late.join()
            for s in servers:
                s.__exit__()
    assert servers[0].attempts == {"GetServerInfo": 1}


def test_max_retries_outside_what_grpc_allows_is_refused():
    with pytest.raises(ValueError, match=r"max_retries: 5 is outside 0\.\.4"):
        Connection("127.0.0.1:1", max_retries=retry.MAX_RETRIES + 1)


def test_the_service_config_names_each_idempotent_method_of_the_service():
    config = json.loads(retry.service_config(3))
    (entry,) = config["methodConfig"]
    assert {(n["service"], n["method"]) for n in entry["name"]} == {
        ("uav_env.v1.UavEnv", m) for m in retry.IDEMPOTENT_METHODS
    }
    assert entry["retryPolicy"]["maxAttempts"] == 4
    assert entry["retryPolicy"]["retryableStatusCodes"] == ["UNAVAILABLE"]
    assert json.loads(retry.service_config(0)) == {"methodConfig": []}
