"""The opt-in global state (``observation.global_state``): off by default, recomputed here from
GetArenaState on every transport (unary, StepStream, shared-memory doorbell) after resets,
steps and autoresets, never in the agent view, and in the PettingZoo and TorchRL adapters."""

from __future__ import annotations

import numpy as np
import pytest

from uav_env import errors
from uav_env._proto import uav_env_pb2
from uav_env.agents import create_shared_session
from uav_env.connection import connect
from uav_env.vector import VectorClient

ON = {"observation": {"global_state": True}}


def _vec(v, d: int) -> np.ndarray:
    return np.array([v.x, v.y, v.z][:d])


def _half_size(ob) -> np.ndarray:
    kind = ob.WhichOneof("shape")
    if kind == "box":
        return _vec(ob.box.half_extents_m, 3)
    if kind == "cylinder":
        r = ob.cylinder.radius_m
        return np.array([r, r, ob.cylinder.half_height_m])
    r = ob.sphere.radius_m
    return np.array([r, r, r])


def expected_state(client: VectorClient, arena: int) -> np.ndarray:
    """Arena `arena`'s global state recomputed from GetArenaState and the spec, in float64
    and then float32, as the proto documents it."""
    spec = client.spec
    d = spec.act_dim
    size = _vec(spec.world_size_m, d)
    half = size / 2
    speed = spec.cruise_speed_mps
    s = client.arena_state(arena)

    def place(p):
        return np.clip((_vec(p, d) - half) / half, -1, 1)

    def moving(v):
        return np.clip(_vec(v, d) / speed, -1, 1)

    parts = []
    for u in s.uavs:
        parts += [place(u.position), moving(u.velocity), place(u.target), [float(u.active)]]
    for ob in s.obstacles:
        parts += [place(ob.position), moving(ob.velocity), np.clip(_half_size(ob)[:d] / half, 0, 1)]
    return np.concatenate(parts).astype(np.float32)


def test_off_by_default_no_state_dim_and_no_states_bytes(address):
    with VectorClient(address, num_arenas=2) as client:
        assert client.state_dim == 0 and client.spec.state_dim == 0
        assert len(client.state_layout) == 0 and client.state_space is None
        client.reset()
        assert client.states is None
        r = client.step(np.zeros((2, 4, 2), np.float32))
        assert r.states is None
    with connect(address) as connection:
        created = connection.call(
            "CreateSession", uav_env_pb2.CreateSessionRequest(preset="paper-crossing", **_modes())
        )
        sid = created.session_id
        reset = connection.call("Reset", uav_env_pb2.ResetRequest(session_id=sid))
        assert not reset.HasField("states")
        actions = uav_env_pb2.StepRequest(session_id=sid)
        actions.actions.CopyFrom(_zeros(4))
        step = connection.call("Step", actions)
        assert not step.HasField("states")
        assert "states" not in [f.name for f, _ in step.ListFields()]
        connection.close_session(sid)


def _modes():
    from uav_env._proto import spec_pb2

    return {
        "num_arenas": 1,
        "autoreset_mode": spec_pb2.AUTORESET_MODE_SAME_STEP,
        "agent_done_mode": spec_pb2.AGENT_DONE_MODE_WAIT,
    }


def _zeros(u: int):
    from uav_env import tensors

    return tensors.encode(np.zeros((1, u, 2), np.float32))


@pytest.mark.parametrize("preset", ["paper-crossing", "dynamic"])
@pytest.mark.parametrize("transport", ["unary", "stream", "doorbell"])
def test_states_match_the_arena_state_after_resets_steps_and_autoresets(address, preset, transport):
    options = {
        "unary": {"shared_memory": False},
        "stream": {"shared_memory": False, "stream": True},
        "doorbell": {},
    }[transport]
    config = {**ON, "max_steps": 12}
    arenas = 3
    with VectorClient(
        address, preset=preset, config=config, num_arenas=arenas, seed=5, **options
    ) as client:
        assert client.transports[0] == transport
        layout = client.state_layout
        u, d = client.uavs_per_arena, client.act_dim
        client.reset()
        n = len(client.arena_state(0).obstacles)
        assert client.state_dim == u * (3 * d + 1) + n * 3 * d
        assert layout.names[0] == "uav[0]/position" and layout.names[-1].endswith("half_size")
        assert client.state_space.shape == (client.state_dim,)
        for a in range(arenas):
            np.testing.assert_allclose(client.states[a], expected_state(client, a), atol=1e-6)
        rng = np.random.default_rng(1)
        restarts = 0
        moved = False
        first = np.array(client.states)
        for _ in range(16):
            actions = rng.uniform(-1, 1, (arenas, u, d)).astype(np.float32)
            r = client.step(actions)
            restarts += int(r.episode_start.all(axis=1).sum())
            assert r.states.shape == (arenas, client.state_dim)
            np.testing.assert_array_equal(r.states, client.states)
            for a in range(arenas):
                np.testing.assert_allclose(r.states[a], expected_state(client, a), atol=1e-6)
            assert client.state_space.contains(np.array(r.states[0]))
            moved |= not np.array_equal(first, r.states)
        assert restarts >= arenas, "max_steps 12 over 16 steps: every arena autoreset once"
        assert moved
        if preset == "dynamic":
            seg = layout.segment(f"obstacle[{n - 1}]/velocity")
            assert np.abs(client.states[:, seg.slice]).max() > 0, "moving obstacles move"


def test_bad_global_state_config_names_the_field(address):
    with pytest.raises(errors.InvalidArgument, match=r"observation\.global_state"):
        VectorClient(address, config={"observation": {"global_state": "yes"}})


def test_the_agent_view_never_carries_the_global_state(address):
    with connect(address) as connection:
        sid, spec = create_shared_session(connection, overrides=ON)
        assert spec.state_dim > 0 and len(spec.state_layout) > 0
        attached = connection.call(
            "AttachAgent", uav_env_pb2.AttachAgentRequest(session_id=sid, uav=0)
        )
        assert attached.spec.state_dim == 0 and len(attached.spec.state_layout) == 0
        names = {f.name for f in uav_env_pb2.AgentStepResponse.DESCRIPTOR.fields}
        names |= {f.name for f in uav_env_pb2.AgentResetResponse.DESCRIPTOR.fields}
        assert not any("state" in name for name in names)
        connection.close_session(sid)


def test_pettingzoo_state_is_the_server_state_when_on_and_observations_when_off(address):
    pytest.importorskip("pettingzoo")
    from uav_env.pettingzoo import UavParallelEnv

    env = UavParallelEnv(address, config=ON, seed=3)
    try:
        env.reset(seed=3)
        assert env.state_space.shape == (env.client.state_dim,)
        np.testing.assert_array_equal(env.state(), expected_state(env.client, 0))
        env.step({a: np.ones(2, np.float32) for a in env.agents})
        state = env.state()
        np.testing.assert_allclose(state, expected_state(env.client, 0), atol=1e-6)
        assert env.state_space.contains(state)
        assert "uav[3]/target" in env.state_layout
    finally:
        env.close()
    env = UavParallelEnv(address, seed=3)
    try:
        obs, _ = env.reset(seed=3)
        u, o = env.client.uavs_per_arena, env.client.obs_dim
        assert env.state_space.shape == (u * o,)
        np.testing.assert_array_equal(env.state(), np.concatenate([obs[a] for a in env.agents]))
    finally:
        env.close()


def test_torchrl_puts_the_arena_state_beside_each_agent(address):
    pytest.importorskip("torchrl")
    from uav_env.torchrl import UavTorchRLEnv

    env = UavTorchRLEnv(address, num_arenas=2, config={**ON, "max_steps": 5}, seed=1)
    try:
        s = env.client.state_dim
        assert env.observation_spec["uav", "state"].shape == (2, 4, s)
        td = env.rollout(7, break_when_any_done=False)
        state, nxt = td["uav", "state"], td["next", "uav", "state"]
        assert state.shape == nxt.shape == (2, 7, 4, s)
        assert (state == state[:, :, :1]).all(), "one row per arena, for every UAV"
        np.testing.assert_array_equal(state[:, 1:].numpy(), nxt[:, :-1].numpy())
        np.testing.assert_array_equal(nxt[:, -1, 0].numpy(), env.client.states)
        assert not (nxt[:, 0] == nxt[:, -1]).all()
    finally:
        env.close()
    env = UavTorchRLEnv(address, num_arenas=2)
    try:
        assert ("uav", "state") not in env.observation_spec.keys(True)
        assert ("uav", "state") not in env.reset().keys(True)
    finally:
        env.close()
