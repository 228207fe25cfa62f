"""Policy families (``--policy conv1d|lstm``) and sampled-action evaluation (``--stochastic``):
the recurrent state starts fresh with each UAV's episode, the same seeds fly the same episodes
at any arena count, the same seed trains the same bytes, every family round-trips ONNX, and the
flags that cannot work are refused by name."""

from __future__ import annotations

import hashlib
import json
import subprocess
from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("stable_baselines3")
pytest.importorskip("sb3_contrib")

from uav_env.sb3 import UavVecEnv

from uav_env_train.cli import eval_main, export_main, train_main
from uav_env_train.conv1d import LidarEncoder, split_layout
from uav_env_train.episodes import run_episodes
from uav_env_train.policies import OnnxController, load_controller
from uav_env_train.run import model_file
from uav_env_train.scenario import SCENARIO_FILE, load_resolved

from .fly_outcomes import FLY, identical_episodes

#: A quick-preset run small enough for CI (as test_train's): 4 arenas x 4 UAVs, 64-step rollouts.
TINY = ["--preset", "quick", "--arenas", "4", "--hparams", '{"n_steps": 64, "batch_size": 256}']
ROLLOUT = 16 * 64
#: Short episodes, so that evaluations and respawns come quickly.
SHORT = '{"max_steps": 60}'
FAMILY_ARGS = {
    "conv1d": ["--policy", "conv1d", "--frames", "3"],
    "lstm": ["--policy", "lstm"],
    "torchrl-conv1d": ["--framework", "torchrl", "--policy", "conv1d", "--frames", "3"],
}


def _train(address: str, out: Path, family: str, *extra: str) -> Path:
    args = [*TINY, *FAMILY_ARGS[family], "--server", address, "--timesteps", str(ROLLOUT)]
    args += ["--override", SHORT, "--out", str(out), "--no-progress", *extra]
    assert train_main(args) == 0
    return out


@pytest.fixture(scope="module")
def runs(address, tmp_path_factory) -> dict[str, Path]:
    pytest.importorskip("torchrl")
    root = tmp_path_factory.mktemp("families")
    return {f: _train(address, root / f, f) for f in FAMILY_ARGS}


def _episodes(run: Path, address: str, arenas: int, *, stochastic: bool = False) -> list[tuple]:
    controller = load_controller(model_file(run), stochastic=stochastic)
    scenario = load_resolved(run / SCENARIO_FILE)
    result = run_episodes(controller, address=address, scenario=scenario, episodes=8,
                          arenas=arenas)  # fmt: skip
    return [(e.seed, e.steps, e.uavs) for e in result.episodes]


def test_a_recurrent_policy_flies_each_episode_from_a_fresh_state(runs, address):
    """At 1 arena every episode follows another in the same UAV slots; at 8 each starts on the
    first reset. A state carried over from the previous episode makes the two differ."""
    one, eight = (_episodes(runs["lstm"], address, n) for n in (1, 8))
    assert one == eight


@pytest.mark.parametrize("family", sorted(FAMILY_ARGS))
def test_sampled_actions_fly_the_same_episodes_at_any_arena_count(runs, address, family):
    one, eight = (_episodes(runs[family], address, n, stochastic=True) for n in (1, 8))
    assert one == eight
    assert one != _episodes(runs[family], address, 8), "sampling changed no episode"


def test_the_recurrent_state_restarts_when_a_uav_respawns(runs, address):
    """In training (RESPAWN), a slot whose UAV respawned starts its new episode from the zero
    state, as RecurrentPPO resets a slot on its done flag; carried over, the state would change
    the slot's action."""
    controller = load_controller(runs["lstm"] / "final_model.zip")
    model, stats = controller.model, controller.stats
    scenario = load_resolved(runs["lstm"] / SCENARIO_FILE)
    env = UavVecEnv(address, num_arenas=2, seed=5, **scenario.client_kwargs())
    try:
        obs, state = env.reset(), None
        starts = np.ones(env.num_envs, dtype=bool)
        respawned = 0
        one, zero = np.ones(1, dtype=bool), np.zeros(1, dtype=bool)
        for _ in range(150):
            norm = stats.normalize_obs(obs) if stats is not None else obs
            actions, new_state = model.predict(
                norm, state, episode_start=starts, deterministic=True
            )
            for i in np.flatnonzero(starts) if state is not None else []:
                row, column = norm[i : i + 1], tuple(s[:, i : i + 1] for s in state)
                fresh, _ = model.predict(row, None, episode_start=one, deterministic=True)
                carried, _ = model.predict(row, column, episode_start=zero, deterministic=True)
                # (1e-6: a batch of one row rounds differently from a batch of 8)
                np.testing.assert_allclose(actions[i], fresh[0], atol=1e-6)
                assert not np.allclose(actions[i], carried[0], atol=1e-6), "state changes nothing"
                respawned += 1
            state = new_state
            obs, _, starts, _ = env.step(actions)
        assert respawned >= 4, f"only {respawned} respawns in 150 steps"
    finally:
        env.close()


def _weights_sha256(run: Path) -> str:
    """The digest of a run's saved parameters: SB3's policy.pth, TorchRL's actor and critic."""
    import zipfile

    import torch

    path = model_file(run)
    if path.suffix == ".pt":
        saved = torch.load(path, map_location="cpu", weights_only=False)
        h = hashlib.sha256()
        for part in ("actor", "critic"):
            for key, value in sorted(saved[part].items()):
                h.update(key.encode() + value.numpy().tobytes())
        return h.hexdigest()
    with zipfile.ZipFile(path) as z:
        return hashlib.sha256(z.read("policy.pth")).hexdigest()


@pytest.mark.parametrize("family", sorted(FAMILY_ARGS))
def test_the_same_seed_trains_the_same_bytes(address, tmp_path, family):
    digests = set()
    for k in range(2):
        run = _train(address, tmp_path / f"run{k}", family, "--seed", "7", "--threads", "1")
        digests.add(_weights_sha256(run))
    assert len(digests) == 1


@pytest.mark.parametrize("family", sorted(FAMILY_ARGS))
def test_every_family_round_trips_onnx_with_its_state(runs, address, family, tmp_path):
    """The exported graph against the PyTorch policy on a real rollout (random actions), the
    recurrent state fed back step to step and zeroed where two arenas start new episodes."""
    pytest.importorskip("onnxruntime")
    from uav_env.vector import VectorClient

    run = runs[family]
    out = tmp_path / f"{family}.onnx"
    assert export_main(["--model", str(run), "--out", str(out), "--server", address]) == 0
    torch_side, onnx_side = load_controller(model_file(run)), OnnxController(out)
    assert (onnx_side.state_shape is not None) == (family == "lstm")
    scenario = load_resolved(run / SCENARIO_FILE)
    rng = np.random.default_rng(0)
    with VectorClient(address, num_arenas=4, seed=3, **scenario.client_kwargs()) as client:
        torch_side.bind(client)
        onnx_side.bind(client)
        obs, _ = client.reset()
        for step in range(30):
            if step == 20:
                for side in (torch_side, onnx_side):
                    side.episodes_started([0, 2], [0, 2])
            a = torch_side.act(obs, None, client)
            b = onnx_side.act(obs, None, client)
            np.testing.assert_allclose(b, a, atol=1e-4, err_msg=f"step {step}")
            actions = rng.uniform(-1, 1, size=(4, client.uavs_per_arena, client.act_dim))
            obs = client.step(actions.astype(np.float32)).obs


@pytest.mark.skipif(not FLY, reason="UAV_ENV_FLY (the Rust `fly` example, feature onnx) not set")
def test_rust_flies_a_recurrent_policy_as_uav_env_eval_does(runs, address, tmp_path):
    """`fly` carries the lstm's state per UAV and zeroes it at each arena's episode start, as
    `run_episodes` does: the same outcomes on the same seeds, 2 arenas for 6 episodes (so most
    episodes follow another in the same slots)."""
    pytest.importorskip("onnxruntime")
    run, onnx_path = runs["lstm"], tmp_path / "lstm.onnx"
    assert export_main(["--model", str(run), "--out", str(onnx_path), "--server", address]) == 0
    outcomes, episodes = tmp_path / "episodes.json", 6
    command = [FLY, "--policy", str(onnx_path), "--scenario", str(run / SCENARIO_FILE),
               "--episodes", str(episodes), "--arenas", "2", "--server", address,
               "--json", str(outcomes)]  # fmt: skip
    fly = subprocess.run(command, capture_output=True, text=True, timeout=600)
    assert fly.returncode == 0, fly.stderr
    python = run_episodes(OnnxController(onnx_path), address=address,
                          scenario=load_resolved(run / SCENARIO_FILE), episodes=episodes,
                          arenas=2)  # fmt: skip
    assert identical_episodes(json.loads(outcomes.read_text()), python) == episodes


def test_the_encoder_convolves_a_ring_of_rays():
    """A scan rotated by s rays gives convolution outputs rotated by s / (total stride): the
    padding wraps around, it does not treat the scan's ends as edges."""
    import torch

    rays, frames = 32, 3
    enc = LidarEncoder([(k * rays, rays) for k in range(frames)], [])
    x = torch.randn(1, frames, rays)
    rotated = torch.roll(x, 4, dims=-1)
    a, b = enc.convs[:-1](x), enc.convs[:-1](rotated)  # [1, 32, rays / 4]
    torch.testing.assert_close(torch.roll(a, 1, dims=-1), b)


def test_the_layout_splits_into_scans_newest_first_and_the_rest(address):
    from uav_env.vector import VectorClient

    config = {"observation": {"history": 3}}
    with VectorClient(address, num_arenas=1, preset="paper-crossing", config=config) as c:
        layout = c.layout
    scans, rest = split_layout(layout)
    # (the newest frame's segments are unprefixed: "lidar", "t-1/lidar", "t-2/lidar")
    lidar = {s.frame: s for s in layout if s.name in ("lidar", f"t-{s.frame}/lidar")}
    assert scans == [(lidar[h].offset, lidar[h].length) for h in range(3)]
    others = [s for s in layout if s.frame not in lidar or s is not lidar[s.frame]]
    assert rest == [i for s in others for i in range(s.offset, s.offset + s.length)]


@pytest.mark.parametrize(
    ("flags", "named"),
    [
        (["--policy", "gcn"], "--policy"),
        (["--policy", "conv1d"], "--frames"),
        (["--policy", "lstm", "--framework", "torchrl"], "--framework"),
        (["--policy", "lstm", "--independent"], "--independent"),
        (["--frames", "0"], "--frames"),
    ],
)
def test_a_family_that_cannot_train_is_refused_by_its_flag(flags, named, tmp_path, capsys):
    with pytest.raises(SystemExit) as e:
        train_main([*TINY, *flags, "--server", "localhost:1", "--out", str(tmp_path / "r")])
    assert named in str(e.value)
    assert not (tmp_path / "r").exists()


def test_stochastic_evaluation_needs_a_model_with_a_distribution(runs, address, tmp_path):
    with pytest.raises(SystemExit, match="--model"):
        eval_main(["--baselines", "apf", "--stochastic", "--server", address])
    onnx_path = tmp_path / "p.onnx"
    assert export_main(["--model", str(runs["conv1d"]), "--out", str(onnx_path),
                        "--server", address]) == 0  # fmt: skip
    with pytest.raises(SystemExit, match="--stochastic"):
        eval_main(["--model", str(onnx_path), "--stochastic", "--server", address])


def test_eval_prints_the_sampled_row_beside_the_mean_one(runs, address, capsys):
    model = runs["lstm"] / "final_model.zip"
    assert eval_main(["--model", str(model), "--stochastic", "--episodes", "2",
                      "--arenas", "2", "--server", address, "--no-plot"]) == 0  # fmt: skip
    rows = [line.split()[0] for line in capsys.readouterr().out.splitlines() if line.strip()]
    assert "ppo" in rows and "ppo(sampled)" in rows


def test_the_conv1d_actor_is_the_same_network_in_sb3_and_torchrl():
    """The same layers, shapes and activations before the action: SB3's LidarFeatures and
    policy head, TorchRL's Encoded actor; and MAPPO's critic reads every UAV's encoding."""
    pytest.importorskip("torchrl")
    import gymnasium as gym
    import torch
    from stable_baselines3.common.policies import ActorCriticPolicy

    from uav_env_train.families import sb3_policy_kwargs
    from uav_env_train.presets import PAPER_HPARAMS, activation_class
    from uav_env_train.torchrl_nets import networks

    h = {**PAPER_HPARAMS, "net_arch": [64, 64]}
    rays, frames, other, uavs = 16, 3, 7, 4
    obs_dim = frames * (rays + other)
    scans = [(k * (rays + other) + other, rays) for k in range(frames)]
    rest = [i for i in range(obs_dim) if not any(o <= i < o + n for o, n in scans)]

    class Layout(list):  # what split_layout reads: segments with a frame, and obs_dim
        pass

    layout = Layout()
    for k, (o, n) in enumerate(scans):
        layout.append(type("S", (), {"name": "lidar" if k == 0 else f"t-{k}/lidar",
                                     "offset": o, "length": n, "frame": k})())  # fmt: skip
    layout.obs_dim = obs_dim
    box = gym.spaces.Box(-1, 1, (obs_dim,), dtype=np.float32)
    sb3 = ActorCriticPolicy(
        box, gym.spaces.Box(-1, 1, (2,), dtype=np.float32), lambda _: 1e-3,
        net_arch={"pi": [64, 64], "vf": [64, 64]}, activation_fn=activation_class("tanh"),
        **sb3_policy_kwargs("conv1d", h, layout),
    )  # fmt: skip
    split = {"scans": [list(s) for s in scans], "rest": rest}
    actor, critic = networks(obs_dim, 2, uavs, h, True, split)

    def layers(*modules):
        return [
            (type(m).__name__, tuple(p.shape for p in m.parameters(recurse=False)))
            for module in modules
            for m in module.modules()
            if isinstance(m, torch.nn.Conv1d | torch.nn.Linear | torch.nn.Tanh | torch.nn.ReLU)
        ]

    assert layers(sb3.features_extractor) == layers(actor.net.encoder)
    sb3_head = [p.shape for m in (sb3.mlp_extractor.policy_net, sb3.action_net)
                for p in m.parameters()]  # fmt: skip
    params = actor.net.head.params  # MultiAgentMLP keeps its layers' parameters here
    layers_in_order = sorted({k[0] for k in params.keys(True, True)}, key=int)
    torchrl_head = [params[k, n].shape for k in layers_in_order for n in ("weight", "bias")]
    assert sb3_head == torchrl_head
    x = torch.zeros(5, uavs, obs_dim)
    assert actor(x)[0].shape == (5, uavs, 2) and critic(x).shape == (5, uavs, 1)
    # centralized: one UAV's observation moves every UAV's value
    y = x.clone()
    y[:, 0] = 1.0
    assert not torch.allclose(critic(y)[:, 1], critic(x)[:, 1])


def test_a_preset_names_its_family_and_a_flag_overrides_it():
    from uav_env_train.cli import _run_config, train_parser

    conv = _run_config(train_parser().parse_args(["--preset", "fast-conv1d"]))
    assert conv.policy == "conv1d" and conv.scenario.history() == 3
    mlp = _run_config(train_parser().parse_args(["--preset", "fast-conv1d", "--policy", "mlp"]))
    assert mlp.policy == "mlp"
    assert _run_config(train_parser().parse_args(["--preset", "fast"])).policy == "mlp"


def test_range_rates_are_conv1d_channels_beside_their_scans(address):
    """``--range-rate`` reaches the scenario, the server adds each frame's ``lidar_rate``, and
    the encoder takes it as a channel after that frame's scan, never among the rest."""
    from uav_env.vector import VectorClient

    from uav_env_train.cli import _run_config, train_parser

    args = ["--preset", "fast-conv1d", "--range-rate"]
    scenario = _run_config(train_parser().parse_args(args)).scenario
    assert scenario.overrides["observation"] == {"history": 3, "range_rate": True}
    config = {"observation": {"history": 2, "range_rate": True}}
    with VectorClient(address, num_arenas=1, preset="paper-crossing", config=config) as c:
        layout = c.layout
    seg = {s.name: s for s in layout}
    channels = ["lidar", "lidar_rate", "t-1/lidar", "t-1/lidar_rate"]
    scans, rest = split_layout(layout)
    assert scans == [(seg[n].offset, seg[n].length) for n in channels]
    assert seg["lidar_rate"].low.min() == -1.0 and seg["lidar_rate"].high.max() == 1.0
    assert "range rate" in seg["t-1/lidar_rate"].description
    taken = {i for n in channels for i in range(seg[n].offset, seg[n].offset + seg[n].length)}
    assert rest == [i for i in range(layout.obs_dim) if i not in taken]
    assert LidarEncoder(scans, rest).channels == 4
