"""The frontier explorer: frontier cells and goal choice against brute force on small grids,
the positions it reads off the observations, its bind's refusals, and on a mapping scenario a
higher team exploration rate than flying straight; its rows in uav-env-eval and uav-env-bench."""

from __future__ import annotations

import argparse
import json
import math
from collections import deque

import numpy as np
import pytest
import uav_env
from uav_env.maps import FREE, OCCUPIED, UNKNOWN
from uav_env.render import MAP_FREE

from uav_env_train import bench
from uav_env_train.baselines import StraightController
from uav_env_train.cli import eval_main
from uav_env_train.episodes import run_episodes
from uav_env_train.eval_stats import mean_interval, statistics
from uav_env_train.evaluation import make_baseline
from uav_env_train.frontier import FrontierController, frontier_mask, nearest_frontiers
from uav_env_train.scenario import parse_scenario

EXPLORE = {"preset": "dense-static", "mapping": {"enabled": True, "cell_size": 0.5},
           "lidar": {"max_range": 4.0}}  # fmt: skip
NEIGHBOURS = ((-1, 0), (1, 0), (0, -1), (0, 1))


def random_grid(rng, ny: int, nx: int) -> np.ndarray:
    return rng.choice([UNKNOWN, FREE, OCCUPIED], p=[0.35, 0.5, 0.15], size=(ny, nx)).astype(
        np.uint8
    )


def brute_frontiers(grid, walls_seen=False, solid_seen=False) -> np.ndarray:
    ny, nx = grid.shape

    def counts_unknown(y, x):
        if not (0 <= y < ny and 0 <= x < nx) or grid[y, x] != UNKNOWN:
            return False
        if walls_seen and (y in (0, ny - 1) or x in (0, nx - 1)):
            return False
        if solid_seen and any(
            0 <= y + dy < ny and 0 <= x + dx < nx and grid[y + dy, x + dx] == OCCUPIED
            for dy, dx in NEIGHBOURS
        ):
            return False
        return True

    out = np.zeros((ny, nx), dtype=bool)
    for y in range(ny):
        for x in range(nx):
            out[y, x] = grid[y, x] == FREE and any(
                counts_unknown(y + dy, x + dx) for dy, dx in NEIGHBOURS
            )
    return out


def brute_goal(grid, pos, reach, retired=None, seen=False):
    """The goal by the module's definition, by a queue BFS and a scan of every cell."""
    ny, nx = grid.shape
    start = (
        min(max(math.floor(pos[1]), 0), ny - 1),
        min(max(math.floor(pos[0]), 0), nx - 1),
    )
    steps = {start: 0}
    queue = deque([start])
    while queue:
        y, x = queue.popleft()
        for dy, dx in NEIGHBOURS:
            n = (y + dy, x + dx)
            if 0 <= n[0] < ny and 0 <= n[1] < nx and n not in steps and grid[n] == FREE:
                steps[n] = steps[(y, x)] + 1
                queue.append(n)
    front = brute_frontiers(grid, seen, seen)
    eligible = []
    for y in range(ny):
        for x in range(nx):
            d = math.hypot(x + 0.5 - pos[0], y + 0.5 - pos[1])
            if front[y, x] and d > reach and not (retired is not None and retired[y, x]):
                eligible.append((y, x, d))
    if not eligible:
        return (-1, -1), False
    by_path = [(steps[(y, x)], d, y * nx + x) for y, x, d in eligible if (y, x) in steps]
    if by_path:
        best = min(by_path)
        return divmod(best[2], nx), True
    best = min((d, y * nx + x) for y, x, d in eligible)
    return divmod(best[1], nx), False


@pytest.mark.parametrize("seed", range(6))
def test_frontier_cells_match_brute_force(seed):
    rng = np.random.default_rng(seed)
    grids = np.stack([random_grid(rng, 7, 9) for _ in range(4)])
    for walls in (False, True):
        for solid in (False, True):
            got = frontier_mask(grids, walls_seen=walls, solid_seen=solid)
            want = np.stack([brute_frontiers(g, walls, solid) for g in grids])
            assert np.array_equal(got, want), (walls, solid)


def test_frontier_cells_of_a_hand_made_grid():
    u, f, o = UNKNOWN, FREE, OCCUPIED
    grid = np.array(
        [
            [u, u, u, u, u],
            [u, f, f, f, u],
            [u, f, o, f, f],
            [u, f, f, f, f],
        ],
        dtype=np.uint8,
    )
    want = np.array(
        [
            [0, 0, 0, 0, 0],
            [0, 1, 1, 1, 0],
            [0, 1, 0, 0, 1],
            [0, 1, 0, 0, 0],
        ],
        dtype=bool,
    )
    assert np.array_equal(frontier_mask(grid), want)
    # The unknown ring is the walls' ring: nothing left to explore.
    assert not frontier_mask(grid, walls_seen=True).any()


@pytest.mark.parametrize("seed", range(8))
def test_the_goal_is_the_nearest_reachable_frontier(seed):
    rng = np.random.default_rng(100 + seed)
    ny, nx = 9, 11
    grids = np.stack([random_grid(rng, ny, nx) for _ in range(6)])
    pos = rng.uniform([0, 0], [nx, ny], size=(6, 2))
    retired = rng.random((6, ny, nx)) < 0.1
    for reach in (0.5, 1.5):
        for seen in (False, True):
            goals, by_path = nearest_frontiers(
                grids, pos, reach_cells=reach, retired=retired, seen=seen
            )
            for b in range(6):
                want, want_path = brute_goal(grids[b], pos[b], reach, retired[b], seen)
                assert tuple(goals[b]) == want, (b, reach, seen)
                assert bool(by_path[b]) == want_path or want == (-1, -1)


def test_the_path_nearest_frontier_wins_over_the_euclidean_nearest():
    u, f, o = UNKNOWN, FREE, OCCUPIED
    # The UAV in cell (2, 3). Frontier (0, 3) is 2 cells away as the crow flies but 8 steps
    # round the wall; frontier (2, 6) is 3 cells and 3 steps away.
    grid = np.array(
        [
            [f, f, f, f, u, o, o, o],
            [f, o, o, o, o, o, o, o],
            [f, f, f, f, f, f, f, u],
        ],
        dtype=np.uint8,
    )[None]
    at = np.array([[3.5, 2.5]])
    assert np.argwhere(frontier_mask(grid[0])).tolist() == [[0, 3], [2, 6]]
    goals, by_path = nearest_frontiers(grid, at, reach_cells=1.0)
    assert tuple(goals[0]) == (2, 6) and by_path[0]
    # Retired, the other one is next.
    retired = np.zeros_like(grid, dtype=bool)
    retired[0, 2, 6] = True
    goals, by_path = nearest_frontiers(grid, at, reach_cells=1.0, retired=retired)
    assert tuple(goals[0]) == (0, 3) and by_path[0]
    # Walled in: the Euclidean-nearest frontier, not by a path.
    walled = grid.copy()
    walled[0, 2, [2, 4]] = OCCUPIED
    goals, by_path = nearest_frontiers(walled, at, reach_cells=1.0)
    assert tuple(goals[0]) == (0, 3) and not by_path[0]
    # No frontier at all.
    goals, _ = nearest_frontiers(np.full((1, 3, 3), FREE, np.uint8), np.array([[1.5, 1.5]]))
    assert tuple(goals[0]) == (-1, -1)


def test_bind_refuses_a_scenario_without_mapping_or_planar_actions(address):
    with uav_env.VectorClient(address, preset="dense-static", seed=1) as env:
        with pytest.raises(ValueError, match="needs mapping"):
            FrontierController().bind(env)
    config = {"mapping": {"enabled": True}}
    with uav_env.VectorClient(address, preset="city-3d", config=config, seed=1) as env:
        with pytest.raises(ValueError, match="planar"):
            FrontierController().bind(env)


def test_positions_read_off_the_observations_follow_the_uavs_across_resets(address):
    config = {k: v for k, v in EXPLORE.items() if k != "preset"}
    with uav_env.VectorClient(
        address, preset="dense-static", config=config, num_arenas=2, seed=5,
        autoreset="disabled", done_mode="wait",
    ) as env:  # fmt: skip
        c = FrontierController(replan_every=1000)  # re-plans only when it must
        c.bind(env)
        try:
            obs, active = env.reset(seeds=[11, 12])
            checked = 0
            for step in range(40):
                if step == 25:  # a new episode in arena 0 only: new targets, new map
                    mask = np.array([True, False])
                    obs, active = env.reset(mask=mask, seeds={0: 13})
                actions = c.act(obs, active, env)
                if step in (0, 25):
                    assert c.has_goal[0].all() and not c.retired[0].any()
                got = c.positions(obs)
                for arena in range(2):
                    state = env.arena_state(arena)
                    for uav, u in enumerate(state.uavs):
                        if active[arena, uav]:
                            want = (u.position.x, u.position.y)
                            assert np.allclose(got[arena, uav], want, atol=1e-3), (step, arena)
                            checked += 1
                r = env.step(actions)
                obs, active = r.obs, r.active
            assert checked > 200
            assert c.replans < 40  # not every step
        finally:
            c.close()


def _team_rates(result):
    last = [max(ep.uavs, key=lambda m: m["length"]) for ep in result.episodes]
    return [m["team_exploration_rate"] for m in last]


def test_frontier_explores_more_than_flying_straight(address):
    scenario = parse_scenario(json.dumps(EXPLORE))
    kwargs = {"address": address, "scenario": scenario, "episodes": 6, "arenas": 3, "seed": 77}
    straight = run_episodes(StraightController(), **kwargs)
    frontier = run_episodes(make_baseline("frontier"), **kwargs)
    assert frontier.name == "frontier" and [e.seed for e in frontier.episodes] == list(
        range(77, 83)
    )
    ours, theirs = _team_rates(frontier), _team_rates(straight)
    assert statistics(frontier)["explored"] == mean_interval(ours)
    assert mean_interval(ours).low > mean_interval(theirs).high, (ours, theirs)
    assert sum(a > b for a, b in zip(ours, theirs, strict=True)) >= 5


def test_eval_adds_a_frontier_row_only_when_the_scenario_maps(address, tmp_path, capsys):
    def rows(scenario: str, out):
        argv = ["--baselines", "--episodes", "2", "--arenas", "2", "--server", address,
                "--scenario", scenario, "--plot", str(out)]  # fmt: skip
        assert eval_main(argv) == 0
        table = capsys.readouterr().out.split("failures")[0].splitlines()
        return table[0], [line.split()[0] for line in table[2:] if line.strip()]

    header, names = rows(json.dumps(EXPLORE), tmp_path / "mapped")
    assert names == ["straight", "apf", "orca", "frontier"]
    assert "explored %" in header and "overlap %" in header
    report = json.loads((tmp_path / "mapped" / "eval.json").read_text())
    assert report["results"]["frontier"]["explored"]["n"] == 2
    import imageio.v3 as iio

    last = iio.imread(tmp_path / "mapped" / "episode.gif", index=None)[-1, ..., :3]
    assert (last == MAP_FREE).all(axis=2).sum() > 1000  # the fused map under the GIF's frames
    header, names = rows("dense-static", tmp_path / "plain")
    assert names == ["straight", "apf", "orca"] and "explored %" not in header
    last = iio.imread(tmp_path / "plain" / "episode.gif", index=None)[-1, ..., :3]
    assert not (last == MAP_FREE).all(axis=2).any()


def test_bench_flies_frontier_only_where_the_scenario_maps(address):
    policy = bench.parse_policy("frontier")
    assert policy.name == "frontier" and not policy.runs
    assert "frontier" not in bench.HEURISTICS  # not a default row
    args = argparse.Namespace(server=[address], episodes=2, arenas=2, seed=9)
    cell = bench.run_cell(parse_scenario("dense-static"), policy, "frontier", args)
    assert "needs mapping" in cell["error"]
    assert "needs mapping" in bench.table([("dense-static", "frontier", bench.aggregate([cell]))])
    cell = bench.run_cell(parse_scenario(json.dumps(EXPLORE)), policy, "frontier", args)
    assert cell["stats"]["success"]["n"] == 8


def test_frontier_covers_more_than_straight_on_the_coverage_preset(address):
    kwargs = {"address": address, "scenario": parse_scenario("explore-4"), "episodes": 3,
              "arenas": 3, "seed": 5}  # fmt: skip
    ours = _team_rates(run_episodes(FrontierController(), **kwargs))
    theirs = _team_rates(run_episodes(StraightController(), **kwargs))
    assert all(a > b for a, b in zip(ours, theirs, strict=True)), (ours, theirs)
