#!/usr/bin/env bash
# The whole test suite, as a careful maintainer runs it before a release. It sets up what is
# missing first, so it works on a fresh machine.
set -euo pipefail
cd "$(dirname "$0")/.."
scripts/setup.sh

echo "==> cargo fmt --check"
cargo fmt --all -- --check
echo "==> cargo clippy"
cargo clippy --workspace --all-targets -- -D warnings
echo "==> cargo test"
cargo test --workspace

if [ -f clients/python/pyproject.toml ]; then
  echo "==> ruff"
  .venv/bin/ruff check clients/python
  .venv/bin/ruff format --check clients/python
  echo "==> pytest"
  UAV_ENV_SERVER="$PWD/target/release/uav-env-server" .venv/bin/python -m pytest clients/python/tests -q
fi
echo "==> all tests passed"
