//! Calibrates `uav_sim::footprint::step_work`: times steps of several scenarios on one thread and
//! prints their modelled work, their time, and the time per work unit (the model is meant to
//! be an upper bound: `ns/unit` at most `1e6 / STEP_WORK_PER_MS`).
//!
//! ```text
//! cargo run --release -p uav-sim --example step_cost
//! ```

use std::time::Instant;

use uav_sim::footprint::{STEP_WORK_PER_MS, step_work};
use uav_sim::{ArenaBatch, AutoresetMode, BatchOptions, DoneMode, StepBuffers, scenario};

/// Work of the batches timed: enough for ~10–100 ms steps without taking long.
const TARGET_WORK: u64 = 40_000_000;

/// The scenarios timed: (label, preset, JSON overrides).
const CASES: &[(&str, &str, &str)] = &[
    ("paper-crossing", "paper-crossing", "{}"),
    ("dense-static", "dense-static", "{}"),
    ("dynamic", "dynamic", "{}"),
    ("swarm-16", "swarm-16", "{}"),
    ("city-3d", "city-3d", "{}"),
    ("open", "open", "{}"),
    (
        "planar 1024 rays",
        "paper-crossing",
        r#"{"lidar": {"pattern": {"type": "planar", "rays": 1024}}}"#,
    ),
    (
        "random 64 UAVs",
        "dense-static",
        r#"{"uav": {"count": 64}, "world": {"size": [60.0, 60.0, 10.0]}}"#,
    ),
    (
        "random 256 UAVs",
        "dense-static",
        r#"{"uav": {"count": 256}, "world": {"size": [100.0, 100.0, 10.0]}, "obstacles": {"random": {"static_count": 0}}}"#,
    ),
    (
        "planar 256 static",
        "dense-static",
        r#"{"obstacles": {"random": {"static_count": 256}}}"#,
    ),
    (
        "city 64x64 rays",
        "city-3d",
        r#"{"lidar": {"pattern": {"type": "volumetric", "rows": 64, "cols": 64}}}"#,
    ),
    (
        "city 256 static",
        "city-3d",
        r#"{"obstacles": {"random": {"static_count": 256}}}"#,
    ),
    (
        "city 64 moving",
        "city-3d",
        r#"{"obstacles": {"random": {"moving_count": 64}}}"#,
    ),
    ("city 32 UAVs", "city-3d", r#"{"uav": {"count": 32}}"#),
    (
        "city 1024 static 16 UAVs",
        "city-3d",
        r#"{"uav": {"count": 16}, "obstacles": {"random": {"static_count": 1000}}}"#,
    ),
];

fn main() {
    println!(
        "| scenario | arena work (units) | arenas | step, 1 thread (ms) | ns / unit | modelled ms |"
    );
    println!("|---|---:|---:|---:|---:|---:|");
    let pool = rayon::ThreadPoolBuilder::new()
        .num_threads(1)
        .build()
        .expect("pool");
    let mut worst: f64 = 0.0;
    for &(label, preset, json) in CASES {
        let overrides = serde_json::from_str(json).expect("json");
        let cfg = match scenario::load(Some(preset), Some(overrides)) {
            Ok(c) => c,
            Err(e) => {
                println!("| {label} | (invalid: {e}) | | | | |");
                continue;
            }
        };
        let work = step_work(&cfg);
        let arenas = (TARGET_WORK / work).clamp(1, 4096) as usize;
        let ms = pool.install(|| median_step_ms(cfg, arenas));
        let total = work * arenas as u64;
        let ns_per_unit = ms * 1e6 / total as f64;
        worst = worst.max(ns_per_unit);
        println!(
            "| {label} | {work} | {arenas} | {ms:.1} | {ns_per_unit:.3} | {:.1} |",
            total as f64 / STEP_WORK_PER_MS as f64
        );
    }
    println!(
        "\nworst ns per unit: {worst:.3} (the model assumes {:.3})",
        1e6 / STEP_WORK_PER_MS as f64
    );
}

/// The median time of ten steps (after two warm-up steps) of `arenas` arenas of `cfg`, on the
/// calling thread's pool, stepping fixed pseudo-random actions.
fn median_step_ms(cfg: uav_sim::ScenarioConfig, arenas: usize) -> f64 {
    let mut batch = ArenaBatch::new(
        cfg,
        BatchOptions {
            num_arenas: arenas,
            seed: 7,
            done_mode: DoneMode::Respawn,
            autoreset: AutoresetMode::SameStep,
        },
    )
    .expect("batch");
    let mut out = StepBuffers::new(&batch);
    let t = batch.template();
    let n = arenas * t.uavs() * t.act_dim();
    let mut x: u64 = 0x9E37_79B9_7F4A_7C15;
    let actions: Vec<f32> = (0..n)
        .map(|_| {
            x ^= x << 13;
            x ^= x >> 7;
            x ^= x << 17;
            (x >> 40) as f32 / (1u64 << 24) as f32 * 2.0 - 1.0
        })
        .collect();
    let mut times = Vec::new();
    batch
        .reset(None, &[], &mut out.obs, &mut out.active)
        .expect("reset");
    for k in 0..12 {
        let t0 = Instant::now();
        batch.step(&actions, out.outputs()).expect("step");
        if k >= 2 {
            times.push(t0.elapsed().as_secs_f64() * 1e3);
        }
    }
    times.sort_by(f64::total_cmp);
    times[times.len() / 2]
}
