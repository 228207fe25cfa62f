"""What the global state (``observation.global_state``) costs end to end: `VectorClient.step`
throughput with it off and on, interleaved on one local server.

    python benchmarks/bench_global_state.py    # paper-crossing and dynamic, A = 64, 256
    python benchmarks/bench_global_state.py --presets dynamic --arenas 256 --rounds 5

For each preset and arena count, a session with the state off and one with it on (RESPAWN +
SAME_STEP, random actions drawn once, the client's default transport: the shared-memory
doorbell for a local server) are stepped in alternating blocks of `--steps` timed steps after
`--warmup` untimed ones, `--rounds` times; the table gives each one's median agent-steps/s
(A·U·steps / elapsed) over the rounds and the ratio on/off. Prints markdown.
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


def rate(client: VectorClient, actions: np.ndarray, steps: int) -> float:
    """Agent-steps/s of `steps` steps with `actions`."""
    start = time.perf_counter()
    for _ in range(steps):
        client.step(actions)
    elapsed = time.perf_counter() - start
    return client.num_arenas * client.uavs_per_arena * steps / elapsed


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--presets", nargs="+", default=["paper-crossing", "dynamic"])
    p.add_argument("--arenas", nargs="+", type=int, default=[64, 256])
    p.add_argument("--steps", type=int, default=300)
    p.add_argument("--warmup", type=int, default=30)
    p.add_argument("--rounds", type=int, default=5)
    args = p.parse_args()
    print("| preset | A | S | off (agent-steps/s) | on (agent-steps/s) | on / off |")
    print("|---|---:|---:|---:|---:|---:|")
    with LocalServer() as server:
        for preset in args.presets:
            for arenas in args.arenas:
                clients = {
                    on: VectorClient(
                        server.address,
                        preset=preset,
                        config={"observation": {"global_state": True}} if on else None,
                        num_arenas=arenas,
                        autoreset="same_step",
                        done_mode="respawn",
                    )
                    for on in (False, True)
                }
                try:
                    c = clients[False]
                    rng = np.random.default_rng(0)
                    actions = rng.uniform(-1, 1, (arenas, c.uavs_per_arena, c.act_dim))
                    actions = actions.astype(np.float32)
                    rates: dict[bool, list[float]] = {False: [], True: []}
                    for client in clients.values():
                        client.reset()
                        rate(client, actions, args.warmup)
                    for _ in range(args.rounds):
                        for on, client in clients.items():
                            rates[on].append(rate(client, actions, args.steps))
                    off, on = (statistics.median(rates[k]) for k in (False, True))
                    s = clients[True].state_dim
                    print(
                        f"| `{preset}` | {arenas} | {s} | {off / 1e3:,.0f} k | {on / 1e3:,.0f} k"
                        f" | {on / off:.2f} |"
                    )
                finally:
                    for client in clients.values():
                        client.close()


if __name__ == "__main__":
    main()
