"""`uav-env-bench`: the suite's rows, its resumption, and its aggregation over training runs."""

from __future__ import annotations

import json
import math
from pathlib import Path

import pytest

from uav_env_train import bench


def _cell(success: float, collisions: float) -> dict:
    one = lambda v: {"value": v, "low": v - 0.1, "high": v + 0.1, "n": 10}  # noqa: E731
    stats = {k: one(0.5) for k in bench.SHOWN}
    stats["success"], stats["collisions"] = one(success), one(collisions)
    return {"stats": stats}


def test_policies_parse_and_name_their_rows():
    assert bench.parse_policy("apf") == bench.Policy("apf")
    p = bench.parse_policy("ppo=runs/a,runs/b")
    assert p.name == "ppo" and p.runs == (Path("runs/a"), Path("runs/b"))
    assert p.cells() == ["runs/a", "runs/b"]
    assert bench.parse_policy("runs/fast-s0").name == "fast-s0"
    assert bench.Policy("apf", safety="shield").label == "apf+DAA"
    assert bench.Policy("apf", safety="monitor").label == "apf+DAA(monitor)"
    with pytest.raises(ValueError, match="heuristic"):
        bench.parse_policy("ppo=")


def test_scenarios_are_presets_then_labelled_specs():
    got = bench.parse_scenarios("open, swarm-16", ['c16={"preset": "open", "uav": {"count": 16}}'])
    assert [label for label, _ in got] == ["open", "swarm-16", "c16"]
    assert got[2][1].preset == "open" and got[2][1].overrides == {"uav": {"count": 16}}
    with pytest.raises(ValueError, match="LABEL=SPEC"):
        bench.parse_scenarios("", ["open"])


def test_several_runs_give_their_mean_and_spread_one_run_its_interval():
    agg = bench.aggregate([_cell(0.9, 0.2), _cell(0.96, 0.0), {"error": "layout"}])
    assert agg["runs"] == 2
    assert math.isclose(agg["success"]["value"], 0.93)
    assert (agg["success"]["low"], agg["success"]["high"]) == (0.9, 0.96)
    assert agg["collisions"] == {"value": 0.1, "low": 0.0, "high": 0.2, "n": 2, "spread": True}
    one = bench.aggregate([_cell(0.9, 0.2)])
    assert one["success"] == {"value": 0.9, "low": 0.8, "high": 1.0, "n": 10}
    assert bench.aggregate([{"error": "expects observations of shape (70,)"}]) == {
        "error": "expects observations of shape (70,)"
    }
    text = bench.table([("open", "ppo", agg), ("city-3d", "ppo", {"error": "layout differs"})])
    assert "| open | ppo | 2 | 93.0 (90.0–96.0) |" in text
    assert "| city-3d | ppo | 0 | not flown: layout differs |" in text


def test_the_suite_flies_every_cell_once_and_resumes(address, tmp_path, monkeypatch):
    argv = ["--presets", "open", "--policy", "straight", "--safety", "shield"]
    argv += ["--episodes", "2", "--arenas", "2", "--server", address, "--out", str(tmp_path)]
    assert bench.bench_cli([*argv, "--no-plot"]) == 0
    cells = json.loads((tmp_path / bench.RESULTS).read_text())["cells"]
    assert set(cells) == {"open|straight|straight", "open|straight+DAA|straight"}
    plain, shielded = cells["open|straight|straight"], cells["open|straight+DAA|straight"]
    # Straight UAVs on `open` meet at the centre; the shield keeps them apart.
    assert plain["stats"]["collisions"]["value"] > 0
    assert shielded["stats"]["collisions"]["value"] == 0
    table = (tmp_path / "bench.md").read_text()
    assert "| open | straight+DAA | 1 |" in table

    def must_not_fly(*args, **kwargs):
        raise AssertionError("a finished cell was flown again")

    monkeypatch.setattr(bench, "run_episodes", must_not_fly)
    assert bench.bench_cli(argv) == 0  # resumed: nothing left to fly; the figure is drawn
    assert (tmp_path / "bench.png").stat().st_size > 0
    with pytest.raises(AssertionError, match="flown again"):
        bench.bench_cli([*argv[:-4], "--episodes", "3", "--out", str(tmp_path), "--no-plot"])
