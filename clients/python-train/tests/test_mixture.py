"""`uav-env-train --mix`: one policy over several scenarios at once (`ScenarioMix`)."""

from __future__ import annotations

import itertools
import json

import numpy as np
import pytest

pytest.importorskip("stable_baselines3")

from uav_env.sb3 import UavVecEnv

from uav_env_train.cli import train_main
from uav_env_train.curriculum import RunProgress, Stage, stages
from uav_env_train.mixture import ScenarioMix, split_arenas


def test_arenas_split_evenly_the_first_taking_the_remainder():
    assert split_arenas(7, 3) == [3, 2, 2]
    assert split_arenas(4, 4) == [1, 1, 1, 1]
    with pytest.raises(ValueError, match="cannot give"):
        split_arenas(2, 3)


def test_the_mix_is_its_scenarios_slots_in_order(address):
    """Stepping the mix gives the bytes of stepping each scenario's VecEnv alone."""
    specs = [("open", 1, 2), ("dense-static", 2, 1)]  # (preset, arenas, seed)
    rng = np.random.default_rng(0)
    actions = rng.uniform(-1, 1, size=(40, 12, 2)).astype(np.float32)
    alone = []
    for preset, arenas, seed in specs:
        env = UavVecEnv(address, preset=preset, num_arenas=arenas, seed=seed)
        try:
            lo = 0 if preset == "open" else 4
            rows = [env.reset()]
            for a in actions:
                obs, rew, done, infos = env.step(a[lo : lo + env.num_envs])
                rows.append((obs, rew, done, [sorted(i) for i in infos]))
            alone.append(rows)
        finally:
            env.close()
    venvs = [UavVecEnv(address, preset=p, num_arenas=n, seed=s) for p, n, s in specs]
    mix = ScenarioMix(venvs, [p for p, _, _ in specs])
    try:
        assert mix.num_envs == 12
        assert np.array_equal(mix.reset(), np.concatenate([alone[0][0], alone[1][0]]))
        for t, a in enumerate(actions, start=1):
            mix.step_async(a)
            obs, rew, done, infos = mix.step_wait()
            parts = [alone[0][t], alone[1][t]]
            assert obs.tobytes() == np.concatenate([p[0] for p in parts]).tobytes()
            assert rew.tobytes() == np.concatenate([p[1] for p in parts]).tobytes()
            assert np.array_equal(done, np.concatenate([p[2] for p in parts]))
            assert [sorted(i) for i in infos] == parts[0][3] + parts[1][3]
        assert mix.get_attr("arena", [0, 4, 11]) == [0, 0, 1]
    finally:
        mix.close()


def test_scenarios_with_other_observations_are_refused(address):
    venvs = [UavVecEnv(address, preset=p) for p in ("open", "city-3d")]
    try:
        with pytest.raises(ValueError, match="city-3d has observation_space"):
            ScenarioMix(venvs, ["open", "city-3d"])
    finally:
        for v in venvs:
            v.close()


def test_a_mixed_run_trains_and_saves_every_scenario(address, tmp_path):
    out = tmp_path / "mix"
    argv = ["--preset", "quick", "--arenas", "3", "--hparams", '{"n_steps": 32, "batch_size": 128}']
    argv += ["--scenario", "open", "--mix", "dense-static", "--mix", "dynamic"]
    argv += ["--timesteps", str(12 * 32), "--server", address, "--out", str(out), "--no-progress"]
    assert train_main(argv) == 0
    config = json.loads((out / "train_config.json").read_text())
    assert [m["preset"] for m in config["mix"]] == ["dense-static", "dynamic"]
    names = [json.loads((out / f).read_text())["name"] for f in
             ("scenario.json", "scenario_mix1.json", "scenario_mix2.json")]  # fmt: skip
    assert names == ["open", "dense-static", "dynamic"]
    assert (out / "final_model.zip").exists()
    with pytest.raises(SystemExit, match="--mix trains one shared policy, not --independent"):
        train_main([*argv[:-1], "--independent", "--no-progress"])


def test_stages_cut_the_budget_evenly_and_each_adds_the_next_scenario():
    assert stages(3, 900, curriculum=False) == [Stage((0, 1, 2), 900)]
    assert stages(3, 900, curriculum=True) == [
        Stage((0,), 300),
        Stage((0, 1), 600),
        Stage((0, 1, 2), 900),
    ]
    assert stages(1, 900, curriculum=True) == [Stage((0,), 900)]


def test_the_run_progress_continues_across_stages():
    """Stage 2 of 3 ends at 2/3 of the run: its learn call's progress 1 -> 0 maps onto the
    run's 2/3 -> 1/3 remaining."""
    schedule = RunProgress(lambda p: p, end=600, total=900)
    assert schedule(0.0) == pytest.approx(1 / 3)
    assert schedule(0.5) == pytest.approx(2 / 3)  # halfway through: 450 of 900 steps done
    assert schedule(1.0) == pytest.approx(1.0)


def _learning_rates(tb) -> list[tuple[int, float]]:
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

    rates = []
    for events in tb.rglob("events.out.tfevents.*"):
        acc = EventAccumulator(str(events))
        acc.Reload()
        if "train/learning_rate" in acc.Tags()["scalars"]:
            rates += [(e.step, e.value) for e in acc.Scalars("train/learning_rate")]
    return sorted(rates)


def test_a_curriculum_trains_stage_by_stage_on_a_decaying_learning_rate(address, tmp_path):
    out = tmp_path / "curriculum"
    rollout = 32 * 4 * 2  # n_steps x 2 arenas of 4 UAVs (open and dense-static have 4)
    argv = ["--preset", "fast", "--arenas", "2", "--hparams", '{"n_steps": 32, "batch_size": 128}']
    argv += ["--scenario", "open", "--mix", "dense-static", "--curriculum"]
    argv += ["--timesteps", str(8 * rollout), "--server", address, "--out", str(out)]
    assert train_main([*argv, "--no-progress"]) == 0
    summary = json.loads((out / "summary.json").read_text())
    first, second = summary["stages"]
    names = [[name.split()[0] for name in stage["scenarios"]] for stage in (first, second)]
    assert names == [["open"], ["open", "dense-static"]]  # "open + {reward}": the preset's patch
    assert first["start"] == 0 and first["end"] >= 4 * rollout
    assert second["start"] == first["end"] and second["end"] >= 8 * rollout
    assert summary["agent_steps"] == second["end"]
    assert json.loads((out / "scenario_mix1.json").read_text())["name"] == "dense-static"
    # One linear decay over the whole run, not one per stage (SB3 logs the rate of every
    # update but a learn call's last: 3 per stage here; a restarted decay would log 0.75 of
    # the initial rate after stage 1's 0.625).
    rates = [lr for _, lr in _learning_rates(out / "tb")]
    assert len(rates) >= 6
    assert all(b < a for a, b in itertools.pairwise(rates)), rates
    assert rates[-1] < 0.5 * rates[0]
    with pytest.raises(SystemExit, match="--curriculum stages the --mix scenarios"):
        train_main([*argv[:8], "--curriculum", "--no-progress"])
