#!/usr/bin/env bash
# The whole test suite, as a careful maintainer runs it before a release. It sets up what is
# missing first, so it works on a fresh machine.
set -euo pipefail
cd "$(dirname "$0")/.."
scripts/setup.sh

echo "==> cargo fmt --check"
cargo fmt --all -- --check
# With the Rust client's `onnx` feature (the tract runtime of exported policies): its tests, and
# the `fly` example that the training package's test_export.py flies (cargo test builds it).
echo "==> cargo clippy"
cargo clippy --workspace --all-targets --features uav-env-client/onnx -- -D warnings
echo "==> cargo test"
cargo test --workspace --features uav-env-client/onnx

echo "==> load test (64 clients, bounded, loopback)"
cargo run --release -q -p uav-env-client --example loadtest -- --clients 64 --seconds "${LOAD_SECONDS:-10}" 2>/dev/null

echo "==> fuzzing request decoding, validation and step (60 s)"
# A debug build of the cargo-fuzz driver: it only drives the fuzz build, and compiles in about
# half the time of a release one (measured 276 s against 499 s beside other builds).
command -v cargo-fuzz >/dev/null || cargo install cargo-fuzz --locked --debug
# The committed fuzz/Cargo.lock must already be right: a stale one fails here, loudly, instead
# of being rewritten by the fuzz build (which would leave the tree dirty).
(cd fuzz && cargo fetch --locked -q)
fuzz_new=$(mktemp -d)
(cd fuzz && cargo fuzz run --sanitizer none requests "$fuzz_new" corpus/requests -- \
   -max_total_time="${FUZZ_SECONDS:-60}" -rss_limit_mb=2048 -timeout=10 -print_final_stats=1 2>&1 | tail -n 15)
rm -rf "$fuzz_new"

if [ -f clients/python/pyproject.toml ]; then
  echo "==> ruff (client and training package)"
  .venv/bin/ruff check clients/python clients/python-train
  .venv/bin/ruff format --check clients/python clients/python-train
  # One pytest run per package: each has its own tests/ (and conftest) and pyproject settings.
  export UAV_ENV_SERVER="$PWD/target/release/uav-env-server"
  export UAV_ENV_FLY="$PWD/target/debug/examples/fly"
  echo "==> pytest: the client (clients/python)"
  (cd clients/python && ../../.venv/bin/python -m pytest -q)
  echo "==> pytest: the training package (clients/python-train)"
  (cd clients/python-train && ../../.venv/bin/python -m pytest -q)
fi
echo "==> all tests passed"
