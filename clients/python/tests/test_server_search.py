"""`find_server_binary`'s search order, on fake binaries in temporary directories (no server
runs): `UAV_ENV_SERVER`, the interpreter's scripts directory (where the `uav-env-server` wheel
installs its binary), the user scheme's scripts outside a virtual environment, PATH, then the
workspace's `target/release` and `target/debug`; the error names every path it tried."""

from __future__ import annotations

import site
import sys
import sysconfig
from pathlib import Path

import pytest

from uav_env import server
from uav_env.server import BINARY_NAME, find_server_binary


def _fake_binary(directory: Path, executable: bool = True) -> Path:
    directory.mkdir(parents=True, exist_ok=True)
    path = directory / BINARY_NAME
    path.write_text("#!/bin/sh\nexit 0\n")
    path.chmod(0o755 if executable else 0o644)
    return path


@pytest.fixture
def places(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> dict[str, Path]:
    """Empty scripts, user-scripts and PATH directories and a fake workspace holding this module,
    wired in with UAV_ENV_SERVER unset; the tests put binaries where they need them."""
    dirs = {
        "scripts": tmp_path / "venv" / "bin",
        "user": tmp_path / "home" / ".local" / "bin",
        "path": tmp_path / "on-path",
        "workspace": tmp_path / "workspace",
    }
    for d in dirs.values():
        d.mkdir(parents=True)
    workspace = dirs["workspace"]
    (workspace / "Cargo.toml").write_text("[workspace]\n")
    (workspace / "target").mkdir()
    module = workspace / "clients" / "python" / "uav_env" / "server.py"
    module.parent.mkdir(parents=True)
    module.write_text("")
    monkeypatch.setattr(server, "__file__", str(module))
    monkeypatch.delenv("UAV_ENV_SERVER", raising=False)
    monkeypatch.setenv("PATH", str(dirs["path"]))

    real_get_path = sysconfig.get_path

    def get_path(name: str, scheme: str | None = None, *args, **kwargs) -> str:
        if name == "scripts":
            return str(dirs["user"] if scheme is not None else dirs["scripts"])
        return real_get_path(name, scheme, *args, **kwargs) if scheme else real_get_path(name)

    monkeypatch.setattr(sysconfig, "get_path", get_path)
    # Inside a virtual environment by default: no user scheme.
    monkeypatch.setattr(sys, "base_prefix", sys.prefix + "-base")
    return dirs


def test_order(places: dict[str, Path], monkeypatch: pytest.MonkeyPatch) -> None:
    release = _fake_binary(places["workspace"] / "target" / "release")
    debug = _fake_binary(places["workspace"] / "target" / "debug")
    on_path = _fake_binary(places["path"])
    scripts = _fake_binary(places["scripts"])
    explicit = _fake_binary(places["workspace"] / "elsewhere")

    monkeypatch.setenv("UAV_ENV_SERVER", str(explicit))
    assert find_server_binary() == explicit
    monkeypatch.delenv("UAV_ENV_SERVER")
    assert find_server_binary() == scripts
    scripts.unlink()
    assert find_server_binary() == on_path
    on_path.unlink()
    assert find_server_binary() == release
    release.unlink()
    assert find_server_binary() == debug


def test_scripts_before_path_and_workspace(places: dict[str, Path]) -> None:
    """The wheel's binary wins over both a PATH one and a workspace build."""
    _fake_binary(places["workspace"] / "target" / "release")
    _fake_binary(places["path"])
    scripts = _fake_binary(places["scripts"])
    assert find_server_binary() == scripts


def test_non_executable_is_skipped(places: dict[str, Path]) -> None:
    _fake_binary(places["scripts"], executable=False)
    release = _fake_binary(places["workspace"] / "target" / "release")
    assert find_server_binary() == release


def test_user_scheme_outside_a_venv(places: dict[str, Path], monkeypatch: pytest.MonkeyPatch):
    user = _fake_binary(places["user"])
    _fake_binary(places["path"])
    # In a virtual environment the user scheme is not searched.
    assert find_server_binary() == places["path"] / BINARY_NAME
    monkeypatch.setattr(sys, "base_prefix", sys.prefix)
    monkeypatch.setattr(site, "ENABLE_USER_SITE", True)
    assert find_server_binary() == user
    # The environment's own scripts still come first.
    scripts = _fake_binary(places["scripts"])
    assert find_server_binary() == scripts


def test_error_lists_every_path_tried(places: dict[str, Path]) -> None:
    with pytest.raises(FileNotFoundError) as info:
        find_server_binary()
    message = str(info.value)
    target = places["workspace"] / "target"
    expected = [
        str(places["scripts"] / BINARY_NAME),
        f"{BINARY_NAME} on PATH ({places['path']})",
        str(target / "release" / BINARY_NAME),
        str(target / "debug" / BINARY_NAME),
    ]
    for tried in expected:
        assert tried in message, (tried, message)
    positions = [message.index(t) for t in expected]
    assert positions == sorted(positions), message
    assert 'pip install "uav-env[server]"' in message


def test_explicit_but_missing_is_an_error(places: dict[str, Path], monkeypatch) -> None:
    _fake_binary(places["scripts"])
    monkeypatch.setenv("UAV_ENV_SERVER", str(places["path"] / "nope"))
    with pytest.raises(FileNotFoundError, match="UAV_ENV_SERVER"):
        find_server_binary()
