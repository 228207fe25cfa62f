"""SB3's `SyncedArenas` (`uav_env_train.wrappers`) restarts arenas as `uav_env.restarts.
ArenaRestarts` schedules them: checked against what the server itself reports (its done flags,
and each arena's ``episode_step`` from GetArenaState, 0 right after a reset). The client's
tests/test_restarts.py checks the schedule and TorchRL's ``sync_arenas=True`` the same way."""

from __future__ import annotations

import numpy as np
import pytest
from uav_env.testing import ServerRecorder

#: Straight-to-goal UAVs on this scenario collide at the centre at different steps, so arenas
#: hold UAVs that have respawned while others still fly their first episode.
STAGGERED = {"max_steps": 40}
STEPS = 150


def straight(client, obs):
    return np.ascontiguousarray(obs[..., client.layout["target_direction"]], dtype=np.float32)


def test_sb3_synced_arenas_against_the_server(address):
    pytest.importorskip("stable_baselines3")
    from uav_env.sb3 import UavVecEnv

    from uav_env_train.wrappers import SyncedArenas

    raw = UavVecEnv(address, num_arenas=3, config=STAGGERED, seed=2)
    env = SyncedArenas(raw, seed=2)
    rec = ServerRecorder(raw.client)
    mixed = 0
    try:
        obs = env.reset()
        for _ in range(STEPS):
            rec.reset_obs = None
            obs, _, dones, infos = env.step(
                straight(raw.client, obs.reshape(3, 4, -1)).reshape(12, -1)
            )
            r, restarted = rec.step_result, rec.restarted()
            server_done = (r.terminated | r.truncated).ravel()
            rows = np.repeat(restarted, 4)
            np.testing.assert_array_equal(dones[~rows], server_done[~rows])
            assert dones[rows].all()
            for slot in np.flatnonzero(rows & ~server_done):
                assert infos[slot]["TimeLimit.truncated"] is True
                np.testing.assert_array_equal(
                    infos[slot]["terminal_observation"], r.obs.reshape(12, -1)[slot]
                )
                assert "metrics" not in infos[slot]  # not an episode the server ended
            if restarted.any():
                np.testing.assert_array_equal(
                    obs[rows], rec.reset_obs[restarted].reshape(-1, obs.shape[1])
                )
            mixed += int(
                (
                    server_done[rows].reshape(-1, 4).any(axis=1)
                    & ~server_done[rows].reshape(-1, 4).all(axis=1)
                ).sum()
            )
        assert env.restarts >= 6
        assert mixed > 0
    finally:
        env.close()
