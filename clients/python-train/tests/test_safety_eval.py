"""The safety layer in evaluation and training: ``uav-env-eval --safety``, the sweep's LiDAR
faults, and ``uav-env-train --override '{"safety": ...}'`` (shielded RL)."""

from __future__ import annotations

import json

import pytest
from uav_env.vector import VectorClient

from uav_env_train.baselines import StraightController
from uav_env_train.cli import eval_main, train_main
from uav_env_train.eval_stats import statistics
from uav_env_train.evaluation import (
    SWEEP_FAULTS,
    Entry,
    fly,
    sweep_conditions,
    with_safety,
)
from uav_env_train.scenario import Scenario, parse_scenario

#: Metrics only the safety layer writes (a monitor may change nothing else).
SAFETY_METRICS = ("interventions", "intervention_steps", "min_time_to_collision_s")


def _straight(_noise: float) -> StraightController:
    return StraightController()


def _fly(address: str, mode: str | None, episodes: int = 4):
    scenario = parse_scenario("paper-crossing")
    return fly(Entry(_straight, mode), scenario, 0.0, address=address, episodes=episodes,
               arenas=episodes, seed=123)  # fmt: skip


def test_with_safety_merges_the_mode_into_a_resolved_section_and_leaves_the_input():
    resolved = Scenario(None, {"name": "x", "safety": {"mode": "off", "horizon": 2.0}})
    shielded = with_safety(resolved, "shield")
    assert shielded.overrides["safety"] == {"mode": "shield", "horizon": 2.0}
    assert resolved.overrides["safety"]["mode"] == "off"
    assert with_safety(resolved, None) is resolved


def test_plain_rows_fly_without_the_shield_where_the_scenario_turns_it_on(address, capsys):
    """A run trained with the shield in the loop saves a scenario with it on: beside the
    ``+DAA`` row, the plain row must still be the policy alone."""
    shielded = '{"preset": "paper-crossing", "safety": {"mode": "shield"}}'
    argv = ["--baselines", "straight", "--episodes", "2", "--arenas", "2", "--server", address,
            "--scenario", shielded, "--safety", "shield", "--no-plot"]  # fmt: skip
    assert eval_main(argv) == 0
    rows = {line.split()[0]: line for line in capsys.readouterr().out.splitlines()[2:4]}
    assert rows["straight"].rstrip().endswith("—")  # no interventions: the layer was off
    assert not rows["straight+DAA"].rstrip().endswith("—")


def test_monitor_rows_fly_the_plain_rows_trajectories_and_count_what_the_shield_would_do(address):
    plain, monitored = _fly(address, None), _fly(address, "monitor")
    assert (plain.name, monitored.name) == ("straight", "straight+DAA(monitor)")
    for a, b in zip(plain.episodes, monitored.episodes, strict=True):
        assert a.steps == b.steps
        for ma, mb in zip(a.uavs, b.uavs, strict=True):
            assert {k: v for k, v in ma.items() if k not in SAFETY_METRICS} == {
                k: v for k, v in mb.items() if k not in SAFETY_METRICS
            }
            assert ma["interventions"] == 0
    # Flying straight through the crossing: the monitor flags the approach.
    assert statistics(monitored)["interventions"].value > 0
    assert "interventions" not in statistics(plain)


def test_shield_rows_avoid_what_the_plain_straight_row_hits(address):
    plain, shielded = statistics(_fly(address, None)), statistics(_fly(address, "shield"))
    assert plain["collisions"].value >= 2.0  # the paths cross at the centre
    assert shielded["collisions"].value <= plain["collisions"].value / 4
    assert shielded["interventions"].value > 0 and shielded["interventions"].n == 4


def test_eval_safety_adds_a_daa_row_beside_each_plain_row(address, tmp_path, capsys):
    argv = ["--baselines", "straight,apf", "--episodes", "2", "--arenas", "2", "--server",
            address, "--safety", "shield", "--plot", str(tmp_path)]  # fmt: skip
    assert eval_main(argv) == 0
    lines = capsys.readouterr().out.splitlines()
    assert "DAA interventions/ep" in lines[0]
    names = [line.split()[0] for line in lines[2:6]]
    assert names == ["straight", "straight+DAA", "apf", "apf+DAA"]
    assert lines[2].rstrip().endswith("—")  # plain rows have no interventions column value
    report = json.loads((tmp_path / "eval.json").read_text())
    assert list(report["results"]) == names and report["safety"] == "shield"
    assert "interventions" in report["results"]["apf+DAA"]
    assert "interventions" not in report["results"]["apf"]


def test_the_sweep_lists_each_fault_alone_at_its_documented_defaults(address):
    conditions = sweep_conditions()
    faults = [(keys, patch) for keys, patch in conditions if keys["fault"]]
    assert [k["fault"] for k, _ in faults] == list(SWEEP_FAULTS)
    assert len(conditions) == 12 + len(SWEEP_FAULTS)
    # service/sim/src/lidar/faults.rs: the defaults each fault's `{}` stands for.
    documented = {
        "frozen": {"probability": 0.05, "steps": 5},
        "blackout": {"probability": 0.05, "steps": 5, "reads": "max_range"},
        "blind_sector": {"start_deg": 0.0, "width_deg": 45.0, "reads": "max_range"},
        "stuck": {"probability": 0.1},
    }
    for keys, patch in faults:
        scenario = parse_scenario("paper-crossing").with_overrides(patch)
        with VectorClient(address, num_arenas=1, **scenario.client_kwargs()) as client:
            lidar = json.loads(client.spec.scenario_json)["lidar"]
        configured = {k: v for k, v in lidar["faults"].items() if v is not None}
        assert configured == {keys["fault"]: documented[keys["fault"]]}
        assert (lidar["noise_std"], lidar["dropout"]) == (0.0, 0.0)


def test_shielded_training_runs_with_the_shield_in_the_loop(address, tmp_path):
    pytest.importorskip("stable_baselines3")
    out = tmp_path / "shielded"
    override = json.dumps({"safety": {"mode": "shield"}, "max_steps": 40})
    argv = ["--preset", "quick", "--arenas", "4", "--hparams",
            '{"n_steps": 64, "batch_size": 256}', "--timesteps", str(2 * 16 * 64),
            "--server", address, "--override", override, "--out", str(out),
            "--no-progress"]  # fmt: skip
    assert train_main(argv) == 0
    resolved = json.loads((out / "scenario.json").read_text())
    assert resolved["safety"]["mode"] == "shield"
    assert resolved["reward"]["collision_penalty"] == 50.0  # the preset's patch is kept
    history = json.loads((out / "summary.json").read_text())["history"]
    assert history and max(row["interventions_per_episode"] for row in history) > 0
