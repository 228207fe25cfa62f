"""Spaces and the observation layout come from the spec, identically in every adapter."""

from __future__ import annotations

import numpy as np
import pytest

import uav_env
from uav_env.spaces import ObservationLayout, action_space, batched_box, observation_space


@pytest.mark.parametrize("preset", ["paper-crossing", "swarm-16", "city-3d"])
def test_spaces_match_the_spec(address, preset):
    with uav_env.VectorClient(address, preset=preset, num_arenas=2) as env:
        spec = env.spec
        obs_box, act_box = observation_space(spec), action_space(spec)
        assert obs_box.shape == (spec.obs_dim,) and obs_box.dtype == np.float32
        assert act_box.shape == (spec.act_dim,) and act_box.dtype == np.float32
        np.testing.assert_array_equal(obs_box.low, np.float32(spec.obs_low))
        np.testing.assert_array_equal(obs_box.high, np.float32(spec.obs_high))
        np.testing.assert_array_equal(act_box.low, np.float32(spec.action_low))
        np.testing.assert_array_equal(act_box.high, np.float32(spec.action_high))
        assert env.observation_space == obs_box and env.action_space == act_box
        obs, _ = env.reset()
        for _ in range(5):
            for row in obs.reshape(-1, spec.obs_dim):
                assert row in obs_box
            actions = np.stack([act_box.sample() for _ in range(2 * spec.uavs_per_arena)])
            obs = env.step(actions.reshape(2, spec.uavs_per_arena, -1)).obs


def test_layout_by_name(address):
    with uav_env.VectorClient(address) as env:
        layout = env.layout
        spec = env.spec
        assert layout.names == tuple(s.name for s in spec.obs_layout)
        assert "lidar" in layout and "target_direction" in layout
        lidar = layout.segment("lidar")
        assert lidar.length == spec.lidar.num_rays == 64
        obs, _ = env.reset()
        np.testing.assert_array_equal(obs[..., layout["lidar"]], obs[..., lidar.offset :])
        np.testing.assert_array_equal(lidar.low, np.float32(spec.obs_low)[layout["lidar"]])
        parts = layout.split(obs)
        assert sum(p.shape[-1] for p in parts.values()) == spec.obs_dim
        with pytest.raises(KeyError, match="known"):
            layout.segment("sonar")


def test_layout_rejects_gaps(address):
    with uav_env.VectorClient(address) as env:
        spec = type(env.spec)()
        spec.CopyFrom(env.spec)
    del spec.obs_layout[0]
    with pytest.raises(ValueError, match="starts at"):
        ObservationLayout(spec)


def test_batched_box():
    from gymnasium import spaces

    box = spaces.Box(low=np.array([-1, 0], np.float32), high=np.array([1, 2], np.float32))
    batched = batched_box(box, 3, 4)
    assert batched.shape == (3, 4, 2)
    np.testing.assert_array_equal(batched.low[2, 3], box.low)


def spec_spaces(address):
    with uav_env.VectorClient(address, num_arenas=2) as core:
        return core.observation_space, core.action_space


def test_gym_adapters_share_the_spec_spaces(address):
    from uav_env.gym import UavEnv, UavVectorEnv

    obs_box, act_box = spec_spaces(address)
    gym_env = UavEnv(address)
    vector_env = UavVectorEnv(address, num_arenas=2)
    try:
        assert gym_env.observation_space == obs_box and gym_env.action_space == act_box
        assert vector_env.single_observation_space == obs_box
        assert vector_env.single_action_space == act_box
        assert vector_env.observation_space.shape == (8, obs_box.shape[0])
        assert vector_env.action_space.shape == (8, act_box.shape[0])
    finally:
        gym_env.close()
        vector_env.close()


def test_the_pettingzoo_adapter_shares_the_spec_spaces(address):
    pytest.importorskip("pettingzoo")
    from uav_env.pettingzoo import UavParallelEnv

    obs_box, act_box = spec_spaces(address)
    parallel_env = UavParallelEnv(address)
    try:
        for agent in parallel_env.possible_agents:
            assert parallel_env.observation_space(agent) == obs_box
            assert parallel_env.action_space(agent) == act_box
    finally:
        parallel_env.close()
