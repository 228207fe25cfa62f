"""MAPPO with the global-state critic (``--critic state``): the state reaches the critic and
never the actor (its in_keys, its actions under a perturbed state, the exported ONNX graph), the
choice is saved with the run, and bad flags are refused by name."""

from __future__ import annotations

import json

import pytest

pytest.importorskip("torchrl")
pytest.importorskip("stable_baselines3")

import torch
from tensordict import TensorDict

from uav_env_train.cli import export_main, train_main
from uav_env_train.torchrl_env import GROUP
from uav_env_train.torchrl_nets import StateCritic, networks
from uav_env_train.torchrl_train import modules

#: A quick-preset run small enough for CI (as test_train's): 4 arenas x 4 UAVs, 64-step rollouts.
TINY = ["--preset", "quick", "--arenas", "4", "--hparams", '{"n_steps": 64, "batch_size": 256}']
ROLLOUT = 16 * 64


@pytest.fixture(scope="module")
def state_run(address, tmp_path_factory):
    out = tmp_path_factory.mktemp("critic") / "mappo-state"
    args = ["--framework", "torchrl", "--mappo", "--critic", "state", *TINY, "--server", address,
            "--out", str(out), "--timesteps", str(ROLLOUT), "--no-progress",
            "--override", '{"max_steps": 40}']  # fmt: skip
    assert train_main(args) == 0
    return out


def _loaded(run):
    saved = torch.load(run / "final_model.pt", map_location="cpu", weights_only=False)
    meta = saved["meta"]
    actor_net, critic_net = networks(
        meta["obs_dim"], meta["act_dim"], meta["uavs"], meta["hparams"], meta["mappo"],
        meta.get("split"), meta["critic"], meta["state_dim"],
    )  # fmt: skip
    actor_net.load_state_dict(saved["actor"])
    critic_net.load_state_dict(saved["critic"])
    return meta, actor_net, critic_net


def test_the_run_saves_its_critic_choice(state_run):
    meta, _, critic_net = _loaded(state_run)
    assert meta["critic"] == "state" and meta["state_dim"] > 0
    assert isinstance(critic_net, StateCritic)
    config = json.loads((state_run / "train_config.json").read_text())
    assert config["critic"] == "state" and config["mappo"] is True
    summary = json.loads((state_run / "summary.json").read_text())
    assert summary["agent_steps"] == ROLLOUT


def test_the_global_state_never_reaches_the_actor(state_run, address, tmp_path):
    from torchrl.data import Bounded

    meta, actor_net, critic_net = _loaded(state_run)
    a, u, o, s, d = 3, meta["uavs"], meta["obs_dim"], meta["state_dim"], meta["act_dim"]
    spec = Bounded(low=-1.0, high=1.0, shape=(a, u, d))
    actor, critic = modules(actor_net, critic_net, "state", spec)
    # The actor's inputs: the observation, nothing else.
    assert actor.in_keys == [(GROUP, "observation")]
    assert all("state" not in str(k) for k in actor.in_keys)
    assert (GROUP, "state") in critic.in_keys
    g = torch.Generator().manual_seed(0)
    obs = torch.randn(a, u, o, generator=g)

    def td(state):
        agents = TensorDict({"observation": obs, "state": state}, batch_size=(a, u))
        return TensorDict({GROUP: agents}, batch_size=(a,))

    random_state = torch.rand(a, 1, s, generator=g).expand(a, u, s) * 2 - 1
    zeros = torch.zeros(a, u, s)
    with torch.no_grad():
        locs = [actor.module[0](td(st))[GROUP, "loc"] for st in (random_state, zeros)]
        values = [critic(td(st))[GROUP, "state_value"] for st in (random_state, zeros)]
    # Identical actions whatever the state; the critic does read it (else this proves nothing).
    torch.testing.assert_close(locs[0], locs[1], rtol=0, atol=0)
    assert not torch.equal(values[0], values[1])
    # The exported policy takes the observation only.
    import onnx

    onnx_path = tmp_path / "state.onnx"
    args = ["--model", str(state_run), "--out", str(onnx_path), "--server", address]
    assert export_main(args) == 0
    model = onnx.load(str(onnx_path))
    assert [i.name for i in model.graph.input] == ["obs"]
    (shape,) = [[dim.dim_value for dim in i.type.tensor_type.shape.dim] for i in model.graph.input]
    assert shape[-1] == o


@pytest.mark.parametrize(
    ("flags", "message"),
    [
        (["--framework", "torchrl", "--critic", "state"], "--critic state"),
        (["--framework", "sb3", "--mappo", "--critic", "obs"], "--critic obs"),
    ],
)
def test_critic_without_torchrl_mappo_is_refused_by_name(flags, message, tmp_path):
    with pytest.raises(SystemExit, match=message):
        train_main([*flags, *TINY, "--out", str(tmp_path / "x"), "--no-progress"])


def test_an_unknown_critic_is_refused_by_name(capsys, tmp_path):
    with pytest.raises(SystemExit):
        train_main(["--critic", "global", "--out", str(tmp_path / "x")])
    assert "--critic" in capsys.readouterr().err
