"""Every adapter returns exactly what the raw VectorClient returns for the same seed, scenario,
modes and actions (episodes are kept short so autoresets happen within the run)."""

from __future__ import annotations

import numpy as np
import pytest

import uav_env

from .conftest import random_actions

CONFIG = {"max_steps": 6}
STEPS = 20
SEED = 21


def raw(address, **kwargs) -> uav_env.VectorClient:
    return uav_env.VectorClient(address, config=kwargs.pop("config", CONFIG), seed=SEED, **kwargs)


def test_gym_env_matches_vector_client(address):
    from uav_env.gym import UavEnv

    one_uav = {**CONFIG, "uav": {"count": 1}}
    actions = random_actions(STEPS, (1, 1, 2), seed=1)
    env = UavEnv(address, config=CONFIG, seed=SEED)
    with raw(address, config=one_uav, autoreset="disabled", done_mode="wait") as core:
        obs, _ = env.reset()
        expected, _ = core.reset()
        np.testing.assert_array_equal(obs, expected[0, 0])
        for a in actions:
            obs, reward, terminated, truncated, info = env.step(a[0, 0])
            r = core.step(a)
            np.testing.assert_array_equal(obs, r.obs[0, 0])
            assert reward == float(r.reward[0, 0])
            assert (terminated, truncated) == (bool(r.terminated[0, 0]), bool(r.truncated[0, 0]))
            if terminated or truncated:
                assert info["metrics"] == r.episode_ends[0].metrics
                obs, _ = env.reset()
                expected, _ = core.reset()
                np.testing.assert_array_equal(obs, expected[0, 0])
    env.close()


@pytest.mark.parametrize("mode", ["NextStep", "SameStep"])
def test_gym_vector_env_matches_vector_client(address, mode):
    from uav_env.gym import UavVectorEnv

    actions = random_actions(STEPS, (2, 4, 2), seed=2)
    env = UavVectorEnv(address, num_arenas=2, config=CONFIG, seed=SEED, autoreset_mode=mode)
    autoreset = {"NextStep": "next_step", "SameStep": "same_step"}[mode]
    with raw(address, num_arenas=2, autoreset=autoreset, done_mode="respawn") as core:
        obs, _ = env.reset()
        np.testing.assert_array_equal(obs, core.reset()[0].reshape(8, -1))
        ended = 0
        for a in actions:
            obs, rewards, terminations, truncations, infos = env.step(a.reshape(8, 2))
            r = core.step(a)
            np.testing.assert_array_equal(obs, r.obs.reshape(8, -1))
            np.testing.assert_array_equal(rewards, r.reward.reshape(8))
            np.testing.assert_array_equal(terminations, r.terminated.reshape(8))
            np.testing.assert_array_equal(truncations, r.truncated.reshape(8))
            np.testing.assert_array_equal(infos["active"], r.active.reshape(8))
            for e in r.episode_ends:
                slot = e.arena * 4 + e.uav
                ended += 1
                assert infos["_metrics"][slot]
                if mode == "SameStep":
                    assert infos["_final_obs"][slot]
                    np.testing.assert_array_equal(infos["final_obs"][slot], e.final_observation)
        assert ended > 0
    env.close()


def test_pettingzoo_env_matches_vector_client(address):
    pytest.importorskip("pettingzoo")
    from uav_env.pettingzoo import UavParallelEnv

    actions = random_actions(STEPS, (1, 4, 2), seed=3)
    env = UavParallelEnv(address, config=CONFIG, seed=SEED)
    with raw(address, autoreset="disabled", done_mode="wait") as core:
        obs, _ = env.reset()
        expected, _ = core.reset()
        for i in range(4):
            np.testing.assert_array_equal(obs[f"uav_{i}"], expected[0, i])
        for a in actions:
            live = list(env.agents)
            obs, rewards, terminations, truncations, _ = env.step(
                {agent: a[0, int(agent[4:])] for agent in live}
            )
            r = core.step(a)
            assert set(obs) == set(live)
            for agent in live:
                i = int(agent[4:])
                np.testing.assert_array_equal(obs[agent], r.obs[0, i])
                assert rewards[agent] == float(r.reward[0, i])
                assert terminations[agent] == bool(r.terminated[0, i])
                assert truncations[agent] == bool(r.truncated[0, i])
            if not env.agents:
                assert r.arena_done[0]
                obs, _ = env.reset()
                core.reset()
    env.close()


def test_sb3_vec_env_matches_vector_client(address):
    pytest.importorskip("stable_baselines3")
    from uav_env.sb3 import UavVecEnv

    actions = random_actions(STEPS, (2, 4, 2), seed=4)
    env = UavVecEnv(address, num_arenas=2, config=CONFIG, seed=SEED)
    with raw(address, num_arenas=2, autoreset="same_step", done_mode="respawn") as core:
        np.testing.assert_array_equal(env.reset(), core.reset()[0].reshape(8, -1))
        ended = 0
        for a in actions:
            obs, rewards, dones, infos = env.step(a.reshape(8, 2))
            r = core.step(a)
            np.testing.assert_array_equal(obs, r.obs.reshape(8, -1))
            np.testing.assert_array_equal(rewards, r.reward.reshape(8))
            np.testing.assert_array_equal(dones, (r.terminated | r.truncated).reshape(8))
            for e in r.episode_ends:
                info = infos[e.arena * 4 + e.uav]
                ended += 1
                np.testing.assert_array_equal(info["terminal_observation"], e.final_observation)
                assert info["TimeLimit.truncated"] == (e.truncated and not e.terminated)
        assert ended > 0
    env.close()


def test_torchrl_env_matches_vector_client(address):
    torch = pytest.importorskip("torch")
    pytest.importorskip("torchrl")
    from uav_env.torchrl import UavTorchRLEnv

    actions = random_actions(STEPS, (2, 4, 2), seed=5)
    env = UavTorchRLEnv(address, num_arenas=2, config=CONFIG, seed=SEED)
    with raw(address, num_arenas=2, autoreset="same_step", done_mode="respawn") as core:
        td = env.reset()
        np.testing.assert_array_equal(td["uav", "observation"].numpy(), core.reset()[0])
        ended = 0
        for a in actions:
            td["uav", "action"] = torch.from_numpy(a)
            stepped, td = env.step_and_maybe_reset(td)
            r = core.step(a)
            nxt = stepped["next", "uav"]
            final = np.array(r.obs)
            for e in r.episode_ends:
                final[e.arena, e.uav] = e.final_observation
                ended += 1
            np.testing.assert_array_equal(nxt["observation"].numpy(), final)
            np.testing.assert_array_equal(nxt["reward"].numpy()[..., 0], r.reward)
            np.testing.assert_array_equal(nxt["terminated"].numpy()[..., 0], r.terminated)
            np.testing.assert_array_equal(nxt["truncated"].numpy()[..., 0], r.truncated)
            done = r.terminated | r.truncated
            np.testing.assert_array_equal(nxt["done"].numpy()[..., 0], done)
            # after TorchRL's partial reset the agents hold the server's new-episode observations
            np.testing.assert_array_equal(td["uav", "observation"].numpy(), r.obs)
            assert not td["uav", "done"].any()
        assert ended > 0
    env.close()
