#!/usr/bin/env bash
# Sets up a machine for uav-env, doing only what is missing or out of date (safe to run again):
#
#   scripts/setup.sh          everything: the release server and a virtual environment at .venv
#                             holding the client (clients/python) and the training package
#                             (clients/python-train), editable, with every extra and the dev tools
#   scripts/setup.sh --main   only what the main job (scripts/quickstart.sh) runs: the release
#                             server, the client and the training package with its default (SB3)
#                             dependencies
#   scripts/setup.sh --python only the full virtual environment (what scripts/test.sh runs while
#                             it compiles: the tests fly the debug server that cargo test builds)
#
# None builds the rest of the Rust workspace: the test command's cargo test and clippy do.
set -euo pipefail
cd "$(dirname "$0")/.."

mode=full
case "${1:-}" in
  "") ;;
  --main) mode=main ;;
  --python) mode=python ;;
  *) echo "usage: scripts/setup.sh [--main | --python]" >&2; exit 2 ;;
esac

# shellcheck source=phase.sh
source scripts/phase.sh

# A fresh clone with everything grows to ~14 GiB (target/ ~8, .venv ~6 with torch): say so
# before a build that would stop on a full disk minutes in.
free_kib=$(df -Pk . 2>/dev/null | awk 'NR == 2 { print $4 }') || true
if [ -n "$free_kib" ] && [ "$free_kib" -lt $((16 * 1048576)) ]; then
  echo "warning: $((free_kib / 1048576)) GiB free on this disk; setup needs up to 14 GiB" \
    "(target/ and .venv)" >&2
fi

# The Python packages come from the lock of this set and Python version (requirements/, every
# third-party package pinned with its hashes; scripts/lock.sh refreshes them), then the two
# local packages editable on top. UAV_ENV_UNLOCKED=1 resolves the newest releases instead.
python_env() {
  if [ ! -x .venv/bin/python ]; then
    python3 -m venv .venv
  fi
  local set=full version lock
  if [ "$mode" = main ]; then
    set=main
  fi
  version=$(.venv/bin/python -c 'import sys; print("%d.%d" % sys.version_info[:2])')
  lock="requirements/$set-py$version.txt"
  .venv/bin/python -m pip install -q --upgrade pip
  if [ "${UAV_ENV_UNLOCKED:-0}" = 1 ] || [ ! -f "$lock" ]; then
    if [ ! -f "$lock" ]; then
      echo "warning: no lock for Python $version ($lock): installing the newest releases" >&2
    fi
    .venv/bin/python -m pip install -q -r "requirements/$set.in"
  else
    .venv/bin/python -m pip install -q --require-hashes -r "$lock"
    .venv/bin/python -m pip install -q --no-deps -r "requirements/$set.in"
  fi
}

if [ "$mode" = python ]; then
  phase "Python environment (.venv: full)" python_env
  exit 0
fi

# The two are independent: the Python environment installs (mostly downloads and unpacking)
# while the server compiles, and setup waits for both; either failing fails setup.
python_pid=
if [ -f clients/python/pyproject.toml ]; then
  phase "Python environment (.venv: $mode)" python_env &
  python_pid=$!
  # A failed server build stops setup: stop the install with it.
  trap 'kill "$python_pid" 2>/dev/null || true' EXIT
fi
phase "release server (cargo build --release -p uav-env-server)" \
  cargo build --release -p uav-env-server --bins
if [ -n "$python_pid" ]; then
  wait "$python_pid"
fi
echo "==> setup done ($mode) in $SECONDS s"
