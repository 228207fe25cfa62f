"""`uav-env-train --independent`: one SB3 PPO learner process per UAV over agent views of one
shared session, then `uav-env-eval` of the saved manifest, and the run exported and flown from
Rust slot by slot (the `fly` example, one `--policy` per UAV slot)."""

from __future__ import annotations

import json
import subprocess
from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("stable_baselines3")

from uav_env_train.cli import eval_main, export_main, train_main
from uav_env_train.evaluation import run_episodes
from uav_env_train.policies import load_controller
from uav_env_train.scenario import SCENARIO_FILE, load_resolved

from .fly_outcomes import FLY, identical_episodes


@pytest.fixture(scope="module")
def independent_run(address, tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("independent") / "run"
    # The conv1d family (the best pilot shared): the learners build it from their agent view's
    # layout, and export and `fly` carry its encoder (mlp takes the same path, with no encoder).
    argv = ["--independent", "--preset", "quick", "--arenas", "2", "--timesteps", "1024",
            "--policy", "conv1d", "--frames", "2",
            "--hparams", '{"n_steps": 64, "batch_size": 64}', "--server", address,
            "--out", str(out), "--no-progress"]  # fmt: skip
    assert train_main(argv) == 0
    return out


def test_independent_training_runs_one_learner_process_per_uav(independent_run, address, capsys):
    out = independent_run
    manifest = json.loads((out / "independent.json").read_text())
    assert manifest["uavs"] == 4
    for k in range(4):
        summary = json.loads((out / f"uav_{k}" / "summary.json").read_text())
        assert summary["agent_steps"] == 256  # 1024 agent steps over 4 learners
        assert (out / f"uav_{k}" / "final_model.zip").exists()
    capsys.readouterr()
    assert eval_main(["--model", str(out / "independent.json"), "--episodes", "2",
                      "--arenas", "2", "--server", address, "--no-plot"]) == 0  # fmt: skip
    assert "ppo-independent" in capsys.readouterr().out


@pytest.mark.skipif(not FLY, reason="UAV_ENV_FLY (the Rust `fly` example, feature onnx) not set")
def test_rust_flies_an_independent_run_slot_by_slot(independent_run, address, tmp_path):
    """Each UAV slot's rows go through that slot's exported learner (checked action by action
    against onnxruntime), and the episodes end as the PyTorch learners fly them."""
    pytest.importorskip("onnxruntime")
    import onnxruntime

    run = independent_run
    assert export_main(["--model", str(run / "independent.json"), "--out",
                        str(tmp_path / "policy.onnx"), "--server", address]) == 0  # fmt: skip
    policies = [tmp_path / f"policy_uav{k}.onnx" for k in range(4)]
    episodes, record, outcomes = 8, tmp_path / "record.json", tmp_path / "episodes.json"
    command = [FLY, *[a for p in policies for a in ("--policy", str(p))],
               "--scenario", str(run / SCENARIO_FILE), "--episodes", str(episodes),
               "--arenas", "4", "--server", address, "--json", str(outcomes),
               "--record", str(record)]  # fmt: skip
    done = subprocess.run(command, capture_output=True, text=True, timeout=600)
    assert done.returncode == 0, done.stderr

    rec = json.loads(record.read_text())
    obs = np.asarray(rec["obs"], dtype=np.float32).reshape(-1, rec["obs_dim"])
    actions = np.asarray(rec["actions"], dtype=np.float32).reshape(len(obs), -1)
    slot = np.arange(len(obs)) % 4  # rows are arena-major: row a * 4 + u is UAV slot u
    outputs = []
    for k, path in enumerate(policies):
        session = onnxruntime.InferenceSession(str(path), providers=["CPUExecutionProvider"])
        (mine,) = session.run(["action"], {"obs": obs})
        np.testing.assert_allclose(actions[slot == k], mine[slot == k], atol=1e-4)
        outputs.append(mine)
    # The learners differ, so routing a row to another slot's policy would have been caught.
    assert not np.allclose(outputs[0], outputs[1], atol=1e-3)

    python = run_episodes(load_controller(run / "independent.json"), address=address,
                          scenario=load_resolved(run / SCENARIO_FILE), episodes=episodes,
                          arenas=4)  # fmt: skip
    rust = json.loads(outcomes.read_text())
    same = identical_episodes(rust, python)
    assert same >= 0.95 * episodes, f"{same}/{episodes} episodes identical"

    wrong = [
        FLY,
        "--policy",
        str(policies[0]),
        "--policy",
        str(policies[1]),
        "--scenario",
        str(run / SCENARIO_FILE),
        "--episodes",
        "1",
        "--server",
        address,
    ]
    refused = subprocess.run(wrong, capture_output=True, text=True, timeout=600)
    assert refused.returncode != 0 and "once per UAV slot" in refused.stderr, refused.stderr
