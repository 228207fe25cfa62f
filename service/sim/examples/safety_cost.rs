//! The safety layer's cost per step in CPU time, for a shared machine: the `safety_step` bench
//! measures wall time, which a loaded machine inflates by whatever else runs; this reads the
//! process's own CPU time (`/proc/self/stat`, one thread steps), so time-slicing does not
//! count. The modes alternate over several rounds on the bench's arena and action streams.
//!
//! Each mode is reported per arena step and per **agent step** (a UAV that acted on the step).
//! The modes fly different trajectories: without the shield, random actions crash UAVs, which
//! then wait out the arena's episode without scanning, so an unshielded arena step does less
//! work. Per agent step compares the same unit of work; `monitor` flies exactly `off`'s
//! trajectories, so its overhead is the check's own cost on identical work.
//!
//! ```text
//! cargo run --release -p uav-sim --example safety_cost [-- ROUNDS STEPS]
//! ```

use rand::{RngExt, SeedableRng};
use rand_chacha::ChaCha8Rng;
use uav_sim::config::SafetyMode;
use uav_sim::{ArenaBatch, AutoresetMode, BatchOptions, DoneMode, StepBuffers, scenario};

/// CPU seconds this process has run (user + system), from `/proc/self/stat`.
fn cpu_seconds() -> f64 {
    let stat = std::fs::read_to_string("/proc/self/stat").expect("/proc/self/stat (Linux)");
    // Fields after the command (which may hold spaces) start after the last ')'.
    let rest = &stat[stat.rfind(')').expect("stat format") + 2..];
    let f: Vec<&str> = rest.split(' ').collect();
    // utime and stime are fields 14 and 15 of the whole line: 12 and 13 after the command.
    let ticks: f64 = f[11].parse::<f64>().expect("utime") + f[12].parse::<f64>().expect("stime");
    // Linux reports these in USER_HZ, 100 on every mainstream architecture.
    ticks / 100.0
}

/// CPU µs per arena step and per agent step of one arena of the bench scenario in `mode`,
/// flying random actions or (`to_goal`) at each UAV's target.
fn cost(mode: SafetyMode, to_goal: bool, steps: usize) -> (f64, f64) {
    let mut cfg = scenario::benchmark_scenario();
    cfg.safety.mode = mode;
    let opts = BatchOptions {
        num_arenas: 1,
        seed: 7,
        done_mode: DoneMode::Wait,
        autoreset: AutoresetMode::SameStep,
    };
    let mut b = ArenaBatch::new(cfg, opts).expect("the benchmark scenario is valid");
    let t = b.template().clone();
    let mut out = StepBuffers::new(&b);
    b.reset(None, &[], &mut out.obs, &mut out.active)
        .expect("reset");
    let (obs_dim, act_dim) = (t.obs_dim(), t.act_dim());
    let target = t
        .layout
        .segment("target_direction")
        .expect("target_direction segment")
        .offset;
    let mut rng = ChaCha8Rng::seed_from_u64(11);
    let mut actions = vec![0.0f32; t.uavs() * act_dim];
    let mut run = |n: usize| {
        let mut agent_steps = 0_usize;
        for _ in 0..n {
            if to_goal {
                for (o, a) in out.obs.chunks(obs_dim).zip(actions.chunks_mut(act_dim)) {
                    a.copy_from_slice(&o[target..target + act_dim]);
                }
            } else {
                actions.fill_with(|| rng.random_range(-1.0..1.0));
            }
            b.step(&actions, out.outputs()).expect("step");
            agent_steps += out.active.iter().filter(|a| **a).count();
        }
        agent_steps
    };
    run(1_000);
    let start = cpu_seconds();
    let agent_steps = run(steps);
    let us = (cpu_seconds() - start) * 1e6;
    (us / steps as f64, us / agent_steps.max(1) as f64)
}

fn main() {
    let mut args = std::env::args().skip(1);
    let rounds: usize = args.next().map_or(3, |a| a.parse().expect("ROUNDS"));
    let steps: usize = args.next().map_or(200_000, |a| a.parse().expect("STEPS"));
    let modes = [SafetyMode::Off, SafetyMode::Monitor, SafetyMode::Shield];
    println!("| actions | round | per | off µs | monitor µs (vs off) | shield µs (vs off) |");
    println!("|---|---:|---|---:|---:|---:|");
    for (label, to_goal) in [("random", false), ("to goal", true)] {
        for round in 1..=rounds {
            let us: Vec<(f64, f64)> = modes.iter().map(|m| cost(*m, to_goal, steps)).collect();
            for (per, pick) in [("arena step", 0), ("agent step", 1)] {
                let x = |k: usize| if pick == 0 { us[k].0 } else { us[k].1 };
                let vs = |k: usize| format!("{:.3} ({:+.0} %)", x(k), (x(k) / x(0) - 1.0) * 100.0);
                println!(
                    "| {label} | {round} | {per} | {:.3} | {} | {} |",
                    x(0),
                    vs(1),
                    vs(2)
                );
            }
        }
    }
}
