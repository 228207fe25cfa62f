"""The book cannot drift: docs/api.md is what scripts/proto_docs.py generates from the proto,
and README.md stays a short front page whose links resolve."""

from __future__ import annotations

import importlib.util
import re
import sys
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[3]
TOOL = REPO / "scripts" / "proto_docs.py"
README = REPO / "README.md"
README_MAX_LINES = 200


def _load_tool():
    spec = importlib.util.spec_from_file_location("proto_docs", TOOL)
    module = importlib.util.module_from_spec(spec)
    sys.modules["proto_docs"] = module
    spec.loader.exec_module(module)
    return module


def test_api_page_matches_the_proto(tmp_path):
    pytest.importorskip("grpc_tools")
    tool = _load_tool()
    fresh = tmp_path / "api.md"
    tool.generate(fresh)
    committed = (REPO / "docs" / "api.md").read_text()
    assert fresh.read_text() == committed, (
        "docs/api.md differs from the proto's comments: run python scripts/proto_docs.py"
    )


def test_api_page_has_an_anchor_for_every_rpc_field_and_enum_value():
    pytest.importorskip("grpc_tools")
    tool = _load_tool()
    text = tool.render(tool.descriptor_set())
    for anchor in (
        "UavEnv.Step",
        "StepRequest.actions",
        "EnvSpec.obs_layout",
        "AutoresetMode.AUTORESET_MODE_NEXT_STEP",
        "Obstacle.box",
    ):
        assert "{#" + anchor + "}" in text, anchor


def test_readme_is_short():
    lines = README.read_text().splitlines()
    assert len(lines) <= README_MAX_LINES, (
        f"README.md has {len(lines)} lines (at most {README_MAX_LINES}): "
        "move the detail into the book (docs/)"
    )


def test_readme_links_resolve():
    text = README.read_text()
    targets = re.findall(r"\]\(([^)\s]+)\)", text)
    missing = [
        t
        for t in targets
        if "://" not in t and not t.startswith("#") and not (REPO / t.split("#", 1)[0]).exists()
    ]
    assert not missing, f"README.md links to files that do not exist: {missing}"
