//! The memory budget's estimate against the allocator: a `#[global_allocator]` that counts live
//! bytes (exact, and immune to glibc's arena noise) measures what sessions of every preset and
//! of heavy configurations hold at their peak (create, reset, steps whose episodes all end,
//! each response encoded as tonic would, a second reset) and the estimate that the server
//! charges before allocating must be an upper bound within +20 % of it.
//!
//! One test, run alone in its own binary: the counter is global, so nothing else may allocate
//! beside it. `cargo test -p uav-env-server --test memory_estimate -- --nocapture` prints the
//! table (BENCHMARKS.md, Reliability).

use std::alloc::{GlobalAlloc, Layout, System};
use std::sync::atomic::{AtomicI64, Ordering};

use prost::Message;
use uav_env_proto::v1 as pb;
use uav_env_server::budget::MemoryBudget;
use uav_env_server::registry::SessionRegistry;
use uav_env_server::{ServerConfig, ServiceError};
use uav_env_server::{admission, session};
use uav_sim::footprint::ALLOCATION_OVERHEAD;

/// Live bytes as glibc holds them: each allocation's size plus [`ALLOCATION_OVERHEAD`].
static LIVE: AtomicI64 = AtomicI64::new(0);
/// The largest `LIVE` since the last [`reset_peak`].
static PEAK: AtomicI64 = AtomicI64::new(0);

struct Counting;

fn add(delta: i64) {
    let now = LIVE.fetch_add(delta, Ordering::Relaxed) + delta;
    PEAK.fetch_max(now, Ordering::Relaxed);
}

const OVERHEAD: i64 = ALLOCATION_OVERHEAD as i64;

// SAFETY: every call forwards to `System` with the caller's arguments unchanged; the counters
// are plain atomics and allocate nothing.
#[allow(unsafe_code)]
unsafe impl GlobalAlloc for Counting {
    unsafe fn alloc(&self, layout: Layout) -> *mut u8 {
        add(layout.size() as i64 + OVERHEAD);
        // SAFETY: forwarded unchanged.
        unsafe { System.alloc(layout) }
    }
    unsafe fn alloc_zeroed(&self, layout: Layout) -> *mut u8 {
        add(layout.size() as i64 + OVERHEAD);
        // SAFETY: forwarded unchanged.
        unsafe { System.alloc_zeroed(layout) }
    }
    unsafe fn dealloc(&self, ptr: *mut u8, layout: Layout) {
        add(-(layout.size() as i64 + OVERHEAD));
        // SAFETY: forwarded unchanged.
        unsafe { System.dealloc(ptr, layout) }
    }
    unsafe fn realloc(&self, ptr: *mut u8, layout: Layout, new_size: usize) -> *mut u8 {
        add(new_size as i64 - layout.size() as i64);
        // SAFETY: forwarded unchanged.
        unsafe { System.realloc(ptr, layout, new_size) }
    }
}

#[global_allocator]
static ALLOCATOR: Counting = Counting;

fn live() -> i64 {
    LIVE.load(Ordering::Relaxed)
}

fn reset_peak() {
    PEAK.store(live(), Ordering::Relaxed);
}

fn peak() -> i64 {
    PEAK.load(Ordering::Relaxed)
}

/// A fixed obstacle patrolling through 64 waypoints (the most a patrol may have).
fn patrol_obstacle(k: usize) -> serde_json::Value {
    let x = 2.0 + (k % 8) as f64 * 2.0;
    let y = 2.0 + (k / 8 % 8) as f64 * 2.0;
    let waypoints: Vec<[f64; 3]> = (0..64).map(|w| [x + 0.01 * w as f64, y, 5.0]).collect();
    serde_json::json!({
        "shape": {"type": "sphere", "radius": 0.2},
        "center": [x, y, 5.0],
        "motion": {"type": "patrol", "waypoints": waypoints, "speed": 1.0},
    })
}

struct Case {
    label: String,
    preset: &'static str,
    arenas: u32,
    overrides: serde_json::Value,
}

fn cases() -> Vec<Case> {
    let mut v: Vec<Case> = uav_sim::scenario::PRESETS
        .iter()
        .map(|p| Case {
            label: p.name.to_string(),
            preset: p.name,
            arenas: 64,
            overrides: serde_json::json!({}),
        })
        .collect();
    let patrols: Vec<_> = (0..64).map(patrol_obstacle).collect();
    v.extend([
        Case {
            label: "64 patrols x 64 waypoints".into(),
            preset: "open",
            arenas: 64,
            overrides: serde_json::json!({
                "world": {"size": [20.0, 20.0, 10.0]},
                "obstacles": {"fixed": patrols, "random": {"static_count": 0}},
            }),
        },
        Case {
            label: "1000 static obstacles".into(),
            preset: "dense-static",
            arenas: 8,
            overrides: serde_json::json!({
                "world": {"size": [200.0, 200.0, 10.0]},
                "obstacles": {"random": {"static_count": 1000, "clearance": 0.1}},
            }),
        },
        Case {
            label: "500 moving obstacles".into(),
            preset: "dense-static",
            arenas: 8,
            overrides: serde_json::json!({
                "world": {"size": [200.0, 200.0, 10.0]},
                "obstacles": {"random": {"static_count": 0, "moving_count": 500, "clearance": 0.1}},
            }),
        },
        Case {
            label: "volumetric 64 x 64 rays".into(),
            preset: "city-3d",
            arenas: 16,
            overrides: serde_json::json!({
                "lidar": {"pattern": {"type": "volumetric", "rows": 64, "cols": 64}},
            }),
        },
        Case {
            label: "256 UAVs".into(),
            preset: "dense-static",
            arenas: 2,
            overrides: serde_json::json!({
                "uav": {"count": 256},
                "world": {"size": [100.0, 100.0, 10.0]},
                "obstacles": {"random": {"static_count": 0}},
            }),
        },
    ]);
    v
}

struct Measured {
    estimate: u64,
    peak: i64,
    held: i64,
    charged: u64,
}

/// Creates, resets and steps one session, measuring the allocator.
fn measure(case: &Case) -> Result<Measured, ServiceError> {
    let mut overrides = case.overrides.clone();
    // Every episode ends at step 2 (truncated): the largest Step response.
    overrides["max_steps"] = 2.into();
    let config = ServerConfig {
        max_session_bytes: usize::MAX,
        max_message_bytes: usize::MAX,
        max_step_work: 0,
        ..ServerConfig::default()
    };
    let req = pb::CreateSessionRequest {
        preset: case.preset.into(),
        config_json: overrides.to_string(),
        num_arenas: case.arenas,
        seed: 3,
        autoreset_mode: pb::AutoresetMode::SameStep as i32,
        agent_done_mode: pb::AgentDoneMode::Wait as i32,
        agent_barrier: None,
    };
    let budget = MemoryBudget::new(0);
    let registry = SessionRegistry::new(4);
    let before = live();
    reset_peak();
    let (state, spec, preset) = admission::create(&config, &budget, &req)?;
    let charged = budget.used();
    let after_create = live() - before;
    let id = session::new_session_id()?;
    let entry = registry.insert(session::new_info(id.clone(), preset, spec.clone()), state)?;
    let (a, u, d) = (
        u64::from(spec.num_arenas),
        u64::from(spec.uavs_per_arena),
        u64::from(spec.act_dim),
    );
    let actions = pb::Tensor::from_f32(vec![a, u, d], &vec![0.5; (a * u * d) as usize])
        .map_err(|e| ServiceError::Internal(e.to_string()))?;
    let actions = session::StepInput::Message(Some(actions));
    {
        let mut state = entry.state.blocking_lock();
        for _ in 0..2 {
            // A response is encoded, then dropped, before the next call runs.
            let reset = state.reset(&pb::ResetRequest::default())?;
            let encoded = reset.encode_to_vec();
            drop((reset, encoded));
            if std::env::var_os("MEMORY_ESTIMATE_DEBUG").is_some() {
                eprintln!(
                    "{}: after create {after_create}, after reset {} (peak {})",
                    case.label,
                    live() - before,
                    peak() - before
                );
            }
            for _ in 0..3 {
                let response = state.step(&actions)?;
                let encoded = response.encode_to_vec();
                drop((response, encoded));
            }
        }
    }
    drop(actions);
    let held = live() - before;
    let peak = peak() - before;
    drop(entry);
    registry.close(&id)?;
    let estimate = admission::session_memory_bytes(
        // Parsed from the request's text, as the server does (floats may round-trip differently).
        &uav_sim::scenario::load(
            Some(case.preset),
            serde_json::from_str(&req.config_json).ok(),
        )?,
        u64::from(case.arenas),
    );
    Ok(Measured {
        estimate,
        peak,
        held,
        charged,
    })
}

#[test]
fn the_estimate_bounds_the_measured_memory_of_every_preset_and_heavy_config() {
    println!(
        "| session | arenas | estimate (MiB) | measured peak (MiB) | held after steps (MiB) | estimate / peak |"
    );
    println!("|---|---:|---:|---:|---:|---:|");
    let mut failures = Vec::new();
    for case in cases() {
        let m = match measure(&case) {
            Ok(m) => m,
            Err(e) => panic!("{}: {e}", case.label),
        };
        let ratio = m.estimate as f64 / m.peak as f64;
        let mib = |b: f64| b / f64::from(1 << 20);
        println!(
            "| {} | {} | {:.2} | {:.2} | {:.2} | {ratio:.3} |",
            case.label,
            case.arenas,
            mib(m.estimate as f64),
            mib(m.peak as f64),
            mib(m.held as f64),
        );
        if m.charged != m.estimate {
            failures.push(format!(
                "{}: charged {} bytes, estimate {}",
                case.label, m.charged, m.estimate
            ));
        }
        if !(1.0..=1.2).contains(&ratio) {
            failures.push(format!(
                "{}: estimate {} bytes is {ratio:.3} x the measured peak {} (must be 1.0 to 1.2)",
                case.label, m.estimate, m.peak
            ));
        }
    }
    // The shared-memory file is charged at its exact size, and given back with the session.
    let budget = MemoryBudget::new(0);
    let config = ServerConfig::default();
    let req = pb::CreateSessionRequest {
        preset: "paper-crossing".into(),
        num_arenas: 16,
        autoreset_mode: pb::AutoresetMode::SameStep as i32,
        agent_done_mode: pb::AgentDoneMode::Wait as i32,
        ..Default::default()
    };
    let (mut state, _, _) = admission::create(&config, &budget, &req).expect("create");
    let session_bytes = budget.used();
    let (response, _stop) = state.map_shared_memory().expect("map");
    let file = std::fs::metadata(&response.path).expect("file").len();
    assert_eq!(budget.used() - session_bytes, file);
    assert_eq!(response.size_bytes, file);
    let (again, _stop) = state.map_shared_memory().expect("remap");
    assert_eq!(
        budget.used() - session_bytes,
        again.size_bytes,
        "the old file's charge is given back"
    );
    drop(state);
    assert_eq!(budget.used(), 0);
    assert!(failures.is_empty(), "{}", failures.join("\n"));
}
