"""The ORCA baseline (`uav_env_train.orca`, our port of RVO2) next to RVO2 itself through its
maintained Python binding `pyrvo`, on the same evaluation episodes, with their wall times.

    pip install --no-deps pyrvo   # its declared dependency (the ir-sim simulator) is not needed
    python benchmarks/orca_vs_rvo2.py --scenario paper-crossing dynamic --episodes 100

`Rvo2Controller` gives RVO2 the same world as the port (the walls as a clockwise boundary, static
obstacles as the same polygons, moving obstacles as agents with their velocity, the same
preferred velocities, horizons, neighbour limits and speed) and takes each UAV's new velocity
from one `doStep`. What RVO2 cannot be told: one radius per agent serves both for other agents
and for obstacles (the port keeps a separate obstacle margin), and every agent takes half of the
avoidance (the port lets a moving obstacle take none, so the UAV avoids it alone).
"""

from __future__ import annotations

import argparse
import math
import time

import numpy as np
import pyrvo
from uav_env.server import LocalServer

from uav_env_train.episodes import run_episodes
from uav_env_train.eval_stats import format_table, statistics
from uav_env_train.orca import OrcaController, _cross_section_radius, _polygon
from uav_env_train.scenario import parse_scenario


class Rvo2Controller(OrcaController):
    """ORCA by RVO2 (`pyrvo.RVOSimulator`), one simulator per arena and step."""

    name = "orca-rvo2"

    def arena_actions(self, state) -> np.ndarray:
        p = self.params
        uavs = state.uavs
        out = np.zeros((len(uavs), 2), dtype=np.float32)
        flying = [i for i, u in enumerate(uavs) if u.active]
        if not flying:
            return out
        z = uavs[flying[0]].position.z
        sx, sy = state.world_size_m.x, state.world_size_m.y
        radius = (uavs[flying[0]].radius_m + self.d_limit) / 2.0 + self.safety_margin
        margin = self.d_limit + self.safety_margin
        sim = pyrvo.RVOSimulator()
        sim.set_time_step(p.dt)
        sim.set_agent_defaults(
            p.neighbor_dist, p.max_neighbors, p.time_horizon, p.time_horizon_obst, radius,
            p.max_speed,
        )  # fmt: skip
        sim.add_obstacle([(0.0, 0.0), (0.0, sy), (sx, sy), (sx, 0.0)])  # clockwise: the walls
        for ob in state.obstacles:
            if not ob.moving:
                poly = _polygon(ob, z)
                if poly is not None:
                    sim.add_obstacle([tuple(v) for v in poly.tolist()])
        sim.process_obstacles()
        ids = {}
        for i in flying:
            u = uavs[i]
            ids[i] = sim.add_agent(
                (u.position.x, u.position.y), p.neighbor_dist, p.max_neighbors, p.time_horizon,
                p.time_horizon_obst, radius, p.max_speed, (u.velocity.x, u.velocity.y),
            )  # fmt: skip
            tx, ty = u.target.x - u.position.x, u.target.y - u.position.y
            dist = math.hypot(tx, ty)
            if dist < p.max_speed * p.dt:
                pref = (tx / p.dt, ty / p.dt)
            elif dist > 0:
                pref = (tx / dist * p.max_speed, ty / dist * p.max_speed)
            else:
                pref = (0.0, 0.0)
            sim.set_agent_pref_velocity(ids[i], pref)
        for ob in state.obstacles:
            r = _cross_section_radius(ob, z) if ob.moving else None
            if r is not None:
                v = (ob.velocity.x, ob.velocity.y)
                speed = max(math.hypot(*v), 1e-3)
                a = sim.add_agent(
                    (ob.position.x, ob.position.y), p.neighbor_dist, p.max_neighbors,
                    p.time_horizon, p.time_horizon_obst, r + margin - radius, speed, v,
                )  # fmt: skip
                sim.set_agent_pref_velocity(a, v)
        sim.do_step()
        for i, a in ids.items():
            v = sim.get_agent_velocity(a)
            out[i] = (v.x / p.max_speed, v.y / p.max_speed)
        return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--scenario", nargs="+", default=["paper-crossing", "dynamic"])
    ap.add_argument("--episodes", type=int, default=100)
    ap.add_argument("--arenas", type=int, default=16)
    args = ap.parse_args()
    with LocalServer() as server:
        for name in args.scenario:
            rows = []
            for controller in (OrcaController(), Rvo2Controller()):
                started = time.perf_counter()
                result = run_episodes(
                    controller,
                    address=server.address,
                    scenario=parse_scenario(name),
                    episodes=args.episodes,
                    arenas=args.arenas,
                )
                wall = time.perf_counter() - started
                steps = sum(ep.steps for ep in result.episodes)
                rows.append((controller.name, statistics(result)))
                print(f"{name} {controller.name}: {wall:.1f} s, {steps} arena steps "
                      f"({1e3 * wall / steps:.2f} ms per arena step)", flush=True)  # fmt: skip
            print(f"\n{name}, {args.episodes} episodes:\n{format_table(rows, markdown=True)}\n")


if __name__ == "__main__":
    main()
