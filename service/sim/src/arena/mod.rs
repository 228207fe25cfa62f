//! One arena: a box, its obstacles and its UAVs, stepped in place without allocation.
//!
//! # One step, in order ([`step`]'s phases)
//! 1. Pending resets (NEXT_STEP autoreset) happen first; their actions are ignored.
//! 2. Moving obstacles advance by `dt`.
//! 3. Every UAV in the world has its action decoded into a command: clipped to norm 1.
//! 4. Every command is integrated: scaled by the cruise speed, rate-limited by `max_accel`,
//!    integrated over `dt`.
//! 5. With all UAVs moved, each one is checked for collision (see [`crate::CollisionConfig`]),
//!    arrival (`goal_radius`; a collision on the same step takes precedence), and proximity, and
//!    gets its reward and its termination flags.
//! 6. Every UAV in the world scans its LiDAR and builds its observation (the world as it is at
//!    the end of the step; a UAV whose episode just ended is still in it; [`observe`]); with
//!    mapping on, the scan goes into its map, then maps are sent and fused
//!    ([`crate::mapping`]).
//! 7. With mapping, the coverage rewards are paid for what the scans added to the team's
//!    record; a coverage mission (`mapping.coverage_goal`) ends for every UAV when the team's
//!    coverage reaches the goal or at `max_steps` arena steps, and then the arena's episode
//!    ends in either done mode.
//! 8. Ended episodes are recorded (final observation, metrics) and handled by the done mode.
//!
//! # Files
//! - this one: the [`Template`] shared by a batch, the [`Arena`] and what it reports;
//! - [`state`]: the arena's mutable [`state::State`], its episodes, respawns and obstacle index;
//! - [`step`]: the step, one function per phase;
//! - [`observe`]: the LiDAR scan and the observation frame of one UAV.
//!
//! What these buffers weigh, and what a step costs, is [`crate::footprint`].

use std::sync::Arc;

use crate::config::ScenarioConfig;
use crate::geometry::{Vec3, wall_distance};
use crate::lidar::{RayPattern, Scene};
use crate::mapping::MapState;
use crate::metrics::{ArenaEpisodeMetrics, EpisodeEnd, EpisodeMetrics};
use crate::observation::{FrameOffsets, ObsLayout};
use crate::obstacle::Obstacle;

mod observe;
mod state;
mod step;

use state::{State, stream};

/// Positions kept per UAV for drawing trails.
pub const TRAIL_CAPACITY: usize = 512;

/// What happens to a UAV whose episode ends before its arena's.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum DoneMode {
    /// It leaves the world, earns 0 and is inactive until its arena resets.
    Wait,
    /// It gets a fresh start and target: every UAV slot is an endless stream of episodes.
    Respawn,
}

/// When an ended episode restarts (Gymnasium's `AutoresetMode`). The episode unit is the arena
/// in [`DoneMode::Wait`] and the UAV slot in [`DoneMode::Respawn`] (where a coverage mission's
/// end restarts the arena too).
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
    /// The box's diagonal: the largest possible distance to a target.
    diagonal: f64,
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
            diagonal: size.length(),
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
    template: Arc<Template>,
    state: State,
}

impl Arena {
    /// A new arena that must be reset before it steps. `seed` seeds its RNG streams.
    pub fn new(template: Arc<Template>, seed: u64) -> Self {
        Self {
            state: State::new(&template, seed),
            template,
        }
    }

    /// Restarts the RNG streams from `seed` (the next reset draws from them).
    pub fn reseed(&mut self, seed: u64) {
        self.state.layout_rng = stream(seed, 0);
        self.state.sensor_rng = stream(seed, 1);
        self.state.fault_rng = stream(seed, 2);
        self.state.map_rng = stream(seed, 3);
    }

    /// Starts a new arena episode: fresh starts, targets and obstacles. Writes `[U, obs_dim]`
    /// observations into `obs`.
    pub fn reset(&mut self, obs: &mut [f32]) {
        // An explicit reset forgets the last step's ended episodes; an autoreset keeps them,
        // so they are still reported for the step that ended them.
        self.state.episode_ends.fill(None);
        self.state.finished_arena_metrics = None;
        self.state.safety.clear_reports();
        self.state.reset_episode(&self.template);
        obs.copy_from_slice(&self.state.observations);
    }

    /// Whether Step may be called.
    pub fn readiness(&self) -> Readiness {
        if !self.state.was_reset {
            Readiness::NotReset
        } else if self.state.arena_ended {
            Readiness::Ended
        } else {
            Readiness::Ready
        }
    }

    /// Whether the arena's episode has ended and it waits for a reset (explicit, or the next
    /// step's under NEXT_STEP autoreset).
    pub fn awaiting_reset(&self) -> bool {
        self.state.arena_reset_pending || self.state.arena_ended
    }

    /// Copies the current `[U, obs_dim]` observations into `obs`.
    pub fn current_observation(&self, obs: &mut [f32]) {
        obs.copy_from_slice(&self.state.observations);
    }

    /// Advances one step. `actions` is `[U, act_dim]`, finite (the batch checks). Returns
    /// whether the arena's episode ended on this step (WAIT mode, or a coverage mission's end
    /// in either mode).
    pub fn step(&mut self, actions: &[f32], out: ArenaOutput<'_>) -> bool {
        self.state.step(&self.template, actions, out)
    }

    /// Episodes that ended on the last step.
    pub fn finished(&self) -> impl Iterator<Item = Finished<'_>> {
        let obs_dim = self.template.obs_dim();
        let state = &self.state;
        let ends = state.episode_ends.iter().enumerate();
        ends.filter_map(move |(i, end)| {
            end.map(|end| Finished {
                uav: i,
                end,
                metrics: &state.final_metrics[i],
                final_observation: &state.final_observations[i * obs_dim..(i + 1) * obs_dim],
            })
        })
    }

    /// The metrics of the arena episode that ended on the last step, if one did.
    pub fn finished_arena_episode(&self) -> Option<ArenaEpisodeMetrics> {
        self.state.finished_arena_metrics
    }

    /// The shared template.
    pub fn template(&self) -> &Arc<Template> {
        &self.template
    }

    /// UAV centres (metres).
    pub fn positions(&self) -> &[Vec3] {
        &self.state.positions
    }

    /// UAV velocities (m/s).
    pub fn velocities(&self) -> &[Vec3] {
        &self.state.velocities
    }

    /// UAV targets.
    pub fn targets(&self) -> &[Vec3] {
        &self.state.targets
    }

    /// Which UAVs are in the world.
    pub fn present(&self) -> &[bool] {
        &self.state.present
    }

    /// Obstacles at their current positions.
    pub fn obstacles(&self) -> &[Obstacle] {
        &self.state.obstacles
    }

    /// Per UAV, whether the safety layer flagged its command on the last step (overridden
    /// under `shield`, would have been under `monitor`); all false when it is off.
    pub fn safety_flags(&self) -> &[bool] {
        self.state.safety.flags()
    }

    /// The arena's mapping: every UAV's fused map, the team's record, the last step's
    /// deliveries (see [`crate::mapping`]); `None` when mapping is off.
    pub fn mapping(&self) -> Option<&MapState> {
        self.state.mapping.enabled().then_some(&self.state.mapping)
    }

    /// Last measured LiDAR ranges of UAV `i` in metres, in ray order.
    pub fn ranges(&self, i: usize) -> &[f64] {
        let rays = self.template.rays.len();
        &self.state.ranges[i * rays..(i + 1) * rays]
    }

    /// The trail of UAV `i` in its current episode, oldest first.
    pub fn trail(&self, i: usize) -> impl Iterator<Item = Vec3> + '_ {
        let state = &self.state;
        let (head, len) = (state.trail_head[i], state.trail_len[i]);
        (0..len).map(move |k| state.trails[i * TRAIL_CAPACITY + (head + k) % TRAIL_CAPACITY])
    }

    /// Steps since the arena episode started.
    pub fn episode_step(&self) -> u32 {
        self.state.episode_step
    }

    /// The scene as the LiDAR sees it, for tests and tools.
    pub fn scene(&self) -> Scene<'_> {
        self.state.scene(&self.template)
    }

    /// The collision distance of UAV `i` to every other body: (walls, obstacles, UAV bodies).
    pub fn clearances(&self, i: usize) -> (f64, f64, f64) {
        let state = &self.state;
        let p = state.positions[i];
        let obstacle = state
            .obstacles
            .iter()
            .map(|ob| ob.shape.distance(ob.center, p))
            .fold(f64::INFINITY, f64::min);
        let uav = (0..state.positions.len())
            .filter(|j| *j != i && state.present[*j])
            .map(|j| (state.positions[j] - p).length() - self.template.cfg.uav.radius)
            .fold(f64::INFINITY, f64::min);
        (wall_distance(self.template.size, p), obstacle, uav)
    }

    /// Replaces the obstacles (tests and hand-made scenes): rebuilds the static BVH.
    pub fn set_obstacles(&mut self, obstacles: Vec<Obstacle>) {
        self.state.obstacles = obstacles;
        self.state.index_obstacles();
    }

    /// Places UAV `i` (tests and hand-made scenes).
    pub fn set_uav(&mut self, i: usize, position: Vec3, target: Vec3) {
        self.state.positions[i] = position;
        self.state.targets[i] = target;
        self.state.previous_distance[i] = (target - position).length();
    }
}
