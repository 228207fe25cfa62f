//! The in-process ceiling of the Python benchmark (`clients/python/benchmarks/bench_vector.py`):
//! the same configuration it steps over the network, stepped here through `uav-sim` directly.
//!
//! paper-crossing (4 UAVs, 64 rays), `AGENT_DONE_MODE_RESPAWN` + `AUTORESET_MODE_SAME_STEP`, 16
//! sets of uniform random actions in [-1, 1] drawn once and cycled, as the Python script does.
//! Prints one JSON object per arena count: `{"arenas": A, "agent_steps_per_s": ...}`.
//!
//! ```text
//! cargo run --release -p uav-env-client --example inprocess -- --arenas 1 64 256
//! ```

use std::time::Instant;

use anyhow::Context;
use clap::Parser;
use uav_sim::{ArenaBatch, AutoresetMode, BatchOptions, DoneMode, StepBuffers, scenario};

/// Command-line arguments.
#[derive(Debug, Parser)]
#[command(about = "in-process ceiling of bench_vector.py")]
struct Args {
    /// Arena counts.
    #[arg(long, num_args = 1.., default_values_t = [1, 64, 256])]
    arenas: Vec<usize>,
    /// Timed steps per arena count.
    #[arg(long, default_value_t = 500)]
    steps: usize,
    /// Untimed steps first.
    #[arg(long, default_value_t = 100)]
    warmup: usize,
    /// Base seed.
    #[arg(long, default_value_t = 0)]
    seed: u64,
}

/// splitmix64: a fixed stream of well-mixed 64-bit values.
fn splitmix(state: &mut u64) -> u64 {
    *state = state.wrapping_add(0x9E37_79B9_7F4A_7C15);
    let mut z = *state;
    z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
    z ^ (z >> 31)
}

fn main() -> anyhow::Result<()> {
    let args = Args::parse();
    for &arenas in &args.arenas {
        let cfg = scenario::preset("paper-crossing").context("no paper-crossing preset")?;
        let mut batch = ArenaBatch::new(
            cfg,
            BatchOptions {
                num_arenas: arenas,
                seed: args.seed,
                done_mode: DoneMode::Respawn,
                autoreset: AutoresetMode::SameStep,
            },
        )?;
        let t = batch.template().clone();
        let n = arenas * t.uavs() * t.act_dim();
        let mut state = args.seed;
        let actions: Vec<Vec<f32>> = (0..16)
            .map(|_| {
                (0..n)
                    .map(|_| (splitmix(&mut state) >> 40) as f32 / (1u64 << 23) as f32 - 1.0)
                    .collect()
            })
            .collect();
        let mut out = StepBuffers::new(&batch);
        batch.reset(None, &[], &mut out.obs, &mut out.active)?;
        let mut started = Instant::now();
        for k in 0..args.warmup + args.steps {
            if k == args.warmup {
                started = Instant::now();
            }
            batch.step(&actions[k % 16], out.outputs())?;
        }
        let rate = (arenas * t.uavs() * args.steps) as f64 / started.elapsed().as_secs_f64();
        println!("{{\"arenas\": {arenas}, \"agent_steps_per_s\": {rate:.0}}}");
    }
    Ok(())
}
