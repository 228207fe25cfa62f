"""LocalServer, connect(), deadlines and StepStream's per-request deadline (retries: test_retry)."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import threading
import time

import grpc
import pytest

import uav_env
from uav_env import errors
from uav_env.connection import Connection
from uav_env.server import find_server_binary

from .test_errors import FakeRpcError


def test_local_server_announces_address_and_stops(server_binary):
    with uav_env.LocalServer(server_binary) as s:
        host, port = s.address.rsplit(":", 1)
        assert host == "127.0.0.1" and int(port) > 0
        assert s.running and s.version
        with uav_env.connect(s.address) as c:
            info = c.server_info()
            assert info.protocol_version == "v1"
            assert "paper-crossing" in [p.name for p in info.presets]
    assert not s.running
    assert s.pid is None


def _alive(pid: int) -> bool:
    """True while `pid` runs (a zombie, dead but not yet reaped, counts as gone)."""
    try:
        with open(f"/proc/{pid}/stat") as f:
            return f.read().rsplit(")", 1)[1].split()[0] != "Z"
    except FileNotFoundError:
        return False


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="reads /proc")
def test_local_server_exits_when_its_parent_is_killed(server_binary):
    """A process that started a LocalServer and is then SIGKILLed (a training rank torchrun
    restarts) leaves no server behind: the server sees its stdin pipe end and shuts down."""
    parent = subprocess.Popen(
        [sys.executable, "-c", "import sys, time, uav_env; s = uav_env.LocalServer(sys.argv[1]); "
         "print(s.pid, flush=True); time.sleep(600)", str(server_binary)],
        stdout=subprocess.PIPE,
    )  # fmt: skip
    server_pid = None
    try:
        assert parent.stdout is not None
        server_pid = int(parent.stdout.readline())
        assert _alive(server_pid)
        parent.send_signal(signal.SIGKILL)
        parent.wait(timeout=10)
        deadline = time.monotonic() + 15
        while _alive(server_pid) and time.monotonic() < deadline:
            time.sleep(0.05)
        assert not _alive(server_pid), "the server outlived its SIGKILLed parent"
    finally:
        if parent.poll() is None:
            parent.kill()
        if server_pid is not None and _alive(server_pid):
            os.kill(server_pid, signal.SIGKILL)


def test_binary_found_through_environment(server_binary, monkeypatch):
    monkeypatch.setenv("UAV_ENV_SERVER", str(server_binary))
    assert find_server_binary() == server_binary
    monkeypatch.setenv("UAV_ENV_SERVER", "/nonexistent/uav-env-server")
    with pytest.raises(FileNotFoundError, match="UAV_ENV_SERVER"):
        find_server_binary()


def test_failed_start_reports_the_log(tmp_path):
    fake = tmp_path / "uav-env-server"
    fake.write_text("#!/bin/sh\necho 'cannot bind' >&2\nexit 3\n")
    fake.chmod(0o755)
    with pytest.raises(errors.ServerUnavailable, match="cannot bind"):
        uav_env.LocalServer(fake, start_timeout=10)


def test_connect_none_embeds_a_server(server_binary, monkeypatch):
    monkeypatch.setenv("UAV_ENV_SERVER", str(server_binary))
    c = uav_env.connect(None)
    embedded = c.server
    assert embedded is not None and embedded.running
    assert c.server_info().server_version
    c.close()
    assert not embedded.running


def test_connect_list_gives_one_connection_per_address(address):
    connections = uav_env.connect([address, address])
    assert [c.address for c in connections] == [address, address]
    for c in connections:
        c.close()


def test_unreachable_server_is_unavailable_within_deadline():
    with Connection("127.0.0.1:1", timeout=1.0) as c:
        with pytest.raises((errors.ServerUnavailable, errors.DeadlineExceeded)):
            c.server_info()


def test_vector_client_owns_what_it_opened(server_binary, monkeypatch):
    monkeypatch.setenv("UAV_ENV_SERVER", str(server_binary))
    env = uav_env.VectorClient(None)
    embedded = env.connections[0].server
    assert embedded is not None and embedded.running
    env.close()
    assert not embedded.running


def test_shared_connection_survives_client_close(connection):
    before = len(connection.list_sessions())
    env = uav_env.VectorClient(connection)
    assert len(connection.list_sessions()) == before + 1
    env.close()
    assert len(connection.list_sessions()) == before
    connection.server_info()


class HangingStepStream:
    """A StepStream call whose server never answers; cancel() ends it like gRPC does."""

    def __init__(self, requests) -> None:
        self._cancelled = threading.Event()

    def __iter__(self):
        return self

    def __next__(self):
        self._cancelled.wait(10)
        raise FakeRpcError(grpc.StatusCode.CANCELLED, "Locally cancelled by application!")

    def cancel(self):
        self._cancelled.set()


def test_stream_step_without_answer_hits_the_per_step_deadline():
    from types import SimpleNamespace

    from uav_env.connection import StepStream

    stream = StepStream(SimpleNamespace(StepStream=HangingStepStream), timeout=0.05)
    stream.send(object())
    with pytest.raises(errors.DeadlineExceeded, match=r"0\.05 s"):
        stream.receive()
    assert stream.broken
    with pytest.raises(errors.ServerUnavailable):
        stream.send(object())
