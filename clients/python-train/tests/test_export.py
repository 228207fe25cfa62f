"""uav-env-export: every kind of run to ONNX, checked against the PyTorch actor; the exported
policy evaluated with onnxruntime and flown from Rust (the `fly` example) on the same episodes."""

from __future__ import annotations

import json
import subprocess
from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("stable_baselines3")
pytest.importorskip("onnx")
pytest.importorskip("onnxruntime")

import onnx
import onnxruntime
from uav_env.vector import VectorClient

from uav_env_train.cli import eval_main, export_main, train_main
from uav_env_train.evaluation import run_episodes
from uav_env_train.policies import OnnxController, load_controller
from uav_env_train.scenario import SCENARIO_FILE, load_resolved

from .fly_outcomes import FLY, identical_episodes

#: A quick-preset run small enough for CI (as test_train's): 4 arenas x 4 UAVs, 64-step rollouts.
TINY = ["--preset", "quick", "--arenas", "4", "--hparams", '{"n_steps": 64, "batch_size": 256}']
ROLLOUT = 16 * 64


@pytest.fixture(scope="module")
def sb3_run(address, tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("export") / "sb3"
    args = [*TINY, "--server", address, "--timesteps", str(ROLLOUT), "--out", str(out)]
    assert train_main([*args, "--no-progress"]) == 0
    return out


@pytest.fixture(scope="module")
def sb3_onnx(sb3_run, address) -> Path:
    out = sb3_run / "policy.onnx"
    assert export_main(["--model", str(sb3_run), "--out", str(out), "--server", address]) == 0
    return out


def _recorded_observations(address: str, run: Path, steps: int = 20) -> np.ndarray:
    """Observations of a real rollout (random actions) on the run's scenario, [N, obs_dim]."""
    scenario = load_resolved(run / SCENARIO_FILE)
    rng = np.random.default_rng(0)
    rows = []
    with VectorClient(address, num_arenas=4, seed=3, **scenario.client_kwargs()) as client:
        obs, _ = client.reset()
        for _ in range(steps):
            rows.append(np.asarray(obs).reshape(-1, client.obs_dim))
            actions = rng.uniform(-1, 1, size=(4, client.uavs_per_arena, client.act_dim))
            obs = client.step(actions.astype(np.float32)).obs
    return np.concatenate(rows).astype(np.float32)


def test_sb3_export_equals_the_pytorch_actor_and_carries_the_spec(sb3_run, sb3_onnx, address):
    model = onnx.load(str(sb3_onnx))
    onnx.checker.check_model(model, full_check=True)
    meta = {p.key: p.value for p in model.metadata_props}
    assert meta["uav_env.format"] == "1" and meta["uav_env.source"] == "sb3"
    assert meta["uav_env.scenario"] == json.loads((sb3_run / SCENARIO_FILE).read_text())["name"]
    (inp,), (out,) = model.graph.input, model.graph.output
    assert (inp.name, out.name) == ("obs", "action")
    obs = _recorded_observations(address, sb3_run)
    torch_actions = load_controller(sb3_run / "final_model.zip").act(obs[:, None, :], None, None)
    session = onnxruntime.InferenceSession(str(sb3_onnx), providers=["CPUExecutionProvider"])
    (onnx_actions,) = session.run(["action"], {"obs": obs})
    assert onnx_actions.shape == (len(obs), int(meta["uav_env.act_dim"]))
    np.testing.assert_allclose(onnx_actions, torch_actions[:, 0, :], atol=1e-5)


def test_torchrl_export_equals_the_pytorch_actor(address, tmp_path):
    pytest.importorskip("torchrl")
    out = tmp_path / "ippo"
    args = ["--framework", "torchrl", *TINY, "--server", address, "--out", str(out),
            "--timesteps", str(ROLLOUT), "--no-progress"]  # fmt: skip
    assert train_main(args) == 0
    onnx_path = tmp_path / "ippo.onnx"
    assert export_main(["--model", str(out), "--out", str(onnx_path), "--server", address]) == 0
    obs = _recorded_observations(address, out)
    uavs = 4
    per_arena = obs.reshape(-1, uavs, obs.shape[1])
    torch_actions = load_controller(out / "final_model.pt").act(per_arena, None, None)
    session = onnxruntime.InferenceSession(str(onnx_path), providers=["CPUExecutionProvider"])
    (onnx_actions,) = session.run(["action"], {"obs": obs})
    np.testing.assert_allclose(onnx_actions, torch_actions.reshape(len(obs), -1), atol=1e-5)
    meta = session.get_modelmeta().custom_metadata_map
    assert meta["uav_env.source"] == "torchrl"


def test_an_exported_policy_is_refused_on_another_observation_layout(sb3_onnx, address):
    controller = OnnxController(sb3_onnx)
    other = {"lidar": {"pattern": {"type": "planar", "rays": 8}}}
    with VectorClient(address, num_arenas=1, preset="paper-crossing", config=other) as c:
        with pytest.raises(ValueError, match=r"observation layout|obs_dim"):
            controller.bind(c)


def test_eval_flies_the_onnx_policy_as_the_pytorch_one(sb3_run, sb3_onnx, address, capsys):
    scenario = load_resolved(sb3_run / SCENARIO_FILE)
    kwargs = {"address": address, "scenario": scenario, "episodes": 6, "arenas": 3}
    torch_run = run_episodes(load_controller(sb3_run / "final_model.zip"), **kwargs)
    onnx_run = run_episodes(OnnxController(sb3_onnx), **kwargs)
    same = sum(
        [m["reached"] for m in a.uavs] == [m["reached"] for m in b.uavs] and a.steps == b.steps
        for a, b in zip(torch_run.episodes, onnx_run.episodes, strict=True)
    )
    assert same >= 5, f"{same}/6 episodes identical"
    capsys.readouterr()
    assert eval_main(["--model", str(sb3_onnx), "--episodes", "2", "--arenas", "2",
                      "--server", address, "--no-plot"]) == 0  # fmt: skip
    assert "ppo-onnx" in capsys.readouterr().out


@pytest.mark.skipif(not FLY, reason="UAV_ENV_FLY (the Rust `fly` example, feature onnx) not set")
def test_rust_flies_the_same_episodes_with_the_same_actions(sb3_run, sb3_onnx, address, tmp_path):
    """The Rust actor (tract) against onnxruntime: actions on the same observations within
    1e-4, and the same episode outcomes on the same evaluation seeds."""
    episodes = 20
    record, outcomes = tmp_path / "record.json", tmp_path / "episodes.json"
    command = [FLY, "--policy", str(sb3_onnx), "--scenario", str(sb3_run / SCENARIO_FILE),
               "--episodes", str(episodes), "--arenas", "4", "--server", address,
               "--json", str(outcomes), "--record", str(record)]  # fmt: skip
    run = subprocess.run(
        command,
        capture_output=True,
        text=True,
        timeout=600,
    )
    assert run.returncode == 0, run.stderr
    assert "success %" in run.stdout and "collisions/ep" in run.stdout
    rec = json.loads(record.read_text())
    obs = np.asarray(rec["obs"], dtype=np.float32).reshape(-1, rec["obs_dim"])
    rust_actions = np.asarray(rec["actions"], dtype=np.float32).reshape(len(obs), -1)
    session = onnxruntime.InferenceSession(str(sb3_onnx), providers=["CPUExecutionProvider"])
    (python_actions,) = session.run(["action"], {"obs": obs})
    np.testing.assert_allclose(rust_actions, python_actions, atol=1e-4)

    scenario = load_resolved(sb3_run / SCENARIO_FILE)
    python = run_episodes(
        OnnxController(sb3_onnx), address=address, scenario=scenario, episodes=episodes, arenas=4
    )
    rust = json.loads(outcomes.read_text())
    same = identical_episodes(rust, python)
    assert same >= 0.95 * episodes, f"{same}/{episodes} episodes identical"
