"""One rank of `test_distributed.py`'s statistics check, started by torchrun:

    python -m torch.distributed.run --standalone --nproc-per-node 2 distributed_worker.py OUT

Every rank draws its own data with `rank_data(rank)`, runs it through the trainer's collectives
(running statistics merged over ranks, advantages standardized over ranks, gradients averaged)
and saves what it ends with in OUT/rank<r>.npz; the test compares that with one process's
computation over the union of the ranks' data.
"""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np
import torch

from uav_env_train.distributed import Ranks
from uav_env_train.normalization import ObsNormalizer, ReturnScaler

OBS_DIM, UAVS, BATCHES, MINIBATCHES = 5, 3, 4, 3


def rank_data(rank: int) -> dict[str, np.ndarray]:
    """Rank `rank`'s inputs: ranks see different sizes and distributions."""
    rng = np.random.default_rng(100 + rank)
    rows = 6 + 4 * rank
    return {
        "obs": rng.normal(rank, 1 + rank, size=(BATCHES, rows, UAVS, OBS_DIM)),
        "reward": rng.normal(0.5 * rank, 2.0, size=(BATCHES, rows, UAVS)),
        "done": rng.random((BATCHES, rows, UAVS)) < 0.2,
        "advantage": rng.normal(rank, 3.0, size=(MINIBATCHES, 8, UAVS, 1)).astype(np.float32),
        "x": rng.normal(size=(16, OBS_DIM)).astype(np.float32),
    }


def model() -> torch.nn.Linear:
    torch.manual_seed(0)
    return torch.nn.Linear(OBS_DIM, 2)


def main(out: Path) -> int:
    ranks = Ranks.from_env()
    ranks.open(torch.device("cpu"))
    try:
        data = rank_data(ranks.rank)
        norm = ObsNormalizer(OBS_DIM, merger=ranks.merge_moments)
        rows = data["obs"].shape[1]
        scaler = ReturnScaler(0.9, (rows, UAVS), merger=ranks.merge_moments)
        for k in range(BATCHES):
            norm.update(data["obs"][k])
            scaler(data["reward"][k], data["done"][k])
        advantages = [torch.from_numpy(a) for a in data["advantage"]]
        standardized = ranks.standardize_advantages(advantages)
        net = model()
        net(torch.from_numpy(data["x"])).pow(2).mean().backward()
        params = list(net.parameters())
        ranks.average_gradients(params)
        np.savez(
            out / f"rank{ranks.rank}.npz",
            obs_mean=norm.stats.mean,
            obs_var=norm.stats.var,
            obs_count=norm.stats.count,
            ret_var=scaler.stats.var,
            advantage=torch.stack(standardized).numpy(),
            grad_weight=params[0].grad.numpy(),
            grad_bias=params[1].grad.numpy(),
        )
    finally:
        ranks.close()
    return 0


if __name__ == "__main__":
    sys.exit(main(Path(sys.argv[1])))
