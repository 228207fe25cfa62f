"""EnvSpec → Gymnasium spaces and the observation layout: the one place spaces are built.

Bounds come from the spec (`obs_low`/`obs_high`, `action_low`/`action_high`), never from local
constants, so the client follows whatever scenario the server runs.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from gymnasium import spaces

from ._proto import spec_pb2


def observation_space(spec: spec_pb2.EnvSpec) -> spaces.Box:
    """Box of one UAV's observation: shape (obs_dim,), float32, bounds from the spec."""
    low = np.asarray(spec.obs_low, dtype=np.float32)
    high = np.asarray(spec.obs_high, dtype=np.float32)
    _check_len("obs_low/obs_high", low, high, spec.obs_dim)
    return spaces.Box(low=low, high=high, dtype=np.float32)


def action_space(spec: spec_pb2.EnvSpec) -> spaces.Box:
    """Box of one UAV's action: shape (act_dim,), float32, bounds from the spec."""
    low = np.asarray(spec.action_low, dtype=np.float32)
    high = np.asarray(spec.action_high, dtype=np.float32)
    _check_len("action_low/action_high", low, high, spec.act_dim)
    return spaces.Box(low=low, high=high, dtype=np.float32)


def batched_box(box: spaces.Box, *leading: int) -> spaces.Box:
    """`box` repeated over leading batch dimensions, e.g. (A, U) → shape (A, U, *box.shape)."""
    shape = (*leading, *box.shape)
    return spaces.Box(
        low=np.broadcast_to(box.low, shape).copy(),
        high=np.broadcast_to(box.high, shape).copy(),
        dtype=box.dtype,
    )


def _check_len(name: str, low: np.ndarray, high: np.ndarray, dim: int) -> None:
    if low.shape != (dim,) or high.shape != (dim,):
        raise ValueError(f"spec {name} have {low.size}/{high.size} values, expected {dim}")


@dataclass(frozen=True)
class Segment:
    """A named slice of the observation vector (mirrors ObservationSegment)."""

    name: str
    offset: int
    length: int
    frame: int
    low: np.ndarray
    high: np.ndarray
    description: str

    @property
    def slice(self) -> slice:
        """Slice of the observation's last axis holding this segment."""
        return slice(self.offset, self.offset + self.length)


class _Layout:
    """Named segments tiling a vector of `dim` elements (`field`: the spec's layout field)."""

    #: What the segments are of, for messages.
    kind = "observation"

    def __init__(self, segments, dim: int, field: str) -> None:
        self.segments: tuple[Segment, ...] = tuple(
            Segment(
                name=s.name,
                offset=s.offset,
                length=s.length,
                frame=s.frame,
                low=np.asarray(s.low, dtype=np.float32),
                high=np.asarray(s.high, dtype=np.float32),
                description=s.description,
            )
            for s in segments
        )
        self._by_name = {s.name: s for s in self.segments}
        end = 0
        for s in self.segments:
            if s.offset != end:
                raise ValueError(f"{field} segment {s.name!r} starts at {s.offset}, not {end}")
            end = s.offset + s.length
        if end != dim:
            raise ValueError(f"{field} covers {end} elements, the spec says {dim}")

    @property
    def names(self) -> tuple[str, ...]:
        """Segment names in offset order."""
        return tuple(s.name for s in self.segments)

    def segment(self, name: str) -> Segment:
        """The segment called `name`; KeyError listing the known names otherwise."""
        try:
            return self._by_name[name]
        except KeyError:
            known = list(self._by_name)
            raise KeyError(f"no {self.kind} segment {name!r}; known: {known}") from None

    def __getitem__(self, name: str) -> slice:
        return self.segment(name).slice

    def __contains__(self, name: object) -> bool:
        return name in self._by_name

    def __iter__(self):
        return iter(self.segments)

    def __len__(self) -> int:
        return len(self.segments)

    def split(self, obs: np.ndarray) -> dict[str, np.ndarray]:
        """Views of `obs` (any batch shape, last axis obs_dim) per segment name."""
        return {s.name: obs[..., s.slice] for s in self.segments}

    def bounds(self) -> tuple[np.ndarray, np.ndarray]:
        """Per-element (low, high) over the whole vector, float32."""
        low = np.concatenate([s.low for s in self.segments] or [np.zeros(0, np.float32)])
        high = np.concatenate([s.high for s in self.segments] or [np.zeros(0, np.float32)])
        return low, high

    def __repr__(self) -> str:
        parts = ", ".join(f"{s.name}[{s.offset}:{s.offset + s.length}]" for s in self.segments)
        return f"{type(self).__name__}({parts})"


class ObservationLayout(_Layout):
    """The observation layout of a spec, by segment name.

    layout = ObservationLayout(spec)
    lidar = obs[..., layout["lidar"]]        # a slice, usable on any batch shape
    layout.segment("lidar").description
    """

    def __init__(self, spec: spec_pb2.EnvSpec) -> None:
        self.obs_dim = spec.obs_dim
        self.history_frames = max(spec.history_frames, 1)
        self.frame_dim = spec.frame_dim or spec.obs_dim
        super().__init__(spec.obs_layout, spec.obs_dim, "obs_layout")


class StateLayout(_Layout):
    """The layout of an arena's global state (`EnvSpec.state_layout`), by segment name: tiles
    ``uav[i]/position``, ``uav[i]/velocity``, ``uav[i]/target``, ``uav[i]/active``, then
    ``obstacle[j]/position``, ``obstacle[j]/velocity``, ``obstacle[j]/half_size``. Empty (and
    `state_dim` 0) when the scenario has no global state. For training critics only: it is
    never part of an observation.

    layout = StateLayout(spec)
    positions = states[..., layout["uav[0]/position"]]
    """

    kind = "global state"

    def __init__(self, spec: spec_pb2.EnvSpec) -> None:
        self.state_dim = spec.state_dim
        super().__init__(spec.state_layout, spec.state_dim, "state_layout")


def state_space(spec: spec_pb2.EnvSpec) -> spaces.Box | None:
    """Box of one arena's global state: shape (state_dim,), float32, bounds from the spec's
    state_layout; None when the scenario has none (state_dim 0)."""
    if spec.state_dim == 0:
        return None
    low, high = StateLayout(spec).bounds()
    return spaces.Box(low=low, high=high, dtype=np.float32)


def layout_signature(spec: spec_pb2.EnvSpec) -> str:
    """The observation layout of `spec` as one line, ``name:offset:length`` per segment in order,
    joined by ``;``: what an exported policy records (``uav_env.obs_layout``) and what a runtime
    compares with its session's spec (the Rust client's `layout_signature` writes the same)."""
    return ";".join(f"{s.name}:{s.offset}:{s.length}" for s in spec.obs_layout)
