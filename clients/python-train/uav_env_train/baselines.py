"""Hand-written controllers to compare learned policies against, and the `Controller` protocol.

A controller maps the batch's observations [A, U, O] (and, if `uses_state`, the arenas' physical
state from the client) to actions [A, U, D]. `StraightController` and `PotentialFieldController`
are decentralized like the learned policy: each UAV uses its own observation only, so LiDAR
noise and dropout affect them the same way. ORCA (`uav_env_train.orca`) reads the true state;
the frontier explorer (`uav_env_train.frontier`) steers the potential field with each UAV's
own fused map.
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Protocol

import numpy as np

if TYPE_CHECKING:
    from uav_env.vector import VectorClient


class Controller(Protocol):
    """What `evaluation.run_episodes` drives."""

    name: str
    uses_state: bool

    def bind(self, client: VectorClient) -> None:
        """Reads what it needs from the client's spec before the first step."""

    def act(self, obs: np.ndarray, active: np.ndarray, client: VectorClient) -> np.ndarray:
        """Actions [A, U, D] for observations [A, U, O]; rows of inactive UAVs are ignored."""

    # Optional: ``episodes_started(arenas, seeds)``, called after every reset with the arenas
    # that start an episode and its seed (a recurrent policy zeroes their UAVs' states, a
    # sampling one restarts their noise streams).


class StraightController:
    """Fly straight at the target at cruise speed: the action is the `target_direction`."""

    name = "straight"
    uses_state = False

    def bind(self, client: VectorClient) -> None:
        self.target = client.layout["target_direction"]

    def act(self, obs: np.ndarray, active: np.ndarray, client: VectorClient) -> np.ndarray:
        return np.ascontiguousarray(obs[..., self.target], dtype=np.float32)


class PotentialFieldController:
    """An artificial potential field (Khatib 1986) on each UAV's own LiDAR scan.

    Attraction: `attraction` × the unit vector to the target. Repulsion from every ray whose
    range d (minus the collision distance) is below `influence_m`:
    `repulsion` × (1/d − 1/d₀) / d² along the ray, away from the hit; plus `swirl` × that force
    turned 90° clockwise, the usual fix for the symmetric head-on minima of crossing UAVs (all
    pass on the same side). The action is the resulting direction at cruise speed.
    """

    name = "apf"
    uses_state = False

    def __init__(
        self,
        attraction: float = 1.0,
        repulsion: float = 0.6,
        influence_m: float = 1.5,
        swirl: float = 1.0,
    ) -> None:
        self.attraction = attraction
        self.repulsion = repulsion
        self.influence_m = influence_m
        self.swirl = swirl

    def bind(self, client: VectorClient) -> None:
        import json

        spec = client.spec
        if spec.act_dim != 2 or not spec.lidar.directions:
            raise ValueError("the potential field here needs planar actions and a fixed LiDAR")
        self.target = client.layout["target_direction"]
        self.lidar = client.layout["lidar"]
        self.max_range = spec.lidar.max_range_m
        self.rays = np.array([(d.x, d.y) for d in spec.lidar.directions], dtype=np.float64)
        self.d_limit = float(json.loads(spec.scenario_json)["collision"]["d_limit"])

    def act(self, obs: np.ndarray, active: np.ndarray, client: VectorClient) -> np.ndarray:
        return self.steer(obs, obs[..., self.target])

    def steer(self, obs: np.ndarray, attract: np.ndarray) -> np.ndarray:
        """The field's actions [A, U, 2] for observations [A, U, O], attracted along the unit
        vectors `attract` [A, U, 2] (`act`: the observation's target direction; the frontier
        explorer: the direction to its goal)."""
        d = np.asarray(obs[..., self.lidar], dtype=np.float64) * self.max_range - self.d_limit
        d = np.maximum(d, 0.05)
        d0 = self.influence_m
        weight = np.where(d < d0, self.repulsion * (1.0 / d - 1.0 / d0) / d**2, 0.0)
        push = -np.einsum("aur,rk->auk", weight, self.rays)
        turned = np.stack([push[..., 1], -push[..., 0]], axis=-1)
        force = self.attraction * attract + push + self.swirl * turned
        norm = np.linalg.norm(force, axis=-1, keepdims=True)
        return (force / np.maximum(norm, 1e-6)).astype(np.float32)
