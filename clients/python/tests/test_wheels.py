"""The wheels (scripts/wheels.sh, scripts/wheel_test.sh): the server's pyproject packages the
binary with maturin's `bin` bindings at the crate's version, the `server` extras pin that same
version, and the client's wheel carries the generated stubs and `py.typed`."""

from __future__ import annotations

import shutil
import subprocess
import sys
import zipfile
from pathlib import Path

import pytest
from packaging.requirements import Requirement

try:
    import tomllib
except ModuleNotFoundError:  # Python 3.10
    import tomli as tomllib

ROOT = Path(__file__).resolve().parents[3]


def _toml(path: str) -> dict:
    return tomllib.loads((ROOT / path).read_text())


def _crate_version() -> str:
    crate = _toml("service/server/Cargo.toml")["package"]
    version = crate["version"]
    if isinstance(version, dict):
        assert version == {"workspace": True}
        version = _toml("Cargo.toml")["workspace"]["package"]["version"]
    return version


def test_the_server_wheel_is_the_crate_binary_at_its_version() -> None:
    pyproject = _toml("service/server/pyproject.toml")
    assert pyproject["build-system"]["build-backend"] == "maturin"
    assert pyproject["project"]["name"] == "uav-env-server"
    # The version is maturin's, read from Cargo (so always the crate's).
    assert "version" not in pyproject["project"]
    assert "version" in pyproject["project"]["dynamic"]
    maturin = pyproject["tool"]["maturin"]
    assert maturin["bindings"] == "bin"
    # The binary `cargo build --release -p uav-env-server --bins` builds: no extra features.
    assert not maturin.get("features") and not maturin.get("all-features")
    assert maturin.get("profile", "release") == "release"


def test_the_server_extras_pin_the_crate_version() -> None:
    version = _crate_version()
    client = _toml("clients/python/pyproject.toml")["project"]
    (server,) = (Requirement(r) for r in client["optional-dependencies"]["server"])
    assert server.name == "uav-env-server"
    assert str(server.specifier) == f"=={version}"
    assert client["version"] == version
    train = _toml("clients/python-train/pyproject.toml")["project"]
    (client_req,) = (Requirement(r) for r in train["optional-dependencies"]["server"])
    assert client_req.name == "uav-env" and client_req.extras == {"server"}


def test_the_client_wheel_has_the_stubs_and_py_typed(tmp_path: Path) -> None:
    """Built from a copy of the package (setuptools builds in the tree it is given)."""
    pytest.importorskip("setuptools")
    source = tmp_path / "python"
    shutil.copytree(
        ROOT / "clients/python",
        source,
        ignore=shutil.ignore_patterns("tests", "benchmarks", "build", "*.egg-info", "__pycache__"),
    )
    out = tmp_path / "dist"
    subprocess.run(
        [
            sys.executable,
            "-m",
            "pip",
            "wheel",
            "--no-deps",
            "--no-build-isolation",
            "-q",
            "-w",
            str(out),
            str(source),
        ],
        check=True,
    )
    (wheel,) = out.glob("uav_env-*.whl")
    names = set(zipfile.ZipFile(wheel).namelist())
    assert "uav_env/py.typed" in names
    stubs = ROOT / "clients/python/uav_env/_proto"
    for path in stubs.rglob("*"):
        if path.suffix in (".py", ".pyi"):
            assert f"uav_env/_proto/{path.relative_to(stubs).as_posix()}" in names, path
    assert "uav_env/_proto/uav_env/v1/uav_env_pb2_grpc.py" in names
    assert not any(n.startswith("tests/") for n in names)
