"""A trainer over several servers (`uav-env-train --server a --server b ...`)."""

from __future__ import annotations

import pytest
import uav_env


@pytest.fixture(scope="module")
def three_servers(server_binary):
    servers = [uav_env.LocalServer(server_binary) for _ in range(3)]
    yield servers
    for s in servers:
        s.close()


def test_a_trainer_over_three_servers_learns_exactly_what_it_learns_on_one(
    three_servers, address, tmp_path
):
    """uav-env-train with three --server flags: the arenas are spread over the servers, and the
    trained policy is bit-identical to the one trained on a single server with the same seed."""
    pytest.importorskip("stable_baselines3")
    import torch
    from stable_baselines3 import PPO

    from uav_env_train.cli import train_main

    def train(servers, out):
        argv = ["--preset", "quick", "--arenas", "6", "--timesteps", "3072", "--seed", "5",
                "--hparams", '{"n_steps": 64, "batch_size": 512}', "--out", str(out),
                "--no-progress"]  # fmt: skip
        for s in servers:
            argv += ["--server", s]
        assert train_main(argv) == 0
        return PPO.load(str(out / "final_model.zip"), device="cpu").policy.state_dict()

    spread = train([s.address for s in three_servers], tmp_path / "three")
    alone = train([address], tmp_path / "one")
    assert spread.keys() == alone.keys()
    for key in spread:
        assert torch.equal(spread[key], alone[key]), key
