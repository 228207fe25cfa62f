"""PPO with and without the DAA shield at the sweep points issue 16 targets: LiDAR σ 0.2 m with
dropout 0.2, and each LiDAR fault alone at its defaults (a subset of ``uav-env-eval --sweep
--safety shield``, through the same functions). Prints the sweep's Markdown table.

    python benchmarks/safety_faults.py runs/fast/final_model.zip [--episodes 100] [--json out]
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from uav_env_train.episodes import DEFAULT_EVAL_SEED
from uav_env_train.eval_stats import statistics
from uav_env_train.evaluation import Entry, fly, format_sweep, sweep_conditions
from uav_env_train.policies import load_controller
from uav_env_train.run import json_safe
from uav_env_train.scenario import SCENARIO_FILE, load_resolved


def main() -> None:
    p = argparse.ArgumentParser()
    p.add_argument("model", type=Path)
    p.add_argument("--episodes", type=int, default=100)
    p.add_argument("--arenas", type=int, default=16)
    p.add_argument("--json", type=Path, default=None)
    args = p.parse_args()
    scenario = load_resolved(args.model.parent / SCENARIO_FILE)
    policy = load_controller(args.model)
    entries = [Entry(lambda _noise: policy), Entry(lambda _noise: policy, "shield")]
    rows = []
    for keys, patch in sweep_conditions():
        if not (keys["fault"] or (keys["noise_std"], keys["dropout"]) == (0.2, 0.2)):
            continue
        for entry in entries:
            varied = scenario.with_overrides(patch)
            result = fly(entry, varied, keys["noise_std"], episodes=args.episodes,
                         arenas=args.arenas, seed=DEFAULT_EVAL_SEED)  # fmt: skip
            stats = statistics(result)
            rows.append(
                {"policy": result.name, **keys, **{k: e.to_dict() for k, e in stats.items()}}
            )
            print(f"{result.name} {keys}: {result.wall_s:.0f} s", file=sys.stderr, flush=True)
    print(format_sweep(rows, markdown=True))
    if args.json is not None:
        args.json.write_text(json.dumps(json_safe(rows), indent=1) + "\n")


if __name__ == "__main__":
    main()
