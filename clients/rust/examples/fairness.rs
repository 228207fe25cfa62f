//! A light session's Step latency while a heavy neighbour saturates the step pool.
//!
//! A 1-arena `paper-crossing` session steps back to back alone (idle), then again while
//! `--heavy-clients` other connections each step a `--heavy-arenas`-arena `--heavy-preset`
//! session as fast as the server answers. Prints p50/p99/max of the light session's round
//! trip for both, and the heavy sessions' throughput.
//!
//! ```text
//! cargo build --release -p uav-env-server
//! cargo run --release -p uav-env-client --example fairness -- --threads 1
//! ```

use std::sync::Arc;
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::time::{Duration, Instant};

use clap::Parser;
use uav_env_client::{Client, LocalServer, SessionOptions};

/// Command-line arguments.
#[derive(Debug, Parser)]
#[command(about = "light-session latency beside a heavy one")]
struct Args {
    /// Server address; without it a LocalServer is spawned with `--threads`.
    #[arg(long)]
    server: Option<String>,
    /// Step threads of the spawned server.
    #[arg(long, default_value_t = 1)]
    threads: usize,
    /// `--step-quantum-us` of the spawned server (default: the server's).
    #[arg(long)]
    step_quantum_us: Option<u64>,
    /// Preset of the heavy sessions.
    #[arg(long, default_value = "city-3d")]
    heavy_preset: String,
    /// Arenas of each heavy session.
    #[arg(long, default_value_t = 512)]
    heavy_arenas: u32,
    /// Heavy sessions, each on its own connection.
    #[arg(long, default_value_t = 1)]
    heavy_clients: usize,
    /// The heavy clients step through shared memory and its doorbell (no message encoding,
    /// so only the step pool is shared, not the CPU the messages would take).
    #[arg(long)]
    heavy_doorbell: bool,
    /// Seconds of each measurement.
    #[arg(long, default_value_t = 5.0)]
    seconds: f64,
}

/// Steps a 1-arena session for `seconds`; returns the sorted round trips.
async fn light(addr: &str, seconds: f64) -> anyhow::Result<Vec<Duration>> {
    let client = Client::connect(addr).await?;
    let session = client
        .create_session(SessionOptions::new("paper-crossing", 1))
        .await?;
    session.reset(None, &[]).await?;
    let actions = vec![0.0f32; session.uavs_per_arena() * session.act_dim()];
    let mut took = Vec::new();
    let end = Instant::now() + Duration::from_secs_f64(seconds);
    while Instant::now() < end {
        let t = Instant::now();
        session.step(&actions).await?;
        took.push(t.elapsed());
    }
    session.close().await?;
    took.sort_unstable();
    Ok(took)
}

fn quantile(sorted: &[Duration], q: f64) -> f64 {
    let i = ((sorted.len() as f64 - 1.0) * q).round() as usize;
    sorted.get(i).map_or(f64::NAN, |d| d.as_secs_f64() * 1e3)
}

fn row(name: &str, took: &[Duration]) {
    println!(
        "{name:<22} {:>7} steps  p50 {:>8.3} ms  p99 {:>8.3} ms  max {:>8.3} ms",
        took.len(),
        quantile(took, 0.5),
        quantile(took, 0.99),
        quantile(took, 1.0)
    );
}

/// Heavy client `k`: on a thread and runtime of its own, as another process would be (decoding
/// its large responses must not delay the light client's tasks), it steps its session until
/// `stop`, counting its steps into `steps`.
fn spawn_heavy(
    args: &Args,
    addr: &str,
    k: usize,
    stop: Arc<AtomicBool>,
    steps: Arc<AtomicU64>,
) -> std::thread::JoinHandle<anyhow::Result<()>> {
    let addr = addr.to_owned();
    let (preset, arenas, doorbell) = (
        args.heavy_preset.clone(),
        args.heavy_arenas,
        args.heavy_doorbell,
    );
    std::thread::spawn(move || {
        let runtime = tokio::runtime::Builder::new_current_thread()
            .enable_all()
            .build()?;
        runtime.block_on(async move {
            let client = Client::connect(&addr).await?;
            let mut options = SessionOptions::new(preset, arenas);
            options.seed = 100 + k as u64;
            let session = client.create_session(options).await?;
            session.reset(None, &[]).await?;
            let n = session.num_arenas() * session.uavs_per_arena() * session.act_dim();
            let actions = vec![0.1f32; n];
            let mut stream = if doorbell {
                Some(session.stream_shared().await?)
            } else {
                None
            };
            while !stop.load(Ordering::Relaxed) {
                match &mut stream {
                    Some(s) => s.step(&actions).await.map(drop)?,
                    None => session.step(&actions).await.map(drop)?,
                }
                steps.fetch_add(1, Ordering::Relaxed);
            }
            if let Some(s) = stream {
                s.close().await?;
            }
            session.close().await?;
            anyhow::Ok(())
        })
    })
}

#[tokio::main(flavor = "current_thread")]
async fn main() -> anyhow::Result<()> {
    let args = Args::parse();
    let local = match &args.server {
        Some(_) => None,
        None => {
            let mut flags = vec!["--threads".to_owned(), args.threads.to_string()];
            if let Some(q) = args.step_quantum_us {
                flags.extend(["--step-quantum-us".to_owned(), q.to_string()]);
            }
            Some(LocalServer::start_with_args(flags)?)
        }
    };
    let addr = args
        .server
        .clone()
        .or_else(|| local.as_ref().map(|l| l.addr().to_owned()))
        .unwrap_or_default();
    let idle = light(&addr, args.seconds).await?;

    let stop = Arc::new(AtomicBool::new(false));
    let heavy_steps = Arc::new(AtomicU64::new(0));
    let heavy: Vec<_> = (0..args.heavy_clients)
        .map(|k| spawn_heavy(&args, &addr, k, Arc::clone(&stop), Arc::clone(&heavy_steps)))
        .collect();
    // Let the heavy sessions start stepping first.
    while heavy_steps.load(Ordering::Relaxed) < args.heavy_clients as u64 * 2 {
        tokio::time::sleep(Duration::from_millis(10)).await;
    }
    let t = Instant::now();
    let before = heavy_steps.load(Ordering::Relaxed);
    let loaded = light(&addr, args.seconds).await?;
    let heavy_rate =
        (heavy_steps.load(Ordering::Relaxed) - before) as f64 / t.elapsed().as_secs_f64();
    stop.store(true, Ordering::Relaxed);
    for h in heavy {
        h.join()
            .map_err(|_| anyhow::anyhow!("a heavy client panicked"))??;
    }
    println!(
        "server threads {}, step quantum {}, heavy: {} x {} arenas of {}{} ({heavy_rate:.1} steps/s together)",
        args.threads,
        args.step_quantum_us
            .map_or_else(|| "default".to_owned(), |q| format!("{q} us")),
        args.heavy_clients,
        args.heavy_arenas,
        args.heavy_preset,
        if args.heavy_doorbell {
            " on doorbells"
        } else {
            ""
        }
    );
    row("light, alone", &idle);
    row("light, heavy beside", &loaded);
    println!(
        "p99 ratio {:.2}",
        quantile(&loaded, 0.99) / quantile(&idle, 0.99)
    );
    Ok(())
}
