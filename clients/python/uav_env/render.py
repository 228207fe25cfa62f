"""Top-down RGB frames of one arena, drawn from a GetArenaState snapshot with PIL.

North (+y) is up, east (+x) right; heights are ignored. Drawn back to front: the fused maps when
the state carries them (mapping scenarios; `render_arena`'s `map_overlay`), the world box, the
UAVs' trails, the obstacles (boxes as rectangles, cylinders and spheres as circles; moving ones
darker), the LiDAR rays (which end on the surfaces they hit, marked red), each UAV's target (a
cross in the UAV's colour), the UAVs (filled discs of their collision radius; hollow once
out of the world) and, around each UAV whose command the scenario's safety layer flagged on the
arena's latest step (`UavState.safety_override`), an amber ring (`SAFETY_RING`) centred
`SAFETY_RING_GAP_M` outside its disc.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np
from PIL import Image, ImageDraw

from ._proto import uav_env_pb2
from .maps import FREE, OCCUPIED, ArenaMaps, arena_maps

if TYPE_CHECKING:
    from .vector import VectorClient

#: The render modes every adapter offers.
RENDER_MODES = ["rgb_array"]


def check_render_mode(render_mode: str | None) -> None:
    """Refuses a render mode the adapters do not offer (None: no rendering)."""
    if render_mode is not None and render_mode not in RENDER_MODES:
        raise ValueError(f"render_mode must be one of {RENDER_MODES} or None")


#: Distinct colours for UAV slots, cycled for more than ten.
UAV_COLOURS = (
    (31, 119, 180),
    (255, 127, 14),
    (44, 160, 44),
    (214, 39, 40),
    (148, 103, 189),
    (140, 86, 75),
    (227, 119, 194),
    (127, 127, 127),
    (188, 189, 34),
    (23, 190, 207),
)
_BACKGROUND = (250, 250, 247)
_BORDER = (40, 40, 40)
_STATIC_OBSTACLE = (120, 120, 120)
_MOVING_OBSTACLE = (70, 70, 95)
_RAY = (205, 215, 230)
_RAY_HIT = (230, 60, 60)
#: Colour of the ring around a UAV the safety layer overrode (no UAV colour is this).
SAFETY_RING = (255, 176, 0)
#: Distance in metres from a UAV's disc to the centre line of its safety ring.
SAFETY_RING_GAP_M = 0.35
#: Fused-map overlay colours: a cell believed free, a cell believed occupied (unknown cells keep
#: the background).
MAP_FREE = (222, 234, 246)
MAP_OCCUPIED = (168, 178, 196)


def _lighten(colour: tuple[int, int, int], amount: float) -> tuple[int, int, int]:
    r, g, b = colour
    return (
        int(r + (255 - r) * amount),
        int(g + (255 - g) * amount),
        int(b + (255 - b) * amount),
    )


def map_layer(maps: ArenaMaps, uav: int | None = None) -> np.ndarray:
    """The top-down map of `render_arena`'s overlay: uint8 [NY, NX] cell states (`uav_env.maps`)
    of UAV slot `uav`'s fused map, or of the team's union for None (a cell is occupied if some
    UAV believes it occupied, else free if some UAV believes it free), the layers projected the
    same way (occupied over free over unknown)."""
    if uav is not None and not 0 <= uav < maps.cells.shape[0]:
        raise ValueError(f"map_overlay: no UAV slot {uav} (the maps have {maps.cells.shape[0]})")
    cells = maps.cells if uav is None else maps.cells[uav : uav + 1]
    # UNKNOWN < FREE < OCCUPIED, so the union is the maximum.
    return cells.max(axis=(0, 1))


def render_arena(
    state: uav_env_pb2.GetArenaStateResponse,
    *,
    width: int = 512,
    margin: int = 8,
    map_overlay: str | int | None = "team",
) -> np.ndarray:
    """An RGB frame of the arena: uint8 array [H, W, 3], W = `width`, H by the box's aspect.

    `map_overlay` (drawn only when the state carries fused maps, i.e. the scenario maps): "team"
    (the default) tints the union of the UAVs' maps (`map_layer`), a UAV slot number that UAV's
    own map, None nothing. Each pixel whose centre lies in a known cell inside the box takes
    `MAP_FREE` or `MAP_OCCUPIED`, under everything else; unknown cells keep the background. A
    state without maps draws the same frame whatever `map_overlay` says."""
    world_x = state.world_size_m.x or 1.0
    world_y = state.world_size_m.y or 1.0
    scale = (width - 2 * margin) / world_x
    height = round(world_y * scale) + 2 * margin
    image = Image.new("RGB", (width, height), _BACKGROUND)
    if map_overlay is not None and state.HasField("maps"):
        if isinstance(map_overlay, str) and map_overlay != "team":
            raise ValueError(f"map_overlay must be 'team', a UAV slot or None, not {map_overlay!r}")
        maps = arena_maps(state)
        assert maps is not None
        layer = map_layer(maps, None if isinstance(map_overlay, str) else int(map_overlay))
        image = Image.fromarray(
            _tint(np.asarray(image).copy(), layer, maps, scale, margin, world_x, world_y)
        )
    draw = ImageDraw.Draw(image)

    def px(x: float, y: float) -> tuple[float, float]:
        return (margin + x * scale, height - margin - y * scale)

    def circle(x: float, y: float, radius_m: float, **style) -> None:
        cx, cy = px(x, y)
        r = max(radius_m * scale, 1.5)
        draw.ellipse((cx - r, cy - r, cx + r, cy + r), **style)

    draw.rectangle((*px(0, world_y), *px(world_x, 0)), outline=_BORDER, width=2)

    for slot, trail in enumerate(state.trails):
        points = [px(p.x, p.y) for p in trail.points]
        if len(points) >= 2:
            colour = _lighten(UAV_COLOURS[slot % len(UAV_COLOURS)], 0.45)
            draw.line(points, fill=colour, width=2, joint="curve")

    for obstacle in state.obstacles:
        fill = _MOVING_OBSTACLE if obstacle.moving else _STATIC_OBSTACLE
        p = obstacle.position
        kind = obstacle.WhichOneof("shape")
        if kind == "box":
            h = obstacle.box.half_extents_m
            draw.rectangle((*px(p.x - h.x, p.y + h.y), *px(p.x + h.x, p.y - h.y)), fill=fill)
        elif kind == "cylinder":
            circle(p.x, p.y, obstacle.cylinder.radius_m, fill=fill)
        elif kind == "sphere":
            circle(p.x, p.y, obstacle.sphere.radius_m, fill=fill)
        # Unknown future shapes are skipped, as the contract asks.

    hit_dot = max(1.5, 0.06 * scale)
    for slot, scan in enumerate(state.lidar):
        if slot >= len(state.uavs) or not scan.hits:
            continue
        origin = px(state.uavs[slot].position.x, state.uavs[slot].position.y)
        for end, hit in zip(scan.hits, scan.hit, strict=False):
            tip = px(end.x, end.y)
            draw.line((origin, tip), fill=_RAY, width=1)
            if hit:
                draw.ellipse(
                    (tip[0] - hit_dot, tip[1] - hit_dot, tip[0] + hit_dot, tip[1] + hit_dot),
                    fill=_RAY_HIT,
                )

    cross = max(4.0, 0.25 * scale)
    for slot, uav in enumerate(state.uavs):
        colour = UAV_COLOURS[slot % len(UAV_COLOURS)]
        tx, ty = px(uav.target.x, uav.target.y)
        draw.line((tx - cross, ty - cross, tx + cross, ty + cross), fill=colour, width=2)
        draw.line((tx - cross, ty + cross, tx + cross, ty - cross), fill=colour, width=2)
    for slot, uav in enumerate(state.uavs):
        colour = UAV_COLOURS[slot % len(UAV_COLOURS)]
        if uav.active:
            circle(uav.position.x, uav.position.y, uav.radius_m, fill=colour, outline=_BORDER)
        else:
            circle(uav.position.x, uav.position.y, uav.radius_m, outline=colour, width=2)
    ring_width = max(2, round(0.12 * scale))
    for uav in state.uavs:
        if uav.safety_override:
            # PIL draws an outline inward from the box, so the box reaches half a width out.
            reach = uav.radius_m + SAFETY_RING_GAP_M + 0.5 * ring_width / scale
            circle(uav.position.x, uav.position.y, reach, outline=SAFETY_RING, width=ring_width)

    return np.asarray(image, dtype=np.uint8)


def _tint(pixels, layer, maps, scale, margin, world_x, world_y) -> np.ndarray:
    """`pixels` with every pixel whose centre lies in a known cell of `layer` (and in the box)
    coloured by the cell's state."""
    height, width = pixels.shape[:2]
    x = (np.arange(width) + 0.5 - margin) / scale
    y = (height - margin - (np.arange(height) + 0.5)) / scale
    ix = np.floor((x - maps.origin_m[0]) / maps.cell_size_m).astype(np.int64)
    iy = np.floor((y - maps.origin_m[1]) / maps.cell_size_m).astype(np.int64)
    ny, nx = layer.shape
    cols = (x >= 0) & (x < world_x) & (ix >= 0) & (ix < nx)
    rows = (y >= 0) & (y < world_y) & (iy >= 0) & (iy < ny)
    state = np.zeros((height, width), dtype=np.uint8)
    state[np.ix_(rows, cols)] = layer[np.ix_(iy[rows], ix[cols])]
    pixels[state == FREE] = MAP_FREE
    pixels[state == OCCUPIED] = MAP_OCCUPIED
    return pixels


def tile(frames: list[np.ndarray], columns: int | None = None) -> np.ndarray:
    """Frames of equal shape laid out in a grid (row-major), e.g. to show several arenas."""
    if not frames:
        raise ValueError("no frames to tile")
    columns = columns or int(np.ceil(np.sqrt(len(frames))))
    rows = -(-len(frames) // columns)
    h, w, c = frames[0].shape
    grid = np.full((rows * h, columns * w, c), 255, dtype=np.uint8)
    for i, frame in enumerate(frames):
        r, k = divmod(i, columns)
        grid[r * h : (r + 1) * h, k * w : (k + 1) * w] = frame
    return grid


def render(
    client: VectorClient,
    arena: int = 0,
    *,
    width: int = 512,
    trails: bool = True,
    map_overlay: str | int | None = "team",
) -> np.ndarray:
    """Fetches arena `arena` of `client` (GetArenaState, with trails) and draws it (the fused
    maps under it on a mapping scenario; `map_overlay` as `render_arena`'s)."""
    state = client.arena_state(arena, trails=trails)
    return render_arena(state, width=width, map_overlay=map_overlay)
