"""Data-parallel training (`uav-env-train --framework torchrl --distributed` under torchrun):
statistics equal to one process's over the union, ranks in sync, the samples of a 1-rank run,
resume at another world size, a killed rank, and refused launches."""

from __future__ import annotations

import hashlib
import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

torch = pytest.importorskip("torch")
pytest.importorskip("torchrl")

# Each test launches torchrun groups of 2-3 processes (~90 s together on 2 vCPUs).
pytestmark = pytest.mark.slow

from uav_env_train.cli import eval_main, train_main  # noqa: E402
from uav_env_train.distributed import shard_arenas, shard_servers  # noqa: E402
from uav_env_train.normalization import (  # noqa: E402
    ObsNormalizer,
    ReturnScaler,
    RunningMeanVar,
    merge_moments,
)

from .distributed_worker import BATCHES, OBS_DIM, UAVS, model, rank_data  # noqa: E402

HERE = Path(__file__).parent
#: 4 arenas x 4 UAVs, 32-step rollouts (512 agent steps an update), 40-step episodes.
TINY = ["--framework", "torchrl", "--preset", "quick", "--arenas", "4",
        "--hparams", '{"n_steps": 32, "batch_size": 128, "n_epochs": 2}',
        "--override", '{"max_steps": 40}', "--no-progress"]  # fmt: skip
UPDATE = 4 * 4 * 32


def _torchrun(*args: str) -> list[str]:
    return [sys.executable, "-m", "torch.distributed.run", *args]


def _env(server_binary) -> dict[str, str]:
    from uav_env_train.launch import FRESH_STORE_ENV

    return {**os.environ, **FRESH_STORE_ENV, "UAV_ENV_SERVER": str(server_binary),
            "PYTHONPATH": str(HERE.parent)}  # fmt: skip


def _train_cmd(*args: str) -> list[str]:
    return ["-m", "uav_env_train.cli", *TINY, *args]


def _parameters_sha256(model_path: Path) -> str:
    """The digest of a saved model's actor and critic tensors, computed here from the file."""
    saved = torch.load(model_path, map_location="cpu", weights_only=False)
    h = hashlib.sha256()
    tensors = {f"actor.{k}": v for k, v in saved["actor"].items()}
    tensors |= {f"critic.{k}": v for k, v in saved["critic"].items()}
    for key in sorted(tensors):
        h.update(key.encode())
        h.update(tensors[key].contiguous().numpy().tobytes())
    return h.hexdigest()


def test_merged_moments_are_those_of_the_union():
    rng = np.random.default_rng(0)
    parts = [rng.normal(k, 1 + k, size=(10 + 7 * k, 3)) for k in range(3)]
    n, mean, var = merge_moments([(len(p), p.mean(0), p.var(0)) for p in parts])
    union = np.concatenate(parts)
    assert n == len(union)
    np.testing.assert_allclose(mean, union.mean(0), rtol=1e-12)
    np.testing.assert_allclose(var, union.var(0), rtol=1e-12)


def test_statistics_advantages_and_gradients_over_two_ranks_equal_one_process(tmp_path):
    """Two gloo ranks with different data end with the statistics, standardized advantages and
    gradients that one process computes over the union of their data."""
    worker = str(HERE / "distributed_worker.py")
    proc = subprocess.run(
        _torchrun("--standalone", "--nproc-per-node", "2", worker, str(tmp_path)),
        env={**os.environ, "PYTHONPATH": str(HERE.parent)},
        capture_output=True,
        text=True,
        timeout=180,
    )
    assert proc.returncode == 0, proc.stderr[-3000:]
    ranks = [np.load(tmp_path / f"rank{r}.npz") for r in range(2)]
    data = [rank_data(r) for r in range(2)]

    # One process over the union: each batch is both ranks' rows together.
    norm = ObsNormalizer(OBS_DIM)
    rows = sum(d["obs"].shape[1] for d in data)
    scaler = ReturnScaler(0.9, (rows, UAVS))
    for k in range(BATCHES):
        norm.update(np.concatenate([d["obs"][k] for d in data]))
        scaler(np.concatenate([d["reward"][k] for d in data]),
               np.concatenate([d["done"][k] for d in data]))  # fmt: skip
    for r in ranks:
        np.testing.assert_allclose(r["obs_mean"], norm.stats.mean, rtol=1e-10, atol=1e-12)
        np.testing.assert_allclose(r["obs_var"], norm.stats.var, rtol=1e-10)
        assert float(r["obs_count"]) == pytest.approx(norm.stats.count)
        np.testing.assert_allclose(r["ret_var"], scaler.stats.var, rtol=1e-10)
    # Bit-identical on both ranks, as the same bytes went through the same merge.
    assert ranks[0]["obs_var"].tobytes() == ranks[1]["obs_var"].tobytes()

    # Advantages: TorchRL's own standardization over each global minibatch (the union).
    from torchrl._utils import _standardize

    for m in range(data[0]["advantage"].shape[0]):
        union = torch.from_numpy(np.concatenate([d["advantage"][m] for d in data]))
        expected = _standardize(union, exclude_dims=(-2,)).numpy()
        got = np.concatenate([r["advantage"][m] for r in ranks])
        np.testing.assert_allclose(got, expected, rtol=1e-5, atol=1e-6)

    # Gradients: the mean of the two ranks' gradients, computed here by autograd.
    grads = []
    for d in data:
        net = model()
        net(torch.from_numpy(d["x"])).pow(2).mean().backward()
        grads.append([p.grad.numpy().copy() for p in net.parameters()])
    for r in ranks:
        np.testing.assert_allclose(r["grad_weight"], (grads[0][0] + grads[1][0]) / 2, rtol=1e-6)
        np.testing.assert_allclose(r["grad_bias"], (grads[0][1] + grads[1][1]) / 2, rtol=1e-6)


def test_running_statistics_without_ranks_are_unchanged():
    """The merger defaults to nothing: one process's running statistics are numpy's."""
    rng = np.random.default_rng(1)
    stats = RunningMeanVar(4)
    seen = []
    for _ in range(5):
        batch = rng.normal(3.0, 2.0, size=(50, 4))
        stats.update(batch)
        seen.append(batch)
    union = np.concatenate(seen)
    # The 1e-4 prior (mean 0, var 1) is all that separates them.
    np.testing.assert_allclose(stats.mean, union.mean(0), rtol=1e-5)
    np.testing.assert_allclose(stats.var, union.var(0), rtol=1e-4)


def test_shares_of_arenas_and_servers():
    assert [shard_arenas(32, 4, r) for r in range(4)] == [(0, 8), (8, 8), (16, 8), (24, 8)]
    with pytest.raises(ValueError, match="world size 3 is larger than --arenas 2"):
        shard_arenas(2, 3, 0)
    with pytest.raises(ValueError, match="use 30 or 33"):
        shard_arenas(32, 3, 0)
    servers = ["a:1", "b:1", "c:1"]
    assert [shard_servers(servers, 2, r) for r in range(2)] == [
        [("a:1", None), ("c:1", None)],
        [("b:1", None)],
    ]
    assert [shard_servers(servers[:1], 2, r) for r in range(2)] == [[("a:1", None)]] * 2
    named = shard_servers(["dns:///localhost:7"], 1, 0)
    assert named and all(name == "localhost" for _, name in named)


def test_two_ranks_stay_in_sync_on_the_samples_of_one_and_resume_on_one(
    server_binary, tmp_path, capsys
):
    """`uav-env-train --nproc-per-node 2`: both ranks end every update with bit-identical
    parameters, each update trains on the samples of a 1-rank run with the same arenas, rank 0
    alone writes, and the run resumes (at world size 1) and evaluates like any TorchRL run."""
    one, two = tmp_path / "one", tmp_path / "two"
    budget = 2 * UPDATE
    subprocess.run(
        [sys.executable, *_train_cmd("--out", str(two), "--timesteps", str(budget),
                                      "--checkpoint-every", str(UPDATE), "--nproc-per-node", "2")],
        env=_env(server_binary), check=True, capture_output=True, timeout=300,
    )  # fmt: skip
    assert train_main([*TINY, "--out", str(one), "--timesteps", str(budget)]) == 0
    s1 = json.loads((one / "summary.json").read_text())
    s2 = json.loads((two / "summary.json").read_text())
    assert s2["learner"]["world_size"] == 2 and s2["learner"]["arenas_per_rank"] == 2
    assert s2["learner"]["updates_in_sync"] == 2
    for key in ("samples_per_update", "minibatches_per_epoch"):
        assert s2["learner"][key] == s1["learner"][key], key
    assert s2["agent_steps"] == s1["agent_steps"] == budget
    assert s2["learner"]["parameters_sha256"] == _parameters_sha256(two / "final_model.pt")
    assert sorted(p.name for p in (two / "checkpoints").glob("*.pt")) == [
        f"model_{2 * UPDATE}_steps.pt",
        f"model_{UPDATE}_steps.pt",
    ]
    assert len(list((two / "tb").glob("**/events.out.tfevents.*"))) == 1  # rank 0's alone
    assert not list(two.glob("**/.partial-*"))

    # Resume with a different world size (one process, no torchrun).
    assert train_main(["--resume", "--out", str(two), "--timesteps", str(3 * UPDATE),
                       "--no-progress"]) == 0  # fmt: skip
    resumed = json.loads((two / "summary.json").read_text())
    assert resumed["resumed_from"] == budget and resumed["agent_steps"] == 3 * UPDATE
    assert resumed["learner"]["world_size"] == 1
    capsys.readouterr()
    assert eval_main(["--model", str(two / "final_model.pt"), "--episodes", "2", "--arenas", "2",
                      "--no-plot"]) == 0  # fmt: skip
    assert "ppo-torchrl" in capsys.readouterr().out


def test_a_torchrl_mix_trains_one_scenario_per_rank(server_binary, tmp_path):
    """`--framework torchrl --nproc-per-node 2 --mix dense-static`: rank 0 steps
    paper-crossing and rank 1 dense-static (each on its own server, which resolved the
    scenario saved for it), and the two stay in sync on one policy."""
    out = tmp_path / "mix"
    subprocess.run(
        [sys.executable, *_train_cmd("--out", str(out), "--timesteps", str(UPDATE),
                                      "--mix", "dense-static", "--nproc-per-node", "2")],
        env=_env(server_binary), check=True, capture_output=True, timeout=300,
    )  # fmt: skip
    summary = json.loads((out / "summary.json").read_text())
    assert summary["learner"]["rank_scenarios"] == [0, 1]
    assert summary["learner"]["updates_in_sync"] == 1
    first = json.loads((out / "scenario.json").read_text())
    mixed = json.loads((out / "scenario_mix1.json").read_text())
    assert (first["name"], mixed["name"]) == ("paper-crossing", "dense-static")
    # The training preset's patch and --override reached the mixed scenario too.
    assert first["max_steps"] == mixed["max_steps"] == 40


def test_a_torchrl_mix_is_refused_unless_every_rank_can_take_a_scenario(tmp_path):
    out = tmp_path / "run"
    with pytest.raises(SystemExit, match="one scenario per rank: give --nproc-per-node N"):
        train_main([*TINY, "--mix", "dense-static", "--out", str(out)])
    with pytest.raises(SystemExit, match=r"world size \(4\) must be a multiple of 3"):
        train_main([*TINY, "--mix", "dense-static", "--mix", "dynamic", "--nproc-per-node",
                    "4", "--out", str(out)])  # fmt: skip
    # Stage 2 of 3 splits 2 scenarios over the ranks: 3 ranks cannot.
    with pytest.raises(
        SystemExit, match=r"world size \(3\) must be a multiple of 2 \(stage 2 of 3\)"
    ):
        train_main([*TINY, "--mix", "dense-static", "--mix", "dynamic", "--curriculum",
                    "--nproc-per-node", "3", "--out", str(out)])  # fmt: skip
    assert not out.exists()


def test_a_torchrl_curriculum_moves_the_ranks_on_stage_by_stage(server_binary, tmp_path):
    """`--curriculum` under torchrun: the first stage trains paper-crossing on both ranks, the
    second splits paper-crossing and dense-static between them; one policy in sync
    throughout, the summary says which rank trained what when, and a run resumed from the
    first stage's checkpoint goes on in the second."""
    out = tmp_path / "staged"
    staged = ["--mix", "dense-static", "--curriculum", "--nproc-per-node", "2"]
    subprocess.run(
        [sys.executable, *_train_cmd("--out", str(out), "--timesteps", str(2 * UPDATE),
                                      "--checkpoint-every", str(UPDATE), *staged)],
        env=_env(server_binary), check=True, capture_output=True, timeout=300,
    )  # fmt: skip
    summary = json.loads((out / "summary.json").read_text())
    stages = summary["stages"]
    assert [s["rank_scenarios"] for s in stages] == [[0, 0], [0, 1]]
    assert [len(s["scenarios"]) for s in stages] == [1, 2]
    assert [(s["start"], s["end"]) for s in stages] == [(0, UPDATE), (UPDATE, 2 * UPDATE)]
    assert summary["agent_steps"] == 2 * UPDATE
    assert summary["learner"]["updates_in_sync"] == 2
    assert summary["learner"]["rank_scenarios"] == [0, 1]
    mixed = json.loads((out / "scenario_mix1.json").read_text())
    assert mixed["name"] == "dense-static"

    # Back to the end of stage 1: the resumed run trains stage 2 alone.
    (out / "final_model.pt").unlink()
    (out / "checkpoints" / f"model_{2 * UPDATE}_steps.pt").unlink()
    (out / "scenario_mix1.json").unlink()
    subprocess.run(
        [sys.executable, "-m", "uav_env_train.cli", "--resume", "--out", str(out),
         "--no-progress", "--nproc-per-node", "2"],
        env=_env(server_binary), check=True, capture_output=True, timeout=300,
    )  # fmt: skip
    resumed = json.loads((out / "summary.json").read_text())
    assert resumed["resumed_from"] == UPDATE and resumed["agent_steps"] == 2 * UPDATE
    assert [s["rank_scenarios"] for s in resumed["stages"]] == [[0, 1]]
    assert json.loads((out / "scenario_mix1.json").read_text())["name"] == "dense-static"


def test_ranks_of_a_mix_must_share_the_uavs_per_arena_and_the_observations():
    from uav_env_train.torchrl_train import check_mix

    names = ["paper-crossing", "swarm-16", "city-3d"]
    same = (4, 2, "lidar:64")
    check_mix([(0, "{}", same), (0, "{}", same), (1, "{}", same)], names)
    with pytest.raises(SystemExit, match=r"swarm-16 and paper-crossing differ in UAVs per arena "
                                         r"\(16 and 4\)"):  # fmt: skip
        check_mix([(0, "{}", same), (1, "{}", (16, 2, "lidar:64"))], names)
    with pytest.raises(SystemExit, match="city-3d and paper-crossing differ in observations"):
        check_mix([(0, "{}", same), (2, "{}", (4, 3, "lidar:256"))], names)


def _children(pid: int) -> list[int]:
    """Process ids whose parent is `pid` (from /proc)."""
    out = []
    for entry in Path("/proc").iterdir():
        if entry.name.isdigit():
            try:
                stat = (entry / "stat").read_text()
            except OSError:
                continue
            if int(stat.rsplit(")", 1)[1].split()[1]) == pid:
                out.append(int(entry.name))
    return out


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="reads /proc")
def test_a_killed_rank_restarts_the_group_from_the_last_checkpoint(server_binary, tmp_path):
    """torchrun --max-restarts 1: SIGKILL one rank after a checkpoint; the group restarts,
    resumes from rank 0's last checkpoint and finishes the budget, losing at most one
    checkpoint interval; the killed rank's server does not outlive it."""
    out = tmp_path / "run"
    total = 8 * UPDATE
    cmd = _torchrun("--standalone", "--nproc-per-node", "2", "--max-restarts", "1",
                    *_train_cmd("--distributed", "--out", str(out), "--timesteps", str(total),
                                "--checkpoint-every", str(UPDATE)))  # fmt: skip
    log_path = tmp_path / "torchrun.log"
    with log_path.open("wb") as log:
        proc = subprocess.Popen(cmd, env=_env(server_binary), stdout=log,
                                stderr=subprocess.STDOUT, start_new_session=True)  # fmt: skip

    def log_tail() -> str:
        return log_path.read_text(errors="replace")[-4000:]

    try:
        deadline = time.monotonic() + 180
        while len(list((out / "checkpoints").glob("model_*_steps.pt"))) < 2:
            assert proc.poll() is None, log_tail()
            assert time.monotonic() < deadline, "no two checkpoints within 180 s"
            time.sleep(0.05)
        ranks = _children(proc.pid)
        assert len(ranks) == 2, ranks
        victim = max(ranks)
        servers = _children(victim)
        saved = max(int(p.name.split("_")[1]) for p in (out / "checkpoints").glob("*.pt"))
        os.kill(victim, signal.SIGKILL)
        proc.wait(timeout=300)
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
    assert proc.returncode == 0, log_tail()
    summary = json.loads((out / "summary.json").read_text())
    assert summary["learner"]["restarts"] == 1
    assert summary["agent_steps"] == total
    # It went on from a checkpoint at or after the last one seen before the kill.
    assert summary["resumed_from"] is not None and summary["resumed_from"] >= saved
    deadline = time.monotonic() + 15
    while any(Path(f"/proc/{pid}").exists() for pid in servers) and time.monotonic() < deadline:
        time.sleep(0.05)
    stat = [Path(f"/proc/{pid}/stat") for pid in servers]
    assert all(not s.exists() or ") Z " in s.read_text() for s in stat), "a server outlived"


def test_distributed_needs_torchrl_and_torchrun(tmp_path):
    out = tmp_path / "run"
    with pytest.raises(SystemExit, match="needs --framework torchrl"):
        train_main(["--distributed", "--out", str(out)])
    with pytest.raises(SystemExit, match="needs --framework torchrl"):
        train_main(["--nproc-per-node", "2", "--independent", "--out", str(out)])
    with pytest.raises(SystemExit, match="start it with"):
        train_main([*TINY, "--distributed", "--out", str(out)])
    assert not out.exists()


def test_more_ranks_than_arenas_is_refused_before_anything_is_written(tmp_path, monkeypatch):
    for name, value in (("RANK", "0"), ("WORLD_SIZE", "8"), ("LOCAL_RANK", "0"),
                        ("LOCAL_WORLD_SIZE", "8")):  # fmt: skip
        monkeypatch.setenv(name, value)
    out = tmp_path / "run"
    with pytest.raises(SystemExit, match="world size 8 is larger than --arenas 4"):
        train_main([*TINY, "--distributed", "--out", str(out)])
    monkeypatch.setenv("WORLD_SIZE", "3")
    with pytest.raises(SystemExit, match="does not split evenly over 3 ranks"):
        train_main([*TINY, "--distributed", "--out", str(out)])
    # The launcher refuses it once, before starting torchrun.
    for name in ("RANK", "WORLD_SIZE", "LOCAL_RANK", "LOCAL_WORLD_SIZE"):
        monkeypatch.delenv(name)
    with pytest.raises(SystemExit, match="world size 8 is larger than --arenas 4"):
        train_main([*TINY, "--nproc-per-node", "4", "--nnodes", "2", "--rdzv-endpoint", "h:1",
                    "--out", str(out)])  # fmt: skip
    assert not out.exists()


def test_an_unreachable_rendezvous_fails_with_a_clear_error(server_binary, tmp_path):
    """A rendezvous endpoint that does not resolve: torchrun gives up within the timeout, the
    command says which endpoint failed, exits non-zero, and no rank wrote anything."""
    out = tmp_path / "run"
    proc = subprocess.run(
        [sys.executable, *_train_cmd("--out", str(out), "--nproc-per-node", "1", "--nnodes", "2",
                                     "--rdzv-endpoint", "no-such-host.invalid:29400",
                                     "--rdzv-timeout", "5")],
        env=_env(server_binary), capture_output=True, text=True, timeout=120,
    )  # fmt: skip
    assert proc.returncode != 0
    last = proc.stderr.strip().splitlines()[-1]
    assert "rendezvous at no-such-host.invalid:29400 failed" in last, proc.stderr[-2000:]
    assert not out.exists()


def test_the_launcher_passes_every_rank_the_command_without_its_own_flags():
    from uav_env_train.launch import torchrun_command

    argv = ["--framework", "torchrl", "--nproc-per-node", "4", "--nnodes=2", "--rdzv-endpoint",
            "node0:29400", "--max-restarts", "2", "--out", "runs/x"]  # fmt: skip
    cmd = torchrun_command(argv, 4, nnodes=2, endpoint="node0:29400", max_restarts=2)
    import torch.distributed.run as torchrun

    launcher = torchrun.get_args_parser().parse_args(cmd[3:])
    assert (launcher.nproc_per_node, launcher.nnodes, launcher.rdzv_endpoint) == (
        "4", "2", "node0:29400")  # fmt: skip
    assert launcher.max_restarts == 2 and launcher.module
    assert launcher.training_script == "uav_env_train.cli"
    assert launcher.training_script_args == ["--framework", "torchrl", "--out", "runs/x",
                                             "--distributed"]  # fmt: skip
    with pytest.raises(SystemExit, match="go with --nproc-per-node"):
        train_main([*TINY, "--max-restarts", "1", "--out", "runs/never"])
