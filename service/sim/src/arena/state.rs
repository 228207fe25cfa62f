//! The mutable state of one arena: its buffers, and how its episodes start (resets, respawns)
//! and its obstacles are indexed.

use parry3d_f64::bounding_volume::Aabb;
use parry3d_f64::partitioning::{Bvh, BvhBuildStrategy, BvhWorkspace};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;

use super::{TRAIL_CAPACITY, Template};
use crate::geometry::Vec3;
use crate::lidar::{FaultState, PlanarSolid, Scene};
use crate::mapping::MapState;
use crate::metrics::{ArenaEpisodeMetrics, EpisodeEnd, EpisodeMetrics};
use crate::obstacle::Obstacle;
use crate::safety::SafetyState;
use crate::spawn::{Occupancy, place_all_uavs, place_obstacles, place_uav};

/// parry's BVH build scratch, kept so that rebuilding the static BVH at a reset reuses its
/// buffers.
#[derive(Default)]
pub(super) struct BvhScratch(BvhWorkspace);

impl std::fmt::Debug for BvhScratch {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str("BvhScratch")
    }
}

/// Everything of an arena that changes. Every buffer is sized at construction (or on the first
/// reset), so steps, respawns and resets allocate nothing once an arena has warmed up.
/// Per-UAV buffers are indexed by UAV; `[U, n]` ones hold UAV `i`'s `n` values at `i * n`.
/// [`crate::footprint::arena_memory_bytes`] counts these buffers: keep it in step with them.
#[derive(Debug)]
pub(super) struct State {
    /// Draws starts, targets and obstacles (RNG stream 0).
    pub(super) layout_rng: ChaCha8Rng,
    /// Draws LiDAR noise and dropouts (RNG stream 1).
    pub(super) sensor_rng: ChaCha8Rng,
    /// Draws LiDAR faults (RNG stream 2; drawn from only when faults are configured).
    pub(super) fault_rng: ChaCha8Rng,
    /// Draws lost map messages (RNG stream 3; drawn from only when mapping is on).
    pub(super) map_rng: ChaCha8Rng,
    pub(super) faults: FaultState,
    pub(super) safety: SafetyState,
    pub(super) mapping: MapState,
    pub(super) obstacles: Vec<Obstacle>,
    /// The BVH over the static obstacles' boxes, leaf `j` being `static_ids[j]`.
    pub(super) static_bvh: Bvh,
    pub(super) bvh_scratch: BvhScratch,
    /// The static obstacles' boxes, the BVH's leaves.
    pub(super) bvh_leaves: Vec<Aabb>,
    /// Indices into `obstacles` of the static ones and of the moving ones.
    pub(super) static_ids: Vec<u32>,
    pub(super) moving_ids: Vec<u32>,
    pub(super) positions: Vec<Vec3>,
    pub(super) velocities: Vec<Vec3>,
    pub(super) targets: Vec<Vec3>,
    /// Each UAV's last decoded action: clipped to norm 1, in units of the cruise speed.
    pub(super) commands: Vec<Vec3>,
    /// Each UAV's distance to its target at the end of the last step (the progress reward).
    pub(super) previous_distance: Vec<f64>,
    /// Whether each UAV is in the world (a WAIT-mode UAV whose episode ended is not).
    pub(super) present: Vec<bool>,
    /// RESPAWN + NEXT_STEP: the UAV's episode ended and it restarts on the next step.
    pub(super) respawn_pending: Vec<bool>,
    /// The UAV restarted at the start of this step and sits it out.
    pub(super) respawned_this_step: Vec<bool>,
    /// The norm of each UAV's command change on this step (the smoothness reward).
    pub(super) action_change: Vec<f64>,
    /// Each UAV's metrics of its running episode.
    pub(super) metrics: Vec<EpisodeMetrics>,
    /// `[U, rays]`: the last LiDAR ranges in metres.
    pub(super) ranges: Vec<f64>,
    /// `[U, obs_dim]`: the current observations.
    pub(super) observations: Vec<f32>,
    /// How each UAV's episode ended on the last step, if it did.
    pub(super) episode_ends: Vec<Option<EpisodeEnd>>,
    /// `[U, obs_dim]`: the last observations of the episodes in `episode_ends`.
    pub(super) final_observations: Vec<f32>,
    /// The metrics of the episodes in `episode_ends`.
    pub(super) final_metrics: Vec<EpisodeMetrics>,
    /// `[U, TRAIL_CAPACITY]` ring buffers of positions, each starting at `trail_head[i]` and
    /// holding `trail_len[i]` of them.
    pub(super) trails: Vec<Vec3>,
    pub(super) trail_len: Vec<usize>,
    pub(super) trail_head: Vec<usize>,
    /// Planar LiDAR solids: the obstacles' cross-sections at altitude `solids_z` first (shared
    /// by every UAV at that altitude), then the other UAVs' of the UAV being scanned.
    pub(super) solids: Vec<PlanarSolid>,
    /// How many of `solids` are obstacles.
    pub(super) obstacle_solids: usize,
    /// The altitude of the cached obstacle cross-sections; `None` after obstacles moved.
    pub(super) solids_z: Option<f64>,
    /// (distance, index) of the UAVs within LiDAR range of the UAV being observed.
    pub(super) neighbors: Vec<(f64, usize)>,
    /// The ranges of the scan in progress, before they are copied into `ranges`.
    pub(super) scratch_ranges: Vec<f64>,
    /// The range rates of the scan in progress (m/s), with `observation.range_rate` on.
    pub(super) scratch_rates: Vec<f64>,
    /// Whether the arena was ever reset (it cannot step before).
    pub(super) was_reset: bool,
    /// WAIT + NEXT_STEP: the arena's episode ended and the next step resets it.
    pub(super) arena_reset_pending: bool,
    /// WAIT + DISABLED: the arena's episode ended and only an explicit reset restarts it.
    pub(super) arena_ended: bool,
    /// Steps since the arena episode started.
    pub(super) episode_step: u32,
    /// Collisions of every UAV in this arena episode.
    pub(super) episode_collisions: u32,
    /// The metrics of the arena episode that ended on the last step, if one did.
    pub(super) finished_arena_metrics: Option<ArenaEpisodeMetrics>,
}

/// The RNG seed of a stream of an arena seed; streams keep layout and sensor noise independent.
pub(super) fn stream(seed: u64, stream: u64) -> ChaCha8Rng {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    rng.set_stream(stream);
    rng
}

impl State {
    pub(super) fn new(template: &Template, seed: u64) -> Self {
        let uavs = template.uavs();
        let rays = template.rays.len();
        let obs_dim = template.obs_dim();
        let random = &template.cfg.obstacles.random;
        let max_obstacles = template.cfg.obstacles.fixed.len()
            + (random.static_count + random.moving_count) as usize;
        Self {
            layout_rng: stream(seed, 0),
            sensor_rng: stream(seed, 1),
            fault_rng: stream(seed, 2),
            map_rng: stream(seed, 3),
            faults: FaultState::new(&template.cfg.lidar.faults, &template.rays.dirs, uavs),
            safety: SafetyState::new(&template.cfg, rays),
            mapping: MapState::new(&template.cfg),
            obstacles: Vec::with_capacity(max_obstacles),
            static_bvh: Bvh::new(),
            bvh_scratch: BvhScratch::default(),
            bvh_leaves: Vec::with_capacity(max_obstacles),
            static_ids: Vec::with_capacity(max_obstacles),
            moving_ids: Vec::with_capacity(max_obstacles),
            positions: vec![Vec3::ZERO; uavs],
            velocities: vec![Vec3::ZERO; uavs],
            targets: vec![Vec3::ZERO; uavs],
            commands: vec![Vec3::ZERO; uavs],
            previous_distance: vec![0.0; uavs],
            present: vec![false; uavs],
            respawn_pending: vec![false; uavs],
            respawned_this_step: vec![false; uavs],
            action_change: vec![0.0; uavs],
            metrics: vec![EpisodeMetrics::start(0.0); uavs],
            ranges: vec![0.0; uavs * rays],
            observations: vec![0.0; uavs * obs_dim],
            episode_ends: vec![None; uavs],
            final_observations: vec![0.0; uavs * obs_dim],
            final_metrics: vec![EpisodeMetrics::start(0.0); uavs],
            trails: vec![Vec3::ZERO; uavs * TRAIL_CAPACITY],
            trail_len: vec![0; uavs],
            trail_head: vec![0; uavs],
            solids: Vec::with_capacity(max_obstacles + uavs),
            obstacle_solids: 0,
            solids_z: None,
            neighbors: Vec::with_capacity(uavs),
            scratch_ranges: vec![0.0; rays],
            scratch_rates: vec![0.0; template.offsets.lidar_rate.map_or(0, |_| rays)],
            was_reset: false,
            arena_reset_pending: false,
            arena_ended: false,
            episode_step: 0,
            episode_collisions: 0,
            finished_arena_metrics: None,
        }
    }

    pub(super) fn scene<'a>(&'a self, template: &Template) -> Scene<'a> {
        Scene {
            size: template.size,
            obstacles: &self.obstacles,
            static_bvh: &self.static_bvh,
            static_ids: &self.static_ids,
            moving_ids: &self.moving_ids,
            uavs: &self.positions,
            present: &self.present,
            uav_radius: template.cfg.uav.radius,
        }
    }

    /// Starts a new arena episode: every UAV and obstacle placed afresh, observed from scratch.
    pub(super) fn reset_episode(&mut self, template: &Template) {
        let cfg = &template.cfg;
        place_all_uavs(
            cfg,
            &mut self.layout_rng,
            &mut self.positions,
            &mut self.targets,
            &mut self.present,
        );
        place_obstacles(
            cfg,
            &mut self.layout_rng,
            &self.positions,
            &self.targets,
            &mut self.obstacles,
        );
        self.index_obstacles();
        self.mapping.start_arena_episode(&self.obstacles);
        for i in 0..template.uavs() {
            self.start_uav_episode(i);
        }
        self.arena_reset_pending = false;
        self.arena_ended = false;
        self.was_reset = true;
        self.episode_step = 0;
        self.episode_collisions = 0;
        for i in 0..template.uavs() {
            self.observe(template, i, true);
        }
    }

    /// Starts UAV `i`'s episode from where it stands: at rest, with fresh metrics and trail.
    fn start_uav_episode(&mut self, i: usize) {
        self.velocities[i] = Vec3::ZERO;
        self.commands[i] = Vec3::ZERO;
        self.present[i] = true;
        self.respawn_pending[i] = false;
        let d = (self.targets[i] - self.positions[i]).length();
        self.previous_distance[i] = d;
        self.metrics[i] = EpisodeMetrics::start(d);
        self.trail_len[i] = 0;
        self.trail_head[i] = 0;
        self.push_trail(i);
        self.mapping.start_uav_episode(i);
    }

    /// Gives UAV `i` a fresh start and target clear of everything else, and observes it.
    pub(super) fn respawn(&mut self, template: &Template, i: usize) {
        let occupancy = Occupancy {
            uavs: &self.positions,
            present: &self.present,
            targets: &self.targets,
            obstacles: &self.obstacles,
        };
        let (start, target) = place_uav(&template.cfg, &mut self.layout_rng, i, None, &occupancy);
        self.positions[i] = start;
        self.targets[i] = target;
        self.start_uav_episode(i);
        self.observe(template, i, true);
    }

    /// Appends UAV `i`'s position to its trail, dropping the oldest one when it is full.
    pub(super) fn push_trail(&mut self, i: usize) {
        let slot = (self.trail_head[i] + self.trail_len[i]) % TRAIL_CAPACITY;
        self.trails[i * TRAIL_CAPACITY + slot] = self.positions[i];
        if self.trail_len[i] < TRAIL_CAPACITY {
            self.trail_len[i] += 1;
        } else {
            self.trail_head[i] = (self.trail_head[i] + 1) % TRAIL_CAPACITY;
        }
    }

    /// Splits obstacles into static (indexed by the BVH) and moving ones. Runs at reset only.
    /// With as many static obstacles as last time (always, within one scenario) the BVH is
    /// rebuilt in its own buffers; a ray's nearest hit does not depend on the tree's shape.
    pub(super) fn index_obstacles(&mut self) {
        self.static_ids.clear();
        self.moving_ids.clear();
        self.bvh_leaves.clear();
        for (i, ob) in self.obstacles.iter().enumerate() {
            if ob.is_moving() {
                self.moving_ids.push(i as u32);
            } else {
                self.static_ids.push(i as u32);
                let h = ob.shape.half_extents();
                self.bvh_leaves
                    .push(Aabb::new(ob.center - h, ob.center + h));
            }
        }
        self.solids_z = None;
        let n = self.bvh_leaves.len();
        if n > 0 && self.static_bvh.leaf_count() as usize == n {
            for (j, aabb) in self.bvh_leaves.iter().enumerate() {
                self.static_bvh
                    .insert_or_update_partially(*aabb, j as u32, 0.0);
            }
            self.static_bvh
                .rebuild(&mut self.bvh_scratch.0, BvhBuildStrategy::Binned);
        } else {
            self.static_bvh = Bvh::from_leaves(BvhBuildStrategy::Binned, &self.bvh_leaves);
        }
    }
}
