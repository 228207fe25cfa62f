"""The fused-map overlay of rendered frames: pixel by pixel on a synthetic state, frames of
scenarios without mapping unchanged, and a live mapping arena."""

from __future__ import annotations

import hashlib
import math

import numpy as np
import PIL
import pytest

import uav_env
from uav_env import tensors
from uav_env._proto import geometry_pb2, uav_env_pb2
from uav_env.maps import FREE, OCCUPIED, UNKNOWN
from uav_env.render import MAP_FREE, MAP_OCCUPIED, render, render_arena

from .test_render import synthetic_state

#: sha256 of `synthetic_state()`'s frames drawn before the overlay existed (PIL 13.0.0).
GOLDEN_PIL = "13.0.0"
GOLDEN = {
    (420, 10): "b4eaf17556770b907da3ac89f38028164f5190ecebc30816baade9c2cdb03353",
    (256, 8): "e791f0b3f1dc69b019a94e00566944ed288d2ae5abea95426cacc0bfb8fc6f38",
}
BACKGROUND = (250, 250, 247)
CELL = 0.5


def with_maps(state: uav_env_pb2.GetArenaStateResponse, cells: np.ndarray):
    """A copy of `state` carrying `cells` [U, NZ, NY, NX] as its fused maps (origin 0, CELL)."""
    out = uav_env_pb2.GetArenaStateResponse()
    out.CopyFrom(state)
    out.maps.cell_size_m = CELL
    out.maps.origin_m.CopyFrom(geometry_pb2.Vec3(x=0, y=0, z=0))
    out.maps.cells.CopyFrom(tensors.encode(cells.astype(np.uint8)))
    out.maps.truth.CopyFrom(tensors.encode(np.zeros(cells.shape[1:], dtype=bool)))
    return out


def random_maps(u: int, nz: int, ny: int, nx: int, seed: int = 3) -> np.ndarray:
    rng = np.random.default_rng(seed)
    return rng.choice([UNKNOWN, FREE, OCCUPIED], p=[0.5, 0.35, 0.15], size=(u, nz, ny, nx))


def expected_states(layer: np.ndarray, shape, width: int, margin: int, world: tuple[float, float]):
    """uint8 [H, W]: the cell state each pixel should show, cell by cell: pixel column j shows
    cell ix when its centre j + 0.5 lies in the cell's span [margin + ix·c·s, margin +
    (ix + 1)·c·s) (s = pixels per metre), rows likewise from the bottom edge, within the box."""
    height = shape[0]
    scale = (width - 2 * margin) / world[0]
    out = np.zeros((height, width), dtype=np.uint8)
    ny, nx = layer.shape
    for iy in range(ny):
        y0, y1 = iy * CELL, min((iy + 1) * CELL, world[1])
        # Pixel row i has centre height (height - margin - (i + 0.5)) / scale metres.
        rows = [i for i in range(height) if y0 <= (height - margin - (i + 0.5)) / scale < y1]
        for ix in range(nx):
            x0, x1 = ix * CELL, min((ix + 1) * CELL, world[0])
            lo = math.ceil(margin + x0 * scale - 0.5)
            hi = math.ceil(margin + x1 * scale - 0.5)
            if rows and hi > lo:
                out[rows[0] : rows[-1] + 1, lo:hi] = layer[iy, ix]
    return out


@pytest.mark.parametrize(("width", "margin"), sorted(GOLDEN))
def test_a_frame_without_maps_is_the_frame_drawn_before(width, margin):
    frame = render_arena(synthetic_state(), width=width, margin=margin)
    for overlay in ("team", 0, None):
        again = render_arena(synthetic_state(), width=width, margin=margin, map_overlay=overlay)
        assert np.array_equal(frame, again)
    if PIL.__version__ != GOLDEN_PIL:
        pytest.skip(f"golden digests drawn with PIL {GOLDEN_PIL}, not {PIL.__version__}")
    assert hashlib.sha256(frame.tobytes()).hexdigest() == GOLDEN[(width, margin)]


@pytest.mark.parametrize("overlay", ["team", 0, 1])
@pytest.mark.parametrize("width", [420, 433])  # cells of 10 pixels, and of 10.325
def test_the_overlay_tints_exactly_the_known_cells(overlay, width):
    margin, world = 10, (20.0, 10.0)
    plain = synthetic_state()
    cells = random_maps(2, 1, 20, 40)
    mapped = with_maps(plain, cells)
    frame = render_arena(mapped, width=width, margin=margin, map_overlay=overlay)
    without = render_arena(plain, width=width, margin=margin)
    # The layer drawn, by its definition: one UAV's map, or occupied if any UAV's is, else
    # free if any UAV's is.
    if overlay == "team":
        layer = np.where(
            (cells == OCCUPIED).any(axis=(0, 1)),
            OCCUPIED,
            np.where((cells == FREE).any(axis=(0, 1)), FREE, UNKNOWN),
        )
    else:
        layer = cells[overlay, 0]
    want = expected_states(layer, frame.shape, width, margin, world)
    # Everything else is drawn over the map: only the background may change.
    floor = (without == BACKGROUND).all(axis=2)
    changed = (frame != without).any(axis=2)
    assert np.array_equal(changed, floor & (want != UNKNOWN))
    assert (frame[changed & (want == FREE)] == MAP_FREE).all()
    assert (frame[changed & (want == OCCUPIED)] == MAP_OCCUPIED).all()
    assert (changed & (want == FREE)).any() and (changed & (want == OCCUPIED)).any()
    # The obstacles and the UAV stay on top.
    assert np.array_equal(frame[~floor], without[~floor])
    assert np.array_equal(
        render_arena(mapped, width=width, margin=margin, map_overlay=None), without
    )


def test_the_overlay_projects_the_layers_and_refuses_a_bad_choice():
    plain = synthetic_state()
    cells = np.zeros((1, 2, 20, 40), dtype=np.uint8)
    cells[0, 0, :, :20] = FREE
    cells[0, 1, :, 10:30] = OCCUPIED  # occupied in any layer wins
    frame = render_arena(with_maps(plain, cells), width=420, margin=10)
    want = expected_states(np.maximum(cells[0, 0], cells[0, 1]), frame.shape, 420, 10, (20, 10))
    without = render_arena(plain, width=420, margin=10)
    floor = (without == BACKGROUND).all(axis=2)
    assert np.array_equal((frame != without).any(axis=2), floor & (want != UNKNOWN))
    with pytest.raises(ValueError, match="UAV slot 3"):
        render_arena(with_maps(plain, cells), map_overlay=3)
    with pytest.raises(ValueError, match="map_overlay"):
        render_arena(with_maps(plain, cells), map_overlay="all")


def test_a_live_mapping_arena_shows_its_map(address):
    config = {"mapping": {"enabled": True, "cell_size": 0.5}}
    frames = {}
    for name, cfg in (("mapped", config), ("plain", None)):
        with uav_env.VectorClient(address, preset="paper-crossing", config=cfg, seed=4) as env:
            env.reset()
            for _ in range(10):
                env.step(np.full((1, 4, 2), 0.5, np.float32))
            frames[name] = render(env, 0, width=256)
            if cfg:
                frames["off"] = render(env, 0, width=256, map_overlay=None)
    tinted = (frames["mapped"] == MAP_FREE).all(axis=2)
    assert tinted.sum() > 1000
    assert not (frames["plain"] == MAP_FREE).all(axis=2).any()
    # Same seed, same flight: without the overlay the mapping arena looks like the plain one.
    assert np.array_equal(frames["off"], frames["plain"])
