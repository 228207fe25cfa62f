//! Flies two hand-written controllers over the network and prints their
//! episode statistics.
//!
//! - `straight`: each UAV's action is its `target_direction` observation
//!   segment (found by name in the spec's `obs_layout`), i.e. fly straight
//!   at the target and ignore everything else.
//! - `orca`: Optimal Reciprocal Collision Avoidance (`dodgy_2d`). Every step
//!   the client fetches each arena's physical state with `GetArenaState`;
//!   each flying UAV is an ORCA agent (position, velocity) whose preferred
//!   velocity is the direction to its target × `cruise_speed_mps`, with a
//!   2 s time horizon for other agents; the action is the chosen velocity
//!   divided by the cruise speed.
//!
//!   World model (planar, at each UAV's altitude):
//!   * other flying UAVs are reciprocal agents (each takes half of the
//!     avoidance); their ORCA radius is half the collision distance
//!     (`radius + collision.d_limit`) plus a safety margin;
//!   * static obstacles are closed polygons (boxes: their rectangle;
//!     cylinders and spheres: the circumscribed 16-gon of their horizontal
//!     cross-section at the UAV's altitude) avoided with margin
//!     `collision.d_limit` + safety, over a 1 s obstacle horizon;
//!   * moving obstacles are agents that take no responsibility (the UAV
//!     avoids them alone), with their current velocity and a circle
//!     enclosing their cross-section;
//!   * the arena walls are a clockwise polygon loop, which ORCA keeps the
//!     agent inside.
//!
//! Sessions use `AGENT_DONE_MODE_WAIT` with `AUTORESET_MODE_SAME_STEP`; an
//! arena's per-UAV episode metrics (from `StepResponse.episode_ends`) are
//! counted once the whole arena episode has ended, until `--episodes` arena
//! episodes are complete.
//!
//! ```text
//! cargo build -p uav-env-server
//! cargo run -p uav-env-client --example heuristic -- --policy both --episodes 20
//! ```

use std::borrow::Cow;
use std::time::Instant;

use anyhow::{Context, bail};
use clap::{Parser, ValueEnum};
use dodgy_2d::{Agent, AvoidanceOptions, Obstacle as Polygon, Vec2};
use uav_env_client::proto::v1::{GetArenaStateResponse, Obstacle, Vec3, obstacle::Shape};
use uav_env_client::{
    AgentDoneMode, AutoresetMode, Client, EpisodeMetrics, LocalServer, Session, SessionOptions,
};

/// Command-line arguments.
#[derive(Debug, Parser)]
#[command(about = "Straight-line and ORCA controllers over uav-env")]
struct Args {
    /// Server address (host:port); without it a LocalServer is spawned.
    #[arg(long)]
    server: Option<String>,
    /// Controller(s) to evaluate.
    #[arg(long, value_enum, default_value_t = PolicyChoice::Both)]
    policy: PolicyChoice,
    /// Number of arena episodes per policy (each has one episode per UAV).
    #[arg(long, default_value_t = 20)]
    episodes: usize,
    /// Number of arenas stepped together.
    #[arg(long, default_value_t = 4)]
    arenas: u32,
    /// Base seed (the same for every policy, so they fly the same layouts).
    #[arg(long, default_value_t = 0)]
    seed: u64,
    /// Scenario preset.
    #[arg(long, default_value = "paper-crossing")]
    preset: String,
}

/// `--policy` values.
#[derive(Debug, Clone, Copy, PartialEq, Eq, ValueEnum)]
enum PolicyChoice {
    Straight,
    Orca,
    Both,
}

/// One controller.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Policy {
    Straight,
    Orca,
}

impl Policy {
    fn name(self) -> &'static str {
        match self {
            Self::Straight => "straight",
            Self::Orca => "orca",
        }
    }
}

/// Aggregated per-UAV episode metrics.
#[derive(Debug, Default)]
struct Stats {
    episodes: usize,
    reached: usize,
    collided: usize,
    collisions: u64,
    efficiency_reached: f64,
    returns: f64,
    steps: u64,
    seconds: f64,
}

impl Stats {
    fn add(&mut self, m: &EpisodeMetrics) {
        self.episodes += 1;
        self.reached += usize::from(m.reached);
        self.collided += usize::from(m.collided);
        self.collisions += u64::from(m.collisions);
        if m.reached {
            self.efficiency_reached += m.path_efficiency;
        }
        self.returns += m.episode_return;
    }

    fn ratio(num: f64, den: usize) -> f64 {
        if den == 0 { f64::NAN } else { num / den as f64 }
    }
}

/// ORCA tuning.
const TIME_HORIZON_S: f32 = 2.0;
const OBSTACLE_TIME_HORIZON_S: f32 = 1.0;
const SAFETY_MARGIN_M: f32 = 0.1;
const CIRCLE_SIDES: usize = 16;

/// What the ORCA controller needs from the spec.
#[derive(Debug, Clone, Copy)]
struct OrcaParams {
    cruise: f32,
    dt: f32,
    /// Collision threshold (`collision.d_limit` of the resolved scenario).
    d_limit: f32,
}

impl OrcaParams {
    fn of(session: &Session) -> anyhow::Result<Self> {
        let spec = session.spec();
        let scenario: serde_json::Value =
            serde_json::from_str(&spec.scenario_json).context("spec.scenario_json")?;
        let d_limit = scenario
            .pointer("/collision/d_limit")
            .and_then(serde_json::Value::as_f64)
            .context("scenario_json has no collision.d_limit")?;
        Ok(Self {
            cruise: spec.cruise_speed_mps as f32,
            dt: spec.dt_s as f32,
            d_limit: d_limit as f32,
        })
    }
}

fn xy(v: Option<&Vec3>) -> Vec2 {
    v.map_or(Vec2::ZERO, |v| Vec2::new(v.x as f32, v.y as f32))
}

/// Horizontal radius of a sphere's or cylinder's cross-section at altitude
/// `z`, `None` if the plane misses it.
fn cross_section_radius(shape: &Shape, centre_z: f64, z: f64) -> Option<f64> {
    let dz = (z - centre_z).abs();
    match shape {
        Shape::Cylinder(c) => (dz <= c.half_height_m).then_some(c.radius_m),
        Shape::Sphere(s) => (dz < s.radius_m).then(|| (s.radius_m * s.radius_m - dz * dz).sqrt()),
        Shape::Box(b) => {
            let h = b.half_extents_m.unwrap_or_default();
            (dz <= h.z).then(|| h.x.hypot(h.y))
        }
    }
}

/// The obstacle's cross-section at altitude `z` as a counter-clockwise
/// polygon (solid inside), `None` if the plane misses it.
fn polygon(obstacle: &Obstacle, z: f64) -> Option<Polygon> {
    let shape = obstacle.shape.as_ref()?;
    let c = obstacle.position.unwrap_or_default();
    let centre = Vec2::new(c.x as f32, c.y as f32);
    let vertices = match shape {
        Shape::Box(b) => {
            let h = b.half_extents_m.unwrap_or_default();
            if (z - c.z).abs() > h.z {
                return None;
            }
            let (hx, hy) = (h.x as f32, h.y as f32);
            [(-hx, -hy), (hx, -hy), (hx, hy), (-hx, hy)]
                .into_iter()
                .map(|(x, y)| centre + Vec2::new(x, y))
                .collect()
        }
        Shape::Cylinder(_) | Shape::Sphere(_) => {
            let r = cross_section_radius(shape, c.z, z)? as f32;
            // Circumscribed polygon: its edges stay outside the circle.
            let vertex_r = r / (std::f32::consts::PI / CIRCLE_SIDES as f32).cos();
            (0..CIRCLE_SIDES)
                .map(|k| {
                    let angle = std::f32::consts::TAU * k as f32 / CIRCLE_SIDES as f32;
                    centre + vertex_r * Vec2::new(angle.cos(), angle.sin())
                })
                .collect()
        }
    };
    Some(Polygon::Closed { vertices })
}

/// A moving obstacle as an ORCA agent at height `z` (`None` when the UAV's plane misses it).
/// The UAV alone must avoid it: zero responsibility, and a radius such that the radii sum to
/// the clearance needed.
fn moving_obstacle(obstacle: &Obstacle, z: f64, uav_radius: f32, p: OrcaParams) -> Option<Agent> {
    let (shape, c) = (obstacle.shape.as_ref()?, obstacle.position?);
    let r = cross_section_radius(shape, c.z, z)?;
    Some(Agent {
        position: Vec2::new(c.x as f32, c.y as f32),
        velocity: xy(obstacle.velocity.as_ref()),
        radius: r as f32 + p.d_limit + SAFETY_MARGIN_M - uav_radius,
        avoidance_responsibility: 0.0,
    })
}

/// Cruise speed toward the target, slowed on the last step so as not to overshoot it.
fn preferred_velocity(to_target: Vec2, p: OrcaParams) -> Vec2 {
    let distance = to_target.length();
    if distance < p.cruise * p.dt {
        to_target / p.dt
    } else {
        to_target / distance * p.cruise
    }
}

/// ORCA actions (`U × D` values) of one arena from its state.
fn orca_actions(state: &GetArenaStateResponse, p: OrcaParams, act_dim: usize, out: &mut [f32]) {
    out.fill(0.0);
    let size = xy(state.world_size_m.as_ref());
    // Clockwise, so the agents are kept inside the loop.
    let walls = Polygon::Closed {
        vertices: vec![
            Vec2::ZERO,
            Vec2::new(0.0, size.y),
            size,
            Vec2::new(size.x, 0.0),
        ],
    };
    let agents: Vec<Option<Agent>> = state
        .uavs
        .iter()
        .map(|u| {
            u.active.then(|| Agent {
                position: xy(u.position.as_ref()),
                velocity: xy(u.velocity.as_ref()),
                radius: (u.radius_m as f32 + p.d_limit) / 2.0 + SAFETY_MARGIN_M,
                avoidance_responsibility: 1.0,
            })
        })
        .collect();
    let options = AvoidanceOptions {
        obstacle_margin: p.d_limit + SAFETY_MARGIN_M,
        time_horizon: TIME_HORIZON_S,
        obstacle_time_horizon: OBSTACLE_TIME_HORIZON_S,
    };
    for (i, (uav, agent)) in state.uavs.iter().zip(&agents).enumerate() {
        let Some(agent) = agent else { continue };
        let z = uav.position.unwrap_or_default().z;
        let mut neighbours: Vec<Cow<'_, Agent>> = agents
            .iter()
            .enumerate()
            .filter(|&(j, _)| j != i)
            .filter_map(|(_, a)| a.as_ref().map(Cow::Borrowed))
            .collect();
        let mut polygons = vec![Cow::Borrowed(&walls)];
        for obstacle in &state.obstacles {
            if obstacle.moving {
                if let Some(o) = moving_obstacle(obstacle, z, agent.radius, p) {
                    neighbours.push(Cow::Owned(o));
                }
            } else if let Some(poly) = polygon(obstacle, z) {
                polygons.push(Cow::Owned(poly));
            }
        }
        let preferred = preferred_velocity(xy(uav.target.as_ref()) - agent.position, p);
        let velocity = agent.compute_avoiding_velocity(
            &neighbours,
            &polygons,
            preferred,
            p.cruise,
            p.dt,
            &options,
        );
        let action = velocity / p.cruise;
        let row = &mut out[i * act_dim..(i + 1) * act_dim];
        row[0] = action.x;
        row[1] = action.y;
    }
}

/// Runs `policy` until `episodes` arena episodes have ended.
async fn evaluate(client: &Client, args: &Args, policy: Policy) -> anyhow::Result<Stats> {
    let session = client
        .create_session(SessionOptions {
            preset: args.preset.clone(),
            config_json: None,
            num_arenas: args.arenas,
            seed: args.seed,
            autoreset: AutoresetMode::SameStep,
            done_mode: AgentDoneMode::Wait,
            agent_barrier: None,
        })
        .await?;
    let shape = session.shape();
    let (o, d, u) = (shape.obs_dim, shape.act_dim, shape.uavs_per_arena);
    if d < 2 {
        bail!("act_dim {d}: these controllers need planar (x, y) actions");
    }
    let target = session
        .obs_segment("target_direction")
        .context("the spec has no target_direction segment")?;
    let (t_off, t_len) = (target.offset as usize, (target.length as usize).min(d));
    let params = OrcaParams::of(&session)?;

    let started = Instant::now();
    let mut stats = Stats::default();
    let mut observations = session.reset(None, &[]).await?.observations;
    let mut actions = vec![0.0f32; shape.action_len()];
    // Metrics of UAV episodes whose arena episode is still running.
    let mut pending: Vec<Vec<EpisodeMetrics>> = vec![Vec::new(); shape.num_arenas];
    let mut arena_episodes = 0;
    while arena_episodes < args.episodes {
        match policy {
            Policy::Straight => {
                actions.fill(0.0);
                for (row, obs) in actions.chunks_mut(d).zip(observations.chunks(o)) {
                    row[..t_len].copy_from_slice(&obs[t_off..t_off + t_len]);
                }
            }
            Policy::Orca => {
                let states = futures::future::try_join_all(
                    (0..args.arenas).map(|arena| session.state(arena, false)),
                )
                .await?;
                for (state, out) in states.iter().zip(actions.chunks_mut(u * d)) {
                    orca_actions(state, params, d, out);
                }
            }
        }
        let out = session.step(&actions).await?;
        stats.steps += 1;
        for end in &out.episode_ends {
            if let (Some(list), Some(m)) = (pending.get_mut(end.arena as usize), end.metrics) {
                list.push(m);
            }
        }
        for (arena, &done) in out.arena_done.iter().enumerate() {
            if done && arena_episodes < args.episodes {
                arena_episodes += 1;
                for m in pending[arena].drain(..) {
                    stats.add(&m);
                }
            } else if done {
                pending[arena].clear();
            }
        }
        observations = out.observations;
    }
    session.close().await?;
    stats.seconds = started.elapsed().as_secs_f64();
    Ok(stats)
}

#[tokio::main]
async fn main() -> anyhow::Result<()> {
    let args = Args::parse();
    let _server;
    let addr = match &args.server {
        Some(addr) => addr.clone(),
        None => {
            let server = LocalServer::start()?;
            let addr = server.addr().to_owned();
            eprintln!("started {} on {addr}", server.binary().display());
            _server = server;
            addr
        }
    };
    let client = Client::connect(&addr).await?;
    let policies: &[Policy] = match args.policy {
        PolicyChoice::Straight => &[Policy::Straight],
        PolicyChoice::Orca => &[Policy::Orca],
        PolicyChoice::Both => &[Policy::Straight, Policy::Orca],
    };
    println!(
        "{} arena episodes per policy on {:?}, {} arenas, seed {}",
        args.episodes, args.preset, args.arenas, args.seed
    );
    println!(
        "{:<9} {:>9} {:>8} {:>9} {:>10} {:>14} {:>9} {:>7} {:>7}",
        "policy",
        "episodes",
        "success",
        "collided",
        "coll./ep",
        "path eff.(ok)",
        "return",
        "steps",
        "secs"
    );
    for &policy in policies {
        let s = evaluate(&client, &args, policy).await?;
        println!(
            "{:<9} {:>9} {:>7.1}% {:>8.1}% {:>10.3} {:>14.3} {:>9.2} {:>7} {:>7.2}",
            policy.name(),
            s.episodes,
            100.0 * Stats::ratio(s.reached as f64, s.episodes),
            100.0 * Stats::ratio(s.collided as f64, s.episodes),
            Stats::ratio(s.collisions as f64, s.episodes),
            Stats::ratio(s.efficiency_reached, s.reached),
            Stats::ratio(s.returns, s.episodes),
            s.steps,
            s.seconds,
        );
    }
    Ok(())
}
