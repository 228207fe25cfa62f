//! One UAV's 64-ray planar scan of `scenario::benchmark_scenario()` (8 static + 2 moving
//! obstacles, 3 other UAVs) by three engines, in rays per second:
//!
//! - `fast_path`: uav-sim's planar cross-sections with angular culling (`scan_planar`);
//! - `parry_bvh`: parry3d shapes, a parry BVH over the static obstacles, the moving obstacles
//!   and UAVs tested one by one (`Scene::cast`, the sim's general path);
//! - `rapier_query_pipeline`: rapier3d's `QueryPipeline` over every obstacle and UAV.
//!
//! The scene is a snapshot: the cost of keeping each engine's structures current as things move
//! (rapier's broad-phase updates, the sim's per-step cross-sections) is not in these figures.
//!
//! `cargo bench -p uav-sim-compare -- --warm-up-time 1 --measurement-time 3`

#![allow(missing_docs)]

use std::hint::black_box;

use criterion::{Criterion, Throughput, criterion_group, criterion_main};
use uav_sim::geometry::Section;
use uav_sim::lidar::scan_planar;
use uav_sim::{ArenaBatch, AutoresetMode, BatchOptions, DoneMode, StepBuffers, scenario};
use uav_sim_compare::RapierScene;

fn reset_arena() -> ArenaBatch {
    let mut b = ArenaBatch::new(
        scenario::benchmark_scenario(),
        BatchOptions {
            num_arenas: 1,
            seed: 7,
            done_mode: DoneMode::Wait,
            autoreset: AutoresetMode::SameStep,
        },
    )
    .expect("the benchmark scenario is valid");
    let mut out = StepBuffers::new(&b);
    b.reset(None, &[], &mut out.obs, &mut out.active)
        .expect("reset");
    b
}

fn geometry(c: &mut Criterion) {
    let b = reset_arena();
    let arena = b.arena(0).expect("one arena");
    let t = arena.template().clone();
    let (dirs, size, max) = (&t.rays.dirs, t.size, t.cfg.lidar.max_range);
    let scene = arena.scene();
    let rapier = RapierScene::new(arena);
    let origins = arena.positions().to_vec();
    let sections: Vec<Vec<Section>> = origins
        .iter()
        .enumerate()
        .map(|(i, o)| {
            let mut s = Vec::new();
            scene.sections(o.z, i, &mut s);
            s
        })
        .collect();
    let mut ranges = vec![0.0; dirs.len()];
    let mut k = 0;

    let mut g = c.benchmark_group("geometry");
    g.throughput(Throughput::Elements(dirs.len() as u64));
    g.bench_function("fast_path", |bench| {
        bench.iter(|| {
            k = (k + 1) % origins.len();
            scan_planar(
                dirs,
                size,
                black_box(origins[k]),
                &sections[k],
                max,
                &mut ranges,
            );
            black_box(&ranges);
        })
    });
    g.bench_function("parry_bvh", |bench| {
        bench.iter(|| {
            k = (k + 1) % origins.len();
            let o = black_box(origins[k]);
            for (r, d) in ranges.iter_mut().zip(dirs) {
                *r = scene.cast(o, *d, max, k);
            }
            black_box(&ranges);
        })
    });
    g.bench_function("rapier_query_pipeline", |bench| {
        bench.iter(|| {
            k = (k + 1) % origins.len();
            let o = black_box(origins[k]);
            for (r, d) in ranges.iter_mut().zip(dirs) {
                *r = rapier.cast(o, *d, max, k);
            }
            black_box(&ranges);
        })
    });
    g.finish();
}

criterion_group!(benches, geometry);
criterion_main!(benches);
