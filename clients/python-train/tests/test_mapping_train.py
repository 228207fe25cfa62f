"""Map fusion in training and evaluation: ``episode/exploration_rate`` and ``episode/overlap``
in TensorBoard from every trainer when the scenario maps (and not otherwise), and
``uav-env-eval``'s explored / overlap / UAV map columns with their intervals."""

from __future__ import annotations

import json
import math
from pathlib import Path

import pytest

from uav_env_train.baselines import StraightController
from uav_env_train.callbacks import summarize
from uav_env_train.cli import eval_main, train_main
from uav_env_train.eval_stats import format_table, mean_interval, statistics
from uav_env_train.evaluation import Entry, fly
from uav_env_train.scenario import parse_scenario

MAPPING = {"mapping": {"enabled": True}}
BASE = {"episode_return": 1.0, "length": 10, "reached": True, "collided": False,
        "collisions": 0, "path_efficiency": 1.0, "min_separation_m": 3.0,
        "min_clearance_m": 1.0, "collision_kind": None}  # fmt: skip


def test_summarize_averages_the_mapping_metrics_only_when_present():
    mapped = [
        {**BASE, "exploration_rate": 0.2, "team_exploration_rate": 0.5, "overlap": 0.1},
        {**BASE, "exploration_rate": 0.4, "team_exploration_rate": 0.7, "overlap": 0.3},
    ]
    s = summarize(mapped)
    assert math.isclose(s["exploration_rate"], 0.3) and math.isclose(s["overlap"], 0.2)
    assert math.isclose(s["team_exploration_rate"], 0.6)
    plain = summarize([BASE, BASE])
    assert not {"exploration_rate", "overlap", "team_exploration_rate"} & set(plain)


def _fly(address: str, overrides: dict, episodes: int = 4):
    scenario = parse_scenario("paper-crossing").with_overrides(overrides)
    return fly(Entry(lambda _n: StraightController(), None), scenario, 0.0, address=address,
               episodes=episodes, arenas=episodes, seed=123)  # fmt: skip


def test_eval_statistics_report_exploration_and_overlap_with_intervals(address):
    result = _fly(address, MAPPING)
    stats = statistics(result)
    # Recomputed here: per evaluation episode the team's values at its last UAV end.
    last = [max(ep.uavs, key=lambda m: m["length"]) for ep in result.episodes]
    assert stats["explored"] == mean_interval([m["team_exploration_rate"] for m in last])
    assert stats["overlap"] == mean_interval([m["overlap"] for m in last])
    uav = [m["exploration_rate"] for ep in result.episodes for m in ep.uavs]
    assert stats["uav_map"] == mean_interval(uav)
    assert stats["explored"].n == 4 and stats["uav_map"].n == 16
    assert 0.0 < stats["explored"].value <= 1.0 and 0.0 < stats["overlap"].value < 1.0
    assert stats["explored"].low <= stats["explored"].value <= stats["explored"].high
    plain = statistics(_fly(address, {}))
    assert not {"explored", "overlap", "uav_map"} & set(plain)
    table = format_table([("mapped", stats), ("plain", plain)]).splitlines()
    assert "explored %" in table[0] and "overlap %" in table[0]
    assert table[3].rstrip().endswith("—")


def test_eval_cli_adds_the_mapping_columns_when_the_scenario_maps(address, tmp_path, capsys):
    argv = ["--baselines", "straight", "--episodes", "2", "--arenas", "2", "--server", address,
            "--scenario", json.dumps({"preset": "paper-crossing", **MAPPING}),
            "--plot", str(tmp_path)]  # fmt: skip
    assert eval_main(argv) == 0
    header = capsys.readouterr().out.splitlines()[0]
    assert "explored %" in header and "overlap %" in header
    report = json.loads((tmp_path / "eval.json").read_text())
    row = report["results"]["straight"]
    assert {"explored", "overlap", "uav_map"} <= set(row) and row["explored"]["n"] == 2


def _scalars(tb: Path) -> set[str]:
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

    tags = set()
    for events in tb.rglob("events.out.tfevents.*"):
        acc = EventAccumulator(str(events))
        acc.Reload()
        tags |= set(acc.Tags()["scalars"])
    return tags


@pytest.mark.parametrize("framework", ["sb3", "torchrl"])
def test_every_trainer_logs_exploration_and_overlap_only_when_mapping(address, tmp_path, framework):
    pytest.importorskip("stable_baselines3" if framework == "sb3" else "torchrl")
    tags = {}
    for name, override in (("mapped", {**MAPPING, "max_steps": 40}), ("plain", {"max_steps": 40})):
        out = tmp_path / name
        argv = ["--framework", framework, "--preset", "quick", "--arenas", "4", "--hparams",
                '{"n_steps": 64, "batch_size": 256, "n_epochs": 2}',
                "--timesteps", str(2 * 16 * 64), "--server", address,
                "--override", json.dumps(override), "--out", str(out), "--no-progress"]  # fmt: skip
        assert train_main(argv) == 0
        tags[name] = _scalars(out / "tb")
    assert {"episode/exploration_rate", "episode/overlap"} <= tags["mapped"], tags["mapped"]
    assert "episode/success_rate" in tags["plain"]
    assert not {"episode/exploration_rate", "episode/overlap"} & tags["plain"]


def test_eval_refuses_the_frontier_baseline_on_a_scenario_without_mapping(address):
    argv = ["--baselines", "frontier", "--episodes", "1", "--server", address, "--no-plot"]
    with pytest.raises(SystemExit, match="uav-env-eval: frontier exploration needs mapping"):
        eval_main(argv)


def test_the_explore_preset_trains_on_the_coverage_task_and_its_missions_end(address, tmp_path):
    pytest.importorskip("stable_baselines3")
    out = tmp_path / "run"
    # A goal the random policy reaches quickly, so missions end (and restart) in the run.
    argv = ["--preset", "explore", "--arenas", "2", "--hparams",
            '{"n_steps": 128, "batch_size": 256, "n_epochs": 1}', "--timesteps", str(8 * 128),
            "--server", address, "--override", '{"mapping": {"coverage_goal": 0.3}}',
            "--out", str(out), "--no-progress"]  # fmt: skip
    assert train_main(argv) == 0
    scenario = json.loads((out / "scenario.json").read_text())
    assert scenario["name"] == "explore-4", "the explore preset's own scenario"
    assert scenario["reward"]["discovery_reward"] == 0.05, "the coverage reward is kept"
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

    successes = []
    for events in (out / "tb").rglob("events.out.tfevents.*"):
        acc = EventAccumulator(str(events))
        acc.Reload()
        successes += [s.value for s in acc.Scalars("episode/success_rate")]
    assert successes and max(successes) > 0.0, "missions reach the goal and end as successes"
