"""A/B of two `uav-env-server` builds under the same `VectorClient` loop, interleaved.

    python benchmarks/ab_servers.py OLD_BINARY NEW_BINARY                 # A = 256, 10 blocks
    python benchmarks/ab_servers.py OLD NEW --arenas 1 --block 2000 --blocks 8

On a shared machine whose speed drifts by tens of percent within minutes, two separate benchmark
runs cannot show a change of a few percent. This script starts both servers, opens one
`VectorClient` on each (paper-crossing, RESPAWN + SAME_STEP, random actions, the default
same-host path: the doorbell), and steps them in alternating blocks (A B, B A, A B, ...), so
both see the same drift. It prints each server's median time per step over the blocks, the
ratio B / A, and in how many block pairs B was the faster.
"""

from __future__ import annotations

import argparse
import statistics
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from uav_env import LocalServer, VectorClient


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("a", type=Path, help="server binary A (the baseline)")
    parser.add_argument("b", type=Path, help="server binary B")
    parser.add_argument("--arenas", type=int, default=256)
    parser.add_argument("--block", type=int, default=300, help="steps per block")
    parser.add_argument("--blocks", type=int, default=10, help="blocks per server")
    parser.add_argument("--warmup", type=int, default=50)
    args = parser.parse_args(argv)

    with LocalServer(args.a) as server_a, LocalServer(args.b) as server_b:
        envs = [
            VectorClient(
                s.address,
                preset="paper-crossing",
                num_arenas=args.arenas,
                seed=1,
                autoreset="same_step",
                done_mode="respawn",
            )
            for s in (server_a, server_b)
        ]
        try:
            rng = np.random.default_rng(0)
            shape = (16, args.arenas, envs[0].uavs_per_arena, envs[0].act_dim)
            actions = rng.uniform(-1, 1, size=shape).astype(np.float32)
            for env in envs:
                env.reset()
                for i in range(args.warmup):
                    env.step(actions[i % 16])
            per_step: list[list[float]] = [[], []]
            for block in range(args.blocks):
                for k in (0, 1) if block % 2 == 0 else (1, 0):
                    start = time.perf_counter()
                    for i in range(args.block):
                        envs[k].step(actions[i % 16])
                    per_step[k].append((time.perf_counter() - start) / args.block * 1e6)
        finally:
            for env in envs:
                env.close()
    a, b = per_step
    for name, times in (("A", a), ("B", b)):
        blocks = ", ".join(f"{t:.0f}" for t in times)
        print(f"{name}: median {statistics.median(times):,.0f} µs per step (blocks: {blocks})")
    faster = sum(y < x for x, y in zip(a, b, strict=True))
    print(
        f"B / A = {statistics.median(b) / statistics.median(a):.3f}; "
        f"B faster in {faster} of {args.blocks} block pairs"
    )
    return 0


if __name__ == "__main__":
    sys.exit(main())
