"""End-to-end throughput and latency of `VectorClient.step` against local servers.

    python benchmarks/bench_vector.py                      # A = 1, 64, 256; prints markdown
    python benchmarks/bench_vector.py --arenas 1 256 --steps 500 --json results.json

Scenario: paper-crossing (4 UAVs, 64 LiDAR rays), RESPAWN + SAME_STEP so arenas never stop,
random actions drawn once up front. For every arena count it measures unary Step and
StepStream on one server, and both again over two local servers (the arenas split between
them; skipped for A = 1), and both again with the batch split into two half batches (two
sessions on one server) stepped EnvPool-style with `step_async` / `step_wait`: one half's
step is in flight while the other's result is read and its next step sent ("2 lanes").
Every configuration runs over in-message tensors and again over same-host shared memory
("+shm": the tensors go through a file the client and server map, see uav_env.shm), and
over that file's doorbell ("doorbell": a byte on a Unix socket per step, no gRPC call).
The ceiling is the same configuration stepped in-process through the Rust simulator (the
`inprocess` example of the Rust client, run with the same arena counts and step counts; it is
built if missing): its rows are "in-process", and every row's last column is its share of it.
Each configuration runs
`--warmup` untimed steps, then `--steps` timed ones; "agent-steps/s" is A·U·steps / elapsed and
"p50"/"p99" are per-step latencies. With `--rounds N` everything (the ceiling too) is measured
N times, on fresh servers each round, and each configuration's best round is kept (highest
agent-steps/s): on a shared machine that compares each path and its ceiling at their least
disturbed. The servers are `uav-env-server` processes found as
LocalServer finds them (release build first); all of them share this machine's cores with
the client.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import statistics
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from uav_env import LocalServer, VectorClient
from uav_env.server import find_server_binary


def cpu_seconds(pid: int | None) -> float | None:
    """CPU time of every thread of process `pid` so far (Linux schedstat), else None."""
    if pid is None:
        return None
    try:
        tasks = Path(f"/proc/{pid}/task").iterdir()
        return sum(int((t / "schedstat").read_text().split()[0]) for t in tasks) / 1e9
    except OSError:
        return None


class CpuMeter:
    """Client (this process) and server CPU per step over a timed loop."""

    def __init__(self, server_pids: list[int | None]) -> None:
        self.pids = server_pids
        self.client = time.process_time()
        self.server = [cpu_seconds(p) for p in server_pids]

    def per_step(self, steps: int) -> dict:
        server = [cpu_seconds(p) for p in self.pids]
        pairs = zip(self.server, server, strict=True)
        known = [b - a for a, b in pairs if a is not None and b is not None]
        return {
            "client_cpu_us": (time.process_time() - self.client) / steps * 1e6,
            "server_cpu_us": sum(known) / steps * 1e6 if known else None,
        }


def result_row(
    arenas: int,
    uavs: int,
    transport: str,
    servers: int,
    latencies: np.ndarray,
    elapsed: float,
    cpu: dict,
) -> dict:
    steps = len(latencies)
    return {
        **cpu,
        "arenas": arenas,
        "uavs": uavs,
        "agents": arenas * uavs,
        "transport": transport,
        "servers": servers,
        "steps": steps,
        "agent_steps_per_s": arenas * uavs * steps / elapsed,
        "steps_per_s": steps / elapsed,
        "p50_us": float(np.percentile(latencies, 50) * 1e6),
        "p99_us": float(np.percentile(latencies, 99) * 1e6),
        "mean_us": float(statistics.fmean(latencies) * 1e6),
    }


#: Paths as (shared memory, doorbell).
PATHS = {"messages": (False, False), "shm": (True, False), "doorbell": (True, True)}


def transport_name(stream: bool, path: str) -> str:
    if path == "doorbell":
        return "doorbell"
    return ("stream" if stream else "unary") + ("+shm" if path == "shm" else "")


def bench(
    addresses,
    arenas: int,
    stream: bool,
    steps: int,
    warmup: int,
    seed: int,
    pids=(),
    path: str = "messages",
) -> dict:
    shm, doorbell = PATHS[path]
    with VectorClient(
        addresses,
        preset="paper-crossing",
        num_arenas=arenas,
        seed=seed,
        autoreset="same_step",
        done_mode="respawn",
        stream=stream,
        shared_memory=shm,
        doorbell=doorbell,
    ) as env:
        assert len(env.shared_memory_servers) == (len(addresses) if shm else 0)
        u, d = env.uavs_per_arena, env.act_dim
        assert env.spec.lidar.num_rays == 64 and u == 4
        rng = np.random.default_rng(seed)
        actions = rng.uniform(-1, 1, size=(16, arenas, u, d)).astype(np.float32)
        env.reset()
        for i in range(warmup):
            env.step(actions[i % 16])
        latencies = np.empty(steps)
        cpu = CpuMeter(list(pids))
        start = time.perf_counter()
        for i in range(steps):
            t0 = time.perf_counter()
            env.step(actions[i % 16])
            latencies[i] = time.perf_counter() - t0
        elapsed = time.perf_counter() - start
        used = cpu.per_step(steps)
    transport = transport_name(stream, path)
    return result_row(arenas, u, transport, len(addresses), latencies, elapsed, used)


def bench_lanes(
    address,
    arenas: int,
    stream: bool,
    steps: int,
    warmup: int,
    seed: int,
    lanes: int = 2,
    pid: int | None = None,
    path: str = "messages",
) -> dict:
    """`lanes` VectorClients of arenas / lanes each, their steps kept in flight in turn."""
    assert arenas % lanes == 0
    share = arenas // lanes
    clients = [
        VectorClient(
            address,
            preset="paper-crossing",
            num_arenas=share,
            seed=seed + k * share,
            autoreset="same_step",
            done_mode="respawn",
            stream=stream,
            shared_memory=PATHS[path][0],
            doorbell=PATHS[path][1],
        )
        for k in range(lanes)
    ]
    try:
        u, d = clients[0].uavs_per_arena, clients[0].act_dim
        rng = np.random.default_rng(seed)
        actions = rng.uniform(-1, 1, size=(16, lanes, share, u, d)).astype(np.float32)
        for c in clients:
            c.reset()
        for k, c in enumerate(clients):
            c.step_async(actions[0, k])
        latencies = np.empty(steps)
        start = time.perf_counter()
        cpu = CpuMeter([pid])
        for i in range(1, warmup + steps + 1):
            if i == warmup + 1:
                start = time.perf_counter()
                cpu = CpuMeter([pid])
            t0 = time.perf_counter()
            for k, c in enumerate(clients):
                c.step_wait()
                c.step_async(actions[i % 16, k])
            if i > warmup:
                latencies[i - warmup - 1] = time.perf_counter() - t0
        elapsed = time.perf_counter() - start
        used = cpu.per_step(steps)
        for c in clients:
            c.step_wait()
    finally:
        for c in clients:
            c.close()
    transport = f"{transport_name(stream, path)}, {lanes} lanes"
    return result_row(arenas, u, transport, 1, latencies, elapsed, used)


WORKSPACE = Path(__file__).resolve().parents[3]


def in_process(arenas: list[int], steps: int, warmup: int, seed: int) -> dict[int, float]:
    """Agent-steps/s of the same configurations stepped in-process (Rust `inprocess` example)."""
    binary = WORKSPACE / "target" / "release" / "examples" / "inprocess"
    if not binary.exists():
        subprocess.run(
            ["cargo", "build", "--release", "-q", "-p", "uav-env-client", "--example", "inprocess"],
            cwd=WORKSPACE,
            check=True,
        )
    args = ["--steps", str(steps), "--warmup", str(warmup), "--seed", str(seed), "--arenas"]
    out = subprocess.run(
        [str(binary), *args, *map(str, arenas)], check=True, capture_output=True, text=True
    ).stdout
    rates = (json.loads(line) for line in out.splitlines() if line.strip())
    return {r["arenas"]: r["agent_steps_per_s"] for r in rates}


def markdown(rows: list[dict]) -> str:
    lines = [
        "| arenas (A) | agents (A·U) | transport | servers | agent-steps/s | steps/s | p50 | p99 "
        "| client CPU / step | server CPU / step | vs in-process |",
        "|---:|---:|---|---:|---:|---:|---:|---:|---:|---:|---:|",
    ]
    for r in rows:
        share = r.get("vs_in_process")
        lines.append(
            f"| {r['arenas']} | {r['agents']} | {r['transport']} | {r['servers']} "
            f"| {r['agent_steps_per_s']:,.0f} | {r['steps_per_s']:,.0f} "
            f"| {_us(r['p50_us'])} | {_us(r['p99_us'])} "
            f"| {_us(r['client_cpu_us'])} | {_us(r['server_cpu_us'])} "
            f"| {'-' if share is None else f'{100 * share:.0f}%'} |"
        )
    return "\n".join(lines)


def _us(value: float | None) -> str:
    if value is None:
        return "-"
    return f"{value:,.0f} µs" if value < 10_000 else f"{value / 1000:,.1f} ms"


def one_round(args: argparse.Namespace, binary: Path, server_args: list[str], report) -> list[dict]:
    """Every configuration once, on fresh servers, then the in-process ceiling."""
    rows = []
    with LocalServer(binary, args=server_args) as one, LocalServer(binary, args=server_args) as two:
        for arenas in args.arenas:
            configs = [([one.address], False), ([one.address], True)]
            if not args.no_two_servers and arenas > 1:
                configs += [([one.address, two.address], False), ([one.address, two.address], True)]
            for path in args.paths:
                # The doorbell steps the same way whatever `stream` says: measure it once.
                for addresses, stream in configs:
                    if path == "doorbell" and stream:
                        continue
                    pids = [s.pid for s in (one, two) if s.address in addresses]
                    row = bench(
                        addresses, arenas, stream, args.steps, args.warmup, args.seed, pids, path
                    )
                    rows.append(row)
                    report(row)
            if args.lanes > 1 and arenas % args.lanes == 0 and arenas > 1:
                for path in args.paths:
                    for stream in (False, True):
                        if path == "doorbell" and stream:
                            continue
                        row = bench_lanes(
                            one.address,
                            *(arenas, stream, args.steps, args.warmup, args.seed, args.lanes),
                            pid=one.pid,
                            path=path,
                        )
                        rows.append(row)
                        report(row)
    for arenas, rate in in_process(args.arenas, args.steps, args.warmup, args.seed).items():
        steps = args.steps
        rows.append(
            {
                "arenas": arenas,
                "uavs": 4,
                "agents": arenas * 4,
                "transport": "in-process",
                "servers": 0,
                "steps": steps,
                "agent_steps_per_s": rate,
                "steps_per_s": rate / (arenas * 4),
                "p50_us": None,
                "p99_us": None,
                "mean_us": None,
                "client_cpu_us": None,
                "server_cpu_us": None,
            }
        )
    return rows


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--arenas", type=int, nargs="+", default=[1, 64, 256])
    parser.add_argument("--steps", type=int, default=1000, help="timed steps per configuration")
    parser.add_argument("--warmup", type=int, default=100)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--binary", help="uav-env-server to run (default: as LocalServer finds it)")
    parser.add_argument("--server-threads", type=int, default=0, help="--threads of each server")
    parser.add_argument("--no-two-servers", action="store_true")
    parser.add_argument("--lanes", type=int, default=2, help="half batches in flight (1: off)")
    parser.add_argument(
        "--paths",
        nargs="+",
        choices=tuple(PATHS),
        default=list(PATHS),
        help="in-message tensors, same-host shared memory, and its doorbell (default: all)",
    )
    parser.add_argument(
        "--rounds",
        type=int,
        default=1,
        help="measure everything (the in-process ceiling too) this many times and keep each "
        "configuration's best round, which filters out other load on a shared machine",
    )
    parser.add_argument("--json", type=Path, help="also write the rows as JSON here")
    args = parser.parse_args(argv)

    binary = Path(args.binary) if args.binary else find_server_binary()
    server_args = ["--threads", str(args.server_threads)]
    print(
        f"server: {binary}\nmachine: {platform.machine()}, {os.cpu_count()} CPUs, "
        f"Python {platform.python_version()}, numpy {np.__version__}\n",
        file=sys.stderr,
    )

    def report(row: dict) -> None:
        print(
            f"A={row['arenas']:4d} {row['transport']:20s} servers={row['servers']}: "
            f"{row['agent_steps_per_s']:12,.0f} agent-steps/s, p50 {row['p50_us']:9.0f} µs, "
            f"CPU/step client {_us(row['client_cpu_us'])}, server {_us(row['server_cpu_us'])}",
            file=sys.stderr,
        )

    best: dict[tuple, dict] = {}
    for round_ in range(args.rounds):
        if args.rounds > 1:
            print(f"round {round_ + 1} of {args.rounds}", file=sys.stderr)
        for row in one_round(args, binary, server_args, report):
            key = (row["arenas"], row["transport"], row["servers"])
            if key not in best or row["agent_steps_per_s"] > best[key]["agent_steps_per_s"]:
                best[key] = row
    rows = list(best.values())
    ceiling = {r["arenas"]: r["agent_steps_per_s"] for r in rows if r["transport"] == "in-process"}
    for row in rows:
        if row["arenas"] in ceiling:
            row["vs_in_process"] = row["agent_steps_per_s"] / ceiling[row["arenas"]]
    rows.sort(key=lambda r: r["arenas"])
    print(markdown(rows))
    if args.json:
        args.json.write_text(json.dumps(rows, indent=2))
    return 0


if __name__ == "__main__":
    sys.exit(main())
