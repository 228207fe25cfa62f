"""`uav-env-train --mix`: one policy over several scenarios at once (`ScenarioMix`)."""

from __future__ import annotations

import json

import numpy as np
import pytest

pytest.importorskip("stable_baselines3")

from uav_env.sb3 import UavVecEnv

from uav_env_train.cli import train_main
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
    with pytest.raises(SystemExit, match="--mix trains one shared SB3 policy"):
        train_main([*argv[:-1], "--framework", "torchrl", "--no-progress"])
