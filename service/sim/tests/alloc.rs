//! A steady-state step allocates nothing: not in one arena, not in a batch stepped on a rayon
//! pool, not when episodes end and restart inside the step (respawns, same-step resets).
//!
//! A counting global allocator wraps the system one. Allocations are counted only on threads
//! whose flag is set (the test's own thread, and the pool's workers through a broadcast), so
//! the test harness's threads never count; a mutex keeps the tests from overlapping.

// A `GlobalAlloc` impl is `unsafe` by definition; it only forwards to `System`.
#![allow(unsafe_code)]

mod common;

use std::alloc::{GlobalAlloc, Layout, System};
use std::cell::Cell;
use std::sync::Mutex;
use std::sync::atomic::{AtomicUsize, Ordering};

use rand::{RngExt, SeedableRng};
use rand_chacha::ChaCha8Rng;
use uav_sim::{ArenaBatch, AutoresetMode, DoneMode, ScenarioConfig, StepBuffers, scenario};

struct Counting;

static ALLOCATIONS: AtomicUsize = AtomicUsize::new(0);
static SERIAL: Mutex<()> = Mutex::new(());

thread_local! {
    static COUNTING: Cell<bool> = const { Cell::new(false) };
}

fn counting_here() -> bool {
    COUNTING.try_with(Cell::get).unwrap_or(false)
}

fn count() {
    if counting_here() {
        ALLOCATIONS.fetch_add(1, Ordering::Relaxed);
    }
}

unsafe impl GlobalAlloc for Counting {
    unsafe fn alloc(&self, layout: Layout) -> *mut u8 {
        count();
        unsafe { System.alloc(layout) }
    }
    unsafe fn alloc_zeroed(&self, layout: Layout) -> *mut u8 {
        count();
        unsafe { System.alloc_zeroed(layout) }
    }
    unsafe fn realloc(&self, ptr: *mut u8, layout: Layout, new_size: usize) -> *mut u8 {
        count();
        unsafe { System.realloc(ptr, layout, new_size) }
    }
    unsafe fn dealloc(&self, ptr: *mut u8, layout: Layout) {
        unsafe { System.dealloc(ptr, layout) }
    }
}

#[global_allocator]
static GLOBAL: Counting = Counting;

/// Scenarios that exercise every part of a step: paper-crossing; neighbours and history;
/// moving obstacles (patrol and bounce) with sensor noise; the safety layer (cooperative
/// shield with its observation segments, monitor under every LiDAR fault, a 3-D shield);
/// mapping with a lossy, late link, and mapping a 3-D flight band.
fn configs() -> Vec<(&'static str, ScenarioConfig)> {
    let paper = scenario::preset("paper-crossing").expect("preset");
    let mut cooperative = paper.clone();
    cooperative.observation.neighbors = 2;
    cooperative.observation.history = 3;
    let mut moving = scenario::benchmark_scenario();
    moving.lidar.noise_std = 0.05;
    moving.lidar.dropout = 0.02;
    let mut shielded = cooperative.clone();
    shielded.safety.mode = uav_sim::config::SafetyMode::Shield;
    shielded.safety.cooperative = true;
    shielded.safety.observe = uav_sim::config::SafetyObservation::Correction;
    let mut faulty = moving.clone();
    faulty.safety.mode = uav_sim::config::SafetyMode::Monitor;
    faulty.lidar.faults = uav_sim::config::LidarFaults {
        frozen: Some(Default::default()),
        blackout: Some(Default::default()),
        blind_sector: Some(Default::default()),
        stuck: Some(Default::default()),
    };
    let mut city = scenario::preset("city-3d").expect("preset");
    city.safety.mode = uav_sim::config::SafetyMode::Off;
    let mut mapping = moving.clone();
    mapping.mapping.enabled = true;
    mapping.mapping.drop_prob = 0.2;
    mapping.mapping.latency = 3;
    mapping.mapping.share_every = 2;
    let mut city_mapping = city.clone();
    city_mapping.mapping.enabled = true;
    city_mapping.mapping.cell_size = 1.0;
    city_mapping.mapping.share_every = 4;
    // A coverage goal low enough that missions end within the test's steps.
    let mut explore = scenario::preset("explore-4").expect("preset");
    explore.mapping.coverage_goal = 0.3;
    vec![
        ("paper-crossing", paper),
        ("neighbors=2, history=3", cooperative),
        ("moving obstacles, noisy lidar", moving),
        ("cooperative shield, DAA observation", shielded),
        ("monitor, every LiDAR fault", faulty),
        ("city-3d, shield", city),
        ("mapping, lossy and late", mapping),
        ("city-3d, mapping", city_mapping),
        ("explore-4: coverage rewards, missions, map crop", explore),
    ]
}

const MODES: [(DoneMode, AutoresetMode); 4] = [
    (DoneMode::Wait, AutoresetMode::SameStep),
    (DoneMode::Wait, AutoresetMode::NextStep),
    (DoneMode::Respawn, AutoresetMode::SameStep),
    (DoneMode::Respawn, AutoresetMode::NextStep),
];

/// A batch, reset, with a seeded action source that heads for the targets with noise, so
/// episodes end by arrival, collision and truncation.
struct Run {
    batch: ArenaBatch,
    out: StepBuffers,
    actions: Vec<f32>,
    rng: ChaCha8Rng,
}

impl Run {
    fn new(cfg: ScenarioConfig, num_arenas: usize, mode: (DoneMode, AutoresetMode)) -> Self {
        let (batch, out) = common::reset_batch(cfg, num_arenas, 3, (mode.0, mode.1));
        let t = batch.template();
        let actions = vec![0.0; num_arenas * t.uavs() * t.act_dim()];
        Self {
            batch,
            out,
            actions,
            rng: ChaCha8Rng::seed_from_u64(17),
        }
    }

    /// Steps `n` times; returns how many episodes ended (UAV and arena ones).
    fn steps(&mut self, n: usize) -> usize {
        let t = self.batch.template();
        let (od, ad) = (t.obs_dim(), t.act_dim());
        let target = t
            .layout
            .segment("target_direction")
            .expect("always present")
            .offset;
        let mut ended = 0;
        for _ in 0..n {
            for (k, a) in self.actions.chunks_mut(ad).enumerate() {
                for (j, x) in a.iter_mut().enumerate() {
                    let noise: f32 = self.rng.random_range(-1.0..1.0);
                    *x = 0.6 * self.out.obs[k * od + target + j] + 0.8 * noise;
                }
            }
            self.batch
                .step(&self.actions, self.out.outputs())
                .expect("step");
            ended += self
                .out
                .terminated
                .iter()
                .chain(&self.out.truncated)
                .chain(&self.out.arena_done)
                .filter(|x| **x)
                .count();
        }
        ended
    }
}

fn describe(name: &str, mode: (DoneMode, AutoresetMode)) -> String {
    format!("{name}, {:?} + {:?}", mode.0, mode.1)
}

#[test]
fn single_arena_steps_do_not_allocate() {
    let _serial = SERIAL.lock().unwrap_or_else(|e| e.into_inner());
    for (name, cfg) in configs() {
        for mode in MODES {
            let mut run = Run::new(cfg.clone(), 1, mode);
            // Warm-up: the first episode ends and restarts; scratch buffers reach their size.
            run.steps(700);
            let before = ALLOCATIONS.load(Ordering::Relaxed);
            COUNTING.set(true);
            let ended = run.steps(1500);
            COUNTING.set(false);
            let allocations = ALLOCATIONS.load(Ordering::Relaxed) - before;
            let case = describe(name, mode);
            assert!(ended > 0, "{case}: no episode ended while counting");
            assert_eq!(allocations, 0, "{case}: {allocations} allocations");
        }
    }
}

#[test]
fn batch_steps_on_a_thread_pool_do_not_allocate() {
    let _serial = SERIAL.lock().unwrap_or_else(|e| e.into_inner());
    let pool = rayon::ThreadPoolBuilder::new()
        .num_threads(2)
        .build()
        .expect("thread pool");
    for (name, cfg) in configs() {
        for mode in MODES {
            let mut run = Run::new(cfg.clone(), 16, mode);
            let case = describe(name, mode);
            pool.install(|| {
                run.steps(400);
                pool.broadcast(|_| COUNTING.set(true));
                let before = ALLOCATIONS.load(Ordering::Relaxed);
                let ended = run.steps(200);
                let allocations = ALLOCATIONS.load(Ordering::Relaxed) - before;
                pool.broadcast(|_| COUNTING.set(false));
                assert!(ended > 0, "{case}: no episode ended while counting");
                assert_eq!(allocations, 0, "{case}: {allocations} allocations");
            });
        }
    }
}
