#!/usr/bin/env bash
# The wheels as a user gets them: installs dist/'s three wheels (scripts/wheels.sh builds them
# when missing) into a clean venv in a temporary directory, with the locked third-party
# dependencies (requirements/main-py<X.Y>.txt, --require-hashes), then, from a directory outside
# the repository, with cargo and rustc off PATH and UAV_ENV_SERVER unset (so neither a Rust
# toolchain nor a workspace build can be used), checks that LocalServer finds the wheel's
# binary and trains and evaluates a small policy with it. Each phase prints its duration.
#
#   scripts/wheel_test.sh          # PYTHON=python3.12 for another Python; UAV_ENV_KEEP=1 keeps the temp dir
#   UAV_ENV_WHEEL_TEST_STEPS=20000 # the training budget (agent steps, `--preset quick`)
set -euo pipefail
cd "$(dirname "$0")/.."
root=$PWD
start=$SECONDS
# shellcheck source=phase.sh
source scripts/phase.sh

python=${PYTHON:-python3}
steps=${UAV_ENV_WHEEL_TEST_STEPS:-20000}
pyver=$("$python" -c 'import sys; print(f"{sys.version_info[0]}.{sys.version_info[1]}")')
lock=$root/requirements/main-py$pyver.txt
if [ ! -f "$lock" ]; then
  echo "error: no lock for Python $pyver ($lock); set PYTHON to a Python with one" >&2
  exit 1
fi
version=$(sed -n '/^\[workspace.package\]/,/^\[/s/^version = "\(.*\)"/\1/p' Cargo.toml)

wheels() {
  ls "$root"/dist/uav_env_server-"$version"-*.whl "$root/dist/uav_env-$version-py3-none-any.whl" \
    "$root/dist/uav_env_train-$version-py3-none-any.whl" 2>/dev/null
}
if [ "$(wheels | wc -l)" -ne 3 ]; then
  phase "building the wheels (scripts/wheels.sh)" scripts/wheels.sh
fi
mapfile -t dist < <(wheels)

tmp=$(mktemp -d "${TMPDIR:-/tmp}/uav-env-wheel-test.XXXXXX")
if [ "${UAV_ENV_KEEP:-}" = 1 ]; then
  echo "keeping $tmp"
else
  trap 'rm -rf "$tmp"' EXIT
fi
venv=$tmp/venv

install() {
  "$python" -m venv "$venv"
  "$venv/bin/python" -m pip install -q --require-hashes -r "$lock"
  "$venv/bin/python" -m pip install -q --no-deps "${dist[@]}"
  # The locked set satisfies every wheel's requirements.
  "$venv/bin/python" -m pip check
  # `uav-env-train[server]` -> `uav-env[server]` -> `uav-env-server==VERSION`: the extras
  # resolve to what is installed, with no index (so nothing else is needed or fetched).
  "$venv/bin/python" -m pip install -q --no-index --find-links "$root/dist" \
    "uav-env-train[server]==$version"
  "$venv/bin/python" -m pip list 2>/dev/null | grep -E '^uav-env'
}
phase "clean venv: the lock ($(basename "$lock")) and the three wheels" install

# PATH without any directory holding cargo, rustc or rustup (nor the venv's bin: the commands
# below are called by their paths), UAV_ENV_SERVER and PYTHONPATH unset, run from $tmp/work.
clean_path=
IFS=: read -r -a dirs <<<"$PATH"
for d in "${dirs[@]}"; do
  case $d in "" | *cargo* | *rustup*) continue ;; esac
  if [ -e "$d/cargo" ] || [ -e "$d/rustc" ] || [ -e "$d/rustup" ]; then continue; fi
  clean_path=${clean_path:+$clean_path:}$d
done
mkdir -p "$tmp/work"
user() {
  (cd "$tmp/work" && env -u UAV_ENV_SERVER -u PYTHONPATH -u CARGO_TARGET_DIR PATH="$clean_path" "$@")
}

check_isolation() {
  # shellcheck disable=SC2016
  user bash -c '
    for tool in cargo rustc uav-env-server; do
      if command -v "$tool" >/dev/null; then
        echo "error: $tool is on PATH: $(command -v "$tool")" >&2
        exit 1
      fi
    done
    echo "no cargo, rustc or uav-env-server on PATH; in $PWD"'
  user "$venv/bin/python" - "$venv" "$root" "$version" <<'EOF'
import sys
from pathlib import Path

import uav_env
import uav_env_train
from uav_env import LocalServer, find_server_binary

venv, root, version = (Path(sys.argv[1]), Path(sys.argv[2]).resolve(), sys.argv[3])
for module in (uav_env, uav_env_train):
    path = Path(module.__file__).resolve()
    assert venv.resolve() in path.parents, f"{module.__name__} from {path}, not the venv"
    assert root not in path.parents, f"{module.__name__} from the repository: {path}"
found = find_server_binary()
print(f"uav_env.server.find_server_binary() -> {found}")
assert found == venv / "bin" / "uav-env-server", f"{found} is not the wheel's binary"
with LocalServer() as server:
    print(f"LocalServer: {server.binary} at {server.address}, version {server.version}")
    assert server.binary == found
    assert server.version == version, (server.version, version)
EOF
}
phase "LocalServer finds the wheel's binary (no cargo, no UAV_ENV_SERVER, outside the repo)" \
  check_isolation

phase "training (uav-env-train --preset quick --timesteps $steps)" \
  user "$venv/bin/uav-env-train" --preset quick --timesteps "$steps" --out "$tmp/run" --no-progress
test -f "$tmp/run/final_model.zip"
phase "evaluation (uav-env-eval, 5 episodes)" \
  user "$venv/bin/uav-env-eval" --model "$tmp/run/final_model.zip" --episodes 5 --no-plot
if [ "${UAV_ENV_KEEP:-}" != 1 ]; then
  trap - EXIT
  phase "removing the temporary venv" rm -rf "$tmp"
fi
echo "==> wheel test done in $((SECONDS - start)) s"
