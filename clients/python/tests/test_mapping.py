"""What a client sees of map fusion: the mapping metrics of EpisodeMetrics flattened into every
episode's metrics dict (and so into every adapter's infos) only when the scenario maps, and
GetArenaState's fused maps as numpy arrays, from which a UAV's metrics can be recomputed."""

from __future__ import annotations

import numpy as np
import pytest

import uav_env
from uav_env._proto import uav_env_pb2
from uav_env.results import MAPPING_METRICS, metrics_to_dict

MAPPING = {"mapping": {"enabled": True, "drop_prob": 0.3, "latency": 2}}
KEYS = ("exploration_rate", "team_exploration_rate", "overlap", "map_accuracy")
STEPS = 320


def toward_targets(layout, obs: np.ndarray) -> np.ndarray:
    return np.ascontiguousarray(obs[..., layout["target_direction"]][..., :2], dtype=np.float32)


def test_metrics_dict_flattens_mapping_only_when_present():
    assert MAPPING_METRICS == KEYS
    m = uav_env_pb2.EpisodeMetrics(length=3)
    off = metrics_to_dict(m)
    assert not set(KEYS) & set(off) and "mapping" not in off
    m.mapping.CopyFrom(
        uav_env_pb2.MappingMetrics(
            exploration_rate=0.5, team_exploration_rate=0.75, overlap=0.25, map_accuracy=1.0
        )
    )
    on = metrics_to_dict(m)
    assert {k: on[k] for k in KEYS} == dict(zip(KEYS, (0.5, 0.75, 0.25, 1.0), strict=True))
    assert "mapping" not in on and on["length"] == 3


def fly(env: uav_env.VectorClient):
    """Flies STEPS steps at the targets; yields each step's result and, for every arena that
    ended a UAV episode on it, its maps right after."""
    obs, _ = env.reset()
    for _ in range(STEPS):
        r = env.step(toward_targets(env.layout, obs))
        arenas = sorted({e.arena for e in r.episode_ends})
        yield r, {a: (env.arena_state(a), env.arena_maps(a)) for a in arenas}
        obs = r.obs


def test_episode_metrics_and_maps_with_mapping_on(address):
    with uav_env.VectorClient(
        address, preset="paper-crossing", config=MAPPING, num_arenas=2, seed=21
    ) as env:
        ends = recomputed = 0
        for r, states in fly(env):
            for e in r.episode_ends:
                assert all(0.0 <= e.metrics[k] <= 1.0 for k in KEYS), e.metrics
                ends += 1
                state, maps = states[e.arena]
                assert isinstance(maps, uav_env.ArenaMaps)
                assert maps.cells.dtype == np.uint8 and maps.cells.shape == (4, 1, 80, 80)
                assert maps.truth.dtype == bool and maps.truth.shape == (1, 80, 80)
                assert maps.cell_size_m == 0.25 and maps.origin_m[:2] == (0.0, 0.0)
                assert set(np.unique(maps.cells)) <= {0, 1, 2}
                if state.episode_step == 0:  # the arena was reset on this step
                    continue
                # The UAV's map stays as its episode left it: its metrics follow from the arrays.
                known, occupied = maps.known()[e.uav], maps.occupied()[e.uav]
                free = ~maps.truth
                assert e.metrics["exploration_rate"] == (known & free).sum() / free.sum()
                right = known & (occupied == maps.truth)
                assert e.metrics["map_accuracy"] == right.sum() / known.sum()
                recomputed += 1
        assert ends >= 8 and recomputed > 0, (ends, recomputed)


def test_mapping_off_has_no_mapping_keys_and_no_maps(address):
    with uav_env.VectorClient(address, preset="paper-crossing", num_arenas=1, seed=21) as env:
        ends = 0
        for r, states in fly(env):
            for e in r.episode_ends:
                assert not set(KEYS) & set(e.metrics), e.metrics
                ends += 1
            for state, maps in states.values():
                assert maps is None and not state.HasField("maps")
        assert ends >= 4


def test_adapter_infos_carry_the_mapping_metrics(address):
    sb3 = pytest.importorskip("uav_env.sb3")
    venv = sb3.UavVecEnv(address, num_arenas=2, preset="paper-crossing", config=MAPPING, seed=21)
    try:
        obs = venv.reset()
        seen = 0
        target = venv.layout["target_direction"]
        for _ in range(STEPS):
            venv.step_async(np.ascontiguousarray(obs[:, target][:, :2], dtype=np.float32))
            obs, _, _, infos = venv.step_wait()
            for info in infos:
                if "metrics" in info:
                    assert all(k in info["metrics"] for k in KEYS), info["metrics"]
                    seen += 1
        assert seen >= 8
    finally:
        venv.close()
