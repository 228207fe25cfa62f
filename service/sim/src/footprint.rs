//! What the sim allocates and what its step costs, told without building anything: the bytes
//! of an arena, a batch's shared template and a whole batch once reset, and the work of one
//! arena step. These are facts about the sim's own buffers and loops, so they live beside them;
//! what a server does with them (limits, budgets, refusals) is the server's.
//!
//! The byte counts mirror the buffers of `arena::state::State` and of [`Template`]: a change to
//! those is a change here. `service/server/tests/memory_estimate.rs` checks the counts against
//! an allocation-counting allocator.

use parry3d_f64::bounding_volume::Aabb;

use crate::arena::{Arena, TRAIL_CAPACITY, Template};
use crate::config::{
    ActionMode, LidarPattern, MotionSpec, ObstacleSpec, SafetyMode, ScenarioConfig,
};
use crate::geometry::Vec3;
use crate::lidar::{FaultState, PlanarSolid};
use crate::mapping::MapState;
use crate::metrics::{EpisodeEnd, EpisodeMetrics};
use crate::observation::ObsLayout;
use crate::obstacle::Obstacle;
use crate::safety::{self, SafetyState};

/// What the allocator adds to each live allocation, on average: glibc's 8-byte chunk header and
/// the rounding of sizes up to 16 bytes. The memory estimates count it once per buffer.
pub const ALLOCATION_OVERHEAD: u64 = 16;

/// Bytes of the parry BVH over one static obstacle: its wide node (two 64-byte children), its
/// parent index, its leaf slot, the build workspace a rebuild reuses, and the vectors' growth
/// slack. Calibrated with an allocation-counting allocator on 1 to 1024 static obstacles
/// (`service/server/tests/memory_estimate.rs`).
const BVH_BYTES_PER_LEAF: u64 = 256;

/// Heap bytes of a buffer of `len` values of `T` (0 when empty: nothing is allocated).
fn buffer<T>(len: u64) -> u64 {
    let bytes = len * std::mem::size_of::<T>() as u64;
    if bytes == 0 {
        0
    } else {
        bytes + ALLOCATION_OVERHEAD
    }
}

/// Static obstacles of every arena of `cfg`: the random static ones and the fixed ones
/// without motion.
fn static_obstacle_count(cfg: &ScenarioConfig) -> u64 {
    u64::from(cfg.obstacles.random.static_count)
        + cfg
            .obstacles
            .fixed
            .iter()
            .filter(|s| matches!(s.motion, MotionSpec::Static))
            .count() as u64
}

/// Obstacles per arena at most (the capacity of its obstacle buffers).
fn obstacle_capacity(cfg: &ScenarioConfig) -> u64 {
    cfg.obstacles.fixed.len() as u64
        + u64::from(cfg.obstacles.random.static_count)
        + u64::from(cfg.obstacles.random.moving_count)
}

/// Bytes one arena of `cfg` holds once it has been reset, within a few percent: its slot in
/// the batch, every buffer of its state (sized at construction or at the first reset, never
/// grown by a step), its obstacles with their patrol polylines, and the BVH over the static
/// ones. A server multiplies it by the arena count to refuse a session before allocating it;
/// `service/server/tests/memory_estimate.rs` checks it against the allocator.
pub fn arena_memory_bytes(cfg: &ScenarioConfig) -> u64 {
    use std::mem::size_of;
    let u = u64::from(cfg.uav.count);
    let rays = cfg.lidar.pattern.num_rays() as u64;
    let od = ObsLayout::new(cfg).dim as u64;
    let cap = obstacle_capacity(cfg);
    let r = &cfg.obstacles.random;
    // Random moving obstacles alternate patrol (2 points) and bounce, patrol first; a fixed
    // patrol holds its centre and up to 64 waypoints.
    let random_patrols = u64::from(r.moving_count).div_ceil(2);
    let fixed_patrol_bytes: u64 = cfg
        .obstacles
        .fixed
        .iter()
        .map(|spec| match &spec.motion {
            MotionSpec::Patrol { waypoints, .. } => {
                buffer::<Vec3>(waypoints.len().min(64) as u64 + 1)
            }
            _ => 0,
        })
        .sum();
    let statics = static_obstacle_count(cfg);
    let per_uav_vectors = 4 * buffer::<Vec3>(u) // positions, velocities, targets, commands
        + 2 * buffer::<f64>(u) // previous distance, action change
        + 3 * buffer::<bool>(u) // present, respawn pending, respawned this step
        + 2 * buffer::<EpisodeMetrics>(u) // metrics, final metrics
        + buffer::<Option<EpisodeEnd>>(u)
        + buffer::<Vec3>(u * TRAIL_CAPACITY as u64)
        + 2 * buffer::<usize>(u) // trail lengths, heads
        + buffer::<(f64, usize)>(u); // neighbours
    let sensor = buffer::<f64>(u * rays) + buffer::<f64>(rays) + 2 * buffer::<f32>(u * od);
    let obstacles = buffer::<Obstacle>(cap)
        + buffer::<Aabb>(cap)
        + 2 * buffer::<u32>(cap)
        + buffer::<PlanarSolid>(cap + u)
        + random_patrols * buffer::<Vec3>(2)
        + fixed_patrol_bytes
        + statics * BVH_BYTES_PER_LEAF;
    let safety = SafetyState::heap_bytes(cfg, rays as usize, ALLOCATION_OVERHEAD)
        + FaultState::heap_bytes(
            &cfg.lidar.faults,
            rays as usize,
            u as usize,
            ALLOCATION_OVERHEAD,
        );
    let mapping = MapState::heap_bytes(cfg, ALLOCATION_OVERHEAD);
    size_of::<Arena>() as u64 + per_uav_vectors + sensor + obstacles + safety + mapping
}

/// Bytes a batch of `cfg` shares by all its arenas: the template (ray directions and tables,
/// observation layout, the scenario with its fixed obstacles) and the arenas' vector.
pub fn template_memory_bytes(cfg: &ScenarioConfig) -> u64 {
    let rays = cfg.lidar.pattern.num_rays() as u64;
    let planar = matches!(cfg.lidar.pattern, LidarPattern::Planar { .. });
    let tables = if planar {
        3 * buffer::<[f64; 2]>(rays)
    } else {
        0
    };
    let fixed: u64 = buffer::<ObstacleSpec>(cfg.obstacles.fixed.len() as u64)
        + cfg
            .obstacles
            .fixed
            .iter()
            .map(|spec| match &spec.motion {
                MotionSpec::Patrol { waypoints, .. } => buffer::<[f64; 3]>(waypoints.len() as u64),
                _ => 0,
            })
            .sum::<u64>();
    // The Arc's counters, the layout's segments, names and small vectors: a few KiB at most.
    let small = 4096;
    std::mem::size_of::<Template>() as u64 + buffer::<Vec3>(rays) + tables + fixed + small
}

/// Bytes a batch of `arenas` arenas of `cfg` holds once reset: [`template_memory_bytes`] plus
/// `arenas` × [`arena_memory_bytes`]. Saturates instead of overflowing.
pub fn batch_memory_bytes(cfg: &ScenarioConfig, arenas: u64) -> u64 {
    arenas
        .saturating_mul(arena_memory_bytes(cfg))
        .saturating_add(template_memory_bytes(cfg))
        .saturating_add(ALLOCATION_OVERHEAD)
}

/// Work units one millisecond of one core does (of this project's 2-vCPU development VM), as
/// calibrated by `cargo run --release -p uav-sim --example step_cost` (BENCHMARKS.md,
/// Reliability).
pub const STEP_WORK_PER_MS: u64 = 1_000_000;

/// The cost of one step of one arena of `cfg`, in work units of about a nanosecond of one core
/// ([`STEP_WORK_PER_MS`]). Per UAV:
/// - its scan: planar LiDAR costs 10 per ray plus 100 per solid (obstacle or other UAV: its
///   cross-section and the rays in its shadow); volumetric LiDAR casts every ray through the BVH
///   of the static obstacles and against every moving one and every other UAV, 160 + 2 per
///   static obstacle + 16 per moving obstacle or UAV, per ray;
/// - its motion, collision checks and respawns: 2.5 per obstacle squared (the denser the
///   obstacles, the more UAVs collide and respawn, each respawn a rejection sampling against
///   every obstacle).
///
/// Plus, with mapping on, the mapping's share of the arena (its constants are estimates
/// from the `mapping_step` bench, not part of the fit below).
///
/// The constants were fitted to the single-thread step times of 15 scenarios (presets, 1024
/// rays, 64 × 64 volumetric rays, 256 UAVs, 1000 obstacles, 64 moving ones; BENCHMARKS.md,
/// Reliability) so that the model is at or above every measured time.
pub fn step_work(cfg: &ScenarioConfig) -> u64 {
    let u = u64::from(cfg.uav.count);
    let rays = cfg.lidar.pattern.num_rays() as u64;
    let obstacles = obstacle_capacity(cfg);
    let statics = static_obstacle_count(cfg);
    let moving = obstacles - statics;
    let scan = match cfg.lidar.pattern {
        LidarPattern::Planar { .. } => 10 * rays + 100 * (obstacles + u),
        LidarPattern::Volumetric { .. } => {
            rays * (160 + 2 * statics + 16 * (moving + u)) + 100 * (obstacles + u)
        }
    };
    u * (scan + obstacles * obstacles * 5 / 2 + safety_work(cfg, rays)) + mapping_work(cfg, rays)
}

/// The mapping's share of an arena's step: every ray of every UAV walks up to
/// `max_range / cell_size` cells per axis it crosses, and on a share step every map is copied
/// once and fused into every other UAV's (counted at its worst, every pair in range).
fn mapping_work(cfg: &ScenarioConfig, rays: u64) -> u64 {
    let m = &cfg.mapping;
    if !m.enabled {
        return 0;
    }
    let u = u64::from(cfg.uav.count);
    let cells_per_ray = 3 * (cfg.lidar.max_range / m.cell_size).ceil() as u64 + 1;
    let trace = u * rays * cells_per_ray * 4;
    let counts = 2 * m.grid(cfg).cells();
    let share = (u + u * u.saturating_sub(1)) * counts / 4 / u64::from(m.share_every);
    let crop = m.crop().map_or(0, |k| 4 * u * (k * k) as u64);
    let overview = m.overview().map_or(0, |(k, b)| u * (k * k * b * b) as u64);
    trace + share + crop + overview
}

/// The safety layer's share of one UAV's step: every candidate velocity (the command itself
/// first, hovering last) may be checked against every scan hit and every observed neighbour.
/// Counted at its worst (a step on which every command is flagged), like the rest of
/// `step_work`.
fn safety_work(cfg: &ScenarioConfig, rays: u64) -> u64 {
    if cfg.safety.mode == SafetyMode::Off {
        return 0;
    }
    let spatial = cfg.action == ActionMode::Spatial;
    let candidates = safety::daa::candidates(spatial, cfg.safety.max_deviation_deg).len() as u64;
    10 * (candidates + 2) * (rays + u64::from(cfg.observation.neighbors))
}

#[cfg(test)]
mod tests {
    use super::{arena_memory_bytes, step_work};
    use crate::config::SafetyMode;
    use crate::scenario::preset;

    /// Admission must see the shield's candidate search: a session cannot buy that work for
    /// the price of an unshielded step.
    #[test]
    fn the_safety_layer_adds_its_candidate_checks_to_the_step_work() {
        for name in ["paper-crossing", "city-3d"] {
            let mut cfg = preset(name).expect("preset");
            let off = step_work(&cfg);
            cfg.safety.mode = SafetyMode::Shield;
            let shield = step_work(&cfg);
            let rays = cfg.lidar.pattern.num_rays() as u64;
            let u = u64::from(cfg.uav.count);
            // At least one check of the command against every ray, per UAV.
            assert!(shield >= off + 10 * u * rays, "{name}: {off} -> {shield}");
            cfg.safety.mode = SafetyMode::Monitor;
            assert_eq!(step_work(&cfg), shield, "{name}: monitor checks as much");
        }
    }

    /// Admission must see the grids and their work: mapping on costs at least its maps' bytes
    /// and a step of work per traced cell.
    #[test]
    fn mapping_adds_its_grids_and_their_work() {
        for name in ["paper-crossing", "city-3d"] {
            let mut cfg = preset(name).expect("preset");
            let (bytes, work) = (arena_memory_bytes(&cfg), step_work(&cfg));
            cfg.mapping.enabled = true;
            let grid = cfg.mapping.grid(&cfg);
            let maps = 4 * grid.cells() * u64::from(cfg.uav.count);
            // The maps and one snapshot of them (latency 0, share every step).
            assert!(arena_memory_bytes(&cfg) >= bytes + 2 * maps, "{name}");
            let rays = cfg.lidar.pattern.num_rays() as u64;
            assert!(
                step_work(&cfg) >= work + u64::from(cfg.uav.count) * rays,
                "{name}"
            );
            cfg.mapping.latency = 9;
            assert!(
                arena_memory_bytes(&cfg) >= bytes + 11 * maps,
                "{name}: 10 sends in flight"
            );
        }
    }
}
