"""ORCA (Optimal Reciprocal Collision Avoidance) as a baseline, computed by RVO2 itself.

van den Berg, Guy, Lin and Manocha, "Reciprocal n-body collision avoidance" (ISRR 2011), in the
authors' library RVO2 through its maintained Python binding `pyrvo`: one ORCA half-plane per
obstacle edge and per neighbouring agent, then RVO2's linear programs.

`OrcaController` flies a `VectorClient`'s UAVs with it from `GetArenaState` (the same world
model as ``clients/rust/examples/heuristic.rs``): other flying UAVs are reciprocal agents,
static obstacles are polygons (boxes as rectangles; cylinders and spheres as the circumscribed
16-gon of their cross-section at the UAV's altitude), moving obstacles are agents moving at their
own velocity, the walls are a clockwise loop that keeps the agents inside. The ORCA is planar:
it flies the scenarios whose actions are 2-D (every preset but city-3d).

Two things RVO2 cannot be told, which our earlier port of it (a numpy transcription with two
extensions from `dodgy_2d`) did: a margin for obstacles apart from the agent radius, and a moving
obstacle that leaves all of the avoidance to the UAV (RVO2 has every agent take half). On the
evaluation episodes the two give the same results within their intervals, faster; BENCHMARKS.md
has the comparison.

`perception_noise` adds Gaussian noise (metres) to the positions of everything the UAV avoids,
for robustness sweeps: ORCA reads the true state, not the LiDAR. With noise every UAV gets a
simulator of its own, since each sees the world shifted by its own draw.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np
import pyrvo

if TYPE_CHECKING:
    from uav_env.vector import VectorClient

CIRCLE_SIDES = 16
SAFETY_MARGIN_M = 0.1


@dataclass
class OrcaParams:
    time_horizon: float = 2.0
    """Seconds ahead agents are avoided."""
    time_horizon_obst: float = 1.0
    """Seconds ahead obstacles are avoided."""
    neighbor_dist: float = 10.0
    max_neighbors: int = 10
    max_speed: float = 2.0
    dt: float = 0.1


def _cross_section_radius(obstacle, z: float) -> float | None:
    kind = obstacle.WhichOneof("shape")
    dz = abs(z - obstacle.position.z)
    if kind == "cylinder":
        c = obstacle.cylinder
        return c.radius_m if dz <= c.half_height_m else None
    if kind == "sphere":
        r = obstacle.sphere.radius_m
        return math.sqrt(r * r - dz * dz) if dz < r else None
    if kind == "box":
        h = obstacle.box.half_extents_m
        return math.hypot(h.x, h.y) if dz <= h.z else None
    return None


def _polygon(obstacle, z: float) -> np.ndarray | None:
    """The obstacle's cross-section at altitude z, counter-clockwise; None if z misses it."""
    kind = obstacle.WhichOneof("shape")
    cx, cy = obstacle.position.x, obstacle.position.y
    if kind == "box":
        h = obstacle.box.half_extents_m
        if abs(z - obstacle.position.z) > h.z:
            return None
        corners = [(-h.x, -h.y), (h.x, -h.y), (h.x, h.y), (-h.x, h.y)]
        return np.array([(cx + x, cy + y) for x, y in corners])
    r = _cross_section_radius(obstacle, z)
    if r is None:
        return None
    vertex_r = r / math.cos(math.pi / CIRCLE_SIDES)  # circumscribed: edges outside the circle
    angles = 2 * math.pi * np.arange(CIRCLE_SIDES) / CIRCLE_SIDES
    return np.stack([cx + vertex_r * np.cos(angles), cy + vertex_r * np.sin(angles)], 1)


def preferred_velocity(p: OrcaParams, position, target) -> tuple[float, float]:
    """Straight to the target at the cruise speed, without overshooting on the last step."""
    tx, ty = target[0] - position[0], target[1] - position[1]
    dist = math.hypot(tx, ty)
    if dist < p.max_speed * p.dt:
        return tx / p.dt, ty / p.dt
    if dist > 0:
        return tx / dist * p.max_speed, ty / dist * p.max_speed
    return 0.0, 0.0


class OrcaController:
    """ORCA for every active UAV of every arena, from `GetArenaState` (see the module docs)."""

    name = "orca"
    uses_state = True

    def __init__(
        self,
        time_horizon: float = 2.0,
        time_horizon_obst: float = 1.0,
        safety_margin: float = SAFETY_MARGIN_M,
        perception_noise: float = 0.0,
        seed: int = 0,
    ) -> None:
        self.time_horizon = time_horizon
        self.time_horizon_obst = time_horizon_obst
        self.safety_margin = safety_margin
        self.perception_noise = perception_noise
        self._rng = np.random.default_rng(seed)
        self._pool = None

    def bind(self, client: VectorClient) -> None:
        import json
        from concurrent.futures import ThreadPoolExecutor

        spec = client.spec
        if spec.act_dim != 2:
            raise ValueError("this ORCA is planar: it needs act_dim 2")
        scenario = json.loads(spec.scenario_json)
        self.d_limit = float(scenario["collision"]["d_limit"])
        self.params = OrcaParams(
            time_horizon=self.time_horizon,
            time_horizon_obst=self.time_horizon_obst,
            max_speed=spec.cruise_speed_mps,
            dt=spec.dt_s,
        )
        if self._pool is None:
            # GetArenaState calls of all arenas in flight at once (blocking gRPC frees the GIL).
            self._pool = ThreadPoolExecutor(max_workers=4, thread_name_prefix="orca-state")

    def close(self) -> None:
        if self._pool is not None:
            self._pool.shutdown()
            self._pool = None

    def _noise(self, n: int) -> np.ndarray:
        if self.perception_noise <= 0.0 or n == 0:
            return np.zeros((n, 2))
        return self._rng.normal(0.0, self.perception_noise, size=(n, 2))

    def _simulator(self, state, flying: list[int], uav_shift, obstacle_shift) -> tuple:
        """An RVO2 simulator of the arena as one UAV sees it (every position shifted by that
        UAV's noise draw), and the agent number of each flying UAV."""
        p = self.params
        uavs = state.uavs
        z = uavs[flying[0]].position.z  # planar: one altitude
        radius = (uavs[flying[0]].radius_m + self.d_limit) / 2.0 + self.safety_margin
        margin = self.d_limit + self.safety_margin
        sx, sy = state.world_size_m.x, state.world_size_m.y
        sim = pyrvo.RVOSimulator()
        sim.set_time_step(p.dt)
        sim.set_agent_defaults(
            p.neighbor_dist, p.max_neighbors, p.time_horizon, p.time_horizon_obst, radius,
            p.max_speed,
        )  # fmt: skip
        sim.add_obstacle([(0.0, 0.0), (0.0, sy), (sx, sy), (sx, 0.0)])  # clockwise: the walls
        moving = []
        for k, ob in enumerate(state.obstacles):
            if ob.moving:
                r = _cross_section_radius(ob, z)
                if r is not None:
                    moving.append((k, ob, r))
            elif (poly := _polygon(ob, z)) is not None:
                sim.add_obstacle([tuple(v) for v in (poly + obstacle_shift[k]).tolist()])
        sim.process_obstacles()
        agents = {}
        for i in flying:
            u = uavs[i]
            pos = (u.position.x + uav_shift[i, 0], u.position.y + uav_shift[i, 1])
            agents[i] = sim.add_agent(
                pos, p.neighbor_dist, p.max_neighbors, p.time_horizon, p.time_horizon_obst,
                radius, p.max_speed, (u.velocity.x, u.velocity.y),
            )  # fmt: skip
            target = (u.target.x, u.target.y)
            sim.set_agent_pref_velocity(agents[i], preferred_velocity(p, pos, target))
        for k, ob, r in moving:
            v = (ob.velocity.x, ob.velocity.y)
            pos = (ob.position.x + obstacle_shift[k, 0], ob.position.y + obstacle_shift[k, 1])
            a = sim.add_agent(
                pos, p.neighbor_dist, p.max_neighbors, p.time_horizon, p.time_horizon_obst,
                r + margin - radius, max(math.hypot(*v), 1e-3), v,
            )  # fmt: skip
            sim.set_agent_pref_velocity(a, v)
        return sim, agents

    def arena_actions(self, state) -> np.ndarray:
        """Actions [U, 2] of one arena from its GetArenaState."""
        uavs = state.uavs
        out = np.zeros((len(uavs), 2), dtype=np.float32)
        flying = [i for i, u in enumerate(uavs) if u.active]
        if not flying:
            return out
        n_obst = len(state.obstacles)
        if self.perception_noise > 0.0:
            # Each UAV sees the others and the obstacles shifted by its own draw.
            views = []
            for i in flying:
                shift = np.zeros((len(uavs), 2))
                shift[[j for j in flying if j != i]] = self._noise(len(flying) - 1)
                views.append(([i], shift, self._noise(n_obst)))
        else:
            views = [(flying, np.zeros((len(uavs), 2)), np.zeros((n_obst, 2)))]
        for own, uav_shift, obstacle_shift in views:
            sim, agents = self._simulator(state, flying, uav_shift, obstacle_shift)
            sim.do_step()
            for i in own:
                v = sim.get_agent_velocity(agents[i])
                out[i] = (v.x / self.params.max_speed, v.y / self.params.max_speed)
        return out

    def act(self, obs: np.ndarray, active: np.ndarray, client: VectorClient) -> np.ndarray:
        actions = np.zeros((*obs.shape[:2], 2), dtype=np.float32)
        arenas = [a for a in range(obs.shape[0]) if active[a].any()]
        assert self._pool is not None, "bind() first"
        states = list(self._pool.map(client.arena_state, arenas))
        for arena, state in zip(arenas, states, strict=True):
            actions[arena] = self.arena_actions(state)
        return actions
