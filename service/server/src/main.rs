//! `uav-env-server`: parses flags, starts logging, binds, prints the bound address as one JSON
//! line on stdout, and serves until SIGTERM or Ctrl-C.

use std::io::Write;
use std::time::Duration;

use anyhow::Context;
use clap::Parser;
use uav_env_server::ServerConfig;

/// Serve multi-UAV collision-avoidance arenas over gRPC (uav_env.v1).
#[derive(Debug, Parser)]
#[command(version, about)]
struct Args {
    /// Address to bind.
    #[arg(long, default_value = "127.0.0.1")]
    host: String,
    /// Port to bind; 0 picks a free one (read it from the first stdout line).
    #[arg(long, default_value_t = 50051)]
    port: u16,
    /// Open sessions at most.
    #[arg(long, default_value_t = ServerConfig::default().max_sessions)]
    max_sessions: usize,
    /// Arenas per session at most.
    #[arg(long, default_value_t = ServerConfig::default().max_arenas_per_session)]
    max_arenas_per_session: usize,
    /// Seconds after which an unused session is closed.
    #[arg(long, default_value_t = ServerConfig::default().session_idle_timeout.as_secs())]
    session_idle_timeout: u64,
    /// Threads that step arenas (0: one per core).
    #[arg(long, default_value_t = 0)]
    threads: usize,
    /// Largest request or response message in bytes.
    #[arg(long, default_value_t = ServerConfig::default().max_message_bytes)]
    max_message_bytes: usize,
}

#[tokio::main]
async fn main() -> anyhow::Result<()> {
    let args = Args::parse();
    tracing_subscriber::fmt()
        .with_env_filter(
            tracing_subscriber::EnvFilter::try_from_default_env()
                .unwrap_or_else(|_| tracing_subscriber::EnvFilter::new("info")),
        )
        .with_writer(std::io::stderr)
        .with_ansi(std::io::IsTerminal::is_terminal(&std::io::stderr()))
        .init();

    let config = ServerConfig {
        max_sessions: args.max_sessions,
        max_arenas_per_session: args.max_arenas_per_session,
        session_idle_timeout: Duration::from_secs(args.session_idle_timeout.max(1)),
        threads: args.threads,
        max_message_bytes: args.max_message_bytes,
        ..ServerConfig::default()
    };
    let listener = tokio::net::TcpListener::bind((args.host.as_str(), args.port))
        .await
        .with_context(|| format!("cannot bind {}:{}", args.host, args.port))?;
    let addr = listener.local_addr()?;
    {
        let mut out = std::io::stdout().lock();
        writeln!(
            out,
            "{}",
            serde_json::json!({"listening": addr.to_string(), "version": env!("CARGO_PKG_VERSION")})
        )?;
        out.flush()?;
    }
    tracing::info!(%addr, "serving uav_env.v1");
    uav_env_server::run(config, listener, shutdown_signal()).await?;
    Ok(())
}

/// Completes on Ctrl-C or SIGTERM.
async fn shutdown_signal() {
    let ctrl_c = async {
        if let Err(e) = tokio::signal::ctrl_c().await {
            tracing::warn!(error = %e, "cannot listen for Ctrl-C");
            std::future::pending::<()>().await;
        }
    };
    #[cfg(unix)]
    let term = async {
        match tokio::signal::unix::signal(tokio::signal::unix::SignalKind::terminate()) {
            Ok(mut s) => {
                s.recv().await;
            }
            Err(e) => {
                tracing::warn!(error = %e, "cannot listen for SIGTERM");
                std::future::pending::<()>().await;
            }
        }
    };
    #[cfg(not(unix))]
    let term = std::future::pending::<()>();
    tokio::select! {
        _ = ctrl_c => {}
        _ = term => {}
    }
}
