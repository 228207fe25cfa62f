//! One arena: a box, its obstacles and its UAVs, stepped in place without allocation.
//!
//! # One step, in order
//! 1. Pending resets (NEXT_STEP autoreset) happen first; their actions are ignored.
//! 2. Moving obstacles advance by `dt`.
//! 3. Every UAV in the world takes its action: clipped to norm 1, scaled by the cruise speed,
//!    rate-limited by `max_accel`, integrated over `dt`.
//! 4. With all UAVs moved, each one is checked for collision (see [`crate::CollisionConfig`]),
//!    arrival (`goal_radius`; a collision on the same step takes precedence), and proximity, and
//!    gets its reward.
//! 5. Every UAV in the world scans its LiDAR and builds its observation (the world as it is at
//!    the end of the step; a UAV whose episode just ended is still in it).
//! 6. Ended episodes are recorded (final observation, metrics) and handled by the done mode.

use std::sync::Arc;

use parry3d_f64::bounding_volume::Aabb;
use parry3d_f64::partitioning::{Bvh, BvhBuildStrategy, BvhWorkspace};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;

use crate::config::{ActionMode, ScenarioConfig};
use crate::geometry::{Shape, Vec3, wall_distance};
use crate::lidar::{
    FaultState, PlanarSolid, RayPattern, Scene, apply_imperfections, scan_planar_table,
};
use crate::metrics::{ArenaEpisodeMetrics, CollisionKind, EpisodeEnd, EpisodeMetrics};
use crate::observation::{FrameOffsets, ObsLayout};
use crate::obstacle::Obstacle;
use crate::reward::RewardInputs;
use crate::safety::{SafetyState, Sensed};
use crate::spawn::{Occupancy, place_all_uavs, place_obstacles, place_uav};

/// Positions kept per UAV for drawing trails.
pub const TRAIL_CAPACITY: usize = 512;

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

/// Obstacles per arena at most (the capacity of its obstacle buffers).
/// Static obstacles of every arena of `cfg`: the random static ones and the fixed ones
/// without motion.
fn static_obstacle_count(cfg: &ScenarioConfig) -> u64 {
    u64::from(cfg.obstacles.random.static_count)
        + cfg
            .obstacles
            .fixed
            .iter()
            .filter(|s| matches!(s.motion, crate::config::MotionSpec::Static))
            .count() as u64
}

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
            crate::config::MotionSpec::Patrol { waypoints, .. } => {
                buffer::<Vec3>(waypoints.len().min(64) as u64 + 1)
            }
            _ => 0,
        })
        .sum();
    let statics = static_obstacle_count(cfg);
    let per_uav_vectors = 4 * buffer::<Vec3>(u) // position, velocity, target, action
        + 2 * buffer::<f64>(u) // previous distance, action change
        + 3 * buffer::<bool>(u) // present, pending, respawned
        + 2 * buffer::<EpisodeMetrics>(u) // metrics, final metrics
        + buffer::<Option<EpisodeEnd>>(u)
        + buffer::<Vec3>(u * TRAIL_CAPACITY as u64)
        + 2 * buffer::<usize>(u) // trail length, head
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
    size_of::<Arena>() as u64 + per_uav_vectors + sensor + obstacles + safety
}

/// Bytes a batch of `cfg` shares by all its arenas: the template (ray directions and tables,
/// observation layout, the scenario with its fixed obstacles) and the arenas' vector.
pub fn template_memory_bytes(cfg: &ScenarioConfig) -> u64 {
    let rays = cfg.lidar.pattern.num_rays() as u64;
    let planar = matches!(
        cfg.lidar.pattern,
        crate::config::LidarPattern::Planar { .. }
    );
    let tables = if planar {
        3 * buffer::<[f64; 2]>(rays)
    } else {
        0
    };
    let fixed: u64 = buffer::<crate::config::ObstacleSpec>(cfg.obstacles.fixed.len() as u64)
        + cfg
            .obstacles
            .fixed
            .iter()
            .map(|spec| match &spec.motion {
                crate::config::MotionSpec::Patrol { waypoints, .. } => {
                    buffer::<[f64; 3]>(waypoints.len() as u64)
                }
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

/// The default cap of a session's step work (`--max-step-work`): about 200 ms of one core.
pub const DEFAULT_MAX_STEP_WORK: u64 = 200 * STEP_WORK_PER_MS;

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
        crate::config::LidarPattern::Planar { .. } => 10 * rays + 100 * (obstacles + u),
        crate::config::LidarPattern::Volumetric { .. } => {
            rays * (160 + 2 * statics + 16 * (moving + u)) + 100 * (obstacles + u)
        }
    };
    u * (scan + obstacles * obstacles * 5 / 2)
}

/// What happens to a UAV whose episode ends before its arena's.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum DoneMode {
    /// It leaves the world, earns 0 and is inactive until its arena resets.
    Wait,
    /// It gets a fresh start and target: every UAV slot is an endless stream of episodes.
    Respawn,
}

/// When an ended episode restarts (Gymnasium's `AutoresetMode`). The episode unit is the arena
/// in [`DoneMode::Wait`] and the UAV slot in [`DoneMode::Respawn`].
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum AutoresetMode {
    /// The step after the end resets the unit; that step's actions are ignored.
    NextStep,
    /// The unit resets within the ending step; the final observation is reported separately.
    SameStep,
    /// Nothing restarts by itself; stepping an ended arena is an error until it is reset.
    Disabled,
}

/// The parts of an arena derived once from the scenario and shared by every arena of a batch.
#[derive(Debug)]
pub struct Template {
    /// The validated scenario.
    pub cfg: ScenarioConfig,
    /// LiDAR directions.
    pub rays: RayPattern,
    /// Observation layout.
    pub layout: ObsLayout,
    pub(crate) offsets: FrameOffsets,
    /// Box size.
    pub size: Vec3,
    diag: f64,
    /// Done mode.
    pub done_mode: DoneMode,
    /// Autoreset mode.
    pub autoreset: AutoresetMode,
}

impl Template {
    /// Derives the shared parts. `cfg` must be validated.
    pub fn new(cfg: ScenarioConfig, done_mode: DoneMode, autoreset: AutoresetMode) -> Self {
        let size = Vec3::from_array(cfg.world.size);
        Self {
            rays: RayPattern::new(&cfg.lidar.pattern),
            layout: ObsLayout::new(&cfg),
            offsets: FrameOffsets::new(&cfg),
            diag: size.length(),
            size,
            cfg,
            done_mode,
            autoreset,
        }
    }

    /// Observation elements per UAV.
    pub fn obs_dim(&self) -> usize {
        self.layout.dim
    }

    /// Action elements per UAV.
    pub fn act_dim(&self) -> usize {
        self.cfg.action.dims()
    }

    /// UAVs per arena.
    pub fn uavs(&self) -> usize {
        self.cfg.uav.count as usize
    }
}

/// Whether an arena can step.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Readiness {
    /// It can.
    Ready,
    /// It was never reset.
    NotReset,
    /// Its episode ended and autoreset is disabled.
    Ended,
}

/// An episode that ended on the last step.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Finished<'a> {
    /// UAV index in the arena.
    pub uav: usize,
    /// How it ended.
    pub end: EpisodeEnd,
    /// Its metrics.
    pub metrics: &'a EpisodeMetrics,
    /// Its last observation (length `obs_dim`).
    pub final_observation: &'a [f32],
}

/// The outputs of one arena for one step, slices of the batch's buffers.
pub struct ArenaOutput<'a> {
    /// `[U, obs_dim]`.
    pub obs: &'a mut [f32],
    /// `[U]`.
    pub reward: &'a mut [f32],
    /// `[U]`.
    pub terminated: &'a mut [bool],
    /// `[U]`.
    pub truncated: &'a mut [bool],
    /// `[U]`.
    pub active: &'a mut [bool],
    /// `[U]`.
    pub episode_start: &'a mut [bool],
}

/// One arena: the shared template and the arena's own state.
///
/// They are separate fields so that a step can borrow the template while it mutates the
/// state, without cloning the `Arc`: its counter is one atomic shared by every arena of a
/// batch, and bumping it from several threads on every step makes them contend for it.
#[derive(Debug)]
pub struct Arena {
    t: Arc<Template>,
    s: State,
}

/// parry's BVH build scratch, kept so that rebuilding the static BVH at a reset reuses its
/// buffers.
#[derive(Default)]
struct BvhScratch(BvhWorkspace);

impl std::fmt::Debug for BvhScratch {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str("BvhScratch")
    }
}

/// Everything of an arena that changes. Every buffer is sized at construction (or on the first
/// reset), so steps, respawns and resets allocate nothing once an arena has warmed up.
#[derive(Debug)]
struct State {
    layout_rng: ChaCha8Rng,
    sensor_rng: ChaCha8Rng,
    /// LiDAR faults' stream (drawn from only when faults are configured).
    fault_rng: ChaCha8Rng,
    faults: FaultState,
    safety: SafetyState,
    obstacles: Vec<Obstacle>,
    static_bvh: Bvh,
    bvh_scratch: BvhScratch,
    bvh_leaves: Vec<Aabb>,
    static_ids: Vec<u32>,
    moving_ids: Vec<u32>,
    pos: Vec<Vec3>,
    vel: Vec<Vec3>,
    target: Vec<Vec3>,
    action: Vec<Vec3>,
    prev_dist: Vec<f64>,
    present: Vec<bool>,
    pending: Vec<bool>,
    respawned: Vec<bool>,
    action_change: Vec<f64>,
    metrics: Vec<EpisodeMetrics>,
    ranges: Vec<f64>,
    obs: Vec<f32>,
    ended: Vec<Option<EpisodeEnd>>,
    final_obs: Vec<f32>,
    final_metrics: Vec<EpisodeMetrics>,
    trails: Vec<Vec3>,
    trail_len: Vec<usize>,
    trail_head: Vec<usize>,
    /// Planar LiDAR solids: the obstacles' cross-sections at altitude `solids_z` first (shared
    /// by every UAV at that altitude), then the other UAVs' of the UAV being scanned.
    solids: Vec<PlanarSolid>,
    /// How many of `solids` are obstacles.
    obstacle_solids: usize,
    /// The altitude of the cached obstacle cross-sections; `None` after obstacles moved.
    solids_z: Option<f64>,
    neighbors: Vec<(f64, usize)>,
    scratch_ranges: Vec<f64>,
    was_reset: bool,
    arena_pending: bool,
    arena_ended: bool,
    episode_step: u32,
    episode_collisions: u32,
    last_arena_metrics: Option<ArenaEpisodeMetrics>,
}

/// The RNG seed of a stream of an arena seed; streams keep layout and sensor noise independent.
fn stream(seed: u64, stream: u64) -> ChaCha8Rng {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    rng.set_stream(stream);
    rng
}

impl Arena {
    /// A new arena that must be reset before it steps. `seed` seeds its RNG streams.
    pub fn new(t: Arc<Template>, seed: u64) -> Self {
        Self {
            s: State::new(&t, seed),
            t,
        }
    }

    /// Restarts the RNG streams from `seed` (the next reset draws from them).
    pub fn reseed(&mut self, seed: u64) {
        self.s.layout_rng = stream(seed, 0);
        self.s.sensor_rng = stream(seed, 1);
        self.s.fault_rng = stream(seed, 2);
    }

    /// Starts a new arena episode: fresh starts, targets and obstacles. Writes `[U, obs_dim]`
    /// observations into `obs`.
    pub fn reset(&mut self, obs: &mut [f32]) {
        // An explicit reset forgets the last step's ended episodes; an autoreset keeps them,
        // so they are still reported for the step that ended them.
        self.s.ended.fill(None);
        self.s.last_arena_metrics = None;
        self.s.reset_episode(&self.t);
        obs.copy_from_slice(&self.s.obs);
    }

    /// Whether Step may be called.
    pub fn readiness(&self) -> Readiness {
        if !self.s.was_reset {
            Readiness::NotReset
        } else if self.s.arena_ended {
            Readiness::Ended
        } else {
            Readiness::Ready
        }
    }

    /// Whether the arena's episode has ended and it waits for a reset (explicit, or the next
    /// step's under NEXT_STEP autoreset).
    pub fn awaiting_reset(&self) -> bool {
        self.s.arena_pending || self.s.arena_ended
    }

    /// Copies the current `[U, obs_dim]` observations into `obs`.
    pub fn current_observation(&self, obs: &mut [f32]) {
        obs.copy_from_slice(&self.s.obs);
    }

    /// Advances one step. `actions` is `[U, act_dim]`, finite (the batch checks). Returns
    /// whether the arena's episode ended on this step (WAIT mode only).
    pub fn step(&mut self, actions: &[f32], out: ArenaOutput<'_>) -> bool {
        self.s.step(&self.t, actions, out)
    }

    /// Episodes that ended on the last step.
    pub fn finished(&self) -> impl Iterator<Item = Finished<'_>> {
        let od = self.t.obs_dim();
        let s = &self.s;
        s.ended.iter().enumerate().filter_map(move |(i, e)| {
            e.map(|end| Finished {
                uav: i,
                end,
                metrics: &s.final_metrics[i],
                final_observation: &s.final_obs[i * od..(i + 1) * od],
            })
        })
    }

    /// The metrics of the arena episode that ended on the last step, if one did.
    pub fn finished_arena_episode(&self) -> Option<ArenaEpisodeMetrics> {
        self.s.last_arena_metrics
    }

    /// The shared template.
    pub fn template(&self) -> &Arc<Template> {
        &self.t
    }

    /// UAV centres (metres).
    pub fn positions(&self) -> &[Vec3] {
        &self.s.pos
    }

    /// UAV velocities (m/s).
    pub fn velocities(&self) -> &[Vec3] {
        &self.s.vel
    }

    /// UAV targets.
    pub fn targets(&self) -> &[Vec3] {
        &self.s.target
    }

    /// Which UAVs are in the world.
    pub fn present(&self) -> &[bool] {
        &self.s.present
    }

    /// Obstacles at their current positions.
    pub fn obstacles(&self) -> &[Obstacle] {
        &self.s.obstacles
    }

    /// Per UAV, whether the safety layer flagged its command on the last step (overridden
    /// under `shield`, would have been under `monitor`); all false when it is off.
    pub fn safety_flags(&self) -> &[bool] {
        self.s.safety.flags()
    }

    /// Last measured LiDAR ranges of UAV `i` in metres, in ray order.
    pub fn ranges(&self, i: usize) -> &[f64] {
        let n = self.t.rays.len();
        &self.s.ranges[i * n..(i + 1) * n]
    }

    /// The trail of UAV `i` in its current episode, oldest first.
    pub fn trail(&self, i: usize) -> impl Iterator<Item = Vec3> + '_ {
        let s = &self.s;
        let (head, len) = (s.trail_head[i], s.trail_len[i]);
        (0..len).map(move |k| s.trails[i * TRAIL_CAPACITY + (head + k) % TRAIL_CAPACITY])
    }

    /// Steps since the arena episode started.
    pub fn episode_step(&self) -> u32 {
        self.s.episode_step
    }

    /// The scene as the LiDAR sees it, for tests and tools.
    pub fn scene(&self) -> Scene<'_> {
        self.s.scene(&self.t)
    }

    /// The collision distance of UAV `i` to every other body: (walls, obstacles, UAV bodies).
    pub fn clearances(&self, i: usize) -> (f64, f64, f64) {
        let s = &self.s;
        let p = s.pos[i];
        let obstacle = s
            .obstacles
            .iter()
            .map(|ob| ob.shape.distance(ob.center, p))
            .fold(f64::INFINITY, f64::min);
        let uav = (0..s.pos.len())
            .filter(|j| *j != i && s.present[*j])
            .map(|j| (s.pos[j] - p).length() - self.t.cfg.uav.radius)
            .fold(f64::INFINITY, f64::min);
        (wall_distance(self.t.size, p), obstacle, uav)
    }

    /// Replaces the obstacles (tests and hand-made scenes): rebuilds the static BVH.
    pub fn set_obstacles(&mut self, obstacles: Vec<Obstacle>) {
        self.s.obstacles = obstacles;
        self.s.index_obstacles();
    }

    /// Places UAV `i` (tests and hand-made scenes).
    pub fn set_uav(&mut self, i: usize, position: Vec3, target: Vec3) {
        self.s.pos[i] = position;
        self.s.target[i] = target;
        self.s.prev_dist[i] = (target - position).length();
    }
}

impl State {
    fn new(t: &Template, seed: u64) -> Self {
        let u = t.uavs();
        let rays = t.rays.len();
        let od = t.obs_dim();
        let cap_obstacles = t.cfg.obstacles.fixed.len()
            + (t.cfg.obstacles.random.static_count + t.cfg.obstacles.random.moving_count) as usize;
        Self {
            layout_rng: stream(seed, 0),
            sensor_rng: stream(seed, 1),
            fault_rng: stream(seed, 2),
            faults: FaultState::new(&t.cfg.lidar.faults, &t.rays.dirs, u),
            safety: SafetyState::new(&t.cfg, rays),
            obstacles: Vec::with_capacity(cap_obstacles),
            static_bvh: Bvh::new(),
            bvh_scratch: BvhScratch::default(),
            bvh_leaves: Vec::with_capacity(cap_obstacles),
            static_ids: Vec::with_capacity(cap_obstacles),
            moving_ids: Vec::with_capacity(cap_obstacles),
            pos: vec![Vec3::ZERO; u],
            vel: vec![Vec3::ZERO; u],
            target: vec![Vec3::ZERO; u],
            action: vec![Vec3::ZERO; u],
            prev_dist: vec![0.0; u],
            present: vec![false; u],
            pending: vec![false; u],
            respawned: vec![false; u],
            action_change: vec![0.0; u],
            metrics: vec![EpisodeMetrics::start(0.0); u],
            ranges: vec![0.0; u * rays],
            obs: vec![0.0; u * od],
            ended: vec![None; u],
            final_obs: vec![0.0; u * od],
            final_metrics: vec![EpisodeMetrics::start(0.0); u],
            trails: vec![Vec3::ZERO; u * TRAIL_CAPACITY],
            trail_len: vec![0; u],
            trail_head: vec![0; u],
            solids: Vec::with_capacity(cap_obstacles + u),
            obstacle_solids: 0,
            solids_z: None,
            neighbors: Vec::with_capacity(u),
            scratch_ranges: vec![0.0; rays],
            was_reset: false,
            arena_pending: false,
            arena_ended: false,
            episode_step: 0,
            episode_collisions: 0,
            last_arena_metrics: None,
        }
    }

    fn scene<'a>(&'a self, t: &Template) -> Scene<'a> {
        Scene {
            size: t.size,
            obstacles: &self.obstacles,
            static_bvh: &self.static_bvh,
            static_ids: &self.static_ids,
            moving_ids: &self.moving_ids,
            uavs: &self.pos,
            present: &self.present,
            uav_radius: t.cfg.uav.radius,
        }
    }

    fn reset_episode(&mut self, t: &Template) {
        let cfg = &t.cfg;
        place_all_uavs(
            cfg,
            &mut self.layout_rng,
            &mut self.pos,
            &mut self.target,
            &mut self.present,
        );
        place_obstacles(
            cfg,
            &mut self.layout_rng,
            &self.pos,
            &self.target,
            &mut self.obstacles,
        );
        self.index_obstacles();
        for i in 0..t.uavs() {
            self.start_uav_episode(i);
        }
        self.arena_pending = false;
        self.arena_ended = false;
        self.was_reset = true;
        self.episode_step = 0;
        self.episode_collisions = 0;
        for i in 0..t.uavs() {
            self.observe(t, i, true);
        }
    }

    fn start_uav_episode(&mut self, i: usize) {
        self.vel[i] = Vec3::ZERO;
        self.action[i] = Vec3::ZERO;
        self.present[i] = true;
        self.pending[i] = false;
        let d = (self.target[i] - self.pos[i]).length();
        self.prev_dist[i] = d;
        self.metrics[i] = EpisodeMetrics::start(d);
        self.trail_len[i] = 0;
        self.trail_head[i] = 0;
        self.push_trail(i);
    }

    fn respawn(&mut self, t: &Template, i: usize) {
        let occ = Occupancy {
            uavs: &self.pos,
            present: &self.present,
            targets: &self.target,
            obstacles: &self.obstacles,
        };
        let (s, g) = place_uav(&t.cfg, &mut self.layout_rng, i, None, &occ);
        self.pos[i] = s;
        self.target[i] = g;
        self.start_uav_episode(i);
        self.observe(t, i, true);
    }

    fn push_trail(&mut self, i: usize) {
        let slot = (self.trail_head[i] + self.trail_len[i]) % TRAIL_CAPACITY;
        self.trails[i * TRAIL_CAPACITY + slot] = self.pos[i];
        if self.trail_len[i] < TRAIL_CAPACITY {
            self.trail_len[i] += 1;
        } else {
            self.trail_head[i] = (self.trail_head[i] + 1) % TRAIL_CAPACITY;
        }
    }

    fn step(&mut self, t: &Template, actions: &[f32], out: ArenaOutput<'_>) -> bool {
        let cfg = &t.cfg;
        let u = t.uavs();
        let ad = t.act_dim();
        self.ended.fill(None);
        self.last_arena_metrics = None;
        out.reward.fill(0.0);
        out.terminated.fill(false);
        out.truncated.fill(false);
        out.episode_start.fill(false);

        if self.arena_pending {
            // NEXT_STEP: this step is the reset; nobody acts.
            self.reset_episode(t);
            out.obs.copy_from_slice(&self.obs);
            out.active.fill(false);
            out.episode_start.fill(true);
            return false;
        }
        // RESPAWN + NEXT_STEP: slots that ended last step restart now and sit this step out.
        for i in 0..u {
            self.respawned[i] = self.pending[i];
            if self.pending[i] {
                self.respawn(t, i);
                out.episode_start[i] = true;
            }
        }

        self.episode_step += 1;
        self.safety.begin_step();
        if !self.moving_ids.is_empty() {
            for &k in &self.moving_ids {
                self.obstacles[k as usize].advance(cfg.dt, t.size);
            }
            self.solids_z = None;
        }

        let speed = cfg.uav.speed;
        let max_dv = cfg.uav.max_accel.map(|a| a * cfg.dt);
        for i in 0..u {
            out.active[i] = self.present[i] && !self.respawned[i];
            if !out.active[i] {
                continue;
            }
            let a = &actions[i * ad..(i + 1) * ad];
            let mut cmd = match cfg.action {
                ActionMode::Planar => Vec3::new(a[0] as f64, a[1] as f64, 0.0),
                ActionMode::Spatial => Vec3::new(a[0] as f64, a[1] as f64, a[2] as f64),
            };
            let n = cmd.length();
            if n > 1.0 {
                cmd /= n;
            }
            if self.safety.enabled() {
                let (rays, od) = (t.rays.len(), t.obs_dim());
                let sensed = Sensed {
                    dirs: &t.rays.dirs,
                    scan: &self.ranges[i * rays..(i + 1) * rays],
                    frame: &self.obs[i * od..i * od + t.layout.frame_dim],
                    slots: t.offsets.neighbor_slots(),
                };
                cmd = self
                    .safety
                    .filter(i, cmd, self.vel[i], sensed, &mut self.metrics[i]);
            }
            let prev_action = self.action[i];
            self.action[i] = cmd;
            let mut dv = cmd * speed - self.vel[i];
            if let Some(m) = max_dv {
                let l = dv.length();
                if l > m {
                    dv *= m / l;
                }
            }
            self.vel[i] += dv;
            self.pos[i] += self.vel[i] * cfg.dt;
            let m = &mut self.metrics[i];
            m.path_length += self.vel[i].length() * cfg.dt;
            m.energy += self.vel[i].length_squared() * cfg.dt;
            self.action_change[i] = (cmd - prev_action).length();
        }

        for i in 0..u {
            if !out.active[i] {
                continue;
            }
            let action_change = self.action_change[i];
            let p = self.pos[i];
            let mut obstacle = f64::INFINITY;
            for ob in &self.obstacles {
                obstacle = obstacle.min(ob.shape.distance(ob.center, p));
            }
            let wall = wall_distance(t.size, p);
            let mut separation = f64::INFINITY;
            for j in 0..u {
                if j != i && self.present[j] {
                    separation = separation.min((self.pos[j] - p).length());
                }
            }
            let uav_body = separation - cfg.uav.radius;
            let d_limit = cfg.collision.d_limit;
            let kind = [
                (wall, CollisionKind::Wall),
                (obstacle, CollisionKind::Obstacle),
                (uav_body, CollisionKind::Uav),
            ]
            .into_iter()
            .filter(|(d, _)| *d < d_limit)
            .min_by(|a, b| a.0.total_cmp(&b.0))
            .map(|(_, k)| k);
            let collided = kind.is_some();
            let distance = (self.target[i] - p).length();
            let reached = !collided && distance < cfg.goal_radius;
            let mut proximity = obstacle.min(uav_body);
            if cfg.reward.proximity_includes_walls {
                proximity = proximity.min(wall);
            }
            let r = cfg.reward.reward(&RewardInputs {
                prev_distance: self.prev_dist[i],
                distance,
                action_change,
                proximity,
                reached,
                collided,
                intervened: self.safety.flagged(i),
            });
            self.prev_dist[i] = distance;
            out.reward[i] = r as f32;

            let m = &mut self.metrics[i];
            m.episode_return += r;
            m.length += 1;
            m.min_separation = m.min_separation.min(separation);
            m.min_clearance = m.min_clearance.min(obstacle.min(wall));
            if collided {
                m.collisions += 1;
                self.episode_collisions += 1;
                if m.first_collision.is_none() {
                    m.first_collision = kind;
                }
            }
            m.reached = reached;
            let terminated = reached || (collided && cfg.collision.ends_episode);
            let truncated = !terminated && m.length >= cfg.max_steps;
            out.terminated[i] = terminated;
            out.truncated[i] = truncated;
            if terminated || truncated {
                self.ended[i] = Some(if reached {
                    EpisodeEnd::Reached
                } else if terminated {
                    EpisodeEnd::Collided
                } else {
                    EpisodeEnd::Truncated
                });
            }
            self.push_trail(i);
        }

        for i in 0..u {
            if self.present[i] && !self.respawned[i] {
                self.observe(t, i, false);
            }
        }

        let od = t.obs_dim();
        let mut arena_done = false;
        for i in 0..u {
            if self.ended[i].is_none() {
                continue;
            }
            self.final_obs[i * od..(i + 1) * od].copy_from_slice(&self.obs[i * od..(i + 1) * od]);
            self.final_metrics[i] = self.metrics[i];
            match (t.done_mode, t.autoreset) {
                (DoneMode::Wait, _) => self.present[i] = false,
                (DoneMode::Respawn, AutoresetMode::SameStep) => {
                    self.respawn(t, i);
                    out.episode_start[i] = true;
                }
                (DoneMode::Respawn, _) => self.pending[i] = true,
            }
        }
        if t.done_mode == DoneMode::Wait && self.present.iter().all(|p| !p) {
            arena_done = true;
            self.last_arena_metrics = Some(ArenaEpisodeMetrics {
                all_reached: self.final_metrics.iter().all(|m| m.reached),
                collisions: self.episode_collisions,
                length: self.episode_step,
            });
            match t.autoreset {
                AutoresetMode::SameStep => {
                    self.reset_episode(t);
                    out.episode_start.fill(true);
                }
                AutoresetMode::NextStep => self.arena_pending = true,
                AutoresetMode::Disabled => self.arena_ended = true,
            }
        }
        out.obs.copy_from_slice(&self.obs);
        arena_done
    }

    /// Scans UAV `i`'s LiDAR and writes its observation into the arena's buffer, shifting the
    /// history (or filling every history frame when `fresh`).
    fn observe(&mut self, t: &Template, i: usize, fresh: bool) {
        let cfg = &t.cfg;
        let f = t.offsets;
        let rays = t.rays.len();
        let o = self.pos[i];
        let max_range = cfg.lidar.max_range;
        if t.rays.planar {
            self.planar_solids(t, o.z, i);
            scan_planar_table(
                t.rays.table(),
                t.size,
                o,
                &self.solids,
                max_range,
                &mut self.scratch_ranges,
            );
        } else {
            let scene = Scene {
                size: t.size,
                obstacles: &self.obstacles,
                static_bvh: &self.static_bvh,
                static_ids: &self.static_ids,
                moving_ids: &self.moving_ids,
                uavs: &self.pos,
                present: &self.present,
                uav_radius: cfg.uav.radius,
            };
            for (r, d) in self.scratch_ranges.iter_mut().zip(&t.rays.dirs) {
                *r = scene.cast(o, *d, max_range, i);
            }
        }
        let ranges = &mut self.scratch_ranges;
        apply_imperfections(&cfg.lidar, &mut self.sensor_rng, ranges);
        if cfg.lidar.faults.any() {
            let last = &self.ranges[i * rays..(i + 1) * rays];
            let rng = &mut self.fault_rng;
            self.faults.apply(i, fresh, rng, max_range, last, ranges);
        }
        self.ranges[i * rays..(i + 1) * rays].copy_from_slice(ranges);

        let od = t.obs_dim();
        let fd = t.layout.frame_dim;
        let obs = &mut self.obs[i * od..(i + 1) * od];
        if !fresh && t.layout.history > 1 {
            obs.copy_within(0..od - fd, fd);
        }
        let frame = &mut obs[..fd];
        let dims = f.dims;
        let to = self.target[i] - o;
        let dist = to.length();
        let dir = if dist > 1e-12 { to / dist } else { Vec3::ZERO };
        let speed = cfg.uav.speed;
        for k in 0..dims {
            frame[f.target_direction + k] = dir[k] as f32;
            frame[f.velocity + k] = (self.vel[i][k] / speed).clamp(-1.0, 1.0) as f32;
            frame[f.last_action + k] = self.action[i][k].clamp(-1.0, 1.0) as f32;
        }
        frame[f.target_distance] = (dist / t.diag).min(1.0) as f32;
        for (k, r) in ranges.iter().enumerate() {
            frame[f.lidar + k] = (r / max_range) as f32;
        }
        if f.neighbors > 0 {
            self.neighbors.clear();
            for j in 0..self.pos.len() {
                if j != i && self.present[j] {
                    let d = (self.pos[j] - o).length();
                    if d <= max_range {
                        self.neighbors.push((d, j));
                    }
                }
            }
            // `sort_unstable_by` sorts in place and never allocates.
            self.neighbors
                .sort_unstable_by(|a, b| a.0.total_cmp(&b.0).then(a.1.cmp(&b.1)));
            for slot in 0..f.neighbors {
                let base = f.neighbor_states + slot * 2 * dims;
                if let Some(&(_, j)) = self.neighbors.get(slot) {
                    let rel = self.pos[j] - o;
                    let rv = self.vel[j] - self.vel[i];
                    for k in 0..dims {
                        frame[base + k] = (rel[k] / max_range).clamp(-1.0, 1.0) as f32;
                        frame[base + dims + k] = (rv[k] / (2.0 * speed)).clamp(-1.0, 1.0) as f32;
                    }
                    frame[f.neighbor_mask + slot] = 1.0;
                } else {
                    frame[base..base + 2 * dims].fill(0.0);
                    frame[f.neighbor_mask + slot] = 0.0;
                }
            }
        }
        if self.safety.enabled() {
            let (active, correction) = (f.daa_active, f.daa_correction);
            self.safety.observe(i, fresh, frame, active, correction);
        }
        if fresh {
            for h in 1..t.layout.history {
                obs.copy_within(0..fd, h * fd);
            }
        }
    }

    /// Fills `solids` with the cross-sections at altitude `z` of every solid but UAV `skip`,
    /// in [`Scene::sections`]' order. The obstacles' part is computed once per altitude and
    /// step and shared by every UAV flying at it (all of them, in the paper's setup).
    fn planar_solids(&mut self, t: &Template, z: f64, skip: usize) {
        if self.solids_z != Some(z) {
            self.solids.clear();
            for ob in &self.obstacles {
                if let Some(s) = ob.shape.section(ob.center, z) {
                    self.solids.push(PlanarSolid::new(s));
                }
            }
            self.obstacle_solids = self.solids.len();
            self.solids_z = Some(z);
        }
        self.solids.truncate(self.obstacle_solids);
        let ball = Shape::Sphere {
            radius: t.cfg.uav.radius,
        };
        for (j, (c, p)) in self.pos.iter().zip(&self.present).enumerate() {
            if j != skip
                && *p
                && let Some(s) = ball.section(*c, z)
            {
                self.solids.push(PlanarSolid::new(s));
            }
        }
    }

    /// Splits obstacles into static (indexed by the BVH) and moving ones. Runs at reset only.
    /// With as many static obstacles as last time (always, within one scenario) the BVH is
    /// rebuilt in its own buffers; a ray's nearest hit does not depend on the tree's shape.
    fn index_obstacles(&mut self) {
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
