"""Training throughput (agent steps *trained* per second) of `uav-env-train --framework torchrl`
for ranks × torch threads layouts, run in alternating rounds on the same machine.

    python benchmarks/bench_training.py --layouts 1x1 1x2 2x1 --rounds 3 --timesteps 131072
    python benchmarks/bench_training.py --layouts 1x8 --device cuda --arenas 256 --rounds 1

Each layout RxT is one run of R ranks (torchrun --standalone, via ``--nproc-per-node``; R = 1
runs without torchrun) of T torch threads each, on the same preset, arenas, seed and budget, each
rank stepping its arenas on its own local server. Throughput is the run's agent steps over its
training loop's wall time (`summary.json` ``learner.train_loop_s``: from the first rollout to
the last update, start-up excluded); the table gives each layout's mean, min and max over the
rounds, its speed-up over the first layout, and where rank 0's time went (collecting rollouts,
PPO updates). Rounds alternate the layouts, so a noisy neighbour on a shared VM slows all alike.
"""

from __future__ import annotations

import argparse
import json
import statistics
import subprocess
import sys
import tempfile
from pathlib import Path


def run_layout(layout: str, args: argparse.Namespace, out: Path) -> dict:
    ranks, threads = (int(x) for x in layout.split("x"))
    cmd = [sys.executable, "-m", "uav_env_train.cli", "--framework", "torchrl",
           "--preset", args.preset, "--timesteps", str(args.timesteps), "--seed", str(args.seed),
           "--threads", str(threads), "--device", args.device, "--out", str(out),
           "--no-progress"]  # fmt: skip
    if args.arenas:
        cmd += ["--arenas", str(args.arenas)]
    if ranks > 1:
        cmd += ["--nproc-per-node", str(ranks)]
    subprocess.run(cmd, check=True, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    summary = json.loads((out / "summary.json").read_text())
    learner = summary["learner"]
    return {
        "steps_per_s": summary["agent_steps"] / learner["train_loop_s"],
        "collect_s": learner["collect_s"],
        "update_s": learner["update_s"],
        "loop_s": learner["train_loop_s"],
    }


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--layouts", nargs="+", default=["1x1", "1x2", "2x1"], help="RANKSxTHREADS")
    p.add_argument("--rounds", type=int, default=3)
    p.add_argument("--timesteps", type=int, default=131072, help="agent steps per run")
    p.add_argument("--preset", default="fast")
    p.add_argument("--arenas", type=int, default=None, help="total arenas (default: preset's)")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--device", choices=["auto", "cpu", "cuda"], default="cpu",
                   help="the learner's device (cuda: the GPU learner's throughput)")  # fmt: skip
    p.add_argument("--json", type=Path, default=None, help="also write every run here")
    args = p.parse_args()
    runs: dict[str, list[dict]] = {layout: [] for layout in args.layouts}
    with tempfile.TemporaryDirectory(prefix="bench-training-") as tmp:
        for r in range(args.rounds):
            for layout in args.layouts:
                result = run_layout(layout, args, Path(tmp) / f"{layout}-{r}")
                runs[layout].append(result)
                print(f"round {r + 1} {layout}: {result['steps_per_s']:,.0f} agent steps/s "
                      f"(collect {result['collect_s']:.1f} s, update {result['update_s']:.1f} s)",
                      file=sys.stderr, flush=True)  # fmt: skip
    base = statistics.mean(x["steps_per_s"] for x in runs[args.layouts[0]])
    print(f"\n{args.preset}, {args.timesteps} agent steps per run, {args.rounds} rounds\n")
    print("| ranks x threads | agent steps/s (mean) | min | max | vs " + args.layouts[0]
          + " | collect s | update s |")  # fmt: skip
    print("|---|---:|---:|---:|---:|---:|---:|")
    for layout, rs in runs.items():
        v = [x["steps_per_s"] for x in rs]
        print(f"| {layout} | {statistics.mean(v):,.0f} | {min(v):,.0f} | {max(v):,.0f} | "
              f"{statistics.mean(v) / base:.2f}x | "
              f"{statistics.mean(x['collect_s'] for x in rs):.1f} | "
              f"{statistics.mean(x['update_s'] for x in rs):.1f} |")  # fmt: skip
    if args.json:
        args.json.write_text(json.dumps(runs, indent=2) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
