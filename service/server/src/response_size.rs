//! Upper bounds of the encoded size of every response a session can send (Step, Reset,
//! GetArenaState with everything it may carry), computed at CreateSession so that a session
//! whose largest response could not fit `--max-message-bytes` is refused at creation instead of
//! failing on every call later (tonic answers an oversize response with OUT_OF_RANGE, after
//! the work is done).
//!
//! Each bound adds, field by field, the most bytes protobuf's encoding can spend on it: the
//! field's key, the length prefix of a nested message or packed array at its widest varint,
//! 9 bytes per `double` and 5 per `fixed32`/`float`, the widest varint (5 bytes for a 32-bit
//! field, 10 for a 64-bit one or an enum) for every integer, and every optional field present.
//! The values that do not depend on the scenario are taken at their widest, so the bound holds
//! whatever the state; only counts (arenas, UAVs, rays, obstacles, trail points, map cells)
//! come from the configuration. `tests/response_size.rs` builds the largest message of each
//! kind and checks that its encoding is within the bound.

use prost::encoding::{encoded_len_varint, key_len};
use uav_sim::config::SafetyMode;
use uav_sim::{ObsLayout, ScenarioConfig};

/// Points a trail holds at most (the simulator's ring buffer): GetArenaState with
/// `include_trails` and `max_trail_points = 0` sends them all.
pub const TRAIL_POINTS: u64 = uav_sim::arena::TRAIL_CAPACITY as u64;

/// Widest varint of a 32-bit field.
const U32: u64 = 5;
/// Widest varint of a 64-bit field or an enum (negative enum values take 10 bytes).
const U64: u64 = 10;
/// A `double` field: key and 8 bytes.
const fn double(tag: u32) -> u64 {
    key(tag) + 8
}

/// The key of field `tag` (one byte up to field 15, two up to 2047).
const fn key(tag: u32) -> u64 {
    // `key_len` is not const; the same rule.
    if tag < 16 { 1 } else { 2 }
}

/// A length-delimited field (nested message, bytes, packed array) of `len` bytes.
fn delimited(tag: u32, len: u64) -> u64 {
    key_len(tag) as u64 + encoded_len_varint(len) as u64 + len
}

/// An integer field at its widest.
const fn varint(tag: u32, width: u64) -> u64 {
    key(tag) + width
}

/// A `Tensor` of `dims` dimensions and `data` bytes (dtype, shape, data).
fn tensor(dims: u64, data: u64) -> u64 {
    varint(1, U64) + delimited(2, dims * U64) + delimited(3, data)
}

/// A `Vec3` with every coordinate present.
const VEC3: u64 = 3 * 9;

/// An `EpisodeMetrics` with every field present and at its widest.
fn episode_metrics() -> u64 {
    let doubles = [1, 7, 8, 9, 10, 11, 12, 13, 16]
        .map(double)
        .iter()
        .sum::<u64>();
    let integers = [2, 6, 14, 15].map(|t| varint(t, U32)).iter().sum::<u64>();
    let flags = varint(3, 1) + varint(4, 1);
    let kind = varint(5, U64);
    let mapping = delimited(17, 4 * 9);
    doubles + integers + flags + kind + mapping
}

/// An `EpisodeEnd` whose final observation has `obs_dim` values.
fn episode_end(obs_dim: u64) -> u64 {
    varint(1, U32)
        + varint(2, U32)
        + varint(3, 1)
        + varint(4, 1)
        + delimited(5, tensor(2, 4 * obs_dim))
        + delimited(6, episode_metrics())
}

/// The dimensions that size a session's responses.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Dims {
    /// Arenas of the session, A.
    pub arenas: u64,
    /// UAVs per arena, U.
    pub uavs: u64,
    /// Observation values per UAV.
    pub obs_dim: u64,
    /// LiDAR rays per UAV.
    pub rays: u64,
    /// Obstacles per arena at most.
    pub obstacles: u64,
    /// Cells of one fused map (0 without mapping).
    pub map_cells: u64,
    /// Whether the safety layer runs (its overrides are listed in each Step response).
    pub safety: bool,
    /// Global state values per arena, S (0 when `observation.global_state` is off).
    pub state_dim: u64,
}

impl Dims {
    /// The dimensions of a session of `arenas` arenas of `cfg`.
    pub fn of(cfg: &ScenarioConfig, arenas: u64) -> Self {
        Self {
            arenas,
            uavs: u64::from(cfg.uav.count),
            obs_dim: ObsLayout::new(cfg).dim as u64,
            rays: cfg.lidar.pattern.num_rays() as u64,
            obstacles: cfg.obstacles.fixed.len() as u64
                + u64::from(cfg.obstacles.random.static_count)
                + u64::from(cfg.obstacles.random.moving_count),
            map_cells: if cfg.mapping.enabled {
                cfg.mapping.grid(cfg).cells()
            } else {
                0
            },
            safety: cfg.safety.mode != SafetyMode::Off,
            state_dim: uav_sim::StateShape::new(cfg).dim() as u64,
        }
    }

    fn slots(&self) -> u64 {
        self.arenas.saturating_mul(self.uavs)
    }
}

/// A Step response at its largest: every tensor, every UAV's episode ending on that step (as
/// all do at `max_steps`), and, with the safety layer, every UAV overridden.
pub fn step_bytes(d: &Dims) -> u64 {
    let slots = d.slots();
    let flags = [3, 4, 5, 9]
        .map(|t| delimited(t, tensor(2, slots)))
        .iter()
        .sum::<u64>();
    let tensors = delimited(1, tensor(3, slots * d.obs_dim * 4))
        + delimited(2, tensor(2, slots * 4))
        + flags
        + delimited(6, tensor(1, d.arenas));
    let ends = slots * delimited(7, episode_end(d.obs_dim));
    let overrides = if d.safety {
        delimited(11, slots * U32)
    } else {
        0
    };
    tensors + ends + varint(8, U64) + varint(10, 1) + overrides + states(12, d)
}

/// The `states` tensor (field `tag`) of a Step or Reset response: [A, S] floats, none when off.
fn states(tag: u32, d: &Dims) -> u64 {
    if d.state_dim == 0 {
        return 0;
    }
    delimited(tag, tensor(2, d.arenas.saturating_mul(d.state_dim) * 4))
}

/// A Reset response at its largest: every arena's observations and active flags.
pub fn reset_bytes(d: &Dims) -> u64 {
    let slots = d.slots();
    delimited(1, tensor(3, slots * d.obs_dim * 4))
        + delimited(2, tensor(2, slots))
        + varint(3, U64)
        + states(4, d)
}

/// The parts of a GetArenaState response at its largest (`include_trails` with every point).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct ArenaStateBytes {
    /// The LiDAR scans: each UAV's hit points, ranges and hit flags.
    pub lidar: u64,
    /// Every UAV's trail of [`TRAIL_POINTS`] positions.
    pub trails: u64,
    /// The fused maps and the true grid (0 without mapping).
    pub maps: u64,
    /// The UAVs' states, the obstacles and the scalars.
    pub rest: u64,
}

impl ArenaStateBytes {
    /// The whole response.
    pub fn total(&self) -> u64 {
        self.lidar + self.trails + self.maps + self.rest
    }
}

/// A GetArenaState response at its largest, by part.
pub fn arena_state_bytes(d: &Dims) -> ArenaStateBytes {
    let u = d.uavs;
    let point = delimited(1, VEC3);
    let scan = d.rays * point + delimited(2, d.rays * 4) + delimited(3, d.rays);
    let lidar = u * delimited(5, scan);
    let trails = u * delimited(6, TRAIL_POINTS * point);
    let maps = if d.map_cells == 0 {
        0
    } else {
        let cells = tensor(4, u * d.map_cells);
        let truth = tensor(3, d.map_cells);
        delimited(
            10,
            double(1) + delimited(2, VEC3) + delimited(3, cells) + delimited(4, truth),
        )
    };
    let uav = 3 * delimited(1, VEC3) + varint(4, 1) + double(5) + varint(6, 1);
    // The largest shape: a box (a nested Vec3).
    let obstacle = delimited(1, delimited(1, VEC3)) + 2 * delimited(10, VEC3) + varint(12, 1);
    let rest = varint(1, U32)
        + delimited(2, VEC3)
        + u * delimited(3, uav)
        + d.obstacles * delimited(4, obstacle)
        + 2 * varint(7, U64)
        + varint(9, 1);
    ArenaStateBytes {
        lidar,
        trails,
        maps,
        rest,
    }
}
