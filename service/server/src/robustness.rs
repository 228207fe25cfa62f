//! Drives a session with arbitrary requests, as a buggy or hostile client would, and checks
//! that every failure is a precise client error (never INTERNAL, never a panic). The cargo-fuzz
//! target (`fuzz/`) and the proptest suite (`tests/random_requests.rs`) share it.

use arbitrary::{Arbitrary, Unstructured};
use prost::Message;
use serde_json::{Map, Value};
use uav_env_proto::v1 as pb;

use crate::config::ServerConfig;
use crate::convert;
use crate::error::ServiceError;
use crate::session;

/// Config paths the generator writes values to (valid and invalid values alike).
const FIELDS: &[&str] = &[
    "uav.count",
    "uav.radius",
    "uav.speed",
    "uav.max_accel",
    "uav.altitude",
    "dt",
    "max_steps",
    "world.size",
    "lidar.pattern.rays",
    "lidar.pattern.type",
    "lidar.pattern.rows",
    "lidar.pattern.cols",
    "lidar.pattern.vfov_deg",
    "lidar.max_range",
    "lidar.noise_std",
    "lidar.dropout",
    "lidar.bias",
    "collision.d_limit",
    "collision.ends_episode",
    "goal_radius",
    "observation.neighbors",
    "observation.history",
    "observation.range_rate",
    "observation.global_state",
    "obstacles.random.static_count",
    "obstacles.random.moving_count",
    "obstacles.random.size",
    "obstacles.random.height",
    "obstacles.random.speed",
    "obstacles.random.clearance",
    "layout.type",
    "layout.radius",
    "layout.jitter",
    "layout.min_spacing",
    "reward.preset",
    "reward.reach_reward",
    "reward.proximity_radius",
    "action",
    "name",
];

const PRESETS: &[&str] = &[
    "paper-crossing",
    "dense-static",
    "dynamic",
    "swarm-16",
    "city-3d",
    "open",
    "",
    "nope",
];

/// A JSON value the generator can put at a config path.
#[derive(Debug, Arbitrary)]
pub enum JsonValue {
    /// A number (NaN and infinities become strings JSON can carry).
    Float(f64),
    /// An integer.
    Int(i64),
    /// A small non-negative integer, the most likely to be valid.
    Small(u8),
    /// A boolean.
    Bool(bool),
    /// A string.
    Text(String),
    /// An array of numbers.
    Array(Vec<f64>),
    /// null.
    Null,
}

impl JsonValue {
    fn to_json(&self) -> Value {
        let num = |f: f64| {
            serde_json::Number::from_f64(f)
                .map(Value::Number)
                .unwrap_or_else(|| Value::String(f.to_string()))
        };
        match self {
            Self::Float(f) => num(*f),
            Self::Int(i) => Value::from(*i),
            Self::Small(s) => Value::from(*s),
            Self::Bool(b) => Value::Bool(*b),
            Self::Text(t) => Value::String(t.clone()),
            Self::Array(v) => Value::Array(v.iter().take(8).map(|f| num(*f)).collect()),
            Self::Null => Value::Null,
        }
    }
}

/// One call on the session.
#[derive(Debug, Arbitrary)]
pub enum Op {
    /// A Step with an arbitrary tensor.
    RawStep {
        /// dtype enum value.
        dtype: i8,
        /// Shape.
        shape: Vec<u8>,
        /// Payload.
        data: Vec<u8>,
    },
    /// Several Steps with a correctly shaped float32 tensor of these values, cycled.
    Steps {
        /// 1 + this % 32 steps.
        count: u8,
        /// Action values (NaN and infinities included).
        values: Vec<f32>,
    },
    /// A Reset.
    Reset {
        /// Arena mask.
        mask: Vec<bool>,
        /// Per-arena seeds.
        seeds: Vec<(u8, u64)>,
    },
    /// MapSharedMemory (when `map`), then a Step through shared memory, with or without a
    /// tensor in the message too (only the former is valid, after a map).
    SharedStep {
        /// Map (or remap) the session's file first.
        map: bool,
        /// Also put a zero tensor in the message.
        with_actions: bool,
    },
    /// GetArenaState.
    State {
        /// Arena index.
        arena: u8,
        /// Trails.
        trails: bool,
        /// Trail points.
        points: u8,
    },
}

/// A whole fuzz case: raw protobuf bytes, a CreateSession request, then calls.
#[derive(Debug, Arbitrary)]
pub struct Case {
    /// Decoded as every request type.
    pub raw: Vec<u8>,
    /// Preset index.
    pub preset: u8,
    /// Config overrides: (field index, value).
    pub overrides: Vec<(u8, JsonValue)>,
    /// Replaces the generated config JSON when set.
    pub raw_json: Option<String>,
    /// Arenas.
    pub num_arenas: u8,
    /// Seed.
    pub seed: u64,
    /// Autoreset enum value.
    pub autoreset: i8,
    /// Done-mode enum value.
    pub done_mode: i8,
    /// Calls.
    pub ops: Vec<Op>,
}

/// Limits small enough that one case runs in milliseconds.
pub fn fuzz_limits() -> ServerConfig {
    ServerConfig {
        max_arenas_per_session: 8,
        max_uavs_per_arena: 32,
        max_lidar_rays: 512,
        max_obstacles: 64,
        max_message_bytes: 8 << 20,
        max_session_bytes: 256 << 20,
        ..ServerConfig::default()
    }
}

fn set_path(root: &mut Map<String, Value>, path: &str, v: Value) {
    let mut parts = path.split('.').peekable();
    let mut node = root;
    while let Some(p) = parts.next() {
        if parts.peek().is_none() {
            node.insert(p.to_string(), v);
            return;
        }
        let child = node
            .entry(p.to_string())
            .or_insert_with(|| Value::Object(Map::new()));
        if !child.is_object() {
            *child = Value::Object(Map::new());
        }
        match child.as_object_mut() {
            Some(m) => node = m,
            None => return,
        }
    }
}

fn client_error(e: &ServiceError) -> Result<(), String> {
    match e {
        ServiceError::Internal(detail) => Err(format!("INTERNAL from a client request: {detail}")),
        _ if e.to_string().is_empty() => Err("an error without a message".into()),
        _ => Ok(()),
    }
}

/// Builds the case from unstructured bytes (for proptest).
pub fn case_from_bytes(bytes: &[u8]) -> Option<Case> {
    Case::arbitrary(&mut Unstructured::new(bytes)).ok()
}

/// How far a case got.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct Outcome {
    /// The session was created.
    pub created: bool,
    /// Calls that succeeded after creation.
    pub ok_calls: usize,
}

/// Runs a case. `Err` names a robustness bug: an INTERNAL error or an empty message. A panic
/// is a bug too, and fails the fuzzer or the test by itself.
pub fn run(case: &Case, limits: &ServerConfig) -> Result<Outcome, String> {
    let _ = pb::StepRequest::decode(case.raw.as_slice());
    let _ = pb::CreateSessionRequest::decode(case.raw.as_slice());
    let _ = pb::ResetRequest::decode(case.raw.as_slice());
    let _ = pb::GetArenaStateRequest::decode(case.raw.as_slice());

    let req = create_request(case);
    let budget = crate::budget::MemoryBudget::new(limits.memory_budget);
    let mut state = match crate::admission::create(limits, &budget, &req) {
        Ok((state, spec, _)) => {
            if spec.obs_low.len() != spec.obs_dim as usize {
                return Err("spec bounds disagree with obs_dim".into());
            }
            state
        }
        Err(e) => return client_error(&e).map(|()| Outcome::default()),
    };
    let mut outcome = Outcome {
        created: true,
        ok_calls: 0,
    };
    // Most clients reset first; the ops may reset again, or step an ended arena.
    if let Err(e) = state.reset(&pb::ResetRequest::default()) {
        return client_error(&e).map(|()| outcome);
    }
    outcome.ok_calls += 1;
    for op in case.ops.iter().take(24) {
        match apply(op, &mut state, &mut outcome)? {
            Ok(()) => outcome.ok_calls += 1,
            Err(e) => client_error(&e)?,
        }
    }
    Ok(outcome)
}

/// The case's CreateSession: its overrides as config JSON (or its raw JSON), mostly valid
/// counts and modes, sometimes zero or out of range.
fn create_request(case: &Case) -> pb::CreateSessionRequest {
    let config_json = match &case.raw_json {
        Some(j) => j.clone(),
        None => {
            let mut root = Map::new();
            for (field, v) in case.overrides.iter().take(12) {
                set_path(
                    &mut root,
                    FIELDS[*field as usize % FIELDS.len()],
                    v.to_json(),
                );
            }
            if root.is_empty() {
                String::new()
            } else {
                Value::Object(root).to_string()
            }
        }
    };
    pb::CreateSessionRequest {
        preset: PRESETS[case.preset as usize % PRESETS.len()].to_string(),
        config_json,
        num_arenas: if case.num_arenas == 255 {
            0
        } else {
            1 + u32::from(case.num_arenas % 9)
        },
        seed: case.seed,
        autoreset_mode: [1, 2, 3, 1, 2, 3, 0, 4][case.autoreset as u8 as usize % 8],
        agent_done_mode: [1, 2, 1, 2, 0, 3][case.done_mode as u8 as usize % 6],
        agent_barrier: None,
    }
}

/// Applies one op to the session: the inner result is the service's answer, the outer `Err`
/// a robustness bug found on the way.
fn apply(
    op: &Op,
    state: &mut session::SessionState,
    outcome: &mut Outcome,
) -> Result<Result<(), ServiceError>, String> {
    Ok(match op {
        Op::RawStep { dtype, shape, data } => {
            let t = pb::Tensor {
                dtype: i32::from(*dtype),
                shape: shape.iter().take(6).map(|d| u64::from(*d)).collect(),
                data: data.clone(),
            };
            state
                .step(&session::StepInput::Message(Some(t)))
                .map(|_| ())
        }
        Op::Steps { count, values } => return steps(state, *count, values, outcome),
        Op::Reset { mask, seeds } => {
            let req = pb::ResetRequest {
                session_id: String::new(),
                arena_mask: mask.iter().take(12).copied().collect(),
                seeds: seeds
                    .iter()
                    .take(12)
                    .map(|(arena, seed)| pb::ArenaSeed {
                        arena: u32::from(*arena % 12),
                        seed: *seed,
                    })
                    .collect(),
            };
            state.reset(&req).map(|_| ())
        }
        Op::SharedStep { map, with_actions } => shared_step(state, *map, *with_actions),
        Op::State {
            arena,
            trails,
            points,
        } => {
            if let Some(ar) = state.batch().arena(usize::from(*arena)) {
                let s =
                    convert::arena_state(usize::from(*arena), ar, *trails, usize::from(*points), 0)
                        .map_err(|e| format!("arena state: {e}"))?;
                if s.uavs.len() != state.batch().template().uavs() {
                    return Err("arena state has the wrong UAV count".into());
                }
            }
            Ok(())
        }
    })
}

/// Up to 32 steps of well-shaped actions cycling through `values` (0.5 when empty), stopping
/// at the first refusal; each accepted step counts in `outcome`.
fn steps(
    state: &mut session::SessionState,
    count: u8,
    values: &[f32],
    outcome: &mut Outcome,
) -> Result<Result<(), ServiceError>, String> {
    let (a, u, ad) = {
        let t = state.batch().template();
        (state.batch().num_arenas(), t.uavs(), t.act_dim())
    };
    let n = a * u * ad;
    let mut r = Ok(());
    for step in 0..=usize::from(count % 32) {
        let v: Vec<f32> = if values.is_empty() {
            vec![0.5; n]
        } else {
            (0..n).map(|k| values[(k + step) % values.len()]).collect()
        };
        let t = pb::Tensor::from_f32(vec![a as u64, u as u64, ad as u64], &v)
            .map_err(|e| format!("tensor: {e}"))?;
        r = state
            .step(&session::StepInput::Message(Some(t)))
            .map(|_| ());
        if r.is_err() {
            break;
        }
        outcome.ok_calls += 1;
    }
    Ok(r)
}

/// A shared-memory step (after mapping the file when `map`), which must answer without
/// tensors.
fn shared_step(
    state: &mut session::SessionState,
    map: bool,
    stray_actions: bool,
) -> Result<(), ServiceError> {
    let mapped = if map {
        state.map_shared_memory().map(|_| ())
    } else {
        Ok(())
    };
    mapped.and_then(|()| {
        let input = session::StepInput::SharedMemory {
            token: None,
            stray_actions,
        };
        state.step(&input).and_then(|r| {
            if r.shared_memory && r.observations.is_none() {
                Ok(())
            } else {
                Err(ServiceError::Internal(
                    "a shared-memory step answered with tensors".into(),
                ))
            }
        })
    })
}
