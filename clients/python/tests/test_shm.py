"""Same-host shared memory: the bytes of in-message tensors, the fallback where the file is
not this host's, and the file's life cycle."""

from __future__ import annotations

import os
import socket

import numpy as np
import pytest

import uav_env
from uav_env import errors
from uav_env._proto import spec_pb2, uav_env_pb2
from uav_env.shm import SharedMemory

from .conftest import SHORT_EPISODES, random_actions
from .test_vector import assert_same_result, rollout

# (stream, doorbell): unary and StepStream calls through shared memory, and the doorbell.
PATHS = [(False, False), (True, False), (False, True)]


@pytest.mark.parametrize(("stream", "doorbell"), PATHS)
@pytest.mark.parametrize("autoreset", ["same_step", "next_step"])
def test_shared_memory_gives_the_bytes_of_in_message_tensors(address, stream, doorbell, autoreset):
    actions = random_actions(30, (3, 4, 2), seed=5)
    kw = dict(config=SHORT_EPISODES, num_arenas=3, seed=7, done_mode="respawn", autoreset=autoreset)
    with uav_env.VectorClient(address, shared_memory=False, **kw) as plain:
        assert plain.shared_memory_servers == []
        _, expected = rollout(plain, actions)
    with uav_env.VectorClient(address, stream=stream, doorbell=doorbell, **kw) as shared:
        assert shared.shared_memory_servers == [address]
        assert shared.transports == ["doorbell" if doorbell else "stream" if stream else "unary"]
        _, got = rollout(shared, actions)
    assert sum(len(r.episode_ends) for r in got) > 0
    for x, y in zip(expected, got, strict=True):
        assert_same_result(x, y)
    # Results are copies: the next step (which rewrites the file) did not change them.
    assert got[0].obs.tobytes() == expected[0].obs.tobytes()
    assert not got[-1].obs.flags.writeable


def test_a_doorbell_that_breaks_hands_over_to_grpc(address):
    """The step whose ring fails raises (nothing reached the server, so it did not step); the
    steps after it go over gRPC, through the same file, and give the bytes of a plain run."""
    actions = random_actions(8, (2, 4, 2), seed=11)
    kw = dict(config=SHORT_EPISODES, num_arenas=2, seed=3, done_mode="respawn")
    with uav_env.VectorClient(address, shared_memory=False, **kw) as plain:
        _, expected = rollout(plain, actions)
    with uav_env.VectorClient(address, doorbell=True, **kw) as shared:
        assert shared.transports == ["doorbell"]
        shared.reset()
        got = [shared.step(a) for a in actions[:3]]
        bell = shared._shards[0].transport.doorbell
        bell._socket.shutdown(socket.SHUT_RDWR)
        with pytest.raises(errors.ServerUnavailable, match="doorbell"):
            shared.step(actions[3])
        assert bell.broken
        got += [shared.step(a) for a in actions[3:]]
        assert shared.shared_memory_servers == [address]
    for x, y in zip(expected, got, strict=True):
        assert_same_result(x, y)


def test_a_doorbell_reply_larger_than_the_receive_buffer_arrives_whole(address):
    # 128 arenas whose 512 episodes end together, each with its final observation: replies
    # of ~170 KB, over the doorbell's first 64 KiB receive buffer.
    actions = random_actions(5, (128, 4, 2), seed=3)
    kw = dict(config={"max_steps": 2}, num_arenas=128, seed=4, done_mode="respawn")
    with uav_env.VectorClient(address, shared_memory=False, **kw) as plain:
        _, expected = rollout(plain, actions)
    with uav_env.VectorClient(address, doorbell=True, **kw) as rung:
        assert rung.transports == ["doorbell"]
        _, got = rollout(rung, actions)
    assert max(len(r.episode_ends) for r in got) == 512
    for x, y in zip(expected, got, strict=True):
        assert_same_result(x, y)


@pytest.fixture(scope="module")
def second_server(server_binary):
    with uav_env.LocalServer(server_binary) as s:
        yield s.address


@pytest.mark.parametrize("doorbell", [False, True])
def test_shared_memory_over_two_servers_and_pipelined(address, second_server, doorbell):
    actions = random_actions(12, (2, 5, 4, 2), seed=9)
    kw = dict(config=SHORT_EPISODES, num_arenas=5, done_mode="respawn")
    alone = []
    for half in range(2):
        with uav_env.VectorClient(address, seed=half, shared_memory=False, **kw) as env:
            alone.append(rollout(env, actions[:, half])[1])
    servers = [address, second_server]
    with (
        uav_env.VectorClient(servers, seed=0, stream=True, doorbell=doorbell, **kw) as a,
        uav_env.VectorClient(servers, seed=1, doorbell=doorbell, **kw) as b,
    ):
        assert a.shared_memory_servers == servers
        a.reset(), b.reset()
        got: list[list] = [[], []]
        for t in range(len(actions)):
            a.step_async(actions[t, 0])
            b.step_async(actions[t, 1])
            got[0].append(a.step_wait())
            got[1].append(b.step_wait())
    for expected, pipelined in zip(alone, got, strict=True):
        for x, y in zip(expected, pipelined, strict=True):
            assert_same_result(x, y)


@pytest.mark.parametrize("doorbell", [False, True])
def test_errors_through_shared_memory_leave_the_session_usable(address, doorbell):
    with uav_env.VectorClient(address, num_arenas=2, doorbell=doorbell) as env:
        env.reset()
        bad = np.zeros((2, 4, 2), np.float32)
        bad[1, 2, 0] = np.nan
        with pytest.raises(errors.InvalidArgument):
            env.step(bad)
        with pytest.raises(errors.InvalidArgument, match=r"expected \[A=2, U=4, act_dim=2\]"):
            env.step(np.zeros((2, 4, 3), np.float32))
        assert env.step(np.zeros((2, 4, 2), np.float32)).active.all()


def _map(connection, num_arenas=2):
    session = connection.call(
        "CreateSession",
        uav_env_pb2.CreateSessionRequest(
            preset="paper-crossing",
            num_arenas=num_arenas,
            autoreset_mode=spec_pb2.AUTORESET_MODE_SAME_STEP,
            agent_done_mode=spec_pb2.AGENT_DONE_MODE_WAIT,
        ),
    ).session_id
    response = connection.call(
        "MapSharedMemory", uav_env_pb2.MapSharedMemoryRequest(session_id=session)
    )
    return session, response


def test_a_file_that_is_not_this_hosts_is_not_used(connection):
    session, response = _map(connection)
    try:
        shm = SharedMemory.open(response)
        assert shm is not None and shm.views["observations"].shape[0] == 2
        shm.close()
        other = uav_env_pb2.MapSharedMemoryResponse()
        other.CopyFrom(response)
        other.token = bytes(16)
        assert SharedMemory.open(other) is None, "another token: another host's file"
        other.CopyFrom(response)
        other.path = response.path + "-elsewhere"
        assert SharedMemory.open(other) is None, "no such file here"
        other.CopyFrom(response)
        other.observations.offset = response.size_bytes
        with pytest.raises(ValueError, match="observations"):
            SharedMemory.open(other)
    finally:
        connection.close_session(session)
    assert not _holds(response.path, response.token), "closing the session closes the file"


def _holds(path: str, token: bytes) -> bool:
    """Whether `path` opens here as the file of `token` (a closed descriptor's number may
    already name another file of the server)."""
    try:
        with open(path, "rb") as f:
            return f.read(16) == token
    except OSError:
        return False


def test_the_file_loses_its_name_at_the_first_shared_step(connection):
    session, response = _map(connection, num_arenas=1)
    try:
        # No name in a directory, and a size nobody can change (a truncated file used to
        # crash the server at its next access).
        assert response.path.startswith("/proc/")
        fd = os.open(response.path, os.O_RDWR)
        try:
            with pytest.raises(PermissionError):
                os.ftruncate(fd, 0)
        finally:
            os.close(fd)
        connection.call("Reset", uav_env_pb2.ResetRequest(session_id=session))
        r = connection.call("Step", uav_env_pb2.StepRequest(session_id=session, shared_memory=True))
        assert r.shared_memory and not r.HasField("observations") and r.step_index == 1
        assert not _holds(response.path, response.token)
    finally:
        connection.close_session(session)


def test_only_loopback_addresses_try_shared_memory():
    from uav_env.transport import is_loopback

    for local in ("localhost:50051", "127.0.0.1:1", "127.3.4.5:9", "[::1]:50051", "LOCALHOST:2"):
        assert is_loopback(local), local
    for remote in ("10.0.0.7:50051", "uav-env:50051", "[2001:db8::1]:1", "example.org:443"):
        assert not is_loopback(remote), remote


def test_a_server_that_cannot_map_leaves_in_message_tensors(address, monkeypatch):
    from uav_env.connection import Connection

    call = Connection.call

    def refusing(self, method, request, **kw):
        if method == "MapSharedMemory":
            raise errors.ResourceExhausted(message="shared memory: no space for /dev/shm/x")
        return call(self, method, request, **kw)

    monkeypatch.setattr(Connection, "call", refusing)
    with uav_env.VectorClient(address, num_arenas=2) as env:
        assert env.shared_memory_servers == []
        env.reset()
        assert env.step(np.zeros((2, 4, 2), np.float32)).active.all()


def test_the_doorbell_steps_answers_errors_and_loses_its_name_once_connected(connection):
    from uav_env.shm import Doorbell

    session, _ = _map(connection, num_arenas=1)
    try:
        response = connection.call(
            "MapSharedMemory",
            uav_env_pb2.MapSharedMemoryRequest(session_id=session, doorbell=True),
        )
        # An abstract socket: no file to squat or leave behind.
        assert response.doorbell_path.startswith("@uav-env-")
        assert not os.path.exists(response.doorbell_path)
        shm = SharedMemory.open(response)
        bell = Doorbell(response.doorbell_path, timeout=10)
        bell.send()  # before Reset: the Step's own error comes back on the socket
        with pytest.raises(errors.FailedPrecondition, match="Reset"):
            bell.receive()
        # The server accepted before it answered, and frees the name when it accepts.
        with pytest.raises(ConnectionRefusedError):
            Doorbell(response.doorbell_path, timeout=10)
        connection.call("Reset", uav_env_pb2.ResetRequest(session_id=session))
        for k in (1, 2):
            bell.send()
            r = bell.receive()
            assert r.shared_memory and r.step_index == k
        assert shm.read("active").all()
        bell.close()
        shm.close()
    finally:
        connection.close_session(session)
