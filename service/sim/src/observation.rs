//! The observation layout: named segments with offsets and bounds, defined once here and sent
//! to clients in the spec, so nobody hard-codes it.
//!
//! One frame (D = 2 for planar actions, 3 for spatial):
//!
//! | segment            | length      | bounds   | meaning                                           |
//! |--------------------|-------------|----------|---------------------------------------------------|
//! | `target_direction` | D           | [-1, 1]  | unit vector to the target (0 when on it)          |
//! | `target_distance`  | 1           | [0, 1]   | distance to the target ÷ box diagonal             |
//! | `velocity`         | D           | [-1, 1]  | own velocity ÷ cruise speed                       |
//! | `last_action`      | D           | [-1, 1]  | the previous action, clipped to norm 1            |
//! | `lidar`            | rays        | [0, 1]   | measured range ÷ max range, in ray order          |
//! | `lidar_rate`       | rays        | [-1, 1]  | each ray's range rate (below), ÷ (2 · speed), clipped |
//! | `neighbor_states`  | k · 2D      | [-1, 1]  | per neighbour (nearest first): relative position ÷ LiDAR range, relative velocity ÷ (2 · speed) |
//! | `neighbor_mask`    | k           | [0, 1]   | 1 where that neighbour slot is filled             |
//! | `daa_active`       | 1           | [0, 1]   | 1 when the safety layer flagged the last command  |
//! | `daa_correction`   | D           | [-1, 1]  | safe velocity − commanded velocity on the last step, ÷ (2 · speed), world frame (0 when not flagged) |
//! | `map_crop`         | k · k       | [-1, 1]  | the UAV's fused map around it (below)             |
//! | `map_overview`     | m · m       | [0, 1]   | how much of the map around it, far out, the UAV knows (below) |
//!
//! `map_crop` exists only when `mapping.observe_crop = k > 0` (see [`crate::mapping`]): the k × k
//! cells of the UAV's fused map centred on the cell it is in, in the layer of its altitude,
//! aligned with the world axes (not rotated: rays and actions are in the world frame too), row
//! by row from −y to +y, each row from −x to +x. A cell reads `(hits − misses) / (hits +
//! misses)`: its sign is the belief (positive: occupied), its size the agreement of the rays; 0
//! when unknown; 1 outside the grid (beyond the box's walls). It is the map after the UAV's own
//! scan of the step, with the messages fused up to the step before.
//!
//! `map_overview` exists only when `mapping.observe_overview = m > 0`: the m × m blocks of
//! `b = mapping.overview_block` cells a side around the UAV, in the same layer, order and
//! alignment as the crop; block (bx, by) (from −m/2 to m/2) spans cells `cx − ⌊b/2⌋ + bx·b`
//! to `+ b − 1` in x (likewise in y) around the UAV's cell (cx, cy). A block reads the fraction
//! of its cells inside the grid that the UAV's fused map knows (1 when none is inside): the
//! coarse "where have we not been" a policy needs to leave a mapped area for an unmapped one
//! beyond the crop.
//!
//! `lidar_rate` exists only when `observation.range_rate` is on: for ray k, (this step's
//! measured range − the last step's) ÷ `dt` ÷ (2 · `uav.speed`), clipped to [−1, 1], so −1 is
//! a surface closing at twice the cruise speed or faster. It is derived from the UAV's own two
//! scans as they were measured (noise, dropouts and faults included), never from other
//! bodies' true velocities; a ray that sweeps past an edge reads a large rate. It is 0 on the
//! first observation of the UAV's episode (a respawn included).
//!
//! The neighbour segments exist only when `observation.neighbors = k > 0`; neighbours are the
//! k nearest other UAVs in the world within LiDAR range. The `daa_*` segments exist only when
//! `safety.observe` asks for them (`active`: `daa_active`; `correction`: both) and the
//! safety layer is on (see [`crate::safety`]); the first observation of an episode has them
//! at 0. With `observation.history = H > 1`
//! the observation is H frames, newest first; frame h's segments are named `t-h/<name>`.

use crate::config::ScenarioConfig;
use crate::config::{SafetyMode, SafetyObservation};
use crate::safety::NeighborSlots;

/// Whether the scenario has the `daa_active` and `daa_correction` segments.
fn safety_segments(cfg: &ScenarioConfig) -> (bool, bool) {
    if cfg.safety.mode == SafetyMode::Off {
        return (false, false);
    }
    match cfg.safety.observe {
        SafetyObservation::None => (false, false),
        SafetyObservation::Active => (true, false),
        SafetyObservation::Correction => (true, true),
    }
}

/// One named slice of the observation vector.
#[derive(Debug, Clone, PartialEq)]
pub struct Segment {
    /// Segment name (see the module table).
    pub name: String,
    /// First element.
    pub offset: usize,
    /// Number of elements.
    pub len: usize,
    /// Lower bound of every element.
    pub low: f32,
    /// Upper bound of every element.
    pub high: f32,
}

/// The layout of one UAV's observation.
#[derive(Debug, Clone, PartialEq)]
pub struct ObsLayout {
    /// All segments of all frames, in offset order.
    pub segments: Vec<Segment>,
    /// Elements per frame.
    pub frame_dim: usize,
    /// Frames (history length).
    pub history: usize,
    /// Total elements: `frame_dim * history`.
    pub dim: usize,
}

/// Offsets of the segments inside one frame, for the writer.
#[derive(Debug, Clone, Copy, PartialEq)]
pub(crate) struct FrameOffsets {
    pub dims: usize,
    pub target_direction: usize,
    pub target_distance: usize,
    pub velocity: usize,
    pub last_action: usize,
    pub lidar: usize,
    pub rays: usize,
    pub lidar_rate: Option<usize>,
    pub neighbor_states: usize,
    pub neighbor_mask: usize,
    pub neighbors: usize,
    pub daa_active: Option<usize>,
    pub daa_correction: Option<usize>,
    pub map_crop: Option<usize>,
    pub crop_side: usize,
    pub map_overview: Option<usize>,
    /// `(side, block)` of `map_overview` (`(0, 0)` without it).
    pub overview: (usize, usize),
    end: usize,
}

impl FrameOffsets {
    pub(crate) fn new(cfg: &ScenarioConfig) -> Self {
        let dims = cfg.action.dims();
        let rays = cfg.lidar.pattern.num_rays();
        let neighbors = cfg.observation.neighbors as usize;
        let target_direction = 0;
        let target_distance = dims;
        let velocity = target_distance + 1;
        let last_action = velocity + dims;
        let lidar = last_action + dims;
        let lidar_rate = cfg.observation.range_rate.then_some(lidar + rays);
        let neighbor_states = lidar + rays * (1 + usize::from(lidar_rate.is_some()));
        let neighbor_mask = neighbor_states + neighbors * 2 * dims;
        let mut end = neighbor_mask + neighbors;
        let (active, correction) = safety_segments(cfg);
        let daa_active = active.then(|| {
            end += 1;
            end - 1
        });
        let daa_correction = correction.then(|| {
            end += dims;
            end - dims
        });
        let crop_side = cfg.mapping.crop().unwrap_or(0);
        let map_crop = (crop_side > 0).then(|| {
            end += crop_side * crop_side;
            end - crop_side * crop_side
        });
        let overview = cfg.mapping.overview().unwrap_or((0, 0));
        let map_overview = (overview.0 > 0).then(|| {
            end += overview.0 * overview.0;
            end - overview.0 * overview.0
        });
        Self {
            map_crop,
            crop_side,
            map_overview,
            overview,
            dims,
            target_direction,
            target_distance,
            velocity,
            last_action,
            lidar,
            rays,
            lidar_rate,
            neighbor_states,
            neighbor_mask,
            neighbors,
            daa_active,
            daa_correction,
            end,
        }
    }

    /// The neighbour segments, for the safety layer's cooperative mode.
    pub(crate) fn neighbor_slots(&self) -> NeighborSlots {
        NeighborSlots {
            states: self.neighbor_states,
            mask: self.neighbor_mask,
            count: self.neighbors,
        }
    }

    pub(crate) fn frame_dim(&self) -> usize {
        self.end
    }
}

impl ObsLayout {
    /// The layout a scenario produces.
    pub fn new(cfg: &ScenarioConfig) -> Self {
        let f = FrameOffsets::new(cfg);
        let mut frame = vec![
            ("target_direction", f.target_direction, f.dims, -1.0, 1.0),
            ("target_distance", f.target_distance, 1, 0.0, 1.0),
            ("velocity", f.velocity, f.dims, -1.0, 1.0),
            ("last_action", f.last_action, f.dims, -1.0, 1.0),
            ("lidar", f.lidar, f.rays, 0.0, 1.0),
        ];
        if let Some(o) = f.lidar_rate {
            frame.push(("lidar_rate", o, f.rays, -1.0, 1.0));
        }
        if f.neighbors > 0 {
            frame.push((
                "neighbor_states",
                f.neighbor_states,
                f.neighbors * 2 * f.dims,
                -1.0,
                1.0,
            ));
            frame.push(("neighbor_mask", f.neighbor_mask, f.neighbors, 0.0, 1.0));
        }
        if let Some(o) = f.daa_active {
            frame.push(("daa_active", o, 1, 0.0, 1.0));
        }
        if let Some(o) = f.daa_correction {
            frame.push(("daa_correction", o, f.dims, -1.0, 1.0));
        }
        if let Some(o) = f.map_crop {
            frame.push(("map_crop", o, f.crop_side * f.crop_side, -1.0, 1.0));
        }
        if let Some(o) = f.map_overview {
            frame.push(("map_overview", o, f.overview.0 * f.overview.0, 0.0, 1.0));
        }
        let frame_dim = f.frame_dim();
        let history = cfg.observation.history.max(1) as usize;
        let mut segments = Vec::with_capacity(frame.len() * history);
        for h in 0..history {
            for &(name, offset, len, low, high) in &frame {
                segments.push(Segment {
                    name: if h == 0 {
                        name.to_string()
                    } else {
                        format!("t-{h}/{name}")
                    },
                    offset: h * frame_dim + offset,
                    len,
                    low,
                    high,
                });
            }
        }
        Self {
            segments,
            frame_dim,
            history,
            dim: frame_dim * history,
        }
    }

    /// The segment called `name`.
    pub fn segment(&self, name: &str) -> Option<&Segment> {
        find_segment(&self.segments, name)
    }

    /// Per-element lower and upper bounds, length `dim`.
    pub fn bounds(&self) -> (Vec<f32>, Vec<f32>) {
        segment_bounds(&self.segments, self.dim)
    }
}

/// The segment of `segments` called `name` (the observation's and the global state's layouts).
pub(crate) fn find_segment<'a>(segments: &'a [Segment], name: &str) -> Option<&'a Segment> {
    segments.iter().find(|s| s.name == name)
}

/// Per-element lower and upper bounds of `segments` tiling a vector of `dim` elements.
pub(crate) fn segment_bounds(segments: &[Segment], dim: usize) -> (Vec<f32>, Vec<f32>) {
    let mut low = vec![0.0; dim];
    let mut high = vec![0.0; dim];
    for s in segments {
        low[s.offset..s.offset + s.len].fill(s.low);
        high[s.offset..s.offset + s.len].fill(s.high);
    }
    (low, high)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn segments_tile_the_vector() {
        let mut cfg = ScenarioConfig::default();
        cfg.observation.neighbors = 2;
        cfg.observation.history = 3;
        let l = ObsLayout::new(&cfg);
        let mut next = 0;
        for s in &l.segments {
            assert_eq!(s.offset, next, "{}", s.name);
            next += s.len;
        }
        assert_eq!(next, l.dim);
        assert_eq!(l.frame_dim, 2 + 1 + 2 + 2 + 64 + 2 * 4 + 2);
        assert_eq!(
            l.segment("t-2/lidar").map(|s| s.offset),
            Some(2 * l.frame_dim + 7)
        );
    }

    #[test]
    fn range_rate_follows_the_scan() {
        let mut cfg = ScenarioConfig::default();
        cfg.observation.neighbors = 1;
        let plain = ObsLayout::new(&cfg);
        cfg.observation.range_rate = true;
        let l = ObsLayout::new(&cfg);
        let lidar = l.segment("lidar").expect("lidar");
        let rate = l.segment("lidar_rate").expect("lidar_rate");
        assert_eq!((rate.offset, rate.len), (lidar.offset + 64, 64));
        assert_eq!((rate.low, rate.high), (-1.0, 1.0));
        assert_eq!(l.frame_dim, plain.frame_dim + 64);
        assert_eq!(
            l.segment("neighbor_states").map(|s| s.offset),
            Some(rate.offset + 64)
        );
        assert!(plain.segment("lidar_rate").is_none());
    }
}
