#!/usr/bin/env bash
# Sets up what the main job needs, then runs it against a local server it starts itself: trains
# a PPO policy (the `fast-conv1d` preset) and prints its evaluation next to the heuristic baselines.
# Each phase prints a progress line and its duration.
set -euo pipefail
cd "$(dirname "$0")/.."
start=$SECONDS
# shellcheck source=phase.sh
source scripts/phase.sh
scripts/setup.sh --main

# `fast-conv1d`: `fast`'s PPO with Long et al.'s Conv1D over the last 3 LiDAR scans, 500k agent
# steps (BENCHMARKS.md, "Policy families": it beats the MLP `fast` trains in about its time).
phase "training (uav-env-train --preset fast-conv1d)" \
  .venv/bin/uav-env-train --preset fast-conv1d --scenario paper-crossing --out runs/quickstart
phase "evaluation (uav-env-eval, 100 episodes, with the baselines)" \
  .venv/bin/uav-env-eval --model runs/quickstart/final_model.zip --episodes 100 --baselines
echo "==> quickstart done in $((SECONDS - start)) s"
