//! End-to-end throughput and latency of the Rust client, against the
//! in-process simulator ceiling.
//!
//! Measures, on `paper-crossing` (4 UAVs, 64-ray planar LiDAR) under
//! `AGENT_DONE_MODE_WAIT` + `AUTORESET_MODE_SAME_STEP`, with every UAV
//! flying straight at its target (the action is its `target_direction`
//! observation segment, computed from the previous observation each step):
//!
//! 1. the round-trip latency of a 1-arena Step, unary and over
//!    `StepStream` (p50/p99 over `--latency-steps` steps);
//! 2. the throughput of a batched Step of `--arenas` arenas in agent-steps/s
//!    (arenas × UAVs × steps / s), unary and streaming;
//! 3. the in-process `uav-sim` ceiling for the same batch (`ArenaBatch`,
//!    same seed and modes, no network, no encoding).
//!
//! ```text
//! cargo build --release -p uav-env-server
//! cargo run --release -p uav-env-client --example bench
//! ```
//!
//! Without `--server` the bench spawns a `LocalServer` (release binary
//! first). Client and server then share the machine's cores, which is the
//! honest setting for a single-machine learner.

use std::time::{Duration, Instant};

use anyhow::Context;
use clap::Parser;
use uav_env_client::{
    AgentDoneMode, AutoresetMode, Client, LocalServer, Session, SessionOptions, StepStream,
};
use uav_sim::{ArenaBatch, BatchOptions, DoneMode, StepBuffers, scenario};

/// Command-line arguments.
#[derive(Debug, Parser)]
#[command(about = "uav-env client latency and throughput")]
struct Args {
    /// Server address (host:port); without it a LocalServer is spawned.
    #[arg(long)]
    server: Option<String>,
    /// Scenario preset.
    #[arg(long, default_value = "paper-crossing")]
    preset: String,
    /// Measured steps of the 1-arena latency runs.
    #[arg(long, default_value_t = 2000)]
    latency_steps: usize,
    /// Arenas of the batched runs.
    #[arg(long, default_value_t = 256)]
    arenas: u32,
    /// Measured steps of each batched run.
    #[arg(long, default_value_t = 300)]
    batch_steps: usize,
    /// Unmeasured warm-up steps before each run.
    #[arg(long, default_value_t = 50)]
    warmup: usize,
    /// Base seed.
    #[arg(long, default_value_t = 1)]
    seed: u64,
}

/// Writes straight-to-target actions for every UAV into `actions`.
fn straight(obs: &[f32], obs_dim: usize, target: usize, act_dim: usize, actions: &mut [f32]) {
    for (a, o) in actions.chunks_mut(act_dim).zip(obs.chunks(obs_dim)) {
        a.copy_from_slice(&o[target..target + act_dim]);
    }
}

/// Latency percentiles in microseconds.
fn percentiles(samples: &mut [Duration]) -> (f64, f64, f64) {
    samples.sort_unstable();
    let at = |q: f64| {
        let i = ((samples.len() as f64 - 1.0) * q).round() as usize;
        samples.get(i).map_or(f64::NAN, |d| d.as_secs_f64() * 1e6)
    };
    let mean = samples.iter().map(Duration::as_secs_f64).sum::<f64>() / samples.len() as f64;
    (at(0.5), at(0.99), mean * 1e6)
}

/// The step transport under test.
enum Stepper {
    Unary(Session),
    Stream(StepStream),
}

impl Stepper {
    async fn step(&mut self, actions: &[f32]) -> uav_env_client::Result<Vec<f32>> {
        match self {
            Self::Unary(session) => Ok(session.step(actions).await?.observations),
            Self::Stream(stream) => Ok(stream.step(actions).await?.observations),
        }
    }
}

/// A reset session with its straight-policy bookkeeping.
struct Run {
    session: Session,
    obs: Vec<f32>,
    actions: Vec<f32>,
    target: usize,
}

impl Run {
    async fn new(client: &Client, args: &Args, num_arenas: u32) -> anyhow::Result<Self> {
        let session = client
            .create_session(SessionOptions {
                preset: args.preset.clone(),
                config_json: None,
                num_arenas,
                seed: args.seed,
                autoreset: AutoresetMode::SameStep,
                done_mode: AgentDoneMode::Wait,
            })
            .await?;
        let target = session
            .obs_segment("target_direction")
            .context("no target_direction segment")?
            .offset as usize;
        let obs = session.reset(None, &[]).await?.observations;
        let actions = vec![0.0; session.shape().action_len()];
        Ok(Self {
            session,
            obs,
            actions,
            target,
        })
    }

    /// Runs `warmup + steps` steps, returning the measured steps' latencies
    /// and their total wall time.
    async fn go(
        &mut self,
        stepper: &mut Stepper,
        warmup: usize,
        steps: usize,
    ) -> anyhow::Result<(Vec<Duration>, Duration)> {
        let (o, d) = (self.session.obs_dim(), self.session.act_dim());
        let mut latencies = Vec::with_capacity(steps);
        let mut started = Instant::now();
        for k in 0..warmup + steps {
            if k == warmup {
                started = Instant::now();
            }
            straight(&self.obs, o, self.target, d, &mut self.actions);
            let t0 = Instant::now();
            self.obs = stepper.step(&self.actions).await?;
            if k >= warmup {
                latencies.push(t0.elapsed());
            }
        }
        Ok((latencies, started.elapsed()))
    }
}

fn in_process(args: &Args) -> anyhow::Result<f64> {
    let cfg = scenario::preset(&args.preset).context("unknown preset")?;
    let mut batch = ArenaBatch::new(
        cfg,
        BatchOptions {
            num_arenas: args.arenas as usize,
            seed: args.seed,
            done_mode: DoneMode::Wait,
            autoreset: uav_sim::AutoresetMode::SameStep,
        },
    )?;
    let t = batch.template().clone();
    let target = t
        .layout
        .segment("target_direction")
        .context("no target_direction segment")?
        .offset;
    let mut out = StepBuffers::new(&batch);
    batch.reset(None, &[], &mut out.obs, &mut out.active)?;
    let mut actions = vec![0.0f32; batch.num_arenas() * t.uavs() * t.act_dim()];
    let mut started = Instant::now();
    for k in 0..args.warmup + args.batch_steps {
        if k == args.warmup {
            started = Instant::now();
        }
        straight(&out.obs, t.obs_dim(), target, t.act_dim(), &mut actions);
        batch.step(&actions, out.outputs())?;
    }
    let agents = batch.num_arenas() * t.uavs();
    Ok((agents * args.batch_steps) as f64 / started.elapsed().as_secs_f64())
}

#[tokio::main]
async fn main() -> anyhow::Result<()> {
    let args = Args::parse();
    let _server;
    let addr = match &args.server {
        Some(addr) => addr.clone(),
        None => {
            let server = LocalServer::start()?;
            let addr = server.addr().to_owned();
            eprintln!("started {} on {addr}", server.binary().display());
            _server = server;
            addr
        }
    };
    let client = Client::connect(&addr).await?;

    // (a) 1-arena round trips.
    let mut run = Run::new(&client, &args, 1).await?;
    let mut unary = Stepper::Unary(run.session.clone());
    let (mut lat_unary, _) = run.go(&mut unary, args.warmup, args.latency_steps).await?;
    let mut stream = Stepper::Stream(run.session.stream());
    let (mut lat_stream, _) = run.go(&mut stream, args.warmup, args.latency_steps).await?;
    if let Stepper::Stream(s) = stream {
        s.close().await?;
    }
    run.session.close().await?;
    let (u50, u99, umean) = percentiles(&mut lat_unary);
    let (s50, s99, smean) = percentiles(&mut lat_stream);

    // (b) batched throughput.
    let mut run = Run::new(&client, &args, args.arenas).await?;
    let agents = run.session.shape().num_agents();
    let mut unary = Stepper::Unary(run.session.clone());
    let (lat_b_unary, wall_unary) = run.go(&mut unary, args.warmup, args.batch_steps).await?;
    let mut stream = Stepper::Stream(run.session.stream());
    let (lat_b_stream, wall_stream) = run.go(&mut stream, args.warmup, args.batch_steps).await?;
    if let Stepper::Stream(s) = stream {
        s.close().await?;
    }
    run.session.close().await?;
    let rate = |wall: Duration| (agents * args.batch_steps) as f64 / wall.as_secs_f64();
    let (rate_unary, rate_stream) = (rate(wall_unary), rate(wall_stream));
    let (b_unary50, _, _) = percentiles(&mut lat_b_unary.clone());
    let (b_stream50, _, _) = percentiles(&mut lat_b_stream.clone());

    // (c) in-process ceiling (the server is idle now).
    let rate_local = in_process(&args)?;

    let cores = std::thread::available_parallelism().map_or(0, usize::from);
    println!(
        "preset {:?}, seed {}, {} cores shared by client and server",
        args.preset, args.seed, cores
    );
    println!();
    println!(
        "1-arena Step round trip (4 UAVs), {} steps:",
        args.latency_steps
    );
    println!(
        "  {:<10} {:>10} {:>10} {:>10}",
        "transport", "p50 µs", "p99 µs", "mean µs"
    );
    println!("  {:<10} {u50:>10.1} {u99:>10.1} {umean:>10.1}", "unary");
    println!("  {:<10} {s50:>10.1} {s99:>10.1} {smean:>10.1}", "stream");
    println!();
    println!(
        "{} arenas × 4 UAVs batched Step, {} steps:",
        args.arenas, args.batch_steps
    );
    println!(
        "  {:<12} {:>16} {:>12} {:>14}",
        "mode", "agent-steps/s", "p50 step ms", "vs in-process"
    );
    println!(
        "  {:<12} {rate_unary:>16.0} {:>12.3} {:>13.1}%",
        "unary",
        b_unary50 / 1e3,
        100.0 * rate_unary / rate_local
    );
    println!(
        "  {:<12} {rate_stream:>16.0} {:>12.3} {:>13.1}%",
        "stream",
        b_stream50 / 1e3,
        100.0 * rate_stream / rate_local
    );
    println!(
        "  {:<12} {rate_local:>16.0} {:>12.3} {:>13.1}%",
        "in-process",
        1e3 * agents as f64 / rate_local,
        100.0
    );
    Ok(())
}
