#!/usr/bin/env bash
# Sets everything up, then runs the main job against a local server it starts itself:
# trains a PPO policy (the `fast` preset) and prints its evaluation next to the heuristic baselines.
set -euo pipefail
cd "$(dirname "$0")/.."
scripts/setup.sh
if [ -x .venv/bin/uav-env-train ]; then
  # The full `fast` preset: ~2.5 minutes of training on 2 cores (shorter budgets learn nothing
  # useful on this scenario: success stays at 0 for the first ~450k agent steps).
  .venv/bin/uav-env-train --preset fast --scenario paper-crossing --out runs/quickstart
  .venv/bin/uav-env-eval --model runs/quickstart/final_model.zip --episodes 100 --baselines
else
  # Until the Python training commands exist: the heuristic baselines over the network.
  cargo run --release -q -p uav-env-client --example heuristic -- --episodes 20
fi
