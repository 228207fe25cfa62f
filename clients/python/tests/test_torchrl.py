"""TorchRL: `UavTorchRLEnv` specs, per-agent done flags, partial resets and a data collector."""

from __future__ import annotations

import numpy as np
import pytest

torch = pytest.importorskip("torch")
pytest.importorskip("torchrl")

import torchrl.collectors  # noqa: E402
from torchrl.envs.utils import check_env_specs  # noqa: E402

from uav_env.torchrl import UavTorchRLEnv  # noqa: E402

from .conftest import SHORT_EPISODES  # noqa: E402

# TorchRL 0.14 renamed SyncDataCollector to Collector.
SyncDataCollector = (
    getattr(torchrl.collectors, "SyncDataCollector", None) or torchrl.collectors.Collector
)


@pytest.fixture
def env(address):
    e = UavTorchRLEnv(address, num_arenas=3, config=SHORT_EPISODES, seed=2)
    yield e
    e.close()


def test_check_env_specs(env):
    check_env_specs(env)
    check_env_specs(env, break_when_any_done="both")


def test_batch_and_group_shapes(env):
    assert env.batch_size == torch.Size([3])
    td = env.reset()
    assert td["uav"].batch_size == torch.Size([3, 4])
    assert td["uav", "observation"].shape == (3, 4, env.client.obs_dim)
    assert env.full_action_spec["uav", "action"].shape == (3, 4, 2)
    for key in ("done", "terminated", "truncated"):
        assert env.full_done_spec["uav", key].shape == (3, 4, 1)
        assert env.full_done_spec["uav", key].dtype == torch.bool
    assert env.full_reward_spec["uav", "reward"].shape == (3, 4, 1)


def test_per_agent_done_and_local_partial_reset(env):
    td = env.reset()
    td["uav", "action"] = torch.zeros(3, 4, 2)
    for _ in range(4):
        stepped, td = env.step_and_maybe_reset(td)
    nxt = stepped["next", "uav"]
    assert nxt["truncated"].all() and nxt["done"].all() and not nxt["terminated"].any()
    assert not td["uav", "done"].any()
    assert not torch.equal(td["uav", "observation"], nxt["observation"])


def test_resetting_agents_mid_episode_needs_whole_arenas(env):
    env.reset()
    partial = env.reset().empty()
    reset = torch.zeros(3, 4, 1, dtype=torch.bool)
    reset[0, 1] = True
    partial.set(("uav", "_reset"), reset)
    with pytest.raises(ValueError, match="whole arenas"):
        env.reset(partial)
    reset[0] = True  # the whole of arena 0
    out = env.reset(partial.set(("uav", "_reset"), reset))
    assert not out["uav", "done"].any()


def test_set_seed_is_reproducible(env):
    env.set_seed(7)
    first = env.reset()["uav", "observation"].clone()
    env.reset()
    env.set_seed(7)
    np.testing.assert_array_equal(env.reset()["uav", "observation"].numpy(), first.numpy())


def test_sync_data_collector(env):
    collector = SyncDataCollector(env, None, frames_per_batch=3 * 10, total_frames=3 * 40)
    batches = list(collector)
    collector.shutdown()
    assert len(batches) == 4
    for batch in batches:
        assert batch.batch_size == torch.Size([3, 10])
        assert batch["next", "uav", "observation"].shape == (3, 10, 4, env.client.obs_dim)
    dones = torch.cat([b["next", "uav", "done"] for b in batches], dim=1)
    assert dones.any()  # 4-step episodes end inside the collection
