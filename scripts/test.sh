#!/usr/bin/env bash
# The whole test suite, as a careful maintainer runs it before a release. It sets up what is
# missing first, so it works on a fresh machine.
#
#   scripts/test.sh          everything (what CI runs): fmt, clippy, every Rust test, the load
#                            test, 60 s of fuzzing, ruff, both pytest suites
#   scripts/test.sh --quick  the inner loop, on a tree set up once (by scripts/test.sh or
#                            scripts/setup.sh): the same without the Python install, the load test
#                            and the fuzzing, the soak cut to 5 s and the pytest tests marked
#                            `slow` left out
#
# Every phase prints its wall-clock and CPU seconds, and the run ends with a table of them.
#
# One debug build serves every phase: the Rust tests, the server that the contract and Python
# tests start (target/debug/uav-env-server: its dependencies and the sim are optimized even in
# debug builds, Cargo.toml's [profile.dev.package.*]), the load-test client and the `fly` example
# that the training package's tests run. The release server that users run is built by
# scripts/setup.sh and the quickstart, not here.
set -euo pipefail
cd "$(dirname "$0")/.."

mode=full
case "${1:-}" in
  "") ;;
  --quick) mode=quick ;;
  *) echo "usage: scripts/test.sh [--quick]" >&2; exit 2 ;;
esac

# shellcheck source=phase.sh
source scripts/phase.sh
PHASE_SUMMARY=$(mktemp)
export PHASE_SUMMARY
python_pid=
python_log=$(mktemp)
finish() {
  if [ -n "$python_pid" ]; then kill "$python_pid" 2>/dev/null || true; fi
  echo "==> phase times ($mode run; wall s, CPU s)"
  awk -F '\t' '{ printf "    %-62s %6s %6s\n", $1, $2, $3 }' "$PHASE_SUMMARY"
  echo "    total: $SECONDS s"
  rm -f "$PHASE_SUMMARY" "$python_log"
}
trap finish EXIT

if [ "$mode" = full ]; then
  # The Python environment installs (mostly downloads and unpacking) while Rust compiles.
  scripts/setup.sh --python >"$python_log" 2>&1 &
  python_pid=$!
elif [ ! -x .venv/bin/python ]; then
  echo "scripts/test.sh --quick needs a tree set up once: run scripts/test.sh first" >&2
  exit 2
fi

# With the Rust client's `onnx` feature (the tract runtime of exported policies): its tests, and
# the `fly` example that the training package's tests fly (cargo test builds every example).
rust=(--workspace --features uav-env-client/onnx)
phase "cargo fmt --check" cargo fmt --all -- --check
phase "cargo clippy" cargo clippy "${rust[@]}" --all-targets -- -D warnings
phase "cargo test: build" cargo test "${rust[@]}" --no-run
export UAV_ENV_SERVER="$PWD/target/debug/uav-env-server"
export UAV_ENV_FLY="$PWD/target/debug/examples/fly"
if [ "$mode" = quick ]; then
  export SOAK_SECONDS="${SOAK_SECONDS:-5}"
fi
phase "cargo test: run" cargo test "${rust[@]}"

if [ "$mode" = full ]; then
  phase "load test (64 clients, bounded, loopback)" \
    target/debug/examples/loadtest --clients 64 --seconds "${LOAD_SECONDS:-10}" 2>/dev/null

  fuzz() {
    # A debug build of the cargo-fuzz driver: it only drives the fuzz build, and compiles in
    # about half the time of a release one (measured 276 s against 499 s beside other builds).
    command -v cargo-fuzz >/dev/null || cargo install cargo-fuzz --locked --debug
    # The committed fuzz/Cargo.lock must already be right: a stale one fails here, loudly,
    # instead of being rewritten by the fuzz build (which would leave the tree dirty).
    (cd fuzz && cargo fetch --locked -q)
    local fuzz_new
    fuzz_new=$(mktemp -d)
    # Optimized, as cargo fuzz builds by default: a --dev build compiles faster but executes
    # 23 inputs a second instead of ~1,000 (measured), too few to be worth the minute.
    (cd fuzz && cargo fuzz run --sanitizer none requests "$fuzz_new" corpus/requests -- \
      -max_total_time="${FUZZ_SECONDS:-60}" -rss_limit_mb=2048 -timeout=10 -print_final_stats=1 \
      2>&1 | tail -n 15)
    rm -rf "$fuzz_new"
  }
  phase "fuzzing request decoding, validation and step (${FUZZ_SECONDS:-60} s)" fuzz

  echo "==> waiting for the Python environment"
  status=0
  wait "$python_pid" || status=$?
  python_pid=
  cat "$python_log"
  if [ "$status" != 0 ]; then
    echo "scripts/setup.sh --python failed ($status)" >&2
    exit "$status"
  fi
fi

if [ -f clients/python/pyproject.toml ]; then
  phase "ruff (client and training package)" bash -c \
    '.venv/bin/ruff check clients/python clients/python-train &&
     .venv/bin/ruff format --check clients/python clients/python-train'
  # The book: every internal link and anchor checked (mkdocs.yml's validation, made errors by
  # --strict), built into a scratch directory. The variable silences Material's banner about
  # MkDocs 2, which is not a warning of this build.
  site=$(mktemp -d)
  phase "docs (mkdocs build --strict)" \
    env NO_MKDOCS_2_WARNING=1 .venv/bin/mkdocs build --strict --quiet --site-dir "$site"
  rm -rf "$site"
  # One pytest run per package: each has its own tests/ (and conftest) and pyproject settings.
  pytest=(../../.venv/bin/python -m pytest -q)
  if [ "$mode" = quick ]; then
    pytest+=(-m "not slow")
  fi
  phase "pytest: the client (clients/python)" bash -c 'cd clients/python && "$@"' _ "${pytest[@]}"
  phase "pytest: the training package (clients/python-train)" \
    bash -c 'cd clients/python-train && "$@"' _ "${pytest[@]}"
fi
echo "==> all tests passed"
