"""ORCA (Optimal Reciprocal Collision Avoidance), a port of RVO2's `Agent::computeNewVelocity`.

van den Berg, Guy, Lin and Manocha, "Reciprocal n-body collision avoidance" (ISRR 2011), as
RVO2 2.0 implements it: one ORCA half-plane per obstacle edge (polygons, with RVO2's convexity,
cut-off and "foreign leg" rules) and per neighbouring agent, then the 2-D linear programs
`linear_program1/2/3` (incremental, randomization-free, as in RVO2; LP3 minimally relaxes the
agent constraints, never the obstacle ones, when the LP is infeasible). Two extensions taken
from `dodgy_2d` (the crate the Rust heuristic example uses): a margin for obstacles separate from
the agent radius, and per-agent avoidance responsibility, so a moving obstacle (responsibility
0) leaves all of the avoidance to the UAV.

`OrcaController` flies a `VectorClient`'s UAVs with it from `GetArenaState` (the same world
model as ``clients/rust/examples/heuristic.rs``): other flying UAVs are reciprocal agents,
static obstacles are polygons (boxes as rectangles; cylinders and spheres as the circumscribed
16-gon of their cross-section at the UAV's altitude), moving obstacles are agents that take no
responsibility, the walls are a clockwise loop that keeps the agents inside. `perception_noise`
adds Gaussian noise (metres) to the positions of everything the UAV avoids, for robustness
sweeps: ORCA reads the true state, not the LiDAR.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

if TYPE_CHECKING:
    from uav_env.vector import VectorClient

RVO_EPSILON = 1e-5
_INF = math.inf


def _det(ax: float, ay: float, bx: float, by: float) -> float:
    return ax * by - ay * bx


@dataclass
class Line:
    """A directed line; the permitted half-plane lies to its left."""

    px: float
    py: float
    dx: float
    dy: float


class Edges:
    """Every obstacle edge of a scene with RVO2's per-vertex data, as arrays (one row per edge
    from vertex 1 to the polygon's next vertex 2). Counter-clockwise polygons are solid
    obstacles; a clockwise one is a boundary the agents stay inside. Two-vertex polygons are
    segments, both vertices convex."""

    def __init__(self, polygons: list[np.ndarray], owners: list[int] | None = None) -> None:
        p1, p2, u_prev, u1, u2, c1, c2, owner = [], [], [], [], [], [], [], []
        for k, poly in enumerate(polygons):
            p = np.asarray(poly, dtype=float)
            nxt = np.roll(p, -1, axis=0)
            d = nxt - p
            unit = d / np.linalg.norm(d, axis=1, keepdims=True)
            if len(p) == 2:
                convex = np.ones(2, dtype=bool)
            else:
                # RVO2's leftOf(prev, cur, next) >= 0.
                a = np.roll(p, 1, axis=0) - nxt
                b = p - np.roll(p, 1, axis=0)
                convex = (a[:, 0] * b[:, 1] - a[:, 1] * b[:, 0]) >= 0.0
            p1.append(p)
            p2.append(nxt)
            u_prev.append(np.roll(unit, 1, axis=0))
            u1.append(unit)
            u2.append(np.roll(unit, -1, axis=0))
            c1.append(convex)
            c2.append(np.roll(convex, -1))
            owner.append(np.full(len(p), -1 if owners is None else owners[k]))

        def cat(xs: list[np.ndarray], w: int) -> np.ndarray:
            return np.concatenate(xs) if xs else np.zeros((0, w))

        self.p1, self.p2 = cat(p1, 2), cat(p2, 2)
        self.u_prev, self.u1, self.u2 = cat(u_prev, 2), cat(u1, 2), cat(u2, 2)
        self.c1 = cat(c1, 1).reshape(-1).astype(bool)
        self.c2 = cat(c2, 1).reshape(-1).astype(bool)
        self.owner = cat(owner, 1).reshape(-1).astype(int)
        """Index of the obstacle each edge belongs to (-1: not an obstacle, e.g. the walls)."""

    def __len__(self) -> int:
        return len(self.p1)

    def shifted(self, shift: np.ndarray) -> Edges:
        """A copy with obstacle k moved by shift[k] (edges with owner -1 stay)."""
        out = object.__new__(Edges)
        out.__dict__.update(self.__dict__)
        move = np.where((self.owner >= 0)[:, None], shift[np.maximum(self.owner, 0)], 0.0)
        out.p1, out.p2 = self.p1 + move, self.p2 + move
        return out


@dataclass
class Agent:
    """An agent as its neighbours see it."""

    x: float
    y: float
    vx: float
    vy: float
    radius: float
    responsibility: float = 1.0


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


def _edges_in_range(px: float, py: float, edges: Edges, range_sq: float) -> np.ndarray:
    """RVO2's obstacle-neighbour query: edges the agent is on the right of (it can see them)
    within range, nearest first by distance to the segment."""
    if not len(edges):
        return np.zeros(0, dtype=int)
    pos = np.array([px, py])
    a = edges.p1 - pos
    e = edges.p2 - edges.p1
    # leftOf(p1, p2, agent) = det(p1 - agent, p2 - p1)
    left_of = a[:, 0] * e[:, 1] - a[:, 1] * e[:, 0]
    len_sq = np.einsum("ij,ij->i", e, e)
    # distSqPointLineSegment(p1, p2, agent)
    r = np.clip(np.einsum("ij,ij->i", -a, e) / len_sq, 0.0, 1.0)
    closest = edges.p1 + r[:, None] * e - pos
    dist_sq = np.einsum("ij,ij->i", closest, closest)
    keep = np.flatnonzero((left_of < 0.0) & (left_of**2 / len_sq < range_sq) & (dist_sq < range_sq))
    return keep[np.argsort(dist_sq[keep], kind="stable")]


def obstacle_lines(
    me: Agent, velocity: tuple[float, float], edges: Edges, margin: float, p: OrcaParams
) -> list[Line]:
    """ORCA lines of the obstacle edges near `me` (RVO2, with `margin` as the radius)."""
    vx, vy = velocity
    inv_t = 1.0 / p.time_horizon_obst
    radius = margin
    radius_sq = radius * radius
    range_sq = (p.time_horizon_obst * p.max_speed + radius) ** 2
    lines: list[Line] = []
    for k in _edges_in_range(me.x, me.y, edges, range_sq).tolist():
        p1x, p1y = edges.p1[k].tolist()
        p2x, p2y = edges.p2[k].tolist()
        u0x, u0y = edges.u_prev[k].tolist()
        u1x, u1y = edges.u1[k].tolist()
        u2x, u2y = edges.u2[k].tolist()
        convex1 = bool(edges.c1[k])
        convex2 = bool(edges.c2[k])
        r1x, r1y = p1x - me.x, p1y - me.y
        r2x, r2y = p2x - me.x, p2y - me.y

        already = False
        for ln in lines:
            if (
                _det(inv_t * r1x - ln.px, inv_t * r1y - ln.py, ln.dx, ln.dy) - inv_t * radius
                >= -RVO_EPSILON
                and _det(inv_t * r2x - ln.px, inv_t * r2y - ln.py, ln.dx, ln.dy) - inv_t * radius
                >= -RVO_EPSILON
            ):
                already = True
                break
        if already:
            continue

        dist_sq1 = r1x * r1x + r1y * r1y
        dist_sq2 = r2x * r2x + r2y * r2y
        ovx, ovy = p2x - p1x, p2y - p1y
        s = (-r1x * ovx - r1y * ovy) / (ovx * ovx + ovy * ovy)
        lx, ly = -r1x - s * ovx, -r1y - s * ovy
        dist_sq_line = lx * lx + ly * ly

        if s < 0.0 and dist_sq1 <= radius_sq:
            # Collision with the left vertex; ignore if non-convex.
            if convex1:
                nrm = math.hypot(r1x, r1y)
                lines.append(Line(0.0, 0.0, -r1y / nrm, r1x / nrm))
            continue
        if s > 1.0 and dist_sq2 <= radius_sq:
            # Collision with the right vertex; ignore if non-convex or if the next edge does it.
            if convex2 and _det(r2x, r2y, u2x, u2y) >= 0.0:
                nrm = math.hypot(r2x, r2y)
                lines.append(Line(0.0, 0.0, -r2y / nrm, r2x / nrm))
            continue
        if 0.0 <= s < 1.0 and dist_sq_line <= radius_sq:
            # Collision with the segment.
            lines.append(Line(0.0, 0.0, -u1x, -u1y))
            continue

        # No collision: the legs. Obliquely viewed, both can come from one vertex; at a
        # non-convex vertex the leg extends the cut-off line.
        # Vertices 1 and 2 of the velocity obstacle: (point, convex, previous edge's direction,
        # own edge direction); an oblique view makes both the same vertex.
        v1 = (p1x, p1y, convex1, u0x, u0y)
        v2 = (p2x, p2y, convex2, u2x, u2y)
        same = False
        if s < 0.0 and dist_sq_line <= radius_sq:
            if not convex1:
                continue
            v2 = (p1x, p1y, convex1, u1x, u1y)
            same = True
            leg1 = math.sqrt(dist_sq1 - radius_sq)
            llx = (r1x * leg1 - r1y * radius) / dist_sq1
            lly = (r1x * radius + r1y * leg1) / dist_sq1
            rlx = (r1x * leg1 + r1y * radius) / dist_sq1
            rly = (-r1x * radius + r1y * leg1) / dist_sq1
        elif s > 1.0 and dist_sq_line <= radius_sq:
            if not convex2:
                continue
            v1 = (p2x, p2y, convex2, u1x, u1y)
            same = True
            leg2 = math.sqrt(dist_sq2 - radius_sq)
            llx = (r2x * leg2 - r2y * radius) / dist_sq2
            lly = (r2x * radius + r2y * leg2) / dist_sq2
            rlx = (r2x * leg2 + r2y * radius) / dist_sq2
            rly = (-r2x * radius + r2y * leg2) / dist_sq2
        else:
            if convex1:
                leg1 = math.sqrt(dist_sq1 - radius_sq)
                llx = (r1x * leg1 - r1y * radius) / dist_sq1
                lly = (r1x * radius + r1y * leg1) / dist_sq1
            else:
                llx, lly = -u1x, -u1y
            if convex2:
                leg2 = math.sqrt(dist_sq2 - radius_sq)
                rlx = (r2x * leg2 + r2y * radius) / dist_sq2
                rly = (-r2x * radius + r2y * leg2) / dist_sq2
            else:
                rlx, rly = u1x, u1y

        # Legs never point into a neighbouring edge at a convex vertex: take that edge's
        # cut-off line instead, and add no constraint if the velocity projects on it.
        o1x, o1y, c1, lnx, lny = v1
        o2x, o2y, c2, o2dx, o2dy = v2
        left_foreign = right_foreign = False
        if c1 and _det(llx, lly, -lnx, -lny) >= 0.0:
            llx, lly = -lnx, -lny
            left_foreign = True
        if c2 and _det(rlx, rly, o2dx, o2dy) <= 0.0:
            rlx, rly = o2dx, o2dy
            right_foreign = True

        lcx, lcy = inv_t * (o1x - me.x), inv_t * (o1y - me.y)
        rcx, rcy = inv_t * (o2x - me.x), inv_t * (o2y - me.y)
        cvx, cvy = rcx - lcx, rcy - lcy
        t = 0.5 if same else ((vx - lcx) * cvx + (vy - lcy) * cvy) / (cvx * cvx + cvy * cvy)
        t_left = (vx - lcx) * llx + (vy - lcy) * lly
        t_right = (vx - rcx) * rlx + (vy - rcy) * rly

        if (t < 0.0 and t_left < 0.0) or (same and t_left < 0.0 and t_right < 0.0):
            # Project on the left cut-off circle.
            wx, wy = vx - lcx, vy - lcy
            nrm = math.hypot(wx, wy)
            ux, uy = wx / nrm, wy / nrm
            lines.append(Line(lcx + radius * inv_t * ux, lcy + radius * inv_t * uy, uy, -ux))
            continue
        if t > 1.0 and t_right < 0.0:
            # Project on the right cut-off circle.
            wx, wy = vx - rcx, vy - rcy
            nrm = math.hypot(wx, wy)
            ux, uy = wx / nrm, wy / nrm
            lines.append(Line(rcx + radius * inv_t * ux, rcy + radius * inv_t * uy, uy, -ux))
            continue

        # Project on the left leg, the right leg or the cut-off line, whichever is closest.
        if t < 0.0 or t > 1.0 or same:
            d_cut = _INF
        else:
            ex, ey = vx - (lcx + t * cvx), vy - (lcy + t * cvy)
            d_cut = ex * ex + ey * ey
        if t_left < 0.0:
            d_left = _INF
        else:
            ex, ey = vx - (lcx + t_left * llx), vy - (lcy + t_left * lly)
            d_left = ex * ex + ey * ey
        if t_right < 0.0:
            d_right = _INF
        else:
            ex, ey = vx - (rcx + t_right * rlx), vy - (rcy + t_right * rly)
            d_right = ex * ex + ey * ey

        if d_cut <= d_left and d_cut <= d_right:
            dx, dy = -u1x, -u1y  # only without an oblique view (d_cut is inf then)
            lines.append(Line(lcx + radius * inv_t * -dy, lcy + radius * inv_t * dx, dx, dy))
        elif d_left <= d_right:
            if left_foreign:
                continue
            lines.append(Line(lcx + radius * inv_t * -lly, lcy + radius * inv_t * llx, llx, lly))
        else:
            if right_foreign:
                continue
            dx, dy = -rlx, -rly
            lines.append(Line(rcx + radius * inv_t * -dy, rcy + radius * inv_t * dx, dx, dy))
    return lines


def agent_lines(me: Agent, others: list[Agent], p: OrcaParams) -> list[Line]:
    """ORCA half-planes induced by the neighbouring agents (RVO2, with responsibility)."""
    inv_t = 1.0 / p.time_horizon
    lines: list[Line] = []
    near = []
    for o in others:
        rx, ry = o.x - me.x, o.y - me.y
        d2 = rx * rx + ry * ry
        if d2 < p.neighbor_dist * p.neighbor_dist:
            near.append((d2, o))
    near.sort(key=lambda t: t[0])
    for dist_sq, o in near[: p.max_neighbors]:
        rx, ry = o.x - me.x, o.y - me.y
        rvx, rvy = me.vx - o.vx, me.vy - o.vy
        r = me.radius + o.radius
        r_sq = r * r
        if dist_sq > r_sq:
            wx, wy = rvx - inv_t * rx, rvy - inv_t * ry
            w_len_sq = wx * wx + wy * wy
            dot1 = wx * rx + wy * ry
            if dot1 < 0.0 and dot1 * dot1 > r_sq * w_len_sq:
                # Project on the cut-off circle.
                w_len = math.sqrt(w_len_sq)
                ux, uy = wx / w_len, wy / w_len
                dx, dy = uy, -ux
                s = r * inv_t - w_len
                u_x, u_y = s * ux, s * uy
            else:
                # Project on the legs.
                leg = math.sqrt(dist_sq - r_sq)
                if _det(rx, ry, wx, wy) > 0.0:
                    dx = (rx * leg - ry * r) / dist_sq
                    dy = (rx * r + ry * leg) / dist_sq
                else:
                    dx = -(rx * leg + ry * r) / dist_sq
                    dy = -(-rx * r + ry * leg) / dist_sq
                dot2 = rvx * dx + rvy * dy
                u_x, u_y = dot2 * dx - rvx, dot2 * dy - rvy
        else:
            # In collision: project on the cut-off circle of one time step.
            inv_dt = 1.0 / p.dt
            wx, wy = rvx - inv_dt * rx, rvy - inv_dt * ry
            w_len = math.hypot(wx, wy)
            if w_len < RVO_EPSILON:
                continue
            ux, uy = wx / w_len, wy / w_len
            dx, dy = uy, -ux
            s = r * inv_dt - w_len
            u_x, u_y = s * ux, s * uy
        total = me.responsibility + o.responsibility
        share = 1.0 if total <= 0.0 else me.responsibility / total
        lines.append(Line(me.vx + share * u_x, me.vy + share * u_y, dx, dy))
    return lines


def linear_program1(
    lines: list[Line],
    no: int,
    radius: float,
    opt: tuple[float, float],
    direction_opt: bool,
) -> tuple[float, float] | None:
    """Optimum on line `no` subject to lines[:no] and the speed circle (None if infeasible)."""
    ln = lines[no]
    dot = ln.px * ln.dx + ln.py * ln.dy
    disc = dot * dot + radius * radius - (ln.px * ln.px + ln.py * ln.py)
    if disc < 0.0:
        return None
    sq = math.sqrt(disc)
    t_left, t_right = -dot - sq, -dot + sq
    for i in range(no):
        li = lines[i]
        denom = _det(ln.dx, ln.dy, li.dx, li.dy)
        numer = _det(li.dx, li.dy, ln.px - li.px, ln.py - li.py)
        if abs(denom) <= RVO_EPSILON:
            if numer < 0.0:
                return None
            continue
        t = numer / denom
        if denom >= 0.0:
            t_right = min(t_right, t)
        else:
            t_left = max(t_left, t)
        if t_left > t_right:
            return None
    if direction_opt:
        t = t_right if opt[0] * ln.dx + opt[1] * ln.dy > 0.0 else t_left
    else:
        t = ln.dx * (opt[0] - ln.px) + ln.dy * (opt[1] - ln.py)
        t = min(max(t, t_left), t_right)
    return (ln.px + t * ln.dx, ln.py + t * ln.dy)


def linear_program2(
    lines: list[Line],
    radius: float,
    opt: tuple[float, float],
    direction_opt: bool,
    result: tuple[float, float],
) -> tuple[int, tuple[float, float]]:
    """The velocity closest to `opt` (or furthest along it) in every half-plane and the circle.
    Returns (index of the first line that failed, or len(lines); the result)."""
    if direction_opt:
        result = (opt[0] * radius, opt[1] * radius)
    elif opt[0] * opt[0] + opt[1] * opt[1] > radius * radius:
        n = math.hypot(*opt)
        result = (opt[0] / n * radius, opt[1] / n * radius)
    else:
        result = opt
    for i, ln in enumerate(lines):
        if _det(ln.dx, ln.dy, ln.px - result[0], ln.py - result[1]) > 0.0:
            found = linear_program1(lines, i, radius, opt, direction_opt)
            if found is None:
                return i, result
            result = found
    return len(lines), result


def linear_program3(
    lines: list[Line],
    num_obst_lines: int,
    begin: int,
    radius: float,
    result: tuple[float, float],
) -> tuple[float, float]:
    """Infeasible LP: the velocity that least violates the agent lines (obstacle lines kept)."""
    distance = 0.0
    for i in range(begin, len(lines)):
        li = lines[i]
        if _det(li.dx, li.dy, li.px - result[0], li.py - result[1]) > distance:
            proj = list(lines[:num_obst_lines])
            for j in range(num_obst_lines, i):
                lj = lines[j]
                determinant = _det(li.dx, li.dy, lj.dx, lj.dy)
                if abs(determinant) <= RVO_EPSILON:
                    if li.dx * lj.dx + li.dy * lj.dy > 0.0:
                        continue
                    px, py = 0.5 * (li.px + lj.px), 0.5 * (li.py + lj.py)
                else:
                    k = _det(lj.dx, lj.dy, li.px - lj.px, li.py - lj.py) / determinant
                    px, py = li.px + k * li.dx, li.py + k * li.dy
                dx, dy = lj.dx - li.dx, lj.dy - li.dy
                n = math.hypot(dx, dy)
                proj.append(Line(px, py, dx / n, dy / n))
            before = result
            fail, result = linear_program2(proj, radius, (-li.dy, li.dx), True, result)
            if fail < len(proj):
                result = before  # floating-point trouble: keep the previous result (as RVO2)
            distance = _det(li.dx, li.dy, li.px - result[0], li.py - result[1])
    return result


def compute_velocity(
    me: Agent,
    others: list[Agent],
    edges: Edges,
    preferred: tuple[float, float],
    p: OrcaParams,
    obstacle_margin: float,
) -> tuple[float, float]:
    """The new velocity of `me` (RVO2's computeNewVelocity)."""
    lines = obstacle_lines(me, (me.vx, me.vy), edges, obstacle_margin, p)
    num_obst = len(lines)
    lines += agent_lines(me, others, p)
    fail, result = linear_program2(lines, p.max_speed, preferred, False, (0.0, 0.0))
    if fail < len(lines):
        result = linear_program3(lines, num_obst, fail, p.max_speed, result)
    return result


# -- the controller over GetArenaState ------------------------------------------------------------

CIRCLE_SIDES = 16
SAFETY_MARGIN_M = 0.1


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

    def arena_actions(self, state) -> np.ndarray:
        """Actions [U, 2] of one arena from its GetArenaState."""
        p = self.params
        uavs = state.uavs
        out = np.zeros((len(uavs), 2), dtype=np.float32)
        sx, sy = state.world_size_m.x, state.world_size_m.y
        agents = [
            Agent(
                u.position.x,
                u.position.y,
                u.velocity.x,
                u.velocity.y,
                (u.radius_m + self.d_limit) / 2.0 + self.safety_margin,
            )
            if u.active
            else None
            for u in uavs
        ]
        margin = self.d_limit + self.safety_margin
        flying = [a for a in agents if a is not None]
        if not flying:
            return out
        z = next(u.position.z for u in uavs if u.active)  # planar: one altitude
        polygons = [np.array([(0.0, 0.0), (0.0, sy), (sx, sy), (sx, 0.0)])]  # clockwise walls
        owners = [-1]
        moving = []
        for k, ob in enumerate(state.obstacles):
            if ob.moving:
                r = _cross_section_radius(ob, z)
                if r is not None:
                    moving.append((k, ob, r))
            else:
                poly = _polygon(ob, z)
                if poly is not None:
                    polygons.append(poly)
                    owners.append(k)
        edges = Edges(polygons, owners)
        n_obst = len(state.obstacles)
        for i, (u, me) in enumerate(zip(uavs, agents, strict=True)):
            if me is None:
                continue
            others = [a for j, a in enumerate(agents) if j != i and a is not None]
            noisy = self.perception_noise > 0.0
            if noisy:
                shift = self._noise(len(others))
                others = [
                    Agent(a.x + dx, a.y + dy, a.vx, a.vy, a.radius)
                    for a, (dx, dy) in zip(others, shift.tolist(), strict=True)
                ]
            shift = self._noise(n_obst)
            for k, ob, r in moving:
                others.append(
                    Agent(
                        ob.position.x + shift[k, 0],
                        ob.position.y + shift[k, 1],
                        ob.velocity.x,
                        ob.velocity.y,
                        r + margin - me.radius,
                        responsibility=0.0,
                    )
                )
            tx, ty = u.target.x - me.x, u.target.y - me.y
            dist = math.hypot(tx, ty)
            if dist < p.max_speed * p.dt:
                preferred = (tx / p.dt, ty / p.dt)  # do not overshoot on the last step
            elif dist > 0:
                preferred = (tx / dist * p.max_speed, ty / dist * p.max_speed)
            else:
                preferred = (0.0, 0.0)
            seen = edges.shifted(shift) if noisy else edges
            vx, vy = compute_velocity(me, others, seen, preferred, p, margin)
            out[i] = (vx / p.max_speed, vy / p.max_speed)
        return out

    def act(self, obs: np.ndarray, active: np.ndarray, client: VectorClient) -> np.ndarray:
        actions = np.zeros((*obs.shape[:2], 2), dtype=np.float32)
        arenas = [a for a in range(obs.shape[0]) if active[a].any()]
        assert self._pool is not None, "bind() first"
        states = list(self._pool.map(client.arena_state, arenas))
        for arena, state in zip(arenas, states, strict=True):
            actions[arena] = self.arena_actions(state)
        return actions
