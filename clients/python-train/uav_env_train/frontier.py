"""Nearest-frontier exploration (Yamauchi, "A frontier-based approach for autonomous
exploration", CIRA 1997) driving the potential field: the exploration baseline of the mapping
scenarios.

Decentralized: each UAV plans on its OWN fused map (``ArenaMaps.cells[u]``, the layer at its
altitude; what its LiDAR saw plus what its neighbours' messages brought) from its own position,
never on the true grid or another UAV's map. Per UAV:

- a *frontier* cell is a known-free cell with an unknown 4-neighbour (cells beyond the grid do
  not count as unknown); `frontier_mask`. The controller discounts two kinds of unknown cell
  that no ray ever resolves, so that it does not chase them: the grid's outer ring (a ray that
  ends on a wall marks no cell) and unknown cells 4-adjacent to an occupied one (mostly the
  inside of an obstacle) — `frontier_mask(walls_seen=True, solid_seen=True)`;
- the goal is the *nearest* eligible frontier cell by path distance: the fewest 4-connected
  steps over known-free cells from the UAV's cell (a breadth-first search, `nearest_frontiers`),
  ties broken by the Euclidean distance from the UAV to the cell's centre, then by cell index.
  Eligible: farther than `reach_cells` cells from the UAV and not retired. When no eligible
  frontier is reachable (the known-free cells around the UAV are closed off, e.g. by noise),
  the Euclidean-nearest eligible frontier;
- hysteresis: a goal is kept until the UAV comes within `reach_cells` cells of its centre, the
  cell stops being a frontier of the UAV's map (checked at re-plans), the UAV has come no
  closer to it (by half a cell) for `stall_steps` steps (a potential-field minimum, a goal
  behind an obstacle) or it has been held `patience` steps. A goal reached or given up is
  *retired*, with the cells within `reach_cells` of it, for the rest of the episode: it is not
  chosen again;
- steering: `PotentialFieldController.steer` with the unit vector to the goal in place of the
  observation's target direction, so obstacles and other UAVs are avoided on the LiDAR as `apf`
  avoids them;
- with no eligible frontier left the UAV flies to its target (plain `apf`), so that its episode
  can still end by reaching it; it does not hover.

Cost: an arena's state (its maps and positions, one GetArenaState) is fetched once per re-plan,
for all its UAVs at once; all UAVs re-planned on one step share one batched search. An arena is
re-planned every `replan_every` steps, and at once when one of its UAVs reached its goal or
started a new episode (an active UAV whose ``last_action`` is 0: the sim zeroes a UAV's command
when its episode starts, and this controller never commands 0 to an active UAV; so arena resets
and respawns alike). Between re-plans a UAV's position
is read off its observation: target − target_direction × target_distance × the box's diagonal.
"""

from __future__ import annotations

import json
from typing import TYPE_CHECKING

import numpy as np
from uav_env.maps import FREE, OCCUPIED, UNKNOWN, arena_maps

from .baselines import PotentialFieldController

if TYPE_CHECKING:
    from uav_env.vector import VectorClient


def frontier_mask(
    grid: np.ndarray, *, walls_seen: bool = False, solid_seen: bool = False
) -> np.ndarray:
    """bool [..., NY, NX]: the known-free cells of `grid` (cell states [..., NY, NX]) with an
    unknown 4-neighbour. With `walls_seen`, unknown cells of the grid's outer ring do not count:
    a ray that ends on a wall marks no cell, so the ring along the walls stays unknown however
    near a UAV flies (unobservable, not unexplored; the walls are known without a map). With
    `solid_seen`, neither do unknown cells 4-adjacent to an occupied cell: mostly the inside of
    an obstacle, which no ray reaches (the rest of a shadow behind it still counts)."""
    unknown = grid == UNKNOWN
    if walls_seen:
        unknown = unknown.copy()
        unknown[..., [0, -1], :] = False
        unknown[..., :, [0, -1]] = False
    if solid_seen:
        unknown = unknown & ~_spread(grid == OCCUPIED)
    return (grid == FREE) & _spread(unknown, keep=False)


def _spread(mask: np.ndarray, *, keep: bool = True) -> np.ndarray:
    """bool [..., NY, NX]: the cells 4-adjacent to a cell of `mask` (and `mask` itself if
    `keep`)."""
    near = mask.copy() if keep else np.zeros_like(mask)
    near[..., 1:, :] |= mask[..., :-1, :]
    near[..., :-1, :] |= mask[..., 1:, :]
    near[..., :, 1:] |= mask[..., :, :-1]
    near[..., :, :-1] |= mask[..., :, 1:]
    return near


def path_steps(free: np.ndarray, start: np.ndarray, stop: np.ndarray | None = None) -> np.ndarray:
    """int [B, NY, NX]: 4-connected steps from cell ``start[b] = (iy, ix)`` to every cell over
    the cells of ``free[b]`` (the start itself need not be free), −1 where unreached. With
    `stop` (bool [B, NY, NX]), grid b's search ends with the first layer that reaches a cell of
    ``stop[b]`` (that layer complete)."""
    b_count = free.shape[0]
    rows = np.arange(b_count)
    steps = np.full(free.shape, -1, dtype=np.int32)
    wave = np.zeros(free.shape, dtype=bool)
    wave[rows, start[:, 0], start[:, 1]] = True
    reached = wave.copy()
    steps[wave] = 0
    found = np.zeros(b_count, dtype=bool) if stop is None else (wave & stop).any(axis=(1, 2))
    depth = 0
    while True:
        going = ~found & wave.any(axis=(1, 2))
        if not going.any():
            return steps
        depth += 1
        grown = _spread(wave[going]) & free[going] & ~reached[going]
        wave[:] = False
        wave[going] = grown
        reached |= wave
        steps[wave] = depth
        if stop is not None:
            found |= (wave & stop).any(axis=(1, 2))


def nearest_frontiers(
    grid: np.ndarray,
    position: np.ndarray,
    *,
    reach_cells: float = 1.0,
    retired: np.ndarray | None = None,
    seen: bool = False,
) -> tuple[np.ndarray, np.ndarray]:
    """Each map's goal (see the module docs): `grid` uint8 [B, NY, NX] cell states, `position`
    [B, 2] each UAV's (x, y) in cell units (cell (iy, ix) spans [ix, ix + 1) × [iy, iy + 1)),
    `retired` bool [B, NY, NX] cells not to choose, `seen` for both of `frontier_mask`'s
    `walls_seen` and `solid_seen`. Returns the goal cells int [B, 2] as (iy, ix), (−1, −1)
    where there is no eligible frontier, and bool [B]: the goal was reached by a path (else it
    is the Euclidean fallback)."""
    b_count, ny, nx = grid.shape
    xs = np.arange(nx) + 0.5
    ys = np.arange(ny) + 0.5
    euclid = np.hypot(
        xs[None, None, :] - position[:, 0, None, None],
        ys[None, :, None] - position[:, 1, None, None],
    )
    eligible = frontier_mask(grid, walls_seen=seen, solid_seen=seen) & (euclid > reach_cells)
    if retired is not None:
        eligible &= ~retired
    start = np.stack(
        [
            np.clip(np.floor(position[:, 1]), 0, ny - 1),
            np.clip(np.floor(position[:, 0]), 0, nx - 1),
        ],
        axis=1,
    ).astype(np.intp)
    steps = path_steps(grid == FREE, start, eligible)
    by_path = eligible & (steps >= 0)
    # Path steps first, the Euclidean distance (below nx + ny + 1) breaking ties; argmin takes
    # the lowest index among equal scores.
    tie = float(nx + ny + 2)
    score = np.where(by_path, steps * tie + euclid, np.inf).reshape(b_count, -1)
    fallback = np.where(eligible, euclid, np.inf).reshape(b_count, -1)
    reachable = by_path.any(axis=(1, 2))
    flat = np.where(reachable, score.argmin(axis=1), fallback.argmin(axis=1))
    goals = np.stack([flat // nx, flat % nx], axis=1)
    goals[~eligible.any(axis=(1, 2))] = -1
    return goals, reachable


class FrontierController:
    """Nearest-frontier exploration on each UAV's own fused map, steering the potential field
    (see the module docs). Needs a mapping scenario with planar actions."""

    name = "frontier"
    uses_state = True

    def __init__(
        self,
        replan_every: int = 5,
        reach_cells: float = 1.0,
        patience: int = 100,
        stall_steps: int = 10,
        apf: PotentialFieldController | None = None,
    ) -> None:
        if min(replan_every, patience, stall_steps) < 1 or reach_cells <= 0:
            raise ValueError("replan_every, patience and stall_steps must be >= 1, reach_cells > 0")
        self.replan_every = replan_every
        self.reach_cells = reach_cells
        self.patience = patience
        self.stall_steps = stall_steps
        self.apf = apf or PotentialFieldController()
        self._pool = None
        self._shape: tuple[int, int] | None = None
        self.replans = 0
        """GetArenaState calls made (arena re-plans), for cost checks."""

    def bind(self, client: VectorClient) -> None:
        from concurrent.futures import ThreadPoolExecutor

        spec = client.spec
        if spec.act_dim != 2:
            raise ValueError("frontier exploration is planar: it needs act_dim 2")
        mapping = json.loads(spec.scenario_json).get("mapping") or {}
        if not mapping.get("enabled", False):
            raise ValueError(
                'frontier exploration needs mapping: the scenario\'s "mapping": {"enabled": true}'
            )
        self.apf.bind(client)
        self.target = client.layout["target_direction"]
        self.distance = client.layout["target_distance"]
        self.last_action = client.layout["last_action"]
        self._shape = None
        if self._pool is None:
            self._pool = ThreadPoolExecutor(max_workers=4, thread_name_prefix="frontier-state")

    def close(self) -> None:
        if self._pool is not None:
            self._pool.shutdown()
            self._pool = None

    # -- per-arena state -----------------------------------------------------------------------

    def _allocate(self, a_count: int, u_count: int) -> None:
        self._shape = (a_count, u_count)
        self.targets = np.zeros((a_count, u_count, 2))
        self.diagonal = np.zeros(a_count)
        self.planned = np.zeros(a_count, dtype=bool)
        self.since = np.zeros(a_count, dtype=int)
        self.has_goal = np.zeros((a_count, u_count), dtype=bool)
        self.goal_cell = np.zeros((a_count, u_count, 2), dtype=np.intp)
        self.goal = np.zeros((a_count, u_count, 2))
        self.held = np.zeros((a_count, u_count), dtype=int)
        self.best = np.full((a_count, u_count), np.inf)
        self.stalled = np.zeros((a_count, u_count), dtype=int)
        self.retired: np.ndarray | None = None  # [A, U, NY, NX], once the grid is known
        self.cell = 1.0
        self.origin = (0.0, 0.0, 0.0)

    def _new_episode(self, uavs: np.ndarray) -> None:
        """Forgets the goals of the UAVs `uavs` (bool [A, U]) that started a new episode."""
        self.has_goal[uavs] = False
        self.held[uavs] = 0
        if self.retired is not None:
            self.retired[uavs] = False

    def _retire(self, arena: int, uav: int) -> None:
        """Retires UAV `uav`'s goal and the cells within reach of it; the UAV has none after."""
        assert self.retired is not None
        ny, nx = self.retired.shape[2:]
        gy, gx = self.goal_cell[arena, uav]
        r = int(np.floor(self.reach_cells))
        ys, xs = np.mgrid[
            max(gy - r, 0) : min(gy + r + 1, ny), max(gx - r, 0) : min(gx + r + 1, nx)
        ]
        near = np.hypot(ys - gy, xs - gx) <= self.reach_cells
        self.retired[arena, uav, ys[near], xs[near]] = True
        self.has_goal[arena, uav] = False

    def positions(self, obs: np.ndarray) -> np.ndarray:
        """[A, U, 2]: each UAV's (x, y) from its observation and the target of the last re-plan."""
        dist = obs[..., self.distance].astype(np.float64) * self.diagonal[:, None, None]
        return self.targets - obs[..., self.target].astype(np.float64) * dist

    # -- the step ------------------------------------------------------------------------------

    def act(self, obs: np.ndarray, active: np.ndarray, client: VectorClient) -> np.ndarray:
        assert self._pool is not None, "bind() first"
        obs = np.asarray(obs)
        active = np.asarray(active, dtype=bool)
        a_count, u_count = obs.shape[:2]
        if self._shape != (a_count, u_count):
            self._allocate(a_count, u_count)
        flying = active.any(axis=1)
        fresh = active & ~(np.abs(obs[..., self.last_action]).max(axis=-1) > 0)
        self._new_episode(fresh)

        position = self.positions(obs)
        gap = np.linalg.norm(position - self.goal, axis=-1)
        heading = self.has_goal & active
        closer = gap < self.best - 0.5 * self.cell
        self.best = np.where(heading & closer, gap, self.best)
        self.stalled = np.where(heading & ~closer, self.stalled + 1, 0)
        arrived = heading & (
            (gap <= self.reach_cells * self.cell) | (self.stalled >= self.stall_steps)
        )
        for arena, uav in np.argwhere(arrived):
            self._retire(int(arena), int(uav))
        due = flying & (
            ~self.planned
            | (self.since >= self.replan_every)
            | arrived.any(axis=1)
            | fresh.any(axis=1)
        )
        if due.any():
            position = self._replan(np.flatnonzero(due), active, position, client)

        direction = obs[..., self.target].astype(np.float64)
        to_goal = self.goal - position
        norm = np.linalg.norm(to_goal, axis=-1, keepdims=True)
        steer = self.has_goal[..., None] & (norm > 1e-9)
        direction = np.where(steer, to_goal / np.maximum(norm, 1e-9), direction)
        actions = self.apf.steer(obs, direction)
        # Never command 0 to an active UAV (a zero last_action marks a new episode, above).
        still = active & (np.linalg.norm(actions, axis=-1) < 1e-3)
        if still.any():
            actions[still] = np.where(
                np.linalg.norm(direction[still], axis=-1, keepdims=True) > 1e-3,
                direction[still],
                (1.0, 0.0),
            )
        self.since += 1
        self.held += self.has_goal
        return actions.astype(np.float32)

    def _replan(
        self, arenas: np.ndarray, active: np.ndarray, position: np.ndarray, client: VectorClient
    ) -> np.ndarray:
        """Fetches the arenas' states (one GetArenaState each), keeps or retires the goals and
        chooses new ones in one batched search; returns the positions, exact for these arenas."""
        assert self._pool is not None
        states = list(self._pool.map(client.arena_state, arenas.tolist()))
        self.replans += len(arenas)
        position = position.copy()
        grids, owners = [], []
        for arena, state in zip(arenas.tolist(), states, strict=True):
            maps = arena_maps(state)
            if maps is None:
                raise RuntimeError("frontier exploration: the arena sends no maps")
            if self.retired is None:
                self.cell = maps.cell_size_m
                self.origin = maps.origin_m
                self.retired = np.zeros((*self._shape, *maps.cells.shape[2:]), dtype=bool)
            w = state.world_size_m
            self.diagonal[arena] = float(np.sqrt(w.x**2 + w.y**2 + w.z**2))
            n_layers = maps.cells.shape[1]
            for uav, u in enumerate(state.uavs):
                self.targets[arena, uav] = (u.target.x, u.target.y)
                position[arena, uav] = (u.position.x, u.position.y)
                if not active[arena, uav]:
                    continue
                iz = int(np.clip((u.position.z - self.origin[2]) // self.cell, 0, n_layers - 1))
                grid = maps.cells[uav, iz]
                if self.has_goal[arena, uav]:
                    gy, gx = self.goal_cell[arena, uav]
                    gap = np.linalg.norm(position[arena, uav] - self.goal[arena, uav])
                    if (
                        gap <= self.reach_cells * self.cell
                        or self.held[arena, uav] >= self.patience
                    ):
                        self._retire(arena, uav)
                    elif not frontier_mask(grid, walls_seen=True, solid_seen=True)[gy, gx]:
                        self.has_goal[arena, uav] = False
                if not self.has_goal[arena, uav]:
                    grids.append(grid)
                    owners.append((arena, uav))
            self.planned[arena] = True
            self.since[arena] = 0
        if owners:
            idx = tuple(np.array(owners).T)
            cells_xy = (position[idx] - np.array(self.origin[:2])) / self.cell
            goals, _ = nearest_frontiers(
                np.stack(grids),
                cells_xy,
                reach_cells=self.reach_cells,
                retired=self.retired[idx],
                seen=True,
            )
            found = goals[:, 0] >= 0
            self.has_goal[idx] = found
            self.goal_cell[idx] = np.where(found[:, None], goals, 0)
            centre = np.array(self.origin[:2]) + (goals[:, ::-1] + 0.5) * self.cell
            self.goal[idx] = np.where(found[:, None], centre, position[idx])
            self.held[idx] = 0
            self.best[idx] = np.inf
            self.stalled[idx] = 0
        return position
