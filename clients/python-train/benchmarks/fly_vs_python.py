"""Issue 19's throughput check: the Rust actor (the `fly` example, tract) against the Python
rollout loop (`run_episodes` + `OnnxController`, onnxruntime) with the same exported policy on
the same evaluation episodes, 32 arenas x 4 UAVs, one local server, side by side (twice):
wall-clock agent steps per second and each client's own CPU per agent step.

    python clients/python-train/benchmarks/fly_vs_python.py FLY POLICY RUN EPISODES TRANSPORT

FLY: target/release/examples/fly (``cargo build --release -p uav-env-client --features onnx
--example fly``); POLICY: the run's ``uav-env-export`` output; TRANSPORT: fly's ``--transport``
(unary, stream, shm or doorbell; the Python client takes shared memory and the doorbell when
the server offers them).
"""

from __future__ import annotations

import json
import resource
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from uav_env import LocalServer

from uav_env_train.episodes import run_episodes
from uav_env_train.policies import OnnxController
from uav_env_train.scenario import load_resolved

ARENAS = 32


def cpu_seconds(who: int) -> float:
    r = resource.getrusage(who)
    return r.ru_utime + r.ru_stime


def main(fly: str, policy: Path, run: Path, episodes: int, transport: str) -> None:
    scenario = load_resolved(run / "scenario.json")
    outcomes = Path(tempfile.mkdtemp()) / "fly.json"
    command = [fly, "--policy", str(policy), "--scenario", str(run / "scenario.json"),
               "--episodes", str(episodes), "--arenas", str(ARENAS), "--json", str(outcomes),
               "--transport", transport]  # fmt: skip
    with LocalServer(args=["--threads", "1"]) as server:
        for rep in range(2):
            c0, t0 = cpu_seconds(resource.RUSAGE_CHILDREN), time.monotonic()
            subprocess.run([*command, "--server", server.address], capture_output=True, check=True)
            rust_cpu = cpu_seconds(resource.RUSAGE_CHILDREN) - c0
            rust_wall = time.monotonic() - t0
            flown = json.loads(outcomes.read_text())
            steps = sum(u["length"] for r in flown for u in r["uavs"])
            c0, t0 = cpu_seconds(resource.RUSAGE_SELF), time.monotonic()
            python = run_episodes(
                OnnxController(policy),
                address=server.address,
                scenario=scenario,
                episodes=episodes,
                arenas=ARENAS,
            )
            py_cpu = cpu_seconds(resource.RUSAGE_SELF) - c0
            py_wall = time.monotonic() - t0
            same = sum(
                [u["reached"] for u in r["uavs"]] == [m["reached"] for m in p.uavs]
                and [u["length"] for u in r["uavs"]] == [m["length"] for m in p.uavs]
                for r, p in zip(flown, python.episodes, strict=True)
            )
            row = {
                "rep": rep,
                "agent_steps": steps,
                "identical_episodes": same,
                "rust_agent_steps_per_s": round(steps / rust_wall),
                "python_agent_steps_per_s": round(steps / py_wall),
                "rust_client_cpu_us_per_agent_step": round(1e6 * rust_cpu / steps, 2),
                "python_client_cpu_us_per_agent_step": round(1e6 * py_cpu / steps, 2),
            }
            print(json.dumps(row), flush=True)


if __name__ == "__main__":
    main(sys.argv[1], Path(sys.argv[2]), Path(sys.argv[3]), int(sys.argv[4]), sys.argv[5])
