//! `uav-env-server`: parses flags, starts logging, binds, prints the bound address as one JSON
//! line on stdout, and serves until SIGTERM or Ctrl-C. `uav-env-server probe` asks a running
//! server's health service instead (for container health checks).

use std::io::Write;
use std::path::PathBuf;
use std::process::ExitCode;
use std::time::Duration;

use anyhow::Context;
use clap::{Parser, Subcommand, ValueEnum};
use uav_env_server::probe::{self, ProbeOptions};
use uav_env_server::{AuthTokens, ServerConfig, TlsSettings};

/// Serve multi-UAV collision-avoidance arenas over gRPC (uav_env.v1).
#[derive(Debug, Parser)]
// A later flag overrides an earlier one, so wrappers (LocalServer, a container CMD) can append
// their own `--host`/`--port` after the defaults they pass.
#[command(
    version,
    about,
    args_conflicts_with_subcommands = true,
    args_override_self = true
)]
struct Cli {
    #[command(subcommand)]
    command: Option<Command>,
    #[command(flatten)]
    serve: ServeArgs,
}

#[derive(Debug, Subcommand)]
enum Command {
    /// Ask a server's gRPC health service whether it is SERVING; exit 0 if so, 1 if not.
    Probe(ProbeArgs),
}

/// The server's flags (the default command).
#[derive(Debug, clap::Args)]
struct ServeArgs {
    /// Address to bind (0.0.0.0 in containers).
    #[arg(long, default_value = "127.0.0.1")]
    host: String,
    /// Port to bind; 0 picks a free one (read it from the first stdout line).
    #[arg(long, default_value_t = 50051)]
    port: u16,
    /// Open sessions at most (0: no limit).
    #[arg(long, default_value_t = ServerConfig::default().max_sessions)]
    max_sessions: usize,
    /// Arenas per session at most (0: no limit).
    #[arg(long, default_value_t = ServerConfig::default().max_arenas_per_session)]
    max_arenas_per_session: usize,
    /// Seconds after which an unused session is closed (0: never).
    #[arg(long, default_value_t = ServerConfig::default().session_idle_timeout.as_secs())]
    session_idle_timeout: u64,
    /// Threads that step arenas (0: one per core).
    #[arg(long, default_value_t = 0)]
    threads: usize,
    /// Microseconds of one round of a long step; between rounds the step threads serve other
    /// sessions' waiting calls, so a heavy session cannot starve a light one (0: no rounds).
    #[arg(long, default_value_t = ServerConfig::default().step_quantum.as_micros() as u64)]
    step_quantum_us: u64,
    /// Seconds that in-flight calls and open streams get to end after SIGTERM; connections
    /// still open then (e.g. a health Watch without a deadline) are closed.
    #[arg(long, default_value_t = ServerConfig::default().shutdown_grace.as_secs_f64())]
    shutdown_grace: f64,
    /// Largest request or response message in bytes (0: no limit).
    #[arg(long, default_value_t = ServerConfig::default().max_message_bytes)]
    max_message_bytes: usize,
    /// Connections open at once at most; more wait in the listen backlog until one closes.
    /// Default: 1024, or less where the open-files limit (raised to its hard limit at start)
    /// leaves less room after 256 descriptors kept for sessions.
    #[arg(long)]
    max_connections: Option<usize>,
    /// Connections open at once from one client IP address at most; more are reset as they
    /// arrive. Behind a proxy, load balancer or NAT every client shares the proxy's address:
    /// raise it there, or 0 for no limit per address. Default: a quarter of --max-connections.
    #[arg(long)]
    max_connections_per_ip: Option<usize>,
    /// HTTP/2 streams (calls in flight) one connection may have open at once, advertised as
    /// SETTINGS_MAX_CONCURRENT_STREAMS; gRPC clients queue calls past it, and a stream a client
    /// opens past it anyway is refused (REFUSED_STREAM). At least 1.
    #[arg(long, default_value_t = ServerConfig::default().max_streams_per_connection)]
    max_streams_per_connection: u32,
    /// Seconds a new connection gets for its TLS handshake and HTTP/2 preface; a socket that
    /// sends nothing in that time is closed.
    #[arg(long, default_value_t = ServerConfig::default().handshake_timeout.as_secs_f64())]
    handshake_timeout: f64,
    /// Seconds between HTTP/2 keepalive pings (and the TCP keepalive idle time): a peer that
    /// answers no ping for min(this, 20) seconds is disconnected.
    #[arg(long, default_value_t = ServerConfig::default().keepalive_interval.as_secs_f64())]
    keepalive_interval: f64,
    /// Memory every session and shared-memory file together may hold, charged before each is
    /// allocated (CreateSession, MapSharedMemory): bytes or with a unit (2GiB, 512MiB); 0 means
    /// no limit. Default: 75% of the cgroup's memory limit (or of the machine's memory) less
    /// 64 MiB, and no more than 75% of the room that RLIMIT_AS and RLIMIT_DATA (`ulimit -v`,
    /// `ulimit -d`) leave above what the process maps at start.
    #[arg(long, value_parser = uav_env_server::budget::parse_bytes)]
    memory_budget: Option<u64>,
    /// Work one Step of a session may cost, in work units summed over its arenas (about 1 ns of
    /// one core each; see BENCHMARKS.md); a session over it is refused at CreateSession. 0
    /// means no limit.
    #[arg(long, default_value_t = ServerConfig::default().max_step_work)]
    max_step_work: u64,
    /// Serve Prometheus metrics at http://<metrics-host>:<port>/metrics (0 picks a free port,
    /// announced as "metrics" on the first stdout line). Off unless given.
    #[arg(long)]
    metrics_port: Option<u16>,
    /// Address the metrics endpoint binds (default: --host).
    #[arg(long, requires = "metrics_port")]
    metrics_host: Option<String>,
    /// Log line format on stderr.
    #[arg(long, value_enum, default_value_t = LogFormat::Text)]
    log_format: LogFormat,
    /// PEM certificate chain: serve gRPC over TLS (needs --tls-key).
    #[arg(long, requires = "tls_key")]
    tls_cert: Option<PathBuf>,
    /// PEM private key of --tls-cert.
    #[arg(long, requires = "tls_cert")]
    tls_key: Option<PathBuf>,
    /// PEM CA bundle: require client certificates signed by it (mutual TLS).
    #[arg(long, requires = "tls_cert")]
    tls_client_ca: Option<PathBuf>,
    /// File of accepted bearer tokens, one per line: the API and reflection then require
    /// `authorization: Bearer <token>` (health stays open).
    #[arg(long)]
    auth_token_file: Option<PathBuf>,
    /// Shut down, as on SIGTERM, once standard input reaches its end: a parent that starts the
    /// server with a pipe on stdin stops it by exiting, however it exits (even SIGKILLed).
    #[arg(long)]
    exit_on_stdin_eof: bool,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, ValueEnum)]
enum LogFormat {
    /// Human-readable lines.
    Text,
    /// One JSON object per line, for log collectors.
    Json,
}

/// `probe`'s flags.
#[derive(Debug, clap::Args)]
struct ProbeArgs {
    /// Server to ask, host:port.
    #[arg(long, default_value = "127.0.0.1:50051")]
    addr: String,
    /// Service to ask about ("" for the whole server).
    #[arg(long, default_value = probe::DEFAULT_SERVICE)]
    service: String,
    /// Seconds to wait for the answer.
    #[arg(long, default_value_t = 3.0)]
    timeout: f64,
    /// PEM CA to verify the server's certificate: probe over TLS.
    #[arg(long)]
    tls_ca: Option<PathBuf>,
    /// Name the server's certificate must carry (default: the host of --addr).
    #[arg(long, requires = "tls_ca")]
    tls_server_name: Option<String>,
    /// PEM client certificate, for servers that require mutual TLS (needs --tls-key).
    #[arg(long, requires_all = ["tls_ca", "tls_key"])]
    tls_cert: Option<PathBuf>,
    /// PEM key of --tls-cert.
    #[arg(long, requires = "tls_cert")]
    tls_key: Option<PathBuf>,
}

fn main() -> ExitCode {
    let cli = Cli::parse();
    let runtime = match tokio::runtime::Runtime::new() {
        Ok(r) => r,
        Err(e) => {
            eprintln!("uav-env-server: cannot start the async runtime: {e}");
            return ExitCode::FAILURE;
        }
    };
    let result = match cli.command {
        Some(Command::Probe(args)) => runtime.block_on(run_probe(args)),
        None => runtime
            .block_on(serve(cli.serve))
            .map(|()| ExitCode::SUCCESS),
    };
    result.unwrap_or_else(|e| {
        eprintln!("uav-env-server: {e:#}");
        ExitCode::FAILURE
    })
}

fn init_logging(format: LogFormat) {
    let filter = tracing_subscriber::EnvFilter::try_from_default_env()
        .unwrap_or_else(|_| tracing_subscriber::EnvFilter::new("info"));
    let builder = tracing_subscriber::fmt()
        .with_env_filter(filter)
        .with_writer(std::io::stderr);
    match format {
        LogFormat::Text => builder
            .with_ansi(std::io::IsTerminal::is_terminal(&std::io::stderr()))
            .init(),
        LogFormat::Json => builder.json().with_current_span(false).init(),
    }
}

async fn serve(args: ServeArgs) -> anyhow::Result<()> {
    init_logging(args.log_format);
    let config = server_config(&args)?;
    let listener = tokio::net::TcpListener::bind((args.host.as_str(), args.port))
        .await
        .with_context(|| format!("cannot bind {}:{}", args.host, args.port))?;
    let addr = listener.local_addr()?;
    let metrics_listener = match args.metrics_port {
        Some(port) => {
            let host = args.metrics_host.as_deref().unwrap_or(&args.host);
            let l = tokio::net::TcpListener::bind((host, port))
                .await
                .with_context(|| format!("cannot bind the metrics endpoint {host}:{port}"))?;
            Some(l)
        }
        None => None,
    };
    let metrics_addr = metrics_listener
        .as_ref()
        .map(tokio::net::TcpListener::local_addr)
        .transpose()?;
    announce(&config, addr, metrics_addr)?;
    let shutdown = shutdown_signal(args.exit_on_stdin_eof);
    uav_env_server::serve(config, listener, metrics_listener, shutdown).await?;
    Ok(())
}

/// The server's settings from the flags, each checked (TLS files read, tokens loaded).
fn server_config(args: &ServeArgs) -> anyhow::Result<ServerConfig> {
    let tls = match (&args.tls_cert, &args.tls_key) {
        (Some(cert), Some(key)) => {
            let tls = TlsSettings::from_files(cert, key, args.tls_client_ca.as_deref())?;
            tls.check()?;
            Some(tls)
        }
        _ => None,
    };
    let auth = args
        .auth_token_file
        .as_deref()
        .map(AuthTokens::from_file)
        .transpose()?;
    let max_connections = max_connections(args.max_connections)?;
    Ok(ServerConfig {
        max_sessions: no_limit_if_zero(args.max_sessions),
        max_arenas_per_session: no_limit_if_zero(args.max_arenas_per_session),
        session_idle_timeout: Duration::from_secs(args.session_idle_timeout),
        threads: args.threads,
        step_quantum: Duration::from_micros(args.step_quantum_us),
        shutdown_grace: seconds("--shutdown-grace", args.shutdown_grace, 0.0, 86_400.0)?,
        max_message_bytes: no_limit_if_zero(args.max_message_bytes),
        max_connections,
        max_connections_per_ip: match args.max_connections_per_ip {
            None => Some(uav_env_server::per_address::default_limit(max_connections)),
            Some(0) => None,
            Some(n) => Some(n),
        },
        max_streams_per_connection: match args.max_streams_per_connection {
            0 => anyhow::bail!(
                "--max-streams-per-connection must be at least 1 (a connection with no streams \
                 could make no call)"
            ),
            n => n,
        },
        handshake_timeout: seconds(
            "--handshake-timeout",
            args.handshake_timeout,
            0.001,
            3_600.0,
        )?,
        keepalive_interval: seconds(
            "--keepalive-interval",
            args.keepalive_interval,
            0.01,
            86_400.0,
        )?,
        memory_budget: args
            .memory_budget
            .unwrap_or_else(uav_env_server::budget::default_memory_budget),
        max_step_work: args.max_step_work,
        tls,
        auth,
        ..ServerConfig::default()
    })
}

/// Prints the one JSON line launchers wait for (address, version, metrics, TLS) and logs the
/// settings served.
fn announce(
    config: &ServerConfig,
    addr: std::net::SocketAddr,
    metrics_addr: Option<std::net::SocketAddr>,
) -> anyhow::Result<()> {
    let mut announcement = serde_json::json!({
        "listening": addr.to_string(),
        "version": env!("CARGO_PKG_VERSION"),
    });
    if let Some(m) = metrics_addr {
        announcement["metrics"] = m.to_string().into();
    }
    if config.tls.is_some() {
        announcement["tls"] = true.into();
    }
    let mut out = std::io::stdout().lock();
    writeln!(out, "{announcement}")?;
    out.flush()?;
    drop(out);
    tracing::info!(
        %addr,
        metrics = %metrics_addr.map_or_else(|| "off".to_owned(), |a| a.to_string()),
        tls = config.tls.is_some(),
        mutual_tls = config.tls.as_ref().is_some_and(TlsSettings::is_mutual),
        auth = config.auth.is_some(),
        max_connections = config.max_connections,
        max_connections_per_ip = config.max_connections_per_ip.unwrap_or(0),
        max_streams_per_connection = config.max_streams_per_connection,
        session_idle_timeout_s = config.session_idle_timeout.as_secs(),
        memory_budget_mib = config.memory_budget >> 20,
        max_step_work = config.max_step_work,
        "serving uav_env.v1"
    );
    Ok(())
}

/// A flag's seconds as a duration, checked to be finite and in `[min, max]`.
fn seconds(flag: &str, value: f64, min: f64, max: f64) -> anyhow::Result<Duration> {
    if !(value.is_finite() && (min..=max).contains(&value)) {
        anyhow::bail!("{flag} must be a number of seconds from {min} to {max}, got {value}");
    }
    Ok(Duration::from_secs_f64(value))
}

/// A limit flag's value: 0 means no limit (as `ServerLimits` reports it).
fn no_limit_if_zero(value: usize) -> usize {
    if value == 0 { usize::MAX } else { value }
}

/// `--max-connections`, checked against the open-files limit (raised to the hard limit first),
/// or the default that limit allows.
fn max_connections(flag: Option<usize>) -> anyhow::Result<usize> {
    use uav_env_server::connections;
    let open_files = connections::raise_open_files_limit();
    let capacity = open_files.map_or(usize::MAX, connections::connection_capacity);
    let default = ServerConfig::default().max_connections;
    match flag {
        None => Ok(default.min(capacity)),
        Some(0) => anyhow::bail!("--max-connections must be at least 1"),
        Some(n) if n > capacity => anyhow::bail!(
            "--max-connections {n} exceeds what the open-files limit allows: RLIMIT_NOFILE is {}, \
             of which {} are kept for sessions and logs, so at most {capacity}; raise `ulimit -n` \
             or lower --max-connections",
            open_files.unwrap_or(0),
            open_files.unwrap_or(0).saturating_sub(capacity as u64),
        ),
        Some(n) => Ok(n),
    }
}

async fn run_probe(args: ProbeArgs) -> anyhow::Result<ExitCode> {
    let read =
        |p: &PathBuf| std::fs::read(p).with_context(|| format!("cannot read {}", p.display()));
    let identity = match (&args.tls_cert, &args.tls_key) {
        (Some(c), Some(k)) => Some((read(c)?, read(k)?)),
        _ => None,
    };
    if !(args.timeout.is_finite() && args.timeout > 0.0) {
        anyhow::bail!("--timeout must be a positive number of seconds");
    }
    let options = ProbeOptions {
        addr: args.addr,
        service: args.service,
        timeout: Duration::from_secs_f64(args.timeout),
        tls_ca_pem: args.tls_ca.as_ref().map(read).transpose()?,
        tls_server_name: args.tls_server_name,
        tls_identity: identity,
    };
    match probe::check(&options).await {
        Ok(status) => {
            let name = status.as_str_name();
            let serving = status == tonic_health::pb::health_check_response::ServingStatus::Serving;
            println!("{}: {name}", options.addr);
            Ok(if serving {
                ExitCode::SUCCESS
            } else {
                ExitCode::FAILURE
            })
        }
        Err(e) => {
            // Transport errors keep the reason (refused, handshake failed, ...) in their sources.
            let mut message = e.to_string();
            let mut source = std::error::Error::source(&e);
            while let Some(s) = source {
                message = format!("{message}: {s}");
                source = s.source();
            }
            eprintln!("uav-env-server probe {}: {message}", options.addr);
            Ok(ExitCode::FAILURE)
        }
    }
}

/// Completes once standard input reaches its end (or cannot be read). The read runs on a
/// plain thread, not tokio's blocking pool: a read still pending at exit must not hold up the
/// runtime's shutdown, and a detached thread ends with the process.
async fn stdin_closed() {
    let (done, closed) = tokio::sync::oneshot::channel::<()>();
    let spawned = std::thread::Builder::new()
        .name("stdin-eof".into())
        .spawn(move || {
            let mut buf = [0_u8; 256];
            let mut stdin = std::io::stdin().lock();
            while matches!(std::io::Read::read(&mut stdin, &mut buf), Ok(n) if n > 0) {}
            let _ = done.send(());
        });
    match spawned {
        // A dropped sender (the thread ended) completes the receiver too.
        Ok(_) => {
            let _ = closed.await;
        }
        Err(e) => {
            tracing::warn!(error = %e, "cannot watch stdin; --exit-on-stdin-eof is ignored");
            std::future::pending::<()>().await;
        }
    }
}

/// Completes on Ctrl-C or SIGTERM, and with `stdin_eof` when standard input ends.
async fn shutdown_signal(stdin_eof: bool) {
    let eof = async {
        if stdin_eof {
            stdin_closed().await;
            tracing::info!("standard input closed: shutting down");
        } else {
            std::future::pending::<()>().await;
        }
    };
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
        _ = eof => {}
    }
}
