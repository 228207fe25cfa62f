#!/usr/bin/env bash
# Sets up what the main job needs, then runs it against a local server it starts itself: trains
# a PPO policy (the `fast` preset) and prints its evaluation next to the heuristic baselines.
# Each phase prints a progress line and its duration.
set -euo pipefail
cd "$(dirname "$0")/.."
start=$SECONDS
# shellcheck source=phase.sh
source scripts/phase.sh
scripts/setup.sh --main

# The full `fast` preset (shorter budgets learn nothing useful on this scenario: success stays at
# 0 for the first ~450k agent steps; BENCHMARKS.md has its wall time).
phase "training (uav-env-train --preset fast)" \
  .venv/bin/uav-env-train --preset fast --scenario paper-crossing --out runs/quickstart
phase "evaluation (uav-env-eval, 100 episodes, with the baselines)" \
  .venv/bin/uav-env-eval --model runs/quickstart/final_model.zip --episodes 100 --baselines
echo "==> quickstart done in $((SECONDS - start)) s"
