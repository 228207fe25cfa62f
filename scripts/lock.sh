#!/usr/bin/env bash
# Refreshes the Python locks in requirements/: for each set (full: what scripts/setup.sh
# installs; main: what scripts/setup.sh --main installs; trainer: the trainer image,
# deploy/Dockerfile) and each supported Python (3.11-3.13), every third-party package pinned with
# its hashes, for Linux x86_64. Run it after changing a dependency in a pyproject.toml, or to
# move to newer releases (--upgrade); commit the result.
#
#   scripts/lock.sh              keep every pin that still satisfies the pyprojects
#   scripts/lock.sh --upgrade    resolve everything to the newest releases
set -euo pipefail
cd "$(dirname "$0")/.."

upgrade=()
case "${1:-}" in
  "") ;;
  --upgrade) upgrade=(--upgrade) ;;
  *) echo "usage: scripts/lock.sh [--upgrade]" >&2; exit 2 ;;
esac

# uv resolves for another Python version and platform than the one it runs on; the pinned
# release, in a scratch virtual environment unless one is on PATH.
UV_VERSION=0.13.15
uv=$(command -v uv || true)
if [ -z "$uv" ]; then
  tools=$(mktemp -d)
  trap 'rm -rf "$tools"' EXIT
  python3 -m venv "$tools"
  "$tools/bin/python" -m pip install -q "uv==$UV_VERSION"
  uv="$tools/bin/uv"
fi

for set in full main trainer; do
  for python in 3.11 3.12 3.13; do
    out="requirements/$set-py$python.txt"
    echo "==> $out"
    # The two local packages are left out of the lock: setup installs them editable.
    "$uv" pip compile "requirements/$set.in" "${upgrade[@]}" --quiet --generate-hashes \
      --python-version "$python" --python-platform x86_64-unknown-linux-gnu \
      --no-emit-package uav-env --no-emit-package uav-env-train \
      --custom-compile-command "scripts/lock.sh" --output-file "$out"
  done
done
