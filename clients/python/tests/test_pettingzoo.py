"""PettingZoo: `UavParallelEnv` passes the official parallel API test."""

from __future__ import annotations

import numpy as np
import pytest

pytest.importorskip("pettingzoo")

from pettingzoo.test import parallel_api_test

from uav_env.pettingzoo import UavParallelEnv


def test_parallel_api_test_passes(address):
    env = UavParallelEnv(address, render_mode="rgb_array")
    try:
        parallel_api_test(env, num_cycles=400)  # longer than an episode: covers its end
    finally:
        env.close()


def test_agents_leave_when_done_and_episode_ends_empty(address):
    env = UavParallelEnv(address, config={"max_steps": 5}, seed=2)
    try:
        env.reset(seed=7)
        assert env.agents == env.possible_agents == ["uav_0", "uav_1", "uav_2", "uav_3"]
        assert env.state().shape == env.state_space.shape
        for _ in range(5):
            _, _, _, truncs, infos = env.step({a: np.zeros(2, np.float32) for a in env.agents})
        assert all(truncs.values()) and env.agents == []
        assert all("metrics" in infos[a] for a in env.possible_agents)
        with pytest.raises(ValueError, match="no action"):
            env.reset()
            env.step({})
    finally:
        env.close()


def test_render(address):
    env = UavParallelEnv(address, render_mode="rgb_array", render_width=200)
    try:
        env.reset(seed=0)
        frame = env.render()
        assert frame.shape == (200, 200, 3) and frame.dtype == np.uint8
    finally:
        env.close()
