"""One batch over three server processes reproduces one server byte for byte, whether the
servers are given as a list or found through a `dns:///name:port` target."""

from __future__ import annotations

import socket

import numpy as np
import pytest

import uav_env
from uav_env.connection import resolve

from .conftest import random_actions

ARENAS = 7
SEED = 2024


def _run(address, steps: int = 60, **kw) -> list[bytes]:
    """Reset + `steps` steps of fixed random actions; every output as bytes, in order."""
    out: list[bytes] = []
    with uav_env.VectorClient(
        address, preset="dynamic", num_arenas=ARENAS, seed=SEED, config={"max_steps": 25}, **kw
    ) as env:
        obs, active = env.reset()
        out += [obs.tobytes(), active.tobytes()]
        actions = random_actions(steps, (ARENAS, env.uavs_per_arena, env.act_dim), seed=3)
        ends = 0
        for a in actions:
            r = env.step(a)
            out += [
                r.obs.tobytes(),
                r.reward.tobytes(),
                r.terminated.tobytes(),
                r.truncated.tobytes(),
                r.active.tobytes(),
                r.episode_start.tobytes(),
                r.arena_done.tobytes(),
            ]
            for e in r.episode_ends:
                out += [f"{e.arena}/{e.uav}".encode(), e.final_observation.tobytes()]
            ends += len(r.episode_ends)
        assert ends > 0, "no episode ended: the comparison would miss episode ends"
    return out


@pytest.fixture(scope="module")
def three_servers(server_binary):
    servers = [uav_env.LocalServer(server_binary) for _ in range(3)]
    yield servers
    for s in servers:
        s.close()


@pytest.fixture(scope="module")
def single_run(address) -> list[bytes]:
    return _run(address)


def test_three_servers_match_one(three_servers, single_run):
    spread = _run([s.address for s in three_servers])
    assert len(spread) == len(single_run)
    for i, (a, b) in enumerate(zip(single_run, spread, strict=True)):
        assert a == b, f"output {i} differs"


def test_three_servers_streaming_match_one(three_servers, single_run):
    spread = _run([s.address for s in three_servers], stream=True)
    assert spread == single_run


def test_arenas_are_sharded_in_server_order(three_servers):
    addresses = [s.address for s in three_servers]
    with uav_env.VectorClient(addresses, num_arenas=ARENAS, seed=SEED) as env:
        assert [c.address for c in env.connections] == addresses
        assert env.arena_offsets == [0, 3, 5]
        assert env.spec.num_arenas == ARENAS
        for c, sid in zip(env.connections, env.session_ids, strict=True):
            assert len(c.list_sessions()) >= 1, sid


def _free_port(hosts: list[str]) -> int:
    """A port free on every one of `hosts` right now."""
    for _ in range(50):
        with socket.socket() as s:
            s.bind((hosts[0], 0))
            port = s.getsockname()[1]
        try:
            for h in hosts[1:]:
                with socket.socket() as t:
                    t.bind((h, port))
        except OSError:
            continue
        return port
    pytest.skip("no port free on every loopback address")


@pytest.fixture
def named_servers(server_binary, monkeypatch):
    """Three servers on one port of 127.0.0.2-4, and the name `uav-env.test` resolving to them,
    as a headless Service resolves to its pods."""
    hosts = ["127.0.0.4", "127.0.0.2", "127.0.0.3"]
    try:
        port = _free_port(hosts)
    except OSError as e:
        pytest.skip(f"cannot bind extra loopback addresses here: {e}")
    servers = [
        uav_env.LocalServer(server_binary, args=["--host", h, "--port", str(port)]) for h in hosts
    ]
    real = socket.getaddrinfo

    def fake(host, port_, *args, **kwargs):
        if host == "uav-env.test":
            return [
                (socket.AF_INET, socket.SOCK_STREAM, 6, "", (h, int(port_)))
                for h in [*hosts, hosts[0]]
            ]
        return real(host, port_, *args, **kwargs)

    monkeypatch.setattr(socket, "getaddrinfo", fake)
    yield port, servers
    for s in servers:
        s.close()


def test_dns_target_resolves_to_every_server(named_servers, single_run):
    port, servers = named_servers
    target = f"dns:///uav-env.test:{port}"
    expected = [f"127.0.0.{i}:{port}" for i in (2, 3, 4)]
    assert resolve(target) == expected  # sorted, duplicates dropped
    assert [s.address for s in sorted(servers, key=lambda s: s.address)] == expected
    assert _run(target) == single_run
    connections = uav_env.connect_all(target)
    try:
        assert [c.address for c in connections] == expected
        assert all(c.server_info().server_version for c in connections)
    finally:
        for c in connections:
            c.close()


def test_resolve_and_connect_reject_bad_targets():
    assert resolve("10.1.2.3:50051") == ["10.1.2.3:50051"]
    assert resolve("dns:///127.0.0.1:7") == ["127.0.0.1:7"]
    for bad in ["dns://resolver.invalid/x:1", "dns:///x", "dns:///x:port", "dns:///:1"]:
        with pytest.raises(ValueError):
            resolve(bad)
    with pytest.raises(ValueError, match="connect_all"):
        uav_env.connect("dns:///127.0.0.1:7")


def test_unresolvable_names_are_unavailable():
    with pytest.raises(uav_env.ServerUnavailable):
        resolve("dns:///no-such-host.invalid:50051")


def test_observations_are_arrays_not_copies(three_servers):
    with uav_env.VectorClient([s.address for s in three_servers], num_arenas=4) as env:
        obs, _ = env.reset()
        assert isinstance(obs, np.ndarray) and not obs.flags.writeable
