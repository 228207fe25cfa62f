#!/usr/bin/env bash
# Sets up everything a fresh machine needs: the Rust workspace (release server binary and all
# test targets) and, when the Python client is present, a virtual environment at .venv with the
# package and its extras installed in editable mode. Safe to run again: it only does what is
# missing or out of date.
set -euo pipefail
cd "$(dirname "$0")/.."

# A clean clone grows to ~14 GiB (target/ ~8, .venv ~6 with torch): say so before a build
# that would stop on a full disk minutes in.
free_kib=$(df -Pk . 2>/dev/null | awk 'NR == 2 { print $4 }') || true
if [ -n "$free_kib" ] && [ "$free_kib" -lt $((16 * 1048576)) ]; then
  echo "warning: $((free_kib / 1048576)) GiB free on this disk; setup needs about 14 GiB" \
    "(target/ and .venv)" >&2
fi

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
