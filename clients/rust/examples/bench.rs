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
//! 3. the same batch split into `--lanes` sessions of `arenas / lanes`
//!    arenas, each stepped over its own `StepStream`, all in flight at once
//!    (EnvPool's asynchronous mode): while the server steps one lane, the
//!    others' responses are on the wire and their next actions computed;
//! 4. (1)-(3) over streams again with [`Session::stream_shared_with`]: the
//!    tensors go through a file shared with the server (same host only) and
//!    the messages carry none ("shm" rows), and with the file's doorbell,
//!    a byte on a Unix socket per step instead of a gRPC message
//!    ("doorbell" rows);
//! 5. the in-process `uav-sim` ceiling for the same batch (`ArenaBatch`,
//!    same seed and modes, no network, no encoding), and the same plus the
//!    protobuf codec work of a Step (server tensors, encode, decode, client
//!    conversion), which splits the remote gap into serialization and
//!    transport.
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
    /// Sessions the batch is split into for the pipelined run (1: skip it).
    #[arg(long, default_value_t = 2)]
    lanes: u32,
    /// Base seed.
    #[arg(long, default_value_t = 1)]
    seed: u64,
    /// Rounds of all measurements; the best round of each is reported
    /// (lowest p50 latency, highest throughput), which filters out
    /// interference from other processes on a shared machine.
    #[arg(long, default_value_t = 3)]
    rounds: usize,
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
    /// A `StepStream` on `session`: `PATHS[path]` (in-message tensors, shared memory, the
    /// shared memory's doorbell).
    async fn stream(session: &Session, path: usize) -> anyhow::Result<Self> {
        let stream = match path {
            0 => session.stream(),
            _ => {
                let s = session.stream_shared_with(path == 2).await?;
                anyhow::ensure!(
                    s.uses_shared_memory(),
                    "the server does not share this host"
                );
                anyhow::ensure!(s.uses_doorbell() == (path == 2), "no doorbell");
                s
            }
        };
        Ok(Self::Stream(stream))
    }

    async fn close(self) -> anyhow::Result<()> {
        if let Self::Stream(s) = self {
            s.close().await?;
        }
        Ok(())
    }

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
                agent_barrier: None,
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

/// The in-process ceiling in agent-steps/s. With `codec`, every step also
/// does what the wire adds on top of the simulation, without the network:
/// the server's response tensors (`Tensor::from_f32`/`from_bool`), the
/// protobuf encoding, its decoding (from a `Bytes` buffer, as tonic does)
/// and the client's conversion back to `Vec<f32>`/`Vec<bool>`. The gap
/// between the two rows is the serialization cost; the rest of the gap to
/// the remote rows is transport (HTTP/2, loopback TCP, wake-ups).
fn in_process(args: &Args, codec: bool) -> anyhow::Result<f64> {
    use prost::Message;
    use uav_env_client::proto::v1::{StepResponse, Tensor};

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
    let (a, u, od) = (
        batch.num_arenas() as u64,
        t.uavs() as u64,
        t.obs_dim() as u64,
    );
    let mut out = StepBuffers::new(&batch);
    batch.reset(None, &[], &mut out.obs, &mut out.active)?;
    let mut actions = vec![0.0f32; batch.num_arenas() * t.uavs() * t.act_dim()];
    let mut obs = out.obs.clone();
    let mut started = Instant::now();
    for k in 0..args.warmup + args.batch_steps {
        if k == args.warmup {
            started = Instant::now();
        }
        straight(&obs, t.obs_dim(), target, t.act_dim(), &mut actions);
        batch.step(&actions, out.outputs())?;
        if !codec {
            obs.copy_from_slice(&out.obs);
            continue;
        }
        let response = StepResponse {
            observations: Some(Tensor::from_f32(vec![a, u, od], &out.obs)?),
            rewards: Some(Tensor::from_f32(vec![a, u], &out.reward)?),
            terminated: Some(Tensor::from_bool(vec![a, u], &out.terminated)?),
            truncated: Some(Tensor::from_bool(vec![a, u], &out.truncated)?),
            active: Some(Tensor::from_bool(vec![a, u], &out.active)?),
            arena_done: Some(Tensor::from_bool(vec![a], &out.arena_done)?),
            episode_ends: Vec::new(),
            step_index: k as u64,
            episode_start: Some(Tensor::from_bool(vec![a, u], &out.episode_start)?),
            shared_memory: false,
            safety_overrides: Vec::new(),
            states: None,
        };
        let wire = prost::bytes::Bytes::from(response.encode_to_vec());
        let decoded = StepResponse::decode(wire)?;
        let tensor = |t: Option<Tensor>| t.context("missing tensor");
        obs = tensor(decoded.observations)?.to_f32_vec()?;
        std::hint::black_box(tensor(decoded.rewards)?.to_f32_vec()?);
        for flags in [
            decoded.terminated,
            decoded.truncated,
            decoded.active,
            decoded.arena_done,
            decoded.episode_start,
        ] {
            std::hint::black_box(tensor(flags)?.to_bool_vec()?);
        }
    }
    let agents = batch.num_arenas() * t.uavs();
    Ok((agents * args.batch_steps) as f64 / started.elapsed().as_secs_f64())
}

/// Latency summary of one run, microseconds.
#[derive(Debug, Clone, Copy)]
struct Latency {
    p50: f64,
    p99: f64,
    mean: f64,
}

impl Latency {
    fn of(mut samples: Vec<Duration>) -> Self {
        let (p50, p99, mean) = percentiles(&mut samples);
        Self { p50, p99, mean }
    }

    /// The run with the lower median.
    fn best(self, other: Option<Self>) -> Self {
        match other {
            Some(o) if o.p50 <= self.p50 => o,
            _ => self,
        }
    }
}

/// CPU time used so far by every thread of process `pid` (Linux:
/// `/proc/<pid>/task/*/schedstat`, nanoseconds on CPU); None elsewhere.
fn cpu_time(pid: u32) -> Option<Duration> {
    let mut total = 0u64;
    for task in std::fs::read_dir(format!("/proc/{pid}/task")).ok()? {
        let stat = std::fs::read_to_string(task.ok()?.path().join("schedstat")).ok()?;
        total += stat.split_whitespace().next()?.parse::<u64>().ok()?;
    }
    Some(Duration::from_nanos(total))
}

/// CPU time of the client (this process) and of the server when the bench
/// spawned it, at one instant.
#[derive(Debug, Clone, Copy)]
struct CpuSample {
    client: Option<Duration>,
    server: Option<Duration>,
    server_pid: Option<u32>,
}

impl CpuSample {
    fn now(server_pid: Option<u32>) -> Self {
        Self {
            client: cpu_time(std::process::id()),
            server: server_pid.and_then(cpu_time),
            server_pid,
        }
    }

    /// CPU µs per step of (client, server) since this sample, over `steps`.
    fn per_step(self, steps: usize) -> (Option<f64>, Option<f64>) {
        let later = Self::now(self.server_pid);
        let us = |a: Option<Duration>, b: Option<Duration>| {
            Some((b?.saturating_sub(a?)).as_secs_f64() * 1e6 / steps.max(1) as f64)
        };
        (us(self.client, later.client), us(self.server, later.server))
    }
}

/// Throughput summary of one batched run.
#[derive(Debug, Clone, Copy)]
struct Throughput {
    agent_steps_per_s: f64,
    p50_step_ms: f64,
    /// CPU µs per step of (client, server), where measurable.
    cpu_us: (Option<f64>, Option<f64>),
}

impl Throughput {
    fn of(
        agents: usize,
        steps: usize,
        wall: Duration,
        latencies: Vec<Duration>,
        cpu_us: (Option<f64>, Option<f64>),
    ) -> Self {
        Self {
            agent_steps_per_s: (agents * steps) as f64 / wall.as_secs_f64(),
            p50_step_ms: Latency::of(latencies).p50 / 1e3,
            cpu_us,
        }
    }

    /// The faster run.
    fn best(self, other: Option<Self>) -> Self {
        match other {
            Some(o) if o.agent_steps_per_s >= self.agent_steps_per_s => o,
            _ => self,
        }
    }
}

/// Runs every lane concurrently over its own stepper.
async fn go_all(
    lanes: &mut [Run],
    streams: &mut [Stepper],
    warmup: usize,
    steps: usize,
) -> anyhow::Result<Vec<(Vec<Duration>, Duration)>> {
    futures::future::try_join_all(
        lanes
            .iter_mut()
            .zip(streams.iter_mut())
            .map(|(lane, stream)| lane.go(stream, warmup, steps)),
    )
    .await
}

/// The stream paths measured, by index: in-message tensors, shared memory, its doorbell.
const PATHS: [&str; 3] = ["stream", "shm stream", "doorbell"];

/// Best-of-rounds results.
#[derive(Debug, Default)]
struct Results {
    unary: Option<Latency>,
    /// Per path of [`PATHS`].
    stream: [Option<Latency>; 3],
    batch_unary: Option<Throughput>,
    batch_stream: [Option<Throughput>; 3],
    lanes: [Option<Throughput>; 3],
    in_process: Option<f64>,
    in_process_codec: Option<f64>,
    in_process_cpu: Option<f64>,
    in_process_codec_cpu: Option<f64>,
}

/// One round of every measurement. The streams are opened per round; the
/// sessions keep running across rounds.
async fn round(
    args: &Args,
    single: &mut Run,
    batched: &mut Run,
    lanes: &mut [Run],
    server_pid: Option<u32>,
    results: &mut Results,
) -> anyhow::Result<()> {
    measure_latency(args, single, results).await?;
    measure_batched(args, batched, server_pid, results).await?;
    if !lanes.is_empty() {
        let agents = batched.session.shape().num_agents();
        measure_lanes(args, lanes, agents, server_pid, results).await?;
    }
    measure_in_process(args, results)
}

/// (a) 1-arena round trips, unary and on every stream path.
async fn measure_latency(
    args: &Args,
    single: &mut Run,
    results: &mut Results,
) -> anyhow::Result<()> {
    let mut unary = Stepper::Unary(single.session.clone());
    let (lat, _) = single
        .go(&mut unary, args.warmup, args.latency_steps)
        .await?;
    results.unary = Some(Latency::of(lat).best(results.unary));
    for k in 0..PATHS.len() {
        let mut stream = Stepper::stream(&single.session, k).await?;
        let (lat, _) = single
            .go(&mut stream, args.warmup, args.latency_steps)
            .await?;
        results.stream[k] = Some(Latency::of(lat).best(results.stream[k]));
        stream.close().await?;
    }
    Ok(())
}

/// (b) batched throughput, unary and on every stream path.
async fn measure_batched(
    args: &Args,
    batched: &mut Run,
    server_pid: Option<u32>,
    results: &mut Results,
) -> anyhow::Result<()> {
    let agents = batched.session.shape().num_agents();
    let all_steps = args.warmup + args.batch_steps;
    let mut unary = Stepper::Unary(batched.session.clone());
    let cpu = CpuSample::now(server_pid);
    let (lat, wall) = batched
        .go(&mut unary, args.warmup, args.batch_steps)
        .await?;
    let t = Throughput::of(agents, args.batch_steps, wall, lat, cpu.per_step(all_steps));
    results.batch_unary = Some(t.best(results.batch_unary));
    for k in 0..PATHS.len() {
        let mut stream = Stepper::stream(&batched.session, k).await?;
        let cpu = CpuSample::now(server_pid);
        let (lat, wall) = batched
            .go(&mut stream, args.warmup, args.batch_steps)
            .await?;
        let t = Throughput::of(agents, args.batch_steps, wall, lat, cpu.per_step(all_steps));
        results.batch_stream[k] = Some(t.best(results.batch_stream[k]));
        stream.close().await?;
    }
    Ok(())
}

/// (c) the same batch of `agents` agents in lanes, all in flight at once, on every stream
/// path.
async fn measure_lanes(
    args: &Args,
    lanes: &mut [Run],
    agents: usize,
    server_pid: Option<u32>,
    results: &mut Results,
) -> anyhow::Result<()> {
    for k in 0..PATHS.len() {
        let mut streams = Vec::with_capacity(lanes.len());
        for lane in lanes.iter() {
            streams.push(Stepper::stream(&lane.session, k).await?);
        }
        go_all(lanes, &mut streams, args.warmup, 0).await?;
        let cpu = CpuSample::now(server_pid);
        let started = Instant::now();
        let runs = go_all(lanes, &mut streams, 0, args.batch_steps).await?;
        let wall = started.elapsed();
        let latencies = runs.into_iter().flat_map(|(lat, _)| lat).collect();
        let t = Throughput::of(
            agents,
            args.batch_steps,
            wall,
            latencies,
            cpu.per_step(args.batch_steps),
        );
        results.lanes[k] = Some(t.best(results.lanes[k]));
        for stream in streams {
            stream.close().await?;
        }
    }
    Ok(())
}

/// (d) in-process ceiling, with and without the codec (the server is idle meanwhile).
fn measure_in_process(args: &Args, results: &mut Results) -> anyhow::Result<()> {
    let all_steps = args.warmup + args.batch_steps;
    let cpu = CpuSample::now(None);
    let local = in_process(args, false)?;
    let local_cpu = cpu.per_step(all_steps).0;
    if results.in_process.is_none_or(|r| local > r) {
        results.in_process = Some(local);
        results.in_process_cpu = local_cpu;
    }
    let cpu = CpuSample::now(None);
    let codec = in_process(args, true)?;
    let codec_cpu = cpu.per_step(all_steps).0;
    if results.in_process_codec.is_none_or(|r| codec > r) {
        results.in_process_codec = Some(codec);
        results.in_process_codec_cpu = codec_cpu;
    }
    Ok(())
}

// One client task, so a current-thread runtime: the response wakes the
// stepping task on the thread that read it, without a cross-thread hand-off
// (what that saves per round trip: BENCHMARKS.md, "The service over loopback").
#[tokio::main(flavor = "current_thread")]
async fn main() -> anyhow::Result<()> {
    let args = Args::parse();
    let _server;
    let mut server_pid = None;
    let addr = match &args.server {
        Some(addr) => addr.clone(),
        None => {
            let server = LocalServer::start()?;
            server_pid = Some(server.pid());
            let addr = server.addr().to_owned();
            eprintln!("started {} on {addr}", server.binary().display());
            _server = server;
            addr
        }
    };
    let client = Client::connect(&addr).await?;
    let mut single = Run::new(&client, &args, 1).await?;
    let mut batched = Run::new(&client, &args, args.arenas).await?;
    let mut lanes = Vec::new();
    if args.lanes > 1 {
        anyhow::ensure!(
            args.arenas % args.lanes == 0,
            "--arenas {} is not a multiple of --lanes {}",
            args.arenas,
            args.lanes
        );
        for _ in 0..args.lanes {
            lanes.push(Run::new(&client, &args, args.arenas / args.lanes).await?);
        }
    }
    let mut results = Results::default();
    for _ in 0..args.rounds.max(1) {
        round(
            &args,
            &mut single,
            &mut batched,
            &mut lanes,
            server_pid,
            &mut results,
        )
        .await?;
    }
    single.session.close().await?;
    batched.session.close().await?;
    for lane in &lanes {
        lane.session.close().await?;
    }
    let agents = batched.session.shape().num_agents();
    print_report(&args, &results, agents, batched.session.uavs_per_arena())
}

/// The header and the 1-arena round-trip table: unary, then each path of [`PATHS`].
fn print_latency(args: &Args, latencies: [Latency; 4]) {
    let cores = std::thread::available_parallelism().map_or(0, usize::from);
    println!(
        "preset {:?}, seed {}, {} cores shared by client and server, best of {} rounds",
        args.preset,
        args.seed,
        cores,
        args.rounds.max(1)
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
    let names = ["unary", "stream", "shm stream", "doorbell"];
    for (name, l) in names.into_iter().zip(latencies) {
        println!(
            "  {name:<10} {:>10.1} {:>10.1} {:>10.1}",
            l.p50, l.p99, l.mean
        );
    }
}

/// Prints the latency and throughput tables of the best rounds.
fn print_report(
    args: &Args,
    results: &Results,
    agents: usize,
    uavs_per_arena: usize,
) -> anyhow::Result<()> {
    let (
        Some(unary),
        [Some(stream), Some(shm_stream), Some(doorbell)],
        Some(b_unary),
        [Some(b_stream), Some(b_shm), Some(b_doorbell)],
        Some(local),
        Some(codec),
    ) = (
        results.unary,
        results.stream,
        results.batch_unary,
        results.batch_stream,
        results.in_process,
        results.in_process_codec,
    )
    else {
        anyhow::bail!("no round ran");
    };

    print_latency(args, [unary, stream, shm_stream, doorbell]);
    println!();
    println!(
        "{} arenas × {} UAVs batched Step, {} steps:",
        args.arenas, uavs_per_arena, args.batch_steps
    );
    println!(
        "  {:<13} {:>15} {:>12} {:>14} {:>15} {:>15}",
        "mode", "agent-steps/s", "p50 step ms", "vs in-process", "client CPU µs", "server CPU µs"
    );
    let us = |v: Option<f64>| v.map_or_else(|| "-".to_owned(), |v| format!("{v:.0}"));
    let lane_names = ["stream", "shm", "doorbell"].map(|p| format!("{p} ×{}", args.lanes));
    let mut rows = vec![("unary", b_unary)];
    for (k, batch) in [b_stream, b_shm, b_doorbell].into_iter().enumerate() {
        rows.push((PATHS[k], batch));
        if let Some(t) = results.lanes[k] {
            rows.push((lane_names[k].as_str(), t));
        }
    }
    let ceiling = |rate: f64, cpu: Option<f64>| Throughput {
        agent_steps_per_s: rate,
        p50_step_ms: 1e3 * agents as f64 / rate,
        cpu_us: (cpu, None),
    };
    rows.push((
        "in-proc+codec",
        ceiling(codec, results.in_process_codec_cpu),
    ));
    rows.push(("in-process", ceiling(local, results.in_process_cpu)));
    for (name, t) in rows {
        println!(
            "  {name:<13} {:>15.0} {:>12.3} {:>13.1}% {:>15} {:>15}",
            t.agent_steps_per_s,
            t.p50_step_ms,
            100.0 * t.agent_steps_per_s / local,
            us(t.cpu_us.0),
            us(t.cpu_us.1)
        );
    }
    println!("  (CPU: per step, all threads of each process; in-process rows: mean step time)");
    Ok(())
}
