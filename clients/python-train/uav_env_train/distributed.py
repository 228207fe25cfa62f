"""Data-parallel PPO across processes and machines (DD-PPO) on `torch.distributed`.

`torchrun` starts the processes (ranks) and rendezvous; this module only reads what it set
(``RANK``, ``WORLD_SIZE``, ``LOCAL_RANK``, ``LOCAL_WORLD_SIZE``, ``TORCHELASTIC_RESTART_COUNT``)
and opens the process group. Each rank collects its own rollouts on its own share of the arenas
and servers; the actor's and the critic's gradients are averaged over the ranks after every
minibatch (`Ranks.average_gradients`); the running statistics that PPO normalizes with are
merged over all ranks (`Ranks.merge_moments`, `Ranks.sum`), so a W-rank run is the algorithm of
a 1-rank run on the same total batch. Rank 0 alone writes.

Collectives run on two groups: the default one (gloo on CPU, NCCL on GPU) for gradients, and a
gloo group for the small CPU-side statistics and objects, so the statistics never travel through
a GPU.
"""

from __future__ import annotations

import hashlib
import os
import sys
from collections.abc import Sequence
from dataclasses import dataclass, field
from datetime import timedelta
from typing import Any

import numpy as np
from uav_env.connection import Connection, Credentials, dns_name, resolve

from .normalization import Moments, merge_moments

#: Environment variables torchrun sets for every rank.
TORCHRUN_ENV = ("RANK", "WORLD_SIZE", "LOCAL_RANK", "LOCAL_WORLD_SIZE")
#: torchrun's switch for a fresh store per restarted group (see `launch.FRESH_STORE_ENV`).
SHARED_STORE_OFF = "TORCH_DISABLE_SHARE_RDZV_TCP_STORE"
#: How long a collective waits for the slowest rank before the group fails.
COLLECTIVE_TIMEOUT = timedelta(minutes=10)


def launched_by_torchrun() -> bool:
    """True in a process that torchrun (torch.distributed.run) started."""
    return all(name in os.environ for name in TORCHRUN_ENV)


def usable_cpus() -> int:
    """CPUs this process may run on (its affinity mask; cgroup quotas are not read)."""
    if hasattr(os, "sched_getaffinity"):
        return max(len(os.sched_getaffinity(0)), 1)
    return max(os.cpu_count() or 1, 1)


def default_threads(local_ranks: int) -> int:
    """Torch threads per rank when --threads is not given: the machine's CPUs shared evenly
    among the ranks on it (BENCHMARKS.md, "Distributed training", measured the choices)."""
    return max(usable_cpus() // max(local_ranks, 1), 1)


def resolve_device(choice: str, local_rank: int = 0) -> Any:
    """`--device`: "cpu", "cuda" (this rank's GPU: cuda:LOCAL_RANK) or "auto" (cuda when
    available). ValueError for cuda without a GPU."""
    import torch

    if choice not in ("auto", "cpu", "cuda"):
        raise ValueError(f"--device must be auto, cpu or cuda, got {choice!r}")
    if choice == "auto":
        choice = "cuda" if torch.cuda.is_available() else "cpu"
    if choice == "cpu":
        return torch.device("cpu")
    if not torch.cuda.is_available():
        raise ValueError("--device cuda: torch sees no CUDA device here (try --device auto)")
    return torch.device("cuda", local_rank % torch.cuda.device_count())


def shard_arenas(total: int, world: int, rank: int) -> tuple[int, int]:
    """(first global arena, count) of `rank`'s share: equal shares of `total` in rank order, so
    the union over ranks is arenas 0..total-1, each seeded seed + its global index as in a
    1-rank run. Equal shares keep every rank's gradient the mean over the same number of
    samples, which the average of the ranks' gradients needs to equal the 1-rank gradient."""
    if world > total:
        raise ValueError(
            f"world size {world} is larger than --arenas {total}: each rank needs an arena"
        )
    if total % world:
        below, above = total - total % world, total - total % world + world
        raise ValueError(
            f"--arenas {total} does not split evenly over {world} ranks (each rank must hold "
            f"as many arenas); use {below} or {above}"
        )
    share = total // world
    return rank * share, share


def shard_scenarios(count: int, world: int, rank: int) -> int:
    """Which of `count` scenarios (``--scenario`` then each ``--mix``) `rank` trains: equal
    blocks of consecutive ranks, so scenario k holds a contiguous range of global arenas, in
    order, as the SB3 mix does. ValueError unless the world size is a multiple of `count`."""
    if world % count:
        raise ValueError(
            f"--mix over {count} scenarios trains one scenario per rank: the world size "
            f"({world}) must be a multiple of {count}"
        )
    return rank * count // world


def shard_servers(targets: Sequence[str], world: int, rank: int) -> list[tuple[str, str | None]]:
    """`rank`'s servers among `targets` ("host:port" or "dns:///name:port", each name expanded
    to every address it resolves to, in the sorted order every rank sees), as (address, the
    dns name it came from or None): every world-th server from the rank's index on; with
    fewer servers than ranks, ranks share server rank mod S."""
    expanded = [(address, dns_name(t)) for t in targets for address in resolve(t)]
    if not expanded:
        return []
    if len(expanded) < world:
        return [expanded[rank % len(expanded)]]
    return expanded[rank::world]


def connect_shard(shard: Sequence[tuple[str, str | None]], timeout: float) -> list[Connection]:
    """Connections to a `shard_servers` share, with the environment's credentials; a server
    found through a dns: name is verified against that name under TLS, as `connect_all` does."""
    creds = Credentials.from_env()
    connections: list[Connection] = []
    try:
        for address, name in shard:
            connections.append(
                Connection(address, timeout=timeout, credentials=creds.with_server_name(name))
            )
    except BaseException:
        for c in connections:
            c.close()
        raise
    return connections


def digest(state: dict[str, Any]) -> str:
    """SHA-256 over the bytes of every tensor of a state dict, in key order: equal digests on
    every rank mean bit-identical parameters."""
    h = hashlib.sha256()
    for key in sorted(state):
        value = state[key]
        h.update(key.encode())
        h.update(value.detach().cpu().contiguous().numpy().tobytes())
    return h.hexdigest()


@dataclass
class Ranks:
    """This process's place in the group (rank 0 of 1 when not distributed) and the
    collectives the trainer uses. Every method is a no-op on one rank."""

    rank: int = 0
    world: int = 1
    local_rank: int = 0
    local_world: int = 1
    #: How many times torchrun has restarted the group (0 on the first start).
    restarts: int = 0
    _stats_group: Any = field(default=None, repr=False)

    @classmethod
    def from_env(cls) -> Ranks:
        """The ranks torchrun describes in the environment (before the group is opened)."""
        env = os.environ
        return cls(
            rank=int(env["RANK"]),
            world=int(env["WORLD_SIZE"]),
            local_rank=int(env["LOCAL_RANK"]),
            local_world=int(env["LOCAL_WORLD_SIZE"]),
            restarts=int(env.get("TORCHELASTIC_RESTART_COUNT", "0")),
        )

    @property
    def main(self) -> bool:
        """True on the rank that writes (TensorBoard, checkpoints, summary)."""
        return self.rank == 0

    @property
    def distributed(self) -> bool:
        return self.world > 1

    def open(self, device: Any) -> None:
        """Joins the process group (NCCL for a CUDA device, else gloo) and opens the gloo
        group for statistics."""
        import torch.distributed as dist

        restarts_allowed = int(os.environ.get("TORCHELASTIC_MAX_RESTARTS", "0")) > 0
        if restarts_allowed and os.environ.get(SHARED_STORE_OFF) != "1" and self.main:
            print(
                f"uav-env-train: warning: torchrun may restart this group, but {SHARED_STORE_OFF}"
                " is not 1: a restarted group can then read the old group's addresses and fail "
                "or hang (pytorch/pytorch#135712); set it in torchrun's environment",
                file=sys.stderr,
            )

        backend = "nccl" if device.type == "cuda" else "gloo"
        if device.type == "cuda":
            import torch

            torch.cuda.set_device(device)
        dist.init_process_group(backend, timeout=COLLECTIVE_TIMEOUT)
        self._stats_group = dist.new_group(backend="gloo") if backend != "gloo" else None

    def close(self) -> None:
        import torch.distributed as dist

        if dist.is_available() and dist.is_initialized():
            dist.destroy_process_group()

    def merge_moments(self, parts: list[Moments]) -> list[Moments]:
        """For each of this rank's batch moments in `parts`, the moments of the union of that
        batch over every rank: one all-gather for all of them (a `MomentsMerger`)."""
        if not self.distributed:
            return parts
        import torch
        import torch.distributed as dist

        flat = [np.concatenate([[n], np.ravel(m), np.ravel(v)]) for n, m, v in parts]
        mine = torch.from_numpy(np.concatenate(flat).astype(np.float64))
        gathered = [torch.empty_like(mine) for _ in range(self.world)]
        dist.all_gather(gathered, mine, group=self._stats_group)
        ranks = [g.numpy() for g in gathered]
        out, offset = [], 0
        for _, m, v in parts:
            d = np.size(m)
            per_rank = [
                (float(a[offset]), a[offset + 1 : offset + 1 + d].reshape(np.shape(m)),
                 a[offset + 1 + d : offset + 1 + 2 * d].reshape(np.shape(v)))
                for a in ranks
            ]  # fmt: skip
            out.append(merge_moments(per_rank))
            offset += 1 + 2 * d
        return out

    def sum(self, tensor: Any) -> Any:
        """`tensor` summed over ranks (on every rank), on the tensor's own device."""
        if not self.distributed:
            return tensor
        import torch.distributed as dist

        out = tensor.clone()
        group = self._stats_group if out.device.type == "cpu" else None
        dist.all_reduce(out, group=group)
        return out

    def broadcast_parameters(self, params: Sequence[Any]) -> None:
        """Overwrites every rank's `params` with rank 0's (the starting point of a run)."""
        if not self.distributed:
            return
        import torch.distributed as dist

        for p in params:
            dist.broadcast(p.data, src=0)

    def average_gradients(self, params: Sequence[Any]) -> None:
        """Replaces each parameter's gradient by its mean over the ranks, in one all-reduce of
        all gradients flattened together (see ARCHITECTURE.md for why not DDP)."""
        if not self.distributed:
            return
        import torch
        import torch.distributed as dist

        grads = [p.grad for p in params if p.grad is not None]
        flat = torch.cat([g.reshape(-1) for g in grads])
        dist.all_reduce(flat)
        flat /= self.world
        offset = 0
        for g in grads:
            g.copy_(flat[offset : offset + g.numel()].view_as(g))
            offset += g.numel()

    def standardize_advantages(self, advantages: list[Any]) -> list[Any]:
        """Each minibatch's advantages [M, U, 1] standardized per UAV index over that minibatch on
        every rank together (the global minibatch a 1-rank run draws), as the loss's own
        `normalize_advantage` (excluding dim -2) standardizes one. One collective for a whole epoch:
        gloo's all-reduce costs about the same whatever its size (BENCHMARKS.md, "Distributed
        training")."""
        import torch

        first = advantages[0]
        u = first.shape[-2]
        dims = tuple(d for d in range(first.dim()) if d != first.dim() - 2)
        rows = []
        for adv in advantages:
            wide = adv.double()
            count = torch.full((1,), adv.numel() / u, dtype=torch.float64, device=adv.device)
            rows.append(torch.cat([wide.sum(dims), (wide * wide).sum(dims), count]))
        sums = self.sum(torch.stack(rows))
        eps = torch.finfo(torch.float).resolution  # the loss's own floor
        shape = [1] * first.dim()
        shape[-2] = u
        out = []
        for adv, row in zip(advantages, sums, strict=True):
            n = row[-1]
            mean = row[:u] / n
            # The loss standardizes with torch's unbiased std: the same over the union.
            var = (row[u : 2 * u] - n * mean * mean) / (n - 1).clamp_min(1)
            std = var.clamp_min(0).sqrt().reshape(shape)
            out.append(((adv.double() - mean.reshape(shape)) / std.clamp_min(eps)).to(adv.dtype))
        return out

    def check_same(self, value: str, what: str) -> None:
        """Raises RuntimeError unless every rank holds the same `value` (a digest of `what`)."""
        if not self.distributed:
            return
        values = self.gather(value)
        if len(set(values)) != 1:
            raise RuntimeError(f"ranks differ in {what}: {values}")

    def gather(self, obj: Any) -> list[Any]:
        """Every rank's `obj`, in rank order, on every rank (picklable objects)."""
        if not self.distributed:
            return [obj]
        import torch.distributed as dist

        out: list[Any] = [None] * self.world
        dist.all_gather_object(out, obj, group=self._stats_group)
        return out

    def broadcast(self, obj: Any) -> Any:
        """Rank 0's `obj` on every rank."""
        if not self.distributed:
            return obj
        import torch.distributed as dist

        box = [obj if self.main else None]
        dist.broadcast_object_list(box, src=0, group=self._stats_group)
        return box[0]


__all__ = [
    "COLLECTIVE_TIMEOUT",
    "Ranks",
    "connect_shard",
    "default_threads",
    "digest",
    "launched_by_torchrun",
    "resolve_device",
    "shard_arenas",
    "shard_scenarios",
    "shard_servers",
    "usable_cpus",
]
