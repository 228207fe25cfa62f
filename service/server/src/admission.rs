//! Admitting a CreateSession: the request validated against the server's limits, the
//! session's memory and step work estimated and checked against its budgets *before* anything
//! is allocated, then the session's state built.

use std::sync::Arc;

use uav_env_proto::v1 as pb;
use uav_sim::{BatchOptions, ScenarioConfig, footprint, scenario};

use crate::budget::MemoryBudget;
use crate::config::ServerConfig;
use crate::error::ServiceError;
use crate::response_size::{self, ArenaStateBytes, Dims};
use crate::session::SessionState;

/// Bytes a session of `arenas` arenas of `cfg` holds at most, besides a shared-memory file
/// (charged on its own by MapSharedMemory): the batch
/// ([`uav_sim::footprint::batch_memory_bytes`]), the step output and action buffers, an agent
/// round's action buffer, and one Step response in flight at its largest (every tensor and
/// every UAV's episode ending on that step, as all do at `max_steps`), counted twice for the
/// message and its encoding. Checked against the allocator in `tests/memory_estimate.rs`.
pub fn session_memory_bytes(cfg: &ScenarioConfig, arenas: u64) -> u64 {
    let u = u64::from(cfg.uav.count);
    let od = uav_sim::ObsLayout::new(cfg).dim as u64;
    let ad = cfg.action.dims() as u64;
    let slots = arenas.saturating_mul(u);
    let per_slot_outputs = 4 * od + 4 + 4; // observation, reward, four flags
    let outputs = slots * per_slot_outputs + arenas + 7 * footprint::ALLOCATION_OVERHEAD;
    let actions = slots * ad * 4;
    // Session, agent round, response: one actions tensor each at most.
    let action_buffers = 2 * actions + u;
    // The Step response at its largest (the global states included), the request's actions
    // tensor, and the session's buffer of global states ([A, S] floats, none when off).
    let sd = uav_sim::StateShape::new(cfg).dim() as u64;
    let states = arenas.saturating_mul(sd * 4);
    let response = response_size::step_bytes(&response_size::Dims::of(cfg, arenas)) + actions;
    // The spec, twice (the session's and CreateSession's response): the scenario as JSON, the
    // observation bounds and the global state's layout (a name and two bounds per element at
    // most).
    let spec = 2 * (json_len(cfg) + 2 * 4 * od + 4096 + sd * (2 * 4 + 64));
    // The info, the agent hub, the registry's entry and the doorbell: a few KiB.
    let bookkeeping = 16 << 10;
    let bytes = footprint::batch_memory_bytes(cfg, arenas)
        .saturating_add(outputs + action_buffers + states)
        .saturating_add(2 * response)
        .saturating_add(spec + bookkeeping);
    // What no term models (the libraries' scratch: parry's queries, rayon's deques): 3 %.
    bytes.saturating_add(bytes / 32)
}

/// The length of `cfg` as JSON, counted without building the string.
fn json_len(cfg: &ScenarioConfig) -> u64 {
    struct Count(u64);
    impl std::io::Write for Count {
        fn write(&mut self, buf: &[u8]) -> std::io::Result<usize> {
            self.0 += buf.len() as u64;
            Ok(buf.len())
        }
        fn flush(&mut self) -> std::io::Result<()> {
            Ok(())
        }
    }
    let mut count = Count(0);
    // Serializing a validated config cannot fail; were it to, the spec would carry "" instead.
    let _ = serde_json::to_writer(&mut count, cfg);
    count.0
}

/// Validates a CreateSession request against the server's limits and builds the session's
/// state, its spec and the name of its preset. Everything a client sends is checked here,
/// and the session's estimated bytes are charged against `budget` before it is allocated.
pub fn create(
    c: &ServerConfig,
    budget: &Arc<MemoryBudget>,
    req: &pb::CreateSessionRequest,
) -> Result<(SessionState, pb::EnvSpec, String), ServiceError> {
    let autoreset = crate::convert::autoreset(req.autoreset_mode)?;
    let done_mode = crate::convert::done_mode(req.agent_done_mode)?;
    let arenas = req.num_arenas as usize;
    check_arena_count(c, arenas)?;
    let (cfg, preset) = load_scenario(req)?;
    check_scenario_limits(c, &cfg)?;
    // Refuse what would not fit before allocating anything.
    let memory = check_session_cost(c, &cfg, arenas)?;
    // Charged before anything is allocated; the charge lives in the state it pays for.
    let charge = budget.charge(memory, "this session")?;
    let state = SessionState::new(
        cfg,
        BatchOptions {
            num_arenas: arenas,
            seed: req.seed,
            done_mode,
            autoreset,
        },
        charge,
    )?
    .paced(c.step_quantum);
    let t = state.batch().template();
    let spec = crate::convert::env_spec(t, arenas, req.seed, preset);
    Ok((state, spec, preset.to_string()))
}

/// At least one arena, and no more than the server allows per session.
fn check_arena_count(c: &ServerConfig, arenas: usize) -> Result<(), ServiceError> {
    if arenas == 0 {
        return Err(ServiceError::invalid("num_arenas", "must be >= 1, got 0"));
    }
    if arenas > c.max_arenas_per_session {
        return Err(ServiceError::ResourceExhausted(format!(
            "num_arenas = {arenas} exceeds this server's max_arenas_per_session = {}",
            c.max_arenas_per_session
        )));
    }
    Ok(())
}

/// The request's preset (`paper-crossing` when empty) with its JSON overrides, validated; and
/// the preset's name.
fn load_scenario(req: &pb::CreateSessionRequest) -> Result<(ScenarioConfig, &str), ServiceError> {
    let overrides =
        if req.config_json.trim().is_empty() {
            None
        } else {
            Some(serde_json::from_str(&req.config_json).map_err(|e| {
                ServiceError::invalid("config_json", format!("is not valid JSON: {e}"))
            })?)
        };
    let preset = if req.preset.is_empty() {
        "paper-crossing"
    } else {
        &req.preset
    };
    Ok((scenario::load(Some(preset), overrides)?, preset))
}

/// UAVs, rays and obstacles within the server's limits, each refusal naming its config path.
fn check_scenario_limits(c: &ServerConfig, cfg: &ScenarioConfig) -> Result<(), ServiceError> {
    let limits = [
        (
            "uav.count",
            cfg.uav.count as usize,
            c.max_uavs_per_arena,
            "UAVs per arena",
        ),
        (
            "lidar.pattern",
            cfg.lidar.pattern.num_rays(),
            c.max_lidar_rays,
            "LiDAR rays",
        ),
        (
            "obstacles",
            cfg.obstacles.fixed.len()
                + (cfg.obstacles.random.static_count + cfg.obstacles.random.moving_count) as usize,
            c.max_obstacles,
            "obstacles per arena",
        ),
    ];
    for (path, value, max, what) in limits {
        if value > max {
            return Err(ServiceError::ResourceExhausted(format!(
                "config_json: {path}: {value} {what} exceeds this server's limit of {max}"
            )));
        }
    }
    Ok(())
}

/// A session of `arenas` arenas of `cfg` within the server's message size (every response,
/// [`check_response_sizes`]), session memory and step work; returns its estimated bytes ([`session_memory_bytes`]).
fn check_session_cost(
    c: &ServerConfig,
    cfg: &ScenarioConfig,
    arenas: usize,
) -> Result<u64, ServiceError> {
    check_response_sizes(c, cfg, arenas as u64)?;
    let memory = session_memory_bytes(cfg, arenas as u64);
    if memory > c.max_session_bytes as u64 {
        return Err(ServiceError::ResourceExhausted(format!(
            "this session would hold about {} MiB ({arenas} arenas), over this server's \
             max_session_bytes = {} MiB; use fewer arenas, UAVs, rays or obstacles",
            memory.div_ceil(1 << 20),
            c.max_session_bytes >> 20
        )));
    }
    let per_arena = footprint::step_work(cfg);
    let work = (arenas as u64).saturating_mul(per_arena);
    if c.max_step_work != 0 && work > c.max_step_work {
        return Err(ServiceError::ResourceExhausted(format!(
            "one Step of this session would cost {work} work units ({arenas} arenas x {per_arena}), over \
             this server's --max-step-work = {} (about {} ms of one core); use fewer arenas per \
             session (split them over sessions or servers), or fewer UAVs, LiDAR rays or obstacles",
            c.max_step_work,
            c.max_step_work / footprint::STEP_WORK_PER_MS,
        )));
    }
    Ok(memory)
}

/// Every response a session of `arenas` arenas of `cfg` can send fits `max_message_bytes`
/// (Step and Reset at their largest, GetArenaState with every trail point and map): else
/// RESOURCE_EXHAUSTED, naming the config fields and the request field that drive the size.
fn check_response_sizes(
    c: &ServerConfig,
    cfg: &ScenarioConfig,
    arenas: u64,
) -> Result<(), ServiceError> {
    let limit = c.max_message_bytes as u64;
    let d = Dims::of(cfg, arenas);
    let (uavs, od) = (d.uavs, d.obs_dim);
    // Every response over the limit is named, so one refusal says all that must change.
    let mut over = Vec::new();
    let batched = [
        (
            "Step",
            response_size::step_bytes(&d),
            ", every episode ending at once",
        ),
        ("Reset", response_size::reset_bytes(&d), ""),
    ];
    for (call, bytes, note) in batched {
        if bytes > limit {
            over.push(format!(
                "num_arenas: a {call} response of this session can reach {bytes} bytes ({arenas} \
                 arenas x uav.count {uavs} x obs_dim {od}{note}), over this server's \
                 max_message_bytes = {limit}; use fewer arenas per session"
            ));
            // Reset is never larger than Step: one is enough.
            break;
        }
    }
    let state = response_size::arena_state_bytes(&d);
    if state.total() > limit {
        over.push(arena_state_refusal(cfg, &d, &state, limit));
    }
    if over.is_empty() {
        Ok(())
    } else {
        Err(ServiceError::ResourceExhausted(over.join("; and ")))
    }
}

/// Why GetArenaState of `cfg` cannot fit `limit`: its parts, largest first, each with the config
/// fields that size it; the message begins with the field of the largest.
fn arena_state_refusal(
    cfg: &ScenarioConfig,
    d: &Dims,
    state: &ArenaStateBytes,
    limit: u64,
) -> String {
    let u = d.uavs;
    let mut parts = vec![
        (
            state.lidar,
            "lidar.pattern",
            format!(
                "LiDAR hit points {} bytes (uav.count {u} x lidar.pattern {} rays)",
                state.lidar, d.rays
            ),
            "fewer UAVs or LiDAR rays",
        ),
        (
            state.trails,
            "uav.count",
            format!(
                "trails {} bytes (uav.count {u} x {} points, with include_trails)",
                state.trails,
                response_size::TRAIL_POINTS
            ),
            "fewer UAVs",
        ),
    ];
    if state.maps > 0 {
        parts.push((
            state.maps,
            "mapping.cell_size",
            format!(
                "maps {} bytes (mapping.cell_size {} m: uav.count {u} maps and the true grid, {} cells each)",
                state.maps, cfg.mapping.cell_size, d.map_cells
            ),
            "larger cells",
        ));
    }
    parts.sort_by_key(|p| std::cmp::Reverse(p.0));
    let field = parts[0].1;
    let remedy = parts[0].3;
    let detail: Vec<&str> = parts.iter().map(|p| p.2.as_str()).collect();
    format!(
        "{field}: a GetArenaState response of this session can reach {} bytes, over this server's \
         max_message_bytes = {limit}: {}, other fields {} bytes; use {remedy}",
        state.total(),
        detail.join(", "),
        state.rest,
    )
}
