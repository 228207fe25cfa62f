//! The safety layer: detect-and-avoid (DAA) between the policy and the UAV.
//!
//! With `safety.mode = shield`, every step each UAV's command (clipped to norm 1, times the
//! cruise speed) is checked against what that UAV sensed on the previous step — the scan it
//! reported (noise, dropout and faults included) and, with `cooperative`, the neighbour states
//! of its observation — and an unsafe command is replaced by the nearest safe velocity
//! ([`daa`]). `monitor` runs the same check and reports it (metrics, the per-step override
//! flags, the observation segments) but flies the command. `off` (the default) runs nothing.
//!
//! The true world state is never read: a threat the UAV did not sense does not exist for it.
//! A scan that cannot be true of what the UAV just saw (blank while hits must still be in
//! range, or frozen while it moved) is replaced by its last trusted scan, dead-reckoned by the
//! UAV's own motion ([`held`]).
//!
//! # Threats
//! - every ray `k` reading `r < max_range` is a point `r · dirᵏ` (a reading of 0 counts as a
//!   body touching the sensor in that direction), at rest, inflated by
//!   `collision.d_limit + margin + v_max · dt`: the collision distance, the configured margin,
//!   and one step of travel of the fastest mover in the scenario, since what the scan saw may
//!   have moved by the time the command flies. The radius also grows by `hit_speed · t`
//!   over the horizon (by default half the top speed of the scenario's moving obstacles, 0
//!   where none move): a scan hit may be a body of unknown velocity closing in
//!   ([`threats`]). Only points within *reach* count: no further beyond their radius than
//!   the UAV flies in the horizon at cruise speed (plus that growth), since no other point
//!   can conflict with any velocity the shield may choose (so a predicted time to
//!   collision is exact below the horizon, and longer ones are those of points within reach);
//! - with `cooperative`, every neighbour slot of the observation is the neighbour's centre at
//!   its relative position, moving at its velocity, inflated by
//!   `uav.radius + collision.d_limit + margin + uav.speed · dt`; the neighbour is assumed to
//!   hold its velocity over the horizon (a plain velocity obstacle). The scan hits on the
//!   neighbour's body stay threats too: they are what keeps two close UAVs from approaching
//!   each other's last seen surface. (Reciprocal velocity obstacles, which assume the
//!   neighbour takes half of the avoidance, and dropping the hits that an observed neighbour
//!   explains, were both tried: with one-step re-planning the first makes pairs oscillate in
//!   place and the second lets fast pairs collide; `tests/safety.rs` catches both.)
//!
//! A velocity is safe when no threat comes within its radius for `horizon` seconds, plus the
//! time to brake from cruise speed (`uav.speed / uav.max_accel`) when the acceleration is
//! bounded.

pub mod daa;
mod held;
pub mod threats;

use crate::config::{ActionMode, LidarPattern, MotionSpec, SafetyMode, ScenarioConfig};
use crate::geometry::Vec3;
use crate::metrics::EpisodeMetrics;
use daa::{Candidate, DaaLimits, candidates, decide};
use held::HeldScans;
use threats::{Threat, Threats};

/// The largest angle between neighbouring rays of `pattern`, radians.
fn ray_gap(pattern: &LidarPattern) -> f64 {
    match *pattern {
        LidarPattern::Planar { rays } => std::f64::consts::TAU / f64::from(rays.max(1)),
        LidarPattern::Volumetric {
            rows,
            cols,
            vfov_deg,
        } => {
            let elevation = (vfov_deg[1] - vfov_deg[0]).to_radians() / f64::from(rows.max(2) - 1);
            (std::f64::consts::TAU / f64::from(cols.max(1))).max(elevation)
        }
    }
}

/// The fastest speed anything in `cfg` moves at (m/s): UAVs and moving obstacles.
fn fastest_mover(cfg: &ScenarioConfig) -> f64 {
    cfg.uav.speed.max(fastest_other_mover(cfg))
}

/// The fastest speed anything but a UAV itself moves at (m/s): the other UAVs (when there are
/// any) and moving obstacles. A UAV's own motion is dead-reckoned, not guessed.
fn fastest_other_mover(cfg: &ScenarioConfig) -> f64 {
    let others = if cfg.uav.count > 1 {
        cfg.uav.speed
    } else {
        0.0
    };
    others.max(fastest_obstacle(cfg))
}

/// The top speed of `cfg`'s moving obstacles (m/s; 0 without any).
fn fastest_obstacle(cfg: &ScenarioConfig) -> f64 {
    let mut v: f64 = 0.0;
    if cfg.obstacles.random.moving_count > 0 {
        v = v.max(cfg.obstacles.random.speed[1]);
    }
    for spec in &cfg.obstacles.fixed {
        match &spec.motion {
            MotionSpec::Static => {}
            MotionSpec::Patrol { speed, .. } => v = v.max(*speed),
            MotionSpec::Bounce { velocity } => v = v.max(Vec3::from_array(*velocity).length()),
        }
    }
    v
}

/// What one UAV sensed on the previous step: all the safety layer may read.
#[derive(Debug, Clone, Copy)]
pub(crate) struct Sensed<'a> {
    /// The pattern's unit ray directions.
    pub dirs: &'a [Vec3],
    /// The scan it reported, metres, in ray order.
    pub scan: &'a [f64],
    /// The newest frame of its observation.
    pub frame: &'a [f32],
    /// Where the neighbour segments are in `frame`.
    pub slots: NeighborSlots,
}

/// Where a UAV's neighbour slots sit in its observation frame, and how they are scaled.
#[derive(Debug, Clone, Copy, PartialEq)]
pub(crate) struct NeighborSlots {
    /// Offset of `neighbor_states` in the frame.
    pub states: usize,
    /// Offset of `neighbor_mask` in the frame.
    pub mask: usize,
    /// Number of slots.
    pub count: usize,
}

/// The safety layer of one arena: parameters, scratch and per-UAV state. Every buffer is
/// sized at construction, so a step allocates nothing.
#[derive(Debug, Clone)]
pub struct SafetyState {
    mode: SafetyMode,
    limits: DaaLimits,
    /// The candidate velocities, nearest first.
    candidates: Vec<Candidate>,
    cooperative: bool,
    dims: usize,
    max_range: f64,
    scan_radius: f64,
    neighbor_radius: f64,
    /// How far a UAV at cruise speed and a hit point's growing radius close in within the
    /// horizon (metres): a point further than this beyond its radius cannot conflict with any
    /// velocity the shield may choose.
    travel: f64,
    /// What the UAV being judged sensed (scratch, one UAV at a time).
    threats: Threats,
    /// `[U, candidates]`: per UAV and candidate, the index of the threat that last rejected
    /// it, which [`decide`] tries first (a hint: it never changes the verdict).
    rejected_by: Vec<u32>,
    /// The last trusted scans, for scans that cannot be true (see [`held`]).
    held: HeldScans,
    dt: f64,
    /// Per UAV: the check flagged its command on the last step.
    flagged: Vec<bool>,
    /// Per UAV: `flagged` of the step before (interventions count the starts of runs).
    was_flagged: Vec<bool>,
    /// Per UAV: flagged on the arena's last step, as reported to clients. Unlike `flagged`
    /// (the UAV's own state, cleared when it starts an episode, so its first observation
    /// shows no intervention), a respawn or an arena autoreset on the same step keeps it: the
    /// override of an episode's last step is reported for that step.
    reported: Vec<bool>,
    /// Per UAV: the safe velocity minus the command, m/s, on the last step.
    correction: Vec<Vec3>,
}

impl SafetyState {
    /// The layer for an arena of validated `cfg` with `rays` rays.
    pub fn new(cfg: &ScenarioConfig, rays: usize) -> Self {
        let s = &cfg.safety;
        let u = cfg.uav.count as usize;
        let brake = cfg.uav.max_accel.map_or(0.0, |a| cfg.uav.speed / a);
        let horizon = s.horizon + brake;
        let step = cfg.uav.speed * cfg.dt;
        let scan_radius = cfg.collision.d_limit + s.margin + fastest_mover(cfg) * cfg.dt;
        let on = s.mode != SafetyMode::Off;
        let hit_speed = s.hit_speed.resolve(fastest_obstacle(cfg));
        let candidates = if on {
            candidates(cfg.action == ActionMode::Spatial, s.max_deviation_deg)
        } else {
            Vec::new()
        };
        Self {
            rejected_by: vec![u32::MAX; u * candidates.len()],
            mode: s.mode,
            limits: DaaLimits {
                horizon,
                speed: cfg.uav.speed,
                max_dv: cfg.uav.max_accel.map(|a| a * cfg.dt),
            },
            candidates,
            cooperative: s.cooperative,
            dims: cfg.action.dims(),
            max_range: cfg.lidar.max_range,
            scan_radius,
            neighbor_radius: cfg.uav.radius + cfg.collision.d_limit + s.margin + step,
            travel: (cfg.uav.speed + hit_speed) * horizon,
            threats: if on {
                Threats::new(rays, cfg.observation.neighbors as usize, hit_speed)
            } else {
                Threats::default()
            },
            held: HeldScans::new(
                u,
                rays,
                cfg.lidar.max_range,
                ray_gap(&cfg.lidar.pattern),
                fastest_other_mover(cfg) * cfg.dt,
                on,
            ),
            dt: cfg.dt,
            flagged: vec![false; u],
            was_flagged: vec![false; u],
            reported: vec![false; u],
            correction: vec![Vec3::ZERO; u],
        }
    }

    /// Heap bytes [`SafetyState::new`] allocates, each buffer with the allocator's `overhead`
    /// (the arena's memory estimate).
    pub fn heap_bytes(cfg: &ScenarioConfig, rays: usize, overhead: u64) -> u64 {
        let u = u64::from(cfg.uav.count);
        let (threats, held) = if cfg.safety.mode == SafetyMode::Off {
            (0, HeldScans::heap_bytes(0, 0, overhead))
        } else {
            let spatial = cfg.action == ActionMode::Spatial;
            let table = candidates(spatial, cfg.safety.max_deviation_deg);
            let memo = u * (table.len() * std::mem::size_of::<u32>()) as u64 + overhead;
            let threats = Threats::heap_bytes(rays, cfg.observation.neighbors as usize, overhead)
                + (table.capacity() * std::mem::size_of::<Candidate>()) as u64
                + overhead
                + memo;
            (threats, HeldScans::heap_bytes(u, rays as u64, overhead))
        };
        threats + held + 3 * (u + overhead) + u * std::mem::size_of::<Vec3>() as u64 + overhead
    }

    /// Starts a step: every flag moves to the previous step's (a UAV that does not act on
    /// this step is not flagged on it).
    pub(crate) fn begin_step(&mut self) {
        self.was_flagged.copy_from_slice(&self.flagged);
        self.flagged.fill(false);
        self.reported.fill(false);
    }

    /// An explicit reset: nothing of the last step is reported any more.
    pub(crate) fn clear_reports(&mut self) {
        self.reported.fill(false);
    }

    /// Whether the layer runs at all.
    pub fn enabled(&self) -> bool {
        self.mode != SafetyMode::Off
    }

    /// Whether UAV `i`'s command was flagged on the last step (overridden under `shield`,
    /// would have been under `monitor`).
    pub fn flagged(&self, i: usize) -> bool {
        self.flagged[i]
    }

    /// Per UAV, whether its command was flagged on the arena's last step (also when the UAV
    /// started a new episode at the end of that step).
    pub fn flags(&self) -> &[bool] {
        &self.reported
    }

    /// Checks UAV `i`'s `cmd` (the clipped action, norm ≤ 1) flying from velocity `vel`, given
    /// what it `sensed`; returns the action to fly and records the verdict in `metrics`.
    pub(crate) fn filter(
        &mut self,
        i: usize,
        cmd: Vec3,
        vel: Vec3,
        sensed: Sensed<'_>,
        metrics: &mut EpisodeMetrics,
    ) -> Vec3 {
        let speed = self.limits.speed;
        let want = cmd * speed;
        let trusted = self.held.judge(i, sensed.dirs, sensed.scan, vel * self.dt);
        self.collect_threats(i, trusted, vel, sensed);
        let n = self.candidates.len();
        let d = decide(
            &self.limits,
            &self.candidates,
            vel,
            want,
            &self.threats,
            &mut self.rejected_by[i * n..(i + 1) * n],
        );
        let was = self.was_flagged[i];
        self.flagged[i] = d.intervened;
        self.reported[i] = d.intervened;
        self.correction[i] = d.velocity - want;
        metrics.min_time_to_collision = metrics.min_time_to_collision.min(d.command_ttc);
        if d.intervened {
            metrics.intervention_steps += 1;
            if !was {
                metrics.interventions += 1;
            }
        }
        if self.mode == SafetyMode::Shield && d.intervened {
            d.velocity / speed
        } else {
            cmd
        }
    }

    /// Collects in `threats` what UAV `i` sensed: the hits of its scan (when `trusted`, else
    /// its held points) that lie within reach, in ray order, then (cooperative) the neighbour
    /// slots of its observation.
    fn collect_threats(&mut self, i: usize, trusted: bool, vel: Vec3, sensed: Sensed<'_>) {
        let threats = &mut self.threats;
        threats.clear();
        let (max, radius) = (self.max_range, self.scan_radius);
        let limit = radius + self.travel;
        if trusted {
            // By blocks of 64 rays: a word of which are within reach, set without branching,
            // then only those visited.
            for (dirs, scan) in sensed.dirs.chunks(64).zip(sensed.scan.chunks(64)) {
                let mut near = 0u64;
                for (k, r) in scan.iter().enumerate() {
                    near |= u64::from(*r < max && *r <= limit) << k;
                }
                while near != 0 {
                    let k = near.trailing_zeros() as usize;
                    near &= near - 1;
                    threats.push_point(dirs[k] * scan[k].max(1e-6), radius);
                }
            }
        } else {
            for (p, spread) in self.held.points(i, sensed.dirs) {
                let radius = radius + spread;
                if p.length() - radius <= self.travel {
                    let rel = if p == Vec3::ZERO { Vec3::X * 1e-6 } else { p };
                    threats.push_point(rel, radius);
                }
            }
        }
        if !self.cooperative {
            return;
        }
        let (frame, n, dims) = (sensed.frame, sensed.slots, self.dims);
        for slot in 0..n.count {
            if frame[n.mask + slot] < 0.5 {
                continue;
            }
            let base = n.states + slot * 2 * dims;
            let (mut rel, mut rv) = (Vec3::ZERO, Vec3::ZERO);
            for k in 0..dims {
                rel[k] = f64::from(frame[base + k]) * self.max_range;
                rv[k] = f64::from(frame[base + dims + k]) * 2.0 * self.limits.speed;
            }
            // The neighbour flies at `vel + rv`, assumed held over the horizon.
            threats.push_moving(Threat {
                rel,
                vel: vel + rv,
                radius: self.neighbor_radius,
            });
        }
    }

    /// Writes UAV `i`'s safety segments (at `active` and `correction` in `frame`, when they
    /// exist); `fresh` (an episode's first observation) clears its state first.
    pub(crate) fn observe(
        &mut self,
        i: usize,
        fresh: bool,
        frame: &mut [f32],
        active: Option<usize>,
        correction: Option<usize>,
    ) {
        if fresh {
            self.held.start_episode(i);
            self.flagged[i] = false;
            self.was_flagged[i] = false;
            self.correction[i] = Vec3::ZERO;
        }
        if let Some(a) = active {
            frame[a] = if self.flagged[i] { 1.0 } else { 0.0 };
        }
        if let Some(c) = correction {
            let scale = 2.0 * self.limits.speed;
            for k in 0..self.dims {
                frame[c + k] = (self.correction[i][k] / scale).clamp(-1.0, 1.0) as f32;
            }
        }
    }
}
