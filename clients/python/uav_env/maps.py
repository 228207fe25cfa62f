"""The fused occupancy maps of GetArenaState (`ArenaMaps`, protocol_minor 4) as numpy arrays."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from . import tensors
from ._proto import uav_env_pb2

#: Cell states of `ArenaMaps.cells`.
UNKNOWN, FREE, OCCUPIED = 0, 1, 2


@dataclass(frozen=True)
class ArenaMaps:
    """Every UAV slot's fused map of one arena. Cell (ix, iy, iz) spans
    ``origin_m + [ix, ix+1) x [iy, iy+1) x [iz, iz+1) * cell_size_m`` in the world frame."""

    cells: np.ndarray
    """uint8 [U, NZ, NY, NX] (index [u, iz, iy, ix]): UNKNOWN (0), FREE (1) or OCCUPIED (2)."""
    truth: np.ndarray
    """bool [NZ, NY, NX]: a static obstacle holds the cell's centre (what the metrics are
    measured against)."""
    cell_size_m: float
    origin_m: tuple[float, float, float]
    """World-frame corner of cell (0, 0, 0): (0, 0, bottom of the lowest layer)."""

    def known(self) -> np.ndarray:
        """bool [U, NZ, NY, NX]: some ray crossed or ended in the cell."""
        return self.cells != UNKNOWN

    def occupied(self) -> np.ndarray:
        """bool [U, NZ, NY, NX]: the UAV believes the cell occupied."""
        return self.cells == OCCUPIED


def arena_maps(state: uav_env_pb2.GetArenaStateResponse) -> ArenaMaps | None:
    """The maps of a GetArenaState response; None when the scenario's mapping is off."""
    if not state.HasField("maps"):
        return None
    m = state.maps
    cells = tensors.decode(m.cells)
    truth = tensors.decode_bool(m.truth)
    if cells.dtype != np.uint8 or cells.ndim != 4 or cells.shape[1:] != truth.shape:
        raise ValueError(f"ArenaMaps: cells {cells.shape} do not match truth {truth.shape}")
    origin = (m.origin_m.x, m.origin_m.y, m.origin_m.z)
    return ArenaMaps(cells, truth, m.cell_size_m, origin)
