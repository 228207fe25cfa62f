#!/usr/bin/env bash
# Sets up everything a fresh machine needs: the Rust workspace (release server binary and all
# test targets) and, when the Python client is present, a virtual environment at .venv with the
# package and its extras installed in editable mode. Safe to run again: it only does what is
# missing or out of date.
set -euo pipefail
cd "$(dirname "$0")/.."

echo "==> building the Rust workspace (release server binary)"
cargo build --release -p uav-env-server --bins
cargo build --workspace --bins

if [ -f clients/python/pyproject.toml ]; then
  echo "==> Python environment (.venv)"
  if [ ! -x .venv/bin/python ]; then
    python3 -m venv .venv
  fi
  .venv/bin/python -m pip install -q --upgrade pip
  .venv/bin/python -m pip install -q -e "clients/python[dev,sb3,torchrl]"
fi
echo "==> setup done"
