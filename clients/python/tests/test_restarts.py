"""Arena restarts for training (`ArenaRestarts`), through TorchRL's ``sync_arenas=True``: checked
against what the server itself reports (its done flags, and each arena's ``episode_step`` from
GetArenaState, 0 right after a reset). SB3's `SyncedArenas` is the training package's
(clients/python-train/tests/test_synced_arenas.py)."""

from __future__ import annotations

import numpy as np
import pytest

from uav_env.restarts import ArenaRestarts
from uav_env.testing import ServerRecorder

#: Straight-to-goal UAVs on this scenario collide at the centre at different steps, so arenas
#: hold UAVs that have respawned while others still fly their first episode.
STAGGERED = {"max_steps": 40}
STEPS = 150


def test_schedule_cuts_each_first_episode_once_then_waits_for_every_uav():
    limit = 5
    s = ArenaRestarts(arenas=3, uavs=2, max_episode_steps=limit, seed=4)
    s.start()
    none = np.zeros((3, 2), bool)
    first = [np.flatnonzero(s.update(none)) for _ in range(limit)]
    # Each arena's first episode is cut off exactly once, at a step in [1, limit].
    assert sorted(np.concatenate(first).tolist()) == [0, 1, 2]
    assert all(not s.update(none).any() for _ in range(3 * limit))
    # From now on an arena restarts on the step its last UAV ends an episode.
    done = none.copy()
    done[0, 0] = True
    assert not s.update(done).any()
    assert not s.update(none).any()
    done = none.copy()
    done[0, 1] = done[1, 0] = True
    np.testing.assert_array_equal(s.update(done), [True, False, False])
    assert not s.update(none).any()  # arena 0 starts over; arena 1 still waits for UAV 1
    done = none.copy()
    done[1] = True
    np.testing.assert_array_equal(s.update(done), [False, True, False])
    assert s.restarts == 5


def test_schedule_is_reproducible_and_spread_over_the_episode():
    def cutoffs(seed):
        s = ArenaRestarts(arenas=64, uavs=4, max_episode_steps=300, seed=seed)
        s.start()
        none = np.zeros((64, 4), bool)
        at = np.zeros(64, int)
        for step in range(1, 301):
            at[s.update(none)] = step
        return at

    a = cutoffs(0)
    np.testing.assert_array_equal(a, cutoffs(0))
    assert a.min() >= 1 and a.max() <= 300 and len(set(a.tolist())) > 32


def straight(client, obs):
    return np.ascontiguousarray(obs[..., client.layout["target_direction"]], dtype=np.float32)


def test_torchrl_sync_arenas_against_the_server(address):
    torch = pytest.importorskip("torch")
    pytest.importorskip("torchrl")
    from uav_env.torchrl import UavTorchRLEnv

    env = UavTorchRLEnv(address, num_arenas=3, config=STAGGERED, seed=2, sync_arenas=True)
    rec = ServerRecorder(env.client)
    mixed = 0
    try:
        td = env.reset()
        for _ in range(STEPS):
            obs = td["uav", "observation"].numpy()
            td["uav", "action"] = torch.from_numpy(straight(env.client, obs))
            rec.reset_obs = None
            stepped, td = env.step_and_maybe_reset(td)
            r, restarted = rec.step_result, rec.restarted()
            server_done = r.terminated | r.truncated
            nxt = stepped["next", "uav"]
            done, trunc = nxt["done"][..., 0].numpy(), nxt["truncated"][..., 0].numpy()
            np.testing.assert_array_equal(nxt["terminated"][..., 0].numpy(), r.terminated)
            np.testing.assert_array_equal(done[~restarted], server_done[~restarted])
            np.testing.assert_array_equal(trunc[~restarted], r.truncated[~restarted])
            assert done[restarted].all()
            np.testing.assert_array_equal(trunc[restarted], (r.truncated | ~server_done)[restarted])
            if restarted.any():
                # Every UAV of a restarted arena starts the arena's new episode.
                np.testing.assert_array_equal(
                    td["uav", "observation"].numpy()[restarted], rec.reset_obs[restarted]
                )
            else:
                assert rec.reset_obs is None
            mixed += int(
                (server_done[restarted].any(axis=1) & ~server_done[restarted].all(axis=1)).sum()
            )
        assert env.restarts.restarts >= 3 + 3  # the first cut-offs, then full arenas
        assert mixed > 0  # some restart cut off a UAV flying a respawned episode
    finally:
        env.close()
