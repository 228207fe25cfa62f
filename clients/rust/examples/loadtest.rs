//! Bounded loopback load test: N concurrent clients for T seconds, each looping
//! create → reset → a burst of steps → close on its own connection. Reports throughput, Step
//! latency percentiles, the error count and the server's RSS before, during and after, then
//! runs a second, shorter round to show memory does not grow round over round (no leak) and
//! that it goes back to the OS after the sessions close.
//!
//! ```text
//! cargo build --release -p uav-env-server
//! cargo run --release -p uav-env-client --example loadtest -- --clients 64 --seconds 60
//! ```
//! Exits non-zero if any call failed. Talks only to a server it starts on 127.0.0.1.

use std::time::{Duration, Instant};

use clap::Parser;
use uav_env_client::{Client, LocalServer, SessionOptions};

/// Command-line arguments.
#[derive(Debug, Parser)]
struct Args {
    /// Concurrent clients.
    #[arg(long, default_value_t = 64)]
    clients: usize,
    /// Seconds of the main round (the second round runs a third of it).
    #[arg(long, default_value_t = 60)]
    seconds: u64,
}

/// Resident set size of `pid` in MiB, from /proc.
fn rss_mib(pid: u32) -> f64 {
    std::fs::read_to_string(format!("/proc/{pid}/status"))
        .ok()
        .and_then(|s| {
            s.lines().find(|l| l.starts_with("VmRSS:")).and_then(|l| {
                l.split_whitespace()
                    .nth(1)
                    .and_then(|kb| kb.parse::<f64>().ok())
            })
        })
        .map(|kb| kb / 1024.0)
        .unwrap_or(f64::NAN)
}

#[derive(Default)]
struct Tally {
    steps: u64,
    sessions: u64,
    errors: u64,
    latencies_us: Vec<u64>,
}

async fn worker(addr: String, id: usize, deadline: Instant) -> Tally {
    let mut t = Tally::default();
    let client = match Client::connect(&addr).await {
        Ok(c) => c,
        Err(e) => {
            eprintln!("client {id}: connect: {e}");
            t.errors += 1;
            return t;
        }
    };
    let mut round = 0u64;
    while Instant::now() < deadline {
        round += 1;
        let preset = if (id + round as usize).is_multiple_of(3) {
            "dynamic"
        } else {
            "paper-crossing"
        };
        let arenas = 1 + ((id as u32 * 7 + round as u32) % 16);
        let mut opts = SessionOptions::new(preset, arenas);
        opts.seed = id as u64 * 1000 + round;
        let session = match client.create_session(opts).await {
            Ok(s) => s,
            Err(e) => {
                eprintln!("client {id}: create: {e}");
                t.errors += 1;
                continue;
            }
        };
        t.sessions += 1;
        if let Err(e) = session.reset(None, &[]).await {
            eprintln!("client {id}: reset: {e}");
            t.errors += 1;
        }
        let actions = vec![0.3_f32; session.shape().action_len()];
        for _ in 0..(20 + (round % 5) * 20) {
            let start = Instant::now();
            match session.step(&actions).await {
                Ok(_) => {
                    t.steps += 1;
                    t.latencies_us.push(start.elapsed().as_micros() as u64);
                }
                Err(e) => {
                    eprintln!("client {id}: step: {e}");
                    t.errors += 1;
                    break;
                }
            }
        }
        if let Err(e) = session.close().await {
            eprintln!("client {id}: close: {e}");
            t.errors += 1;
        }
    }
    t
}

async fn round(addr: &str, clients: usize, seconds: u64, pid: u32) -> (Tally, f64, Duration) {
    let start = Instant::now();
    let deadline = start + Duration::from_secs(seconds);
    let handles: Vec<_> = (0..clients)
        .map(|i| tokio::spawn(worker(addr.to_string(), i, deadline)))
        .collect();
    let sampler = tokio::spawn(async move {
        let mut peak = 0.0_f64;
        while Instant::now() < deadline {
            peak = peak.max(rss_mib(pid));
            tokio::time::sleep(Duration::from_millis(250)).await;
        }
        peak
    });
    let mut total = Tally::default();
    for h in handles {
        let t = h.await.unwrap_or_default();
        total.steps += t.steps;
        total.sessions += t.sessions;
        total.errors += t.errors;
        total.latencies_us.extend(t.latencies_us);
    }
    let peak = sampler.await.unwrap_or(f64::NAN);
    (total, peak, start.elapsed())
}

fn percentile(sorted: &[u64], p: f64) -> f64 {
    if sorted.is_empty() {
        return f64::NAN;
    }
    sorted[((sorted.len() - 1) as f64 * p).round() as usize] as f64 / 1000.0
}

#[tokio::main]
async fn main() -> anyhow::Result<()> {
    let args = Args::parse();
    let server = LocalServer::start_with_args(["--max-sessions", "256"])?;
    let pid = server.pid();
    tokio::time::sleep(Duration::from_millis(300)).await;
    let before = rss_mib(pid);

    let (main, peak, took) = round(server.addr(), args.clients, args.seconds, pid).await;
    tokio::time::sleep(Duration::from_secs(2)).await;
    let after = rss_mib(pid);
    let (second, peak2, _) =
        round(server.addr(), args.clients, (args.seconds / 3).max(1), pid).await;
    tokio::time::sleep(Duration::from_secs(2)).await;
    let after2 = rss_mib(pid);

    let mut lat = main.latencies_us.clone();
    lat.sort_unstable();
    let secs = took.as_secs_f64();
    println!("load: {} clients x {secs:.0} s on loopback", args.clients);
    println!("| metric | value |\n|---|---|");
    println!("| sessions created and closed | {} |", main.sessions);
    println!(
        "| Step calls | {} ({:.0}/s) |",
        main.steps,
        main.steps as f64 / secs
    );
    println!(
        "| Step p50 / p99 | {:.2} ms / {:.2} ms |",
        percentile(&lat, 0.5),
        percentile(&lat, 0.99)
    );
    println!(
        "| errors | {} (second round: {}) |",
        main.errors, second.errors
    );
    println!("| server RSS before / peak / after | {before:.1} / {peak:.1} / {after:.1} MiB |");
    println!("| second round peak / after | {peak2:.1} / {after2:.1} MiB |");
    let returned = (peak - after) / (peak - before).max(1e-9);
    println!(
        "| memory returned after close | {:.0}% of the peak's growth |",
        100.0 * returned
    );
    let leak = after2 > after * 1.10 + 8.0;
    println!(
        "| memory growth round over round | {:+.1} MiB ({}) |",
        after2 - after,
        if leak { "LEAK?" } else { "none" }
    );
    if main.errors + second.errors > 0 {
        anyhow::bail!("{} calls failed", main.errors + second.errors);
    }
    if leak {
        anyhow::bail!("server memory grew from {after:.1} to {after2:.1} MiB between rounds");
    }
    if returned < 0.5 {
        anyhow::bail!(
            "server RSS stayed at {after:.1} MiB after every session closed (peak {peak:.1})"
        );
    }
    Ok(())
}
