"""The committed gRPC stubs are exactly what tools/gen_stubs.py generates from proto/."""

import importlib.util
import sys
from pathlib import Path

import pytest

TOOL = Path(__file__).resolve().parents[1] / "tools" / "gen_stubs.py"


def _load_tool():
    spec = importlib.util.spec_from_file_location("gen_stubs", TOOL)
    module = importlib.util.module_from_spec(spec)
    sys.modules["gen_stubs"] = module
    spec.loader.exec_module(module)
    return module


def test_committed_stubs_match_regeneration():
    pytest.importorskip("grpc_tools")
    tool = _load_tool()
    stale = tool.diff()
    assert not stale, f"stubs differ from the proto: {stale}; run python tools/gen_stubs.py"


def test_stubs_import_relatively():
    for path in (TOOL.parents[1] / "uav_env" / "_proto" / "uav_env" / "v1").glob("*.py"):
        assert "from uav_env.v1 import" not in path.read_text(), path.name


def test_grpc_pins_match():
    tomllib = pytest.importorskip("tomllib")

    project = tomllib.loads((TOOL.parents[1] / "pyproject.toml").read_text())["project"]
    deps = project["dependencies"] + project["optional-dependencies"]["dev"]
    pins = {d.split("==")[0]: d.split("==")[1] for d in deps if d.startswith("grpcio")}
    assert pins["grpcio"] == pins["grpcio-tools"]
