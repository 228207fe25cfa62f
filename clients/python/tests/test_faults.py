"""Faults: a server killed with SIGKILL mid-run, failover across servers, graceful shutdown."""

from __future__ import annotations

import os
import signal
import threading
import time

import numpy as np
import pytest

import uav_env
from uav_env import VectorClient
from uav_env.errors import ServerUnavailable

from .conftest import random_actions

#: Generous bound on how long after its deadline a failing call may take to raise (CI noise).
SLACK_S = 5.0
#: (stream, doorbell): unary Step, StepStream, and the shared-memory doorbell.
PATHS = [(False, False), (True, False), (False, True)]


def _kill(server: uav_env.LocalServer) -> None:
    assert server.pid is not None
    os.kill(server.pid, signal.SIGKILL)
    deadline = time.monotonic() + 10
    while server.running and time.monotonic() < deadline:
        time.sleep(0.01)
    assert not server.running


@pytest.mark.parametrize(("stream", "doorbell"), PATHS, ids=["unary", "stream", "doorbell"])
def test_a_killed_server_raises_server_unavailable_within_the_deadline(
    server_binary, stream, doorbell
):
    timeout = 3.0
    with uav_env.LocalServer(server_binary) as s:
        env = VectorClient(
            s.address, num_arenas=4, seed=1, stream=stream, doorbell=doorbell, timeout=timeout
        )
        env.reset()
        actions = random_actions(3, (4, env.uavs_per_arena, env.act_dim))
        env.step(actions[0])
        _kill(s)
        started = time.monotonic()
        with pytest.raises(ServerUnavailable) as info:
            env.step(actions[1])
        elapsed = time.monotonic() - started
        assert elapsed < timeout + SLACK_S, f"raised after {elapsed:.1f} s"
        assert info.value.code.name == "UNAVAILABLE"
        # Closing a client whose server is gone neither hangs nor raises.
        started = time.monotonic()
        env.close()
        assert time.monotonic() - started < timeout + SLACK_S


@pytest.mark.parametrize(("stream", "doorbell"), PATHS, ids=["unary", "stream", "doorbell"])
def test_failover_recreates_the_lost_arenas_on_the_remaining_servers(
    server_binary, stream, doorbell
):
    seed, arenas = 40, 6
    with (
        uav_env.LocalServer(server_binary) as a,
        uav_env.LocalServer(server_binary) as b,
        uav_env.LocalServer(server_binary) as c,
    ):
        env = VectorClient(
            [a.address, b.address, c.address],
            num_arenas=arenas,
            seed=seed,
            autoreset="same_step",
            done_mode="respawn",
            stream=stream,
            doorbell=doorbell,
            failover=True,
            timeout=5.0,
        )
        with env:
            u, d = env.uavs_per_arena, env.act_dim
            actions = random_actions(8, (arenas, u, d), seed=3)
            obs, _ = env.reset()
            for k in range(4):
                r = env.step(actions[k])
                before = np.array(r.obs)
            _kill(b)  # held arenas 2 and 3
            r = env.step(actions[4])

            # Arenas 2 and 3 start over on the servers left, seeded as they were at creation:
            # their observations are those of a fresh batch's first reset.
            with VectorClient(a.address, num_arenas=arenas, seed=seed) as fresh:
                first, _ = fresh.reset()
            np.testing.assert_array_equal(r.obs[2:4], first[2:4])
            assert r.episode_start[2:4].all() and r.truncated[2:4].all()
            assert not r.terminated[2:4].any() and (r.reward[2:4] == 0).all()
            lost = [e for e in r.episode_ends if e.lost]
            assert sorted((e.arena, e.uav) for e in lost) == [
                (arena, uav) for arena in (2, 3) for uav in range(u)
            ]
            for e in lost:
                assert e.truncated and not e.terminated and e.metrics is None
                np.testing.assert_array_equal(e.final_observation, before[e.arena, e.uav])
            # The other arenas stepped as if nothing happened.
            assert not r.episode_start[[0, 1, 4, 5]].any()

            assert len(env.failovers) == 1
            record = env.failovers[0]
            assert record.address == b.address and record.arenas == range(2, 4)
            assert set(record.to) <= {a.address, c.address}
            assert b.address not in {conn.address for conn in env.connections}

            # The batch keeps stepping, and resets, with every arena in place.
            for k in range(5, 8):
                r = env.step(actions[k])
                assert r.obs.shape == (arenas, u, env.obs_dim)
                assert not any(e.lost for e in r.episode_ends)
            obs, _ = env.reset(seeds=seed)
            np.testing.assert_array_equal(obs, first)


def test_without_failover_or_servers_left_the_loss_is_raised(server_binary):
    with uav_env.LocalServer(server_binary) as a, uav_env.LocalServer(server_binary) as b:
        plain = VectorClient([a.address, b.address], num_arenas=2, timeout=3.0)
        keen = VectorClient([a.address, b.address], num_arenas=2, timeout=3.0, failover=True)
        for env in (plain, keen):
            env.reset()
        shape = (2, plain.uavs_per_arena, plain.act_dim)
        _kill(b)
        with pytest.raises(ServerUnavailable):
            plain.step(np.zeros(shape, np.float32))
        keen.step(np.zeros(shape, np.float32))  # fails over to a
        _kill(a)
        with pytest.raises(ServerUnavailable, match="no server is left"):
            keen.step(np.zeros(shape, np.float32))
        plain.close()
        keen.close()


def test_graceful_shutdown_drains_in_flight_steps(server_binary):
    """SIGTERM while steps of a large batch are in flight: each one completes (or the next
    call is refused as UNAVAILABLE); none is cut off half-way or hangs."""
    with uav_env.LocalServer(server_binary) as s:
        env = VectorClient(s.address, num_arenas=256, seed=0, timeout=10.0)
        env.reset()
        actions = random_actions(1, (256, env.uavs_per_arena, env.act_dim))[0]
        completed, errors = [], []

        def stepper() -> None:
            try:
                while True:
                    completed.append(env.step(actions))
            except ServerUnavailable as e:
                errors.append(e)

        t = threading.Thread(target=stepper)
        t.start()
        while len(completed) < 3:
            time.sleep(0.005)
        assert s.pid is not None
        os.kill(s.pid, signal.SIGTERM)
        t.join(timeout=20)
        assert not t.is_alive(), "a step hung through shutdown"
        assert s._process is not None and s._process.wait(timeout=20) == 0
        assert len(errors) == 1
        assert all(r.obs.shape[0] == 256 for r in completed)
        env.close()
