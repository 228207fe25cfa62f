#!/usr/bin/env bash
# Builds the three wheels into dist/: uav-env-server (the release binary in the wheel's scripts,
# through maturin's `bin` bindings: service/server/pyproject.toml), uav-env (the client, with its
# generated gRPC stubs and py.typed) and uav-env-train. Then checks what each holds (unzip).
#
#   scripts/wheels.sh            # needs Rust (cargo) for the server and Python 3.10+
#
# The build tools (maturin, build) are pinned and live in their own venv, outside the tree:
# $UAV_ENV_WHEEL_TOOLS (default ${TMPDIR:-/tmp}/uav-env-wheel-tools), made when missing. The
# server builds into the workspace's target/ (CARGO_TARGET_DIR if set), so a tree whose release
# server is already built only relinks it. The Python wheels are built from copies of the
# packages in a temporary directory, leaving no build/ or egg-info in the tree.
# scripts/wheel_test.sh installs them into a clean venv and trains with them.
set -euo pipefail
cd "$(dirname "$0")/.."
root=$PWD
start=$SECONDS
# shellcheck source=phase.sh
source scripts/phase.sh

MATURIN_VERSION=1.16.0
BUILD_VERSION=1.6.1
tools=${UAV_ENV_WHEEL_TOOLS:-${TMPDIR:-/tmp}/uav-env-wheel-tools}
python=${PYTHON:-python3}

setup_tools() {
  if [ "$("$tools/bin/maturin" --version 2>/dev/null)" != "maturin $MATURIN_VERSION" ] ||
    [ "$("$tools/bin/python" -c 'import build; print(build.__version__)' 2>/dev/null)" != "$BUILD_VERSION" ]; then
    "$python" -m venv "$tools"
    "$tools/bin/python" -m pip install -q "maturin==$MATURIN_VERSION" "build==$BUILD_VERSION"
  fi
  "$tools/bin/maturin" --version
}

build_server() {
  "$tools/bin/maturin" build --release -m service/server/Cargo.toml --out dist
}

# build_python DIR: a wheel of the package in DIR, built from a copy of it.
build_python() {
  local copy
  copy=$(mktemp -d)
  # The package's sources and metadata only: not its tests, benchmarks or build leftovers.
  tar -C "$1" --exclude=tests --exclude=benchmarks --exclude=build --exclude='*.egg-info' \
    --exclude=__pycache__ -cf - . | tar -C "$copy" -xf -
  "$tools/bin/python" -m build --wheel --outdir "$root/dist" "$copy" >"$copy.log" 2>&1 ||
    { cat "$copy.log"; rm -rf "$copy" "$copy.log"; return 1; }
  tail -1 "$copy.log"
  rm -rf "$copy" "$copy.log"
}

# has WHEEL PATH...: every PATH is in WHEEL (unzip -l), or the build failed.
has() {
  local wheel=$1 listing path
  shift
  listing=$(unzip -l "$wheel")
  for path in "$@"; do
    if ! grep -qE "[[:space:]]$path\$" <<<"$listing"; then
      echo "error: $wheel lacks $path" >&2
      return 1
    fi
  done
}

check_wheels() {
  local version server client train
  version=$(sed -n '/^\[workspace.package\]/,/^\[/s/^version = "\(.*\)"/\1/p' Cargo.toml)
  server=$(ls dist/uav_env_server-"$version"-*.whl)
  client=dist/uav_env-$version-py3-none-any.whl
  train=dist/uav_env_train-$version-py3-none-any.whl
  has "$server" "uav_env_server-$version.data/scripts/uav-env-server"
  has "$client" uav_env/py.typed uav_env/server.py uav_env/_proto/__init__.py \
    uav_env/_proto/uav_env/v1/uav_env_pb2.py uav_env/_proto/uav_env/v1/uav_env_pb2.pyi \
    uav_env/_proto/uav_env/v1/uav_env_pb2_grpc.py uav_env/_proto/uav_env/v1/spec_pb2.py \
    uav_env/_proto/uav_env/v1/tensor_pb2.py uav_env/_proto/uav_env/v1/geometry_pb2.py
  # Every committed stub is in the client's wheel.
  local stub
  while read -r stub; do
    has "$client" "uav_env/${stub#clients/python/uav_env/}"
  done < <(git ls-files 'clients/python/uav_env/_proto/*.py' 'clients/python/uav_env/_proto/*.pyi')
  has "$train" uav_env_train/cli.py "uav_env_train-$version.dist-info/entry_points.txt"
  unzip -p "$train" "uav_env_train-$version.dist-info/entry_points.txt" | grep -q '^uav-env-train = '
  unzip -p "$client" "uav_env-$version.dist-info/METADATA" |
    grep -q "^Requires-Dist: uav-env-server==$version; extra == \"server\"$"
  # No tests or build leftovers in the Python wheels.
  if unzip -l "$client" | grep -qE ' (tests|benchmarks)/' ||
    unzip -l "$train" | grep -qE ' (tests|benchmarks)/'; then
    echo "error: tests or benchmarks in a wheel" >&2
    return 1
  fi
  ls -l "$server" "$client" "$train"
}

mkdir -p dist
rm -f dist/uav_env_server-*.whl dist/uav_env-*.whl dist/uav_env_train-*.whl
phase "wheel tools (maturin $MATURIN_VERSION, build $BUILD_VERSION in $tools)" setup_tools
phase "server wheel (maturin, release)" build_server
phase "client wheel (uav-env)" build_python clients/python
phase "training wheel (uav-env-train)" build_python clients/python-train
phase "checking the wheels (unzip -l)" check_wheels
echo "==> wheels in dist/ in $((SECONDS - start)) s"
