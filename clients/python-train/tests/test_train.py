"""uav-env-train and uav-env-eval end to end (tiny budgets), resume after a kill, statistics."""

from __future__ import annotations

import json
import math
import os
import signal
import subprocess
import sys
import time
import zipfile
from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("stable_baselines3")

from uav_env_train.baselines import StraightController
from uav_env_train.cli import eval_main, train_main, train_parser
from uav_env_train.episodes import run_episodes
from uav_env_train.eval_stats import mean_interval, statistics, wilson
from uav_env_train.evaluation import SWEEP_FAULTS, eval_parser
from uav_env_train.orca import OrcaController
from uav_env_train.run import save_atomically
from uav_env_train.scenario import parse_scenario

#: A quick-preset run small enough for CI: 4 arenas x 4 UAVs = 16 slots, 64-step rollouts.
TINY = ["--preset", "quick", "--arenas", "4", "--hparams", '{"n_steps": 64, "batch_size": 256}']
ROLLOUT = 16 * 64


def _tb_tags(run_dir: Path) -> set[str]:
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

    tags: set[str] = set()
    for events in run_dir.glob("tb/**/events.out.tfevents.*"):
        acc = EventAccumulator(str(events))
        acc.Reload()
        tags |= set(acc.Tags()["scalars"])
    return tags


def _n_updates(model_zip: Path) -> int:
    with zipfile.ZipFile(model_zip) as z:
        return int(json.loads(z.read("data"))["_n_updates"])


def test_train_writes_model_checkpoints_tensorboard_and_summary(address, tmp_path, capsys):
    out = tmp_path / "run"
    args = [*TINY, "--server", address, "--timesteps", str(3 * ROLLOUT), "--out", str(out)]
    assert train_main([*args, "--checkpoint-every", str(ROLLOUT), "--no-progress"]) == 0
    assert "trained" in capsys.readouterr().out
    for name in ("final_model.zip", "vecnormalize.pkl", "train_config.json", "scenario.json"):
        assert (out / name).exists(), name
    steps = sorted(int(p.name.split("_")[1]) for p in (out / "checkpoints").glob("model_*.zip"))
    assert steps == [ROLLOUT, 2 * ROLLOUT, 3 * ROLLOUT]
    summary = json.loads((out / "summary.json").read_text())
    assert summary["agent_steps"] == 3 * ROLLOUT and len(summary["history"]) >= 1
    scenario = json.loads((out / "scenario.json").read_text())
    assert scenario["name"] == "paper-crossing" and scenario["reward"]["preset"] == "shaped"
    tags = _tb_tags(out)  # (episode/path_efficiency appears once a UAV reaches its target)
    for tag in (
        "rollout/ep_rew_mean",
        "rollout/ep_len_mean",
        "rollout/success_rate",
        "episode/success_rate",
        "episode/collisions_per_episode",
        "train/explained_variance",
        "train/value_loss",
        "train/policy_gradient_loss",
        "train/entropy_loss",
    ):
        assert tag in tags, f"{tag} not logged; have {sorted(tags)}"


def test_a_killed_run_resumes_from_its_last_checkpoint_without_losing_updates(
    server_binary, address, tmp_path
):
    """SIGKILL mid-run, then --resume: the run ends with the same number of PPO updates and
    agent steps as one that was never interrupted, continuing from the last checkpoint."""
    out = tmp_path / "run"
    total, epochs = 8 * ROLLOUT, 10
    cmd = [
        sys.executable,
        "-c",
        "import sys; from uav_env_train.cli import train_main; sys.exit(train_main())",
        *TINY,
        "--server",
        address,
        "--timesteps",
        str(total),
        "--checkpoint-every",
        str(ROLLOUT),
        "--out",
        str(out),
        "--no-progress",
    ]
    env = {**os.environ, "UAV_ENV_SERVER": str(server_binary)}
    proc = subprocess.Popen(cmd, env=env, stderr=subprocess.PIPE, stdout=subprocess.PIPE)
    try:
        deadline = time.monotonic() + 120
        while len(list((out / "checkpoints").glob("model_*_steps.zip"))) < 2:
            assert proc.poll() is None, proc.stderr.read().decode() if proc.stderr else ""
            assert time.monotonic() < deadline, "no checkpoints within 120 s"
            time.sleep(0.05)
        proc.send_signal(signal.SIGKILL)
        proc.wait(timeout=30)
    finally:
        if proc.poll() is None:
            proc.kill()
    assert not (out / "final_model.zip").exists(), "the run finished before it was killed"
    saved = sorted(int(p.name.split("_")[1]) for p in (out / "checkpoints").glob("model_*.zip"))
    last = saved[-1]
    assert last < total
    # The newest checkpoint holds every update made before it.
    assert _n_updates(out / "checkpoints" / f"model_{last}_steps.zip") == epochs * last // ROLLOUT

    assert train_main(["--resume", "--out", str(out), "--no-progress"]) == 0
    summary = json.loads((out / "summary.json").read_text())
    assert summary["resumed_from"] == last
    assert summary["agent_steps"] == total
    assert _n_updates(out / "final_model.zip") == epochs * total // ROLLOUT


def test_a_save_interrupted_midway_leaves_the_previous_file_whole(tmp_path):
    path = tmp_path / "model_8_steps.zip"
    save_atomically(path, lambda p: Path(p).write_bytes(b"first"))

    def dies_midway(partial: str) -> None:
        Path(partial).write_bytes(b"trunc")
        raise KeyboardInterrupt  # as a kill while writing would leave it

    with pytest.raises(KeyboardInterrupt):
        save_atomically(path, dies_midway)
    assert path.read_bytes() == b"first"
    assert sorted(p.name for p in tmp_path.glob("model_*_steps.zip")) == ["model_8_steps.zip"]


def test_eval_prints_the_table_and_writes_plots(address, tmp_path, capsys):
    out = tmp_path / "run"
    train_main([*TINY, "--server", address, "--timesteps", str(ROLLOUT), "--out", str(out),
                "--no-progress"])  # fmt: skip
    capsys.readouterr()
    plots = tmp_path / "plots"
    argv = ["--model", str(out / "final_model.zip"), "--baselines", "straight,apf,orca",
            "--episodes", "6", "--arenas", "3", "--server", address, "--plot", str(plots),
            "--sweep", "--sweep-episodes", "2"]  # fmt: skip
    assert eval_main(argv) == 0
    text = capsys.readouterr().out
    header = text.splitlines()[0]
    for column in ("success %", "collisions/ep", "path eff.", "time to goal s", "min sep. m",
                   "energy"):  # fmt: skip
        assert column in header
    for policy in ("ppo", "straight", "apf", "orca"):
        assert any(line.startswith(policy) for line in text.splitlines()), policy
    for name in ("trajectories.png", "episode.gif", "sweep.png", "eval.md", "eval.json"):
        assert (plots / name).stat().st_size > 0, name
    report = json.loads((plots / "eval.json").read_text())
    assert set(report["results"]) == {"ppo", "straight", "apf", "orca"}
    # 4 policies x (4 noise levels x 3 dropout levels, then the 4 LiDAR faults alone).
    assert len(report["sweep"]) == 64
    assert [r["fault"] for r in report["sweep"][48::4]] == list(SWEEP_FAULTS)
    assert (plots / "faults.png").stat().st_size > 0
    assert report["results"]["ppo"]["success"]["n"] == 6 * 4


def test_every_controller_flies_the_same_episodes(address):
    scenario = parse_scenario("paper-crossing")
    a = run_episodes(StraightController(), address=address, scenario=scenario, episodes=5,
                     arenas=2, seed=77)  # fmt: skip
    b = run_episodes(StraightController(), address=address, scenario=scenario, episodes=5,
                     arenas=5, seed=77)  # fmt: skip
    # The same seeds give the same episodes, however many arenas run them at once.
    assert [ep.seed for ep in a.episodes] == list(range(77, 82))
    assert [ep.uavs for ep in a.episodes] == [ep.uavs for ep in b.episodes]


def test_orca_avoids_what_flying_straight_hits(address):
    scenario = parse_scenario("paper-crossing")

    def fly(controller):
        return statistics(
            run_episodes(controller, address=address, scenario=scenario, episodes=10, arenas=5)
        )

    straight, orca = fly(StraightController()), fly(OrcaController())
    assert straight["collisions"].value >= 2.0  # the paths cross at the centre
    assert orca["collisions"].value < 0.5
    assert orca["success"].value > 0.8


@pytest.mark.parametrize("parser", [train_parser, eval_parser])
def test_help_names_each_default_once_and_no_empty_ones(parser):
    text = " ".join(parser().format_help().split())
    assert "(default: None)" not in text and "(default: False)" not in text
    assert "(default 0) (default" not in text  # --seed's help says its own default
    assert "(default: 100)" in text or "(default: fast)" in text  # the others still show


def test_wilson_interval_matches_published_values():
    # Wilson score intervals, 95%: 0/10 -> [0, 0.2775]; 5/10 -> [0.2366, 0.7634].
    e = wilson(0, 10)
    assert (e.value, e.low) == (0.0, 0.0) and e.high == pytest.approx(0.2775, abs=1e-4)
    e = wilson(5, 10)
    assert (e.low, e.high) == (pytest.approx(0.2366, abs=1e-4), pytest.approx(0.7634, abs=1e-4))
    e = wilson(95, 100)
    assert (e.low, e.high) == (pytest.approx(0.8882, abs=1e-4), pytest.approx(0.9785, abs=1e-4))


def test_mean_intervals_use_the_published_t_quantiles():
    # Two-sided 95% Student t quantiles of a printed table (3 decimals), by degrees of freedom.
    table = {1: 12.706, 2: 4.303, 3: 3.182, 4: 2.776, 9: 2.262, 29: 2.045, 99: 1.984}
    for dof, quantile in table.items():
        n = dof + 1
        e = mean_interval(np.arange(n))  # 0..n-1: mean (n-1)/2, sample variance n(n+1)/12
        s = math.sqrt(n * (n + 1) / 12)
        assert e.value == (n - 1) / 2
        assert (e.high - e.value) * math.sqrt(n) / s == pytest.approx(quantile, abs=6e-4), dof
        assert e.value - e.low == pytest.approx(e.high - e.value)
    e = mean_interval([1, 2, 3, 4, 5])  # mean 3, s = 1.5811, t(4) = 2.7764
    assert e.value == 3 and e.high - 3 == pytest.approx(2.7764 * 1.5811 / math.sqrt(5), abs=2e-3)
    # No collision in n episodes: the rule of three bounds the rate by 3/n.
    e = mean_interval(np.zeros(60), counts=True)
    assert (e.value, e.low, e.high) == (0.0, 0.0, 0.05)


def test_torchrl_ippo_trains_resumes_and_evaluates(address, tmp_path, capsys):
    pytest.importorskip("torchrl")
    out = tmp_path / "ippo"
    # 40-step episodes: arena restarts (sync_arenas) leave few episodes ending otherwise.
    base = ["--framework", "torchrl", *TINY, "--server", address, "--out", str(out),
            "--override", '{"max_steps": 40}',
            "--no-progress", "--checkpoint-every", str(ROLLOUT)]  # fmt: skip
    assert train_main([*base, "--timesteps", str(2 * ROLLOUT)]) == 0
    assert sorted(p.name for p in (out / "checkpoints").glob("*.pt")) == [
        f"model_{ROLLOUT}_steps.pt",
        f"model_{2 * ROLLOUT}_steps.pt",
    ]
    tags = _tb_tags(out)
    assert {"train/loss_objective", "train/explained_variance", "episode/success_rate"} <= tags
    # Resume to a larger budget: it continues from the last checkpoint's step count.
    assert train_main(["--resume", "--out", str(out), "--timesteps", str(3 * ROLLOUT),
                       "--no-progress"]) == 0  # fmt: skip
    summary = json.loads((out / "summary.json").read_text())
    assert summary["resumed_from"] == 2 * ROLLOUT and summary["agent_steps"] == 3 * ROLLOUT
    capsys.readouterr()
    assert eval_main(["--model", str(out / "final_model.pt"), "--episodes", "2", "--arenas", "2",
                      "--server", address, "--no-plot"]) == 0  # fmt: skip
    assert "ppo-torchrl" in capsys.readouterr().out


def test_torchrl_mappo_trains_and_evaluates(address, tmp_path, capsys):
    pytest.importorskip("torchrl")
    out = tmp_path / "mappo"
    assert train_main(["--framework", "torchrl", "--mappo", *TINY, "--server", address,
                       "--out", str(out), "--no-progress", "--timesteps", str(ROLLOUT),
                       "--override", '{"max_steps": 40}']) == 0  # fmt: skip
    summary = json.loads((out / "summary.json").read_text())
    assert summary["framework"] == "torchrl-mappo" and summary["agent_steps"] == ROLLOUT
    capsys.readouterr()
    assert eval_main(["--model", str(out / "final_model.pt"), "--episodes", "2", "--arenas", "2",
                      "--server", address, "--no-plot"]) == 0  # fmt: skip
    assert "ppo-torchrl" in capsys.readouterr().out


def test_return_scaler_divides_by_the_std_of_discounted_returns():
    pytest.importorskip("torchrl")
    from uav_env_train.normalization import ReturnScaler

    rng = np.random.default_rng(0)
    scaler, gamma = ReturnScaler(0.9, (3, 2)), 0.9
    returns, seen = np.zeros((3, 2)), []
    for _ in range(200):
        reward = rng.normal(5.0, 3.0, size=(3, 2))
        done = rng.random((3, 2)) < 0.1
        scaled = scaler(reward, done)
        returns = returns * gamma + reward  # the same recursion, computed independently
        seen.append(returns.copy())
        returns[done] = 0.0
        std = np.sqrt(np.var(np.concatenate(seen)))
        np.testing.assert_allclose(scaled, np.clip(reward / std, -10, 10), rtol=2e-3)
