"""Gymnasium: `UavEnv` passes the official checker; `UavVectorEnv` follows each autoreset mode."""

from __future__ import annotations

import gymnasium
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env
from gymnasium.vector import AutoresetMode

from uav_env import errors
from uav_env.gym import ENV_ID, UavEnv, UavVectorEnv

from .conftest import SHORT_EPISODES


# Alternative render modes are checked through gymnasium.make in the next test.
@pytest.mark.filterwarnings("ignore:.*not having a spec")
def test_uav_env_passes_gymnasium_check_env(address):
    env = UavEnv(address, render_mode="rgb_array")
    try:
        check_env(env)
    finally:
        env.close()


def test_registered_env_passes_check_env_with_render_modes(address):
    env = gymnasium.make(ENV_ID, address=address, render_mode="rgb_array")
    try:
        check_env(env.unwrapped)
        env.reset(seed=0)
        frame = env.render()
        assert frame.dtype == np.uint8 and frame.ndim == 3
    finally:
        env.close()


def test_uav_env_episode_and_errors(address):
    env = UavEnv(address, config=SHORT_EPISODES, seed=1)
    try:
        env.reset(seed=3)
        for _ in range(3):
            *_, terminated, truncated, info = env.step(np.zeros(2, np.float32))
            assert not (terminated or truncated) and info == {"safety_override": False}
        *_, terminated, truncated, info = env.step(np.zeros(2, np.float32))
        assert truncated and not terminated and info["metrics"]["length"] == 4
        with pytest.raises(errors.FailedPrecondition):
            env.step(np.zeros(2, np.float32))
        with pytest.raises(errors.InvalidArgument, match=r"expected \(2,\)"):
            env.reset()
            env.step(np.zeros(3, np.float32))
    finally:
        env.close()


def test_uav_env_refuses_multi_uav_scenarios(address):
    with pytest.raises(ValueError, match="one-UAV"):
        UavEnv(address, config={"uav": {"count": 4}})


def vector_env(address, mode, **kwargs):
    return UavVectorEnv(
        address, num_arenas=2, config=SHORT_EPISODES, seed=5, autoreset_mode=mode, **kwargs
    )


HOVER = np.zeros((8, 2), np.float32)


def test_vector_env_metadata_and_spaces(address):
    env = vector_env(address, AutoresetMode.SAME_STEP)
    try:
        assert env.metadata["autoreset_mode"] == AutoresetMode.SAME_STEP
        assert env.num_envs == 8
        obs, infos = env.reset(seed=1)
        assert obs.shape == env.observation_space.shape and obs in env.observation_space
        assert obs.flags.writeable
        assert infos["active"].all()
    finally:
        env.close()


def test_vector_env_next_step(address):
    env = vector_env(address, AutoresetMode.NEXT_STEP)
    try:
        env.reset(seed=1)
        for _ in range(3):
            _, _, term, trunc, _ = env.step(HOVER)
            assert not term.any() and not trunc.any()
        final, _, term, trunc, infos = env.step(HOVER)
        assert trunc.all() and not term.any()
        assert "final_obs" not in infos and infos["_metrics"].all()
        obs, rewards, term, trunc, infos = env.step(HOVER)  # the reset step
        assert (rewards == 0).all() and not term.any() and not trunc.any()
        assert not infos["active"].any()
        assert not np.array_equal(obs, final)
        _, _, _, _, infos = env.step(HOVER)
        assert infos["active"].all()
    finally:
        env.close()


def test_vector_env_same_step(address):
    env = vector_env(address, AutoresetMode.SAME_STEP)
    try:
        env.reset(seed=1)
        for _ in range(3):
            previous, *_ = env.step(HOVER)
        obs, _, _, trunc, infos = env.step(HOVER)
        assert trunc.all() and infos["_final_obs"].all() and infos["_final_info"].all()
        for slot in range(8):
            np.testing.assert_array_equal(infos["final_obs"][slot], previous[slot])
        assert infos["final_info"]["metrics"]["length"].tolist() == [4] * 8
        assert not np.array_equal(obs, previous)
        _, _, _, _, infos = env.step(HOVER)
        assert infos["active"].all() and "final_obs" not in infos
    finally:
        env.close()


def test_vector_env_disabled(address):
    env = vector_env(address, AutoresetMode.DISABLED)
    try:
        env.reset(seed=1)
        for _ in range(3):
            env.step(HOVER)
        _, _, _, trunc, infos = env.step(HOVER)
        assert trunc.all() and infos["arena_done"].all()
        with pytest.raises(errors.FailedPrecondition):
            env.step(HOVER)
        mask = np.zeros(8, bool)
        mask[:4] = True  # arena 0 only
        env.reset(options={"reset_mask": mask})
        with pytest.raises(errors.FailedPrecondition):
            env.step(HOVER)
        env.reset(options={"reset_mask": ~mask})
        _, _, _, trunc, infos = env.step(HOVER)
        assert infos["active"].all() and not trunc.any()
    finally:
        env.close()


def test_vector_env_renders_one_frame_per_arena(address):
    env = vector_env(address, AutoresetMode.NEXT_STEP, render_mode="rgb_array", render_width=128)
    try:
        env.reset(seed=0)
        frames = env.render()
        assert len(frames) == 2 and all(f.shape == (128, 128, 3) for f in frames)
    finally:
        env.close()
