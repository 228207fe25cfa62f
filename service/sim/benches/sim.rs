//! Simulation throughput on `scenario::benchmark_scenario()` (paper-crossing, 64 planar rays,
//! 4 UAVs, 8 static + 2 moving obstacles).
//!
//! - `planar_lidar`: one 64-ray scan from a UAV of a reset arena, by the planar fast path and by
//!   the general parry path; throughput in rays.
//! - `arena_step`: one arena stepping seeded random actions on one thread; throughput in
//!   arena-steps.
//! - `batch_256`: 256 arenas on 1 and 2 rayon threads; the ratio is the scaling figure.
//! - `safety_step`: one arena on one thread with `safety.mode` `off`, `monitor` and `shield`,
//!   side by side (the same actions): the safety layer's cost per step; under random actions
//!   and (`to_goal_*`) with every UAV flying at its target, a policy-like stream; then both
//!   again with ended UAVs respawning (`respawn_*`), so every mode steps 4 UAVs every step.
//!
//! - `mapping_step`: one arena on one thread with `mapping` off and on (0.25 m cells over the
//!   20 × 20 m floor, share every step, no loss, no latency), side by side (the same actions):
//!   the mapping's cost per step; then sharing every 10 steps and 0.5 m cells, to see what the
//!   cost is made of.
//!
//! `cargo bench -p uav-sim -- --warm-up-time 1 --measurement-time 3`. Figures go to
//! BENCHMARKS.md.

#![allow(missing_docs)]

use std::hint::black_box;
use std::time::Instant;

use criterion::{Criterion, Throughput, criterion_group, criterion_main};
use rand::{RngExt, SeedableRng};
use rand_chacha::ChaCha8Rng;
use uav_sim::geometry::Section;
use uav_sim::lidar::scan_planar;
use uav_sim::{ArenaBatch, AutoresetMode, BatchOptions, DoneMode, StepBuffers, scenario};

/// Seeded uniform actions in [-1, 1] for `steps` batch steps.
fn random_actions(len: usize, steps: usize, seed: u64) -> Vec<Vec<f32>> {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    (0..steps)
        .map(|_| (0..len).map(|_| rng.random_range(-1.0..1.0)).collect())
        .collect()
}

fn batch(num_arenas: usize) -> ArenaBatch {
    batch_of(scenario::benchmark_scenario(), num_arenas, DoneMode::Wait)
}

fn batch_of(cfg: uav_sim::ScenarioConfig, num_arenas: usize, done_mode: DoneMode) -> ArenaBatch {
    ArenaBatch::new(
        cfg,
        BatchOptions {
            num_arenas,
            seed: 7,
            done_mode,
            autoreset: AutoresetMode::SameStep,
        },
    )
    .expect("the benchmark scenario is valid")
}

fn planar_lidar(c: &mut Criterion) {
    let mut b = batch(1);
    let mut out = StepBuffers::new(&b);
    b.reset(None, &[], &mut out.obs, &mut out.active)
        .expect("reset");
    let arena = b.arena(0).expect("one arena");
    let t = b.template().clone();
    let scene = arena.scene();
    let origins = arena.positions().to_vec();
    let sections: Vec<Vec<Section>> = (0..origins.len())
        .map(|i| {
            let mut s = Vec::new();
            scene.sections(origins[i].z, i, &mut s);
            s
        })
        .collect();
    let (dirs, size, max_range) = (&t.rays.dirs, t.size, t.cfg.lidar.max_range);
    let mut ranges = vec![0.0; dirs.len()];

    let mut g = c.benchmark_group("planar_lidar");
    g.throughput(Throughput::Elements(dirs.len() as u64));
    let mut k = 0;
    g.bench_function("fast_path_64", |bench| {
        bench.iter(|| {
            k = (k + 1) % origins.len();
            scan_planar(
                dirs,
                size,
                black_box(origins[k]),
                &sections[k],
                max_range,
                &mut ranges,
            );
            black_box(&ranges);
        })
    });
    g.bench_function("sections_and_fast_path_64", |bench| {
        let mut s = Vec::with_capacity(64);
        bench.iter(|| {
            k = (k + 1) % origins.len();
            let o = black_box(origins[k]);
            scene.sections(o.z, k, &mut s);
            scan_planar(dirs, size, o, &s, max_range, &mut ranges);
            black_box(&ranges);
        })
    });
    g.bench_function("parry_cast_64", |bench| {
        bench.iter(|| {
            k = (k + 1) % origins.len();
            let o = black_box(origins[k]);
            for (r, d) in ranges.iter_mut().zip(dirs) {
                *r = scene.cast(o, *d, max_range, k);
            }
            black_box(&ranges);
        })
    });
    g.finish();
}

/// Steps `b` through a cycle of pre-drawn action sets inside `pool`.
fn bench_batch(
    g: &mut criterion::BenchmarkGroup<'_, criterion::measurement::WallTime>,
    name: &str,
    num_arenas: usize,
    threads: usize,
) {
    bench_batch_of(g, name, scenario::benchmark_scenario(), num_arenas, threads);
}

/// [`bench_batch`] for any scenario.
fn bench_batch_of(
    g: &mut criterion::BenchmarkGroup<'_, criterion::measurement::WallTime>,
    name: &str,
    cfg: uav_sim::ScenarioConfig,
    num_arenas: usize,
    threads: usize,
) {
    bench_flying(
        g,
        name,
        cfg,
        num_arenas,
        threads,
        Pilot::Random,
        DoneMode::Wait,
    );
}

/// Where a benchmark's actions come from.
#[derive(Clone, Copy, PartialEq)]
enum Pilot {
    /// Seeded uniform random actions (a fresh heading every step: the adversarial case).
    Random,
    /// Every UAV flies at its target at cruise speed, read from its own observation (a
    /// policy-like stream: headings persist, UAVs meet each other and the obstacles on the way).
    ToGoal,
}

fn bench_flying(
    g: &mut criterion::BenchmarkGroup<'_, criterion::measurement::WallTime>,
    name: &str,
    cfg: uav_sim::ScenarioConfig,
    num_arenas: usize,
    threads: usize,
    pilot: Pilot,
    done_mode: DoneMode,
) {
    let pool = rayon::ThreadPoolBuilder::new()
        .num_threads(threads)
        .build()
        .expect("thread pool");
    let mut b = batch_of(cfg, num_arenas, done_mode);
    let t = b.template().clone();
    let mut out = StepBuffers::new(&b);
    b.reset(None, &[], &mut out.obs, &mut out.active)
        .expect("reset");
    let mut actions = random_actions(num_arenas * t.uavs() * t.act_dim(), 97, 11);
    let (obs_dim, act_dim) = (t.obs_dim(), t.act_dim());
    let target = t
        .layout
        .segment("target_direction")
        .expect("target_direction segment")
        .offset;
    let mut k = 0;
    g.throughput(Throughput::Elements(num_arenas as u64));
    // The timed loop runs on a pool thread: one `install` per sample, not per step, so the
    // figure is the step itself rather than the hand-off into the pool.
    g.bench_function(name, |bench| {
        bench.iter_custom(|iters| {
            pool.install(|| {
                let start = Instant::now();
                for _ in 0..iters {
                    k = (k + 1) % actions.len();
                    if pilot == Pilot::ToGoal {
                        let a = &mut actions[k];
                        for (o, a) in out.obs.chunks(obs_dim).zip(a.chunks_mut(act_dim)) {
                            a.copy_from_slice(&o[target..target + act_dim]);
                        }
                    }
                    b.step(&actions[k], out.outputs()).expect("step");
                    black_box(&out.obs);
                }
                start.elapsed()
            })
        })
    });
}

fn arena_step(c: &mut Criterion) {
    let mut g = c.benchmark_group("arena_step");
    bench_batch(&mut g, "1_arena_1_thread", 1, 1);
    g.finish();
}

fn batch_256(c: &mut Criterion) {
    let mut g = c.benchmark_group("batch_256");
    bench_batch(&mut g, "1_thread", 256, 1);
    bench_batch(&mut g, "2_threads", 256, 2);
    g.finish();
}

fn safety_step(c: &mut Criterion) {
    use uav_sim::config::SafetyMode;
    let mut g = c.benchmark_group("safety_step");
    for (name, mode) in [
        ("off", SafetyMode::Off),
        ("monitor", SafetyMode::Monitor),
        ("shield", SafetyMode::Shield),
    ] {
        let mut cfg = scenario::benchmark_scenario();
        cfg.safety.mode = mode;
        bench_batch_of(&mut g, name, cfg.clone(), 1, 1);
        let wait = DoneMode::Wait;
        bench_flying(
            &mut g,
            &format!("to_goal_{name}"),
            cfg.clone(),
            1,
            1,
            Pilot::ToGoal,
            wait,
        );
        // Every UAV acts on every step in every mode (an ended UAV respawns): the modes do
        // the same work per step, where under WAIT the UAVs the shield keeps alive scan on.
        for (pilot, label) in [
            (Pilot::Random, "respawn"),
            (Pilot::ToGoal, "respawn_to_goal"),
        ] {
            let respawn = DoneMode::Respawn;
            bench_flying(
                &mut g,
                &format!("{label}_{name}"),
                cfg.clone(),
                1,
                1,
                pilot,
                respawn,
            );
        }
    }
    g.finish();
}

fn mapping_step(c: &mut Criterion) {
    let mut g = c.benchmark_group("mapping_step");
    // The target case, then what its cost is made of: sharing rarely, coarser cells.
    for (name, on, share_every, cell) in [
        ("off", false, 1, 0.25),
        ("on", true, 1, 0.25),
        ("on_share_every_10", true, 10, 0.25),
        ("on_cell_0.5", true, 1, 0.5),
    ] {
        let mut cfg = scenario::benchmark_scenario();
        cfg.mapping.enabled = on;
        cfg.mapping.cell_size = cell;
        cfg.mapping.share_every = share_every;
        cfg.mapping.comm_range = 30.0;
        bench_batch_of(&mut g, name, cfg, 1, 1);
    }
    g.finish();
}

criterion_group!(
    benches,
    planar_lidar,
    arena_step,
    batch_256,
    safety_step,
    mapping_step
);
criterion_main!(benches);
