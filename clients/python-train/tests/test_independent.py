"""`uav-env-train --independent`: one SB3 PPO learner process per UAV over agent views of one
shared session, then `uav-env-eval` of the saved manifest."""

from __future__ import annotations

import json

import pytest


def test_independent_training_runs_one_learner_process_per_uav(address, tmp_path, capsys):
    pytest.importorskip("stable_baselines3")
    from uav_env_train.cli import eval_main, train_main

    out = tmp_path / "run"
    argv = ["--independent", "--preset", "quick", "--arenas", "2", "--timesteps", "1024",
            "--hparams", '{"n_steps": 64, "batch_size": 64}', "--server", address,
            "--out", str(out), "--no-progress"]  # fmt: skip
    assert train_main(argv) == 0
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
