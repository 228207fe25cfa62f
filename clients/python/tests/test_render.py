"""Top-down frames: drawn from GetArenaState, checked pixel by pixel on a synthetic state."""

from __future__ import annotations

import numpy as np

import uav_env
from uav_env._proto import geometry_pb2, uav_env_pb2
from uav_env.gym import UavEnv
from uav_env.render import SAFETY_RING, SAFETY_RING_GAP_M, UAV_COLOURS, render, render_arena, tile


def vec(x, y, z=0.0):
    return geometry_pb2.Vec3(x=x, y=y, z=z)


def synthetic_state() -> uav_env_pb2.GetArenaStateResponse:
    s = uav_env_pb2.GetArenaStateResponse(world_size_m=vec(20, 10, 5))
    s.uavs.add(position=vec(5, 5, 1), target=vec(15, 8, 1), active=True, radius_m=0.5)
    s.uavs.add(position=vec(2, 2, 1), target=vec(18, 2, 1), active=False, radius_m=0.5)
    s.obstacles.add(box=geometry_pb2.BoxShape(half_extents_m=vec(1, 1, 1)), position=vec(10, 5, 1))
    s.obstacles.add(
        cylinder=geometry_pb2.CylinderShape(radius_m=1, half_height_m=2), position=vec(15, 3)
    )
    s.obstacles.add(sphere=geometry_pb2.SphereShape(radius_m=0.8), position=vec(3, 8), moving=True)
    s.obstacles.add(position=vec(1, 1))  # no known shape: skipped
    scan = s.lidar.add()
    scan.hits.extend([vec(9, 5), vec(5, 9.9)])
    scan.ranges.extend([4.0, 4.9])
    scan.hit.extend([True, False])
    s.lidar.add()
    s.trails.add().points.extend([vec(1, 5), vec(3, 5), vec(5, 5)])
    s.trails.add()
    return s


def pixel(frame, x, y, width=420, margin=10, world_x=20.0):
    scale = (width - 2 * margin) / world_x
    h = frame.shape[0]
    return frame[round(h - margin - y * scale), round(margin + x * scale)]


def test_synthetic_frame_shows_every_element():
    frame = render_arena(synthetic_state(), width=420, margin=10)
    assert frame.dtype == np.uint8 and frame.shape == (220, 420, 3)  # aspect of a 20 x 10 box
    assert tuple(pixel(frame, 5, 5)) == UAV_COLOURS[0]  # active UAV, filled
    assert tuple(pixel(frame, 10, 5)) == (120, 120, 120)  # static box
    assert tuple(pixel(frame, 15, 3)) == (120, 120, 120)  # cylinder
    assert tuple(pixel(frame, 3, 8)) == (70, 70, 95)  # moving sphere
    assert tuple(pixel(frame, 2, 2)) != UAV_COLOURS[1]  # inactive UAV: hollow
    assert tuple(pixel(frame, 15, 8)) == UAV_COLOURS[0]  # centre of its target's cross
    assert tuple(pixel(frame, 2, 5)) != (250, 250, 247)  # trail
    assert tuple(pixel(frame, 7, 5)) != (250, 250, 247)  # LiDAR ray
    assert tuple(pixel(frame, 9, 5)) == (230, 60, 60)  # its hit point
    assert tuple(pixel(frame, 12, 9)) == (250, 250, 247)  # empty floor


def test_render_from_a_live_arena(address):
    with uav_env.VectorClient(address, preset="dynamic", seed=1) as env:
        env.reset()
        for _ in range(5):
            env.step(np.full((1, 4, 2), 0.5, np.float32))
        frame = render(env, 0, width=256)
        assert frame.shape == (256, 256, 3)
        state = env.arena_state(0, trails=True)
        assert len(state.trails[0].points) >= 2
        for i, uav in enumerate(state.uavs):
            assert tuple(pixel(frame, uav.position.x, uav.position.y, 256, 8)) == UAV_COLOURS[i]


def test_gym_render_mode(address):
    env = UavEnv(address, render_mode="rgb_array", render_width=100)
    try:
        env.reset(seed=0)
        assert env.render().shape == (100, 100, 3)
    finally:
        env.close()
    env = UavEnv(address)
    try:
        env.reset(seed=0)
        assert env.render() is None
    finally:
        env.close()


def test_tile():
    frames = [np.full((4, 6, 3), i, np.uint8) for i in range(3)]
    grid = tile(frames, columns=2)
    assert grid.shape == (8, 12, 3)
    assert grid[5, 1, 0] == 2 and grid[5, 7, 0] == 255


def ring_check(state, uav: int, width: int, margin: int) -> None:
    """The frame of `state` with UAV `uav` flagged differs from the one without exactly on a
    ring SAFETY_RING_GAP_M outside the UAV's disc, drawn in SAFETY_RING."""
    flagged = uav_env_pb2.GetArenaStateResponse()
    flagged.CopyFrom(state)
    plain = uav_env_pb2.GetArenaStateResponse()
    plain.CopyFrom(state)
    for k, u in enumerate(flagged.uavs):
        u.safety_override = k == uav
    for u in plain.uavs:
        u.safety_override = False
    with_ring = render_arena(flagged, width=width, margin=margin)
    without = render_arena(plain, width=width, margin=margin)
    p = state.uavs[uav].position
    on_ring = state.uavs[uav].radius_m + SAFETY_RING_GAP_M
    for dx, dy in [(on_ring, 0), (-on_ring, 0), (0, on_ring), (0, -on_ring)]:
        x, y = p.x + dx, p.y + dy
        assert tuple(pixel(with_ring, x, y, width, margin, state.world_size_m.x)) == SAFETY_RING
        assert tuple(pixel(without, x, y, width, margin, state.world_size_m.x)) != SAFETY_RING
    # Every changed pixel lies on the ring (within its width and a pixel of anti-aliasing).
    scale = (width - 2 * margin) / state.world_size_m.x
    rows, cols = np.nonzero((with_ring != without).any(axis=2))
    assert rows.size > 0
    cx, cy = margin + p.x * scale, with_ring.shape[0] - margin - p.y * scale
    dist_m = np.hypot(cols - cx, rows - cy) / scale
    half = max(2, round(0.12 * scale)) / scale
    assert np.all(np.abs(dist_m - on_ring) <= half + 1.5 / scale), dist_m.max()
    # The UAV itself keeps its colour.
    centre = pixel(with_ring, p.x, p.y, width, margin, state.world_size_m.x)
    assert tuple(centre) == UAV_COLOURS[uav]


def test_a_flagged_uav_gets_a_ring_on_a_synthetic_state():
    ring_check(synthetic_state(), 0, 420, 10)


def test_a_uav_the_shield_overrides_is_ringed_in_the_live_frame(address):
    head_on = {
        "uav": {"count": 2},
        "layout": {"type": "circle", "radius": 8, "jitter": 0, "random_rotation": False},
        "safety": {"mode": "shield"},
    }
    with uav_env.VectorClient(address, preset="open", config=head_on, seed=7) as env:
        toward = env.layout["target_direction"]
        obs, _ = env.reset()
        ringed = 0
        for _ in range(120):
            r = env.step(np.ascontiguousarray(obs[..., toward][..., :2]))
            obs = r.obs
            state = env.arena_state(0)
            assert [u.safety_override for u in state.uavs] == r.safety_override[0].tolist()
            for uav in np.flatnonzero(r.safety_override[0]):
                ring_check(state, int(uav), 512, 8)
                ringed += 1
        assert ringed > 0
