//! Conversions between the simulation's types and the wire types. Proto types stop here: the
//! sim never sees them.

use uav_env_proto::v1 as pb;
use uav_sim::arena::{Arena, Template};
use uav_sim::config::{LidarPattern, ScenarioConfig};
use uav_sim::geometry::{Shape, Vec3};
use uav_sim::mapping::MapState;
use uav_sim::metrics::MappingMetrics;
use uav_sim::scenario;
use uav_sim::{AutoresetMode, CollisionKind, DoneMode, EpisodeEnd, Finished};

use crate::config::ServerConfig;
use crate::error::ServiceError;

/// The wire vector of a sim vector.
pub fn vec3(v: Vec3) -> pb::Vec3 {
    pb::Vec3 {
        x: v.x,
        y: v.y,
        z: v.z,
    }
}

/// The sim's autoreset mode of a request's; the zero value is rejected.
pub fn autoreset(mode: i32) -> Result<AutoresetMode, ServiceError> {
    match pb::AutoresetMode::try_from(mode) {
        Ok(pb::AutoresetMode::NextStep) => Ok(AutoresetMode::NextStep),
        Ok(pb::AutoresetMode::SameStep) => Ok(AutoresetMode::SameStep),
        Ok(pb::AutoresetMode::Disabled) => Ok(AutoresetMode::Disabled),
        _ => Err(ServiceError::invalid(
            "autoreset_mode",
            format!(
                "must be AUTORESET_MODE_NEXT_STEP (1), AUTORESET_MODE_SAME_STEP (2) or AUTORESET_MODE_DISABLED (3), got {mode}"
            ),
        )),
    }
}

/// The sim's done mode of a request's; the zero value is rejected.
pub fn done_mode(mode: i32) -> Result<DoneMode, ServiceError> {
    match pb::AgentDoneMode::try_from(mode) {
        Ok(pb::AgentDoneMode::Wait) => Ok(DoneMode::Wait),
        Ok(pb::AgentDoneMode::Respawn) => Ok(DoneMode::Respawn),
        _ => Err(ServiceError::invalid(
            "agent_done_mode",
            format!("must be AGENT_DONE_MODE_WAIT (1) or AGENT_DONE_MODE_RESPAWN (2), got {mode}"),
        )),
    }
}

fn autoreset_pb(mode: AutoresetMode) -> pb::AutoresetMode {
    match mode {
        AutoresetMode::NextStep => pb::AutoresetMode::NextStep,
        AutoresetMode::SameStep => pb::AutoresetMode::SameStep,
        AutoresetMode::Disabled => pb::AutoresetMode::Disabled,
    }
}

fn done_mode_pb(mode: DoneMode) -> pb::AgentDoneMode {
    match mode {
        DoneMode::Wait => pb::AgentDoneMode::Wait,
        DoneMode::Respawn => pb::AgentDoneMode::Respawn,
    }
}

/// A layout segment (the observation's or the global state's) as the spec sends it.
fn segment_pb(s: &uav_sim::Segment, frame: u32, description: &str) -> pb::ObservationSegment {
    pb::ObservationSegment {
        name: s.name.clone(),
        offset: s.offset as u32,
        length: s.len as u32,
        low: vec![s.low; s.len],
        high: vec![s.high; s.len],
        frame,
        description: description.to_string(),
    }
}

/// What each observation segment means, by its base name (history frames share it).
fn segment_description(name: &str) -> &'static str {
    match name.rsplit('/').next().unwrap_or(name) {
        "target_direction" => "unit vector from the UAV to its target, world frame (0 when on it)",
        "target_distance" => "distance to the target divided by the box diagonal",
        "velocity" => "own velocity divided by the cruise speed, world frame",
        "last_action" => "the previous action, clipped to norm 1",
        "lidar" => "measured LiDAR range divided by max range, in ray order (see lidar.ray_layout)",
        "lidar_rate" => {
            "each ray's range rate from the UAV's own last two scans: (range - last range) / dt / \
             (2 * cruise speed), clipped to [-1, 1], 0 on an episode's first observation"
        }
        "neighbor_states" => {
            "per neighbour, nearest first: relative position / LiDAR range, then relative velocity / (2 * cruise speed)"
        }
        "neighbor_mask" => "1 where the neighbour slot is filled",
        "map_crop" => {
            "k x k cells of the UAV's fused map centred on its cell, world-aligned, rows -y to +y, \
             each -x to +x: (hits - misses) / (hits + misses), 0 unknown, 1 outside the box"
        }
        _ => "",
    }
}

fn ray_layout(pattern: &LidarPattern) -> String {
    match *pattern {
        LidarPattern::Planar { rays } => format!(
            "planar: {rays} horizontal rays, ray k at azimuth 2*pi*k/{rays} counter-clockwise from +x (world frame)"
        ),
        LidarPattern::Volumetric {
            rows,
            cols,
            vfov_deg,
        } => format!(
            "volumetric: {rows} rows x {cols} columns, row-major; ray row*{cols}+col at azimuth 2*pi*col/{cols} \
             counter-clockwise from +x and elevation linear from {} deg (row 0) to {} deg (row {})",
            vfov_deg[0],
            vfov_deg[1],
            rows.saturating_sub(1)
        ),
    }
}

/// The spec a session advertises.
pub fn env_spec(t: &Template, num_arenas: usize, seed: u64, preset: &str) -> pb::EnvSpec {
    let cfg: &ScenarioConfig = &t.cfg;
    let (obs_low, obs_high) = t.layout.bounds();
    let frame_dim = t.layout.frame_dim;
    let state = uav_sim::StateLayout::new(cfg);
    pb::EnvSpec {
        num_arenas: num_arenas as u32,
        uavs_per_arena: t.uavs() as u32,
        obs_dim: t.obs_dim() as u32,
        act_dim: t.act_dim() as u32,
        obs_layout: t
            .layout
            .segments
            .iter()
            .map(|s| {
                let frame = (s.offset / frame_dim.max(1)) as u32;
                segment_pb(s, frame, segment_description(&s.name))
            })
            .collect(),
        obs_low,
        obs_high,
        action_low: vec![-1.0; t.act_dim()],
        action_high: vec![1.0; t.act_dim()],
        max_episode_steps: cfg.max_steps,
        reward_preset: cfg.reward.preset.clone(),
        dt_s: cfg.dt,
        autoreset_mode: autoreset_pb(t.autoreset) as i32,
        agent_done_mode: done_mode_pb(t.done_mode) as i32,
        seed,
        scenario_json: serde_json::to_string(cfg).unwrap_or_default(),
        lidar: Some(pb::LidarSpec {
            num_rays: t.rays.len() as u32,
            max_range_m: cfg.lidar.max_range,
            ray_layout: ray_layout(&cfg.lidar.pattern),
            directions: t.rays.dirs.iter().map(|d| vec3(*d)).collect(),
        }),
        history_frames: t.layout.history as u32,
        frame_dim: frame_dim as u32,
        preset: preset.to_string(),
        cruise_speed_mps: cfg.uav.speed,
        world_size_m: Some(vec3(t.size)),
        state_dim: state.dim as u32,
        state_layout: state
            .segments
            .iter()
            .map(|s| segment_pb(s, 0, uav_sim::global_state::segment_description(&s.name)))
            .collect(),
    }
}

/// The spec a learner attached to one UAV slot gets (AttachAgentResponse): the session's,
/// without the global state, which the agent view never carries.
pub fn agent_spec(spec: &pb::EnvSpec) -> pb::EnvSpec {
    pb::EnvSpec {
        state_dim: 0,
        state_layout: Vec::new(),
        ..spec.clone()
    }
}

/// The wire form of an ended episode.
pub fn episode_end(
    arena: usize,
    f: &Finished<'_>,
    dt: f64,
) -> Result<pb::EpisodeEnd, ServiceError> {
    let m = f.metrics;
    let kind = match m.first_collision {
        None => pb::CollisionKind::Unspecified,
        Some(CollisionKind::Uav) => pb::CollisionKind::Uav,
        Some(CollisionKind::Obstacle) => pb::CollisionKind::Obstacle,
        Some(CollisionKind::Wall) => pb::CollisionKind::Wall,
    };
    let final_observation =
        pb::Tensor::from_f32(vec![f.final_observation.len() as u64], f.final_observation)
            .map_err(|e| ServiceError::Internal(e.to_string()))?;
    Ok(pb::EpisodeEnd {
        arena: arena as u32,
        uav: f.uav as u32,
        terminated: f.end != EpisodeEnd::Truncated,
        truncated: f.end == EpisodeEnd::Truncated,
        final_observation: Some(final_observation),
        metrics: Some(pb::EpisodeMetrics {
            episode_return: m.episode_return,
            length: m.length,
            reached: m.reached,
            collided: m.collided(),
            collision_kind: kind as i32,
            collisions: m.collisions,
            min_separation_m: m.min_separation,
            min_clearance_m: m.min_clearance,
            path_length_m: m.path_length,
            straight_line_m: m.straight_line,
            path_efficiency: m.path_efficiency(),
            energy: m.energy,
            time_to_goal_s: m.time_to_goal(dt),
            interventions: m.interventions,
            intervention_steps: m.intervention_steps,
            min_time_to_collision_s: m.min_time_to_collision,
            mapping: m.mapping.map(mapping_metrics),
        }),
    })
}

fn mapping_metrics(m: MappingMetrics) -> pb::MappingMetrics {
    pb::MappingMetrics {
        exploration_rate: m.exploration_rate,
        team_exploration_rate: m.team_exploration_rate,
        overlap: m.overlap,
        map_accuracy: m.map_accuracy,
    }
}

/// Cell states of `ArenaMaps.cells` (see the proto).
const CELL_UNKNOWN: u8 = 0;
const CELL_FREE: u8 = 1;
const CELL_OCCUPIED: u8 = 2;

/// Every UAV's fused map as `ArenaMaps`: one byte per cell, in the sim's own cell order
/// (x fastest, then y, then z), which is the wire's.
fn arena_maps(maps: &MapState, uavs: usize) -> Result<pb::ArenaMaps, ServiceError> {
    let g = maps.grid();
    let cells = g.cells();
    let mut bytes = Vec::with_capacity(uavs * cells);
    for i in 0..uavs {
        let map = maps.map(i);
        bytes.extend((0..cells).map(|c| match (map.known(c), map.occupied(c)) {
            (false, _) => CELL_UNKNOWN,
            (true, false) => CELL_FREE,
            (true, true) => CELL_OCCUPIED,
        }));
    }
    let [nx, ny, nz] = g.n.map(|k| k as u64);
    let internal = |e: uav_env_proto::TensorError| ServiceError::Internal(e.to_string());
    Ok(pb::ArenaMaps {
        cell_size_m: g.cell,
        origin_m: Some(pb::Vec3::new(0.0, 0.0, g.z0)),
        cells: Some(
            pb::Tensor::from_slice(vec![uavs as u64, nz, ny, nx], &bytes).map_err(internal)?,
        ),
        truth: Some(pb::Tensor::from_bool(vec![nz, ny, nx], maps.truth()).map_err(internal)?),
    })
}

fn obstacle(ob: &uav_sim::obstacle::Obstacle) -> pb::Obstacle {
    let shape = match ob.shape {
        Shape::Box { half } => pb::obstacle::Shape::Box(pb::BoxShape {
            half_extents_m: Some(vec3(half)),
        }),
        Shape::Cylinder {
            radius,
            half_height,
        } => pb::obstacle::Shape::Cylinder(pb::CylinderShape {
            radius_m: radius,
            half_height_m: half_height,
        }),
        Shape::Sphere { radius } => {
            pb::obstacle::Shape::Sphere(pb::SphereShape { radius_m: radius })
        }
    };
    pb::Obstacle {
        shape: Some(shape),
        position: Some(vec3(ob.center)),
        velocity: Some(vec3(ob.velocity())),
        moving: ob.is_moving(),
    }
}

/// What GetArenaState returns for one arena.
pub fn arena_state(
    index: usize,
    arena: &Arena,
    trails: bool,
    max_trail_points: usize,
    step_index: u64,
) -> Result<pb::GetArenaStateResponse, ServiceError> {
    let t = arena.template();
    let max_range = t.cfg.lidar.max_range;
    let n = arena.positions().len();
    let uavs = (0..n)
        .map(|i| pb::UavState {
            position: Some(vec3(arena.positions()[i])),
            velocity: Some(vec3(arena.velocities()[i])),
            target: Some(vec3(arena.targets()[i])),
            active: arena.present()[i],
            radius_m: t.cfg.uav.radius,
            safety_override: arena.safety_flags()[i],
        })
        .collect();
    let lidar = (0..n)
        .map(|i| {
            let p = arena.positions()[i];
            let ranges = arena.ranges(i);
            pb::LidarScan {
                hits: ranges
                    .iter()
                    .zip(&t.rays.dirs)
                    .map(|(r, d)| vec3(p + *d * *r))
                    .collect(),
                ranges: ranges.iter().map(|r| *r as f32).collect(),
                hit: ranges.iter().map(|r| *r < max_range).collect(),
            }
        })
        .collect();
    let trails = if trails {
        (0..n)
            .map(|i| {
                let all: Vec<Vec3> = arena.trail(i).collect();
                let keep = if max_trail_points == 0 {
                    all.len()
                } else {
                    max_trail_points.min(all.len())
                };
                pb::Trail {
                    points: all[all.len() - keep..].iter().map(|p| vec3(*p)).collect(),
                }
            })
            .collect()
    } else {
        Vec::new()
    };
    let maps = arena.mapping().map(|m| arena_maps(m, n)).transpose()?;
    Ok(pb::GetArenaStateResponse {
        arena: index as u32,
        world_size_m: Some(vec3(t.size)),
        uavs,
        obstacles: arena.obstacles().iter().map(obstacle).collect(),
        lidar,
        trails,
        episode_step: arena.episode_step() as u64,
        step_index,
        arena_done: arena.awaiting_reset(),
        maps,
    })
}

/// What GetServerInfo answers on a server of `c`.
pub fn server_info(c: &ServerConfig) -> pb::GetServerInfoResponse {
    pb::GetServerInfoResponse {
        server_version: env!("CARGO_PKG_VERSION").to_string(),
        protocol_version: uav_env_proto::PROTOCOL_VERSION.to_string(),
        protocol_minor: uav_env_proto::PROTOCOL_MINOR,
        limits: Some(pb::ServerLimits {
            max_sessions: wire_limit(c.max_sessions),
            max_arenas_per_session: wire_limit(c.max_arenas_per_session),
            max_uavs_per_arena: c.max_uavs_per_arena as u32,
            max_lidar_rays: c.max_lidar_rays as u32,
            max_obstacles: c.max_obstacles as u32,
            max_message_bytes: wire_limit(c.max_message_bytes),
            session_idle_timeout_s: c.session_idle_timeout.as_secs(),
        }),
        capabilities: [
            uav_env_proto::capabilities::STEP_STREAM,
            uav_env_proto::capabilities::LIDAR_3D,
            uav_env_proto::capabilities::MOVING_OBSTACLES,
            uav_env_proto::capabilities::AGENT_VIEW,
            uav_env_proto::capabilities::SHARED_MEMORY,
            uav_env_proto::capabilities::SAFETY_SHIELD,
            uav_env_proto::capabilities::LIDAR_FAULTS,
            uav_env_proto::capabilities::MAPPING,
            uav_env_proto::capabilities::GLOBAL_STATE,
            uav_env_proto::capabilities::EXACTLY_ONCE_STEPS,
        ]
        .map(str::to_string)
        .to_vec(),
        presets: scenario::PRESETS
            .iter()
            .map(|p| pb::PresetInfo {
                name: p.name.to_string(),
                description: p.description.to_string(),
            })
            .collect(),
    }
}

/// A limit as `ServerLimits` reports it: 0 for none (`usize::MAX`, or more than the field holds).
fn wire_limit<T: TryFrom<usize> + Default>(limit: usize) -> T {
    if limit == usize::MAX {
        return T::default();
    }
    T::try_from(limit).unwrap_or_default()
}
