"""Stable-Baselines3: `UavVecEnv` semantics, per-slot access, wrappers, checker and PPO."""

from __future__ import annotations

import numpy as np
import pytest

pytest.importorskip("stable_baselines3")

from stable_baselines3 import PPO
from stable_baselines3.common.env_checker import check_env
from stable_baselines3.common.vec_env import VecCheckNan, VecMonitor

from uav_env.gym import UavEnv
from uav_env.sb3 import UavVecEnv

from .conftest import SHORT_EPISODES


def test_sb3_check_env_on_the_gymnasium_env(address):
    env = UavEnv(address)
    try:
        check_env(env, warn=True)
    finally:
        env.close()


def test_same_step_autoreset_with_terminal_observation(address):
    env = UavVecEnv(address, num_arenas=2, config=SHORT_EPISODES, seed=3)
    try:
        env.reset()
        hover = np.zeros((8, 2), np.float32)
        for _ in range(3):
            previous, _, dones, infos = env.step(hover)
            assert not dones.any() and infos == [{"safety_override": False}] * 8
        obs, rewards, dones, infos = env.step(hover)
        assert dones.all() and rewards.dtype == np.float32
        for i, info in enumerate(infos):
            np.testing.assert_array_equal(info["terminal_observation"], previous[i])
            assert info["TimeLimit.truncated"] is True
            assert info["metrics"]["length"] == 4
        assert not np.array_equal(obs, previous)  # already the next episode's first observations
    finally:
        env.close()


def test_get_set_attr_env_method_and_seed(address):
    env = UavVecEnv(address, num_arenas=2, seed=0, render_mode="rgb_array", render_width=64)
    try:
        assert env.num_envs == 8
        assert env.get_attr("arena") == [0, 0, 0, 0, 1, 1, 1, 1]
        assert env.get_attr("uav", indices=[1, 6]) == [1, 2]
        assert env.get_attr("render_mode") == ["rgb_array"] * 8
        env.set_attr("learning_rate_scale", 0.5, indices=[2])
        assert env.get_attr("learning_rate_scale", indices=2) == [0.5]
        assert not env.has_attr("nonexistent")
        assert env.env_is_wrapped(VecMonitor) == [False] * 8
        assert env.seed(100) == list(range(100, 108))
        first = env.reset()
        frames = env.env_method("render", indices=[0, 4])  # (arenas are drawn once reset)
        assert all(f.shape == (64, 64, 3) for f in frames)
        env.step(np.zeros((8, 2), np.float32))
        env.seed(100)
        np.testing.assert_array_equal(env.reset(), first)
        assert env.render().ndim == 3
    finally:
        env.close()


def test_ppo_learns_under_vec_monitor_and_vec_check_nan(address):
    venv = UavVecEnv(address, num_arenas=2, config={"max_steps": 20}, seed=0)
    env = VecCheckNan(VecMonitor(venv), raise_exception=True)
    try:
        model = PPO("MlpPolicy", env, n_steps=32, batch_size=64, n_epochs=2, seed=0, verbose=0)
        model.learn(total_timesteps=256)
        assert model.num_timesteps >= 256
        assert len(model.ep_info_buffer) > 0  # VecMonitor saw episodes end
        actions, _ = model.predict(env.reset(), deterministic=True)
        assert actions.shape == (8, 2)
    finally:
        env.close()


def test_step_async_overlaps_two_envs_and_matches_step(address):
    rng = np.random.default_rng(4)
    actions = rng.uniform(-1, 1, (12, 8, 2)).astype(np.float32)
    kw = dict(num_arenas=2, config=SHORT_EPISODES, seed=6)
    with_step, split = UavVecEnv(address, **kw), [UavVecEnv(address, **kw) for _ in range(2)]
    try:
        with_step.reset(), [e.reset() for e in split]
        for a in actions:
            expected = with_step.step(a)
            for e in split:  # both in flight at once
                e.step_async(a)
            for e in split:
                got = e.step_wait()
                for x, y in zip(expected[:3], got[:3], strict=True):
                    np.testing.assert_array_equal(x, y)
                assert [i.keys() for i in expected[3]] == [i.keys() for i in got[3]]
        with pytest.raises(RuntimeError, match="without step_async"):
            split[0].step_wait()
    finally:
        with_step.close(), [e.close() for e in split]
