//! `uav-env-server`: the gRPC service (`uav_env.v1.UavEnv`) that hosts batches of multi-UAV
//! arenas for reinforcement-learning clients anywhere on the network.
//!
//! # A tour
//! - [`config`]: [`ServerConfig`], the limits and the thread count.
//! - [`connections`]: admission on the gRPC port (connection limit, handshake timeout).
//! - [`per_address`]: connections counted per client address (`--max-connections-per-ip`).
//! - [`auth`]: bearer tokens and the interceptor that checks them.
//! - [`tls`]: rustls settings of the gRPC port (and mutual TLS).
//! - [`stream`]: a connection's bytes as tonic serves them, plaintext or TLS.
//! - [`service`]: the RPC handlers; short, they decode, delegate and encode.
//! - [`pool`]: [`pool::StepPool`], where session work runs (the rayon pool, off the reactor).
//! - [`deadline`]: a call's `grpc-timeout`, so the pool drops work its client gave up on.
//! - [`registry`]: [`SessionRegistry`], the open sessions, each behind its own lock.
//! - [`budget`]: the server-wide memory budget sessions are charged against before they allocate.
//! - [`memory`]: giving freed memory back to the operating system.
//! - [`admission`]: a CreateSession validated, estimated and charged before it is built.
//! - [`session`]: one session's batch and buffers; the synchronous Reset and Step.
//! - [`exactly_once`]: a Step's `expected_step_index`: step, answer the last Step again, or refuse.
//! - [`pacing`]: long steps cut into rounds so that sessions share the step pool fairly.
//! - [`shm`]: a session's same-host shared-memory file for the Step tensors.
//! - [`doorbell`]: Steps through that file rung over a Unix socket instead of a gRPC call.
//! - [`agents`]: learners attached to one UAV slot each; the round they gather.
//! - [`agent_rounds`]: running a gathered round and each learner's view of its outcome.
//! - [`convert`]: conversions between the sim's types and the wire's (the sim never sees proto).
//! - [`error`]: [`ServiceError`] and the one mapping to gRPC status codes.
//! - [`status_codes`]: RESOURCE_EXHAUSTED for oversize requests, as documented (tonic: OUT_OF_RANGE).
//! - [`response_size`]: upper bounds of every response's encoded size, checked at CreateSession.
//! - [`redact`]: bounded echoes of client input in messages; redacted session ids in logs.
//! - [`metrics`]: Prometheus metrics, the RPC-counting tower layer and the `/metrics` endpoint.
//! - [`probe`]: the health probe behind `uav-env-server probe`.
//! - `robustness` (feature `fuzzing`): the arbitrary-request driver of the fuzzer and the
//!   proptest suite, outside the normal build.
//!
//! [`run`] serves on a listener the caller bound, until `shutdown` completes: the binary and the
//! tests share it ([`serve`] also serves metrics). Health (`grpc.health.v1.Health`) and
//! reflection are served beside the API; with tokens configured, the API and reflection require
//! one and health stays open to probes.

pub mod admission;
pub mod agent_rounds;
pub mod agents;
pub mod auth;
pub mod budget;
pub mod config;
pub mod connections;
pub mod convert;
pub mod deadline;
pub mod doorbell;
pub mod error;
pub mod exactly_once;
pub mod memory;
pub mod metrics;
pub mod pacing;
pub mod per_address;
pub mod pool;
pub mod probe;
pub mod redact;
pub mod registry;
pub mod response_size;
#[cfg(feature = "fuzzing")]
pub mod robustness;
pub mod service;
pub mod session;
pub mod shm;
pub mod status_codes;
pub mod stream;
pub mod tls;

use std::future::Future;
use std::sync::Arc;

use tokio::net::TcpListener;
use tokio::sync::watch;
use tonic::service::interceptor::InterceptedService;
use tonic::transport::Server;
use uav_env_proto::v1::uav_env_server::UavEnvServer;

pub use auth::AuthTokens;
pub use config::ServerConfig;
pub use error::ServiceError;
pub use metrics::Metrics;
pub use registry::SessionRegistry;
pub use service::UavEnvService;
pub use tls::TlsSettings;

/// Why the server could not run.
#[derive(Debug, thiserror::Error)]
pub enum RunError {
    /// The step thread pool could not start.
    #[error("cannot build the step thread pool: {0}")]
    Pool(#[from] rayon::ThreadPoolBuildError),
    /// Reflection could not load the descriptors.
    #[error("cannot build the reflection service: {0}")]
    Reflection(#[from] tonic_reflection::server::Error),
    /// The TLS certificate, key or client CA is unusable.
    #[error("TLS: {0}")]
    Tls(#[from] tls::TlsError),
    /// The transport failed.
    #[error("transport: {0}")]
    Transport(#[from] tonic::transport::Error),
}

/// Serves `uav_env.v1.UavEnv`, health and reflection on `listener` until `shutdown` completes.
/// Then health turns NOT_SERVING, streams end with UNAVAILABLE, in-flight unary calls finish,
/// and it returns; connections still open after `config.shutdown_grace` are closed.
pub async fn run(
    config: ServerConfig,
    listener: TcpListener,
    shutdown: impl Future<Output = ()> + Send,
) -> Result<(), RunError> {
    serve(config, listener, None, shutdown).await
}

/// As [`run`], and serves Prometheus metrics (`GET /metrics`, see [`metrics`]) on
/// `metrics_listener` when one is given, until the same shutdown.
pub async fn serve(
    config: ServerConfig,
    listener: TcpListener,
    metrics_listener: Option<TcpListener>,
    shutdown: impl Future<Output = ()> + Send,
) -> Result<(), RunError> {
    let config = Arc::new(config);
    let metrics = Arc::new(Metrics::new());
    // TLS first: a bad certificate fails here, before anything is spawned.
    let tls = config.tls.as_ref().map(TlsSettings::acceptor).transpose()?;
    let builder = transport(&config);
    let registry = Arc::new(SessionRegistry::with_budget(
        config.max_sessions,
        budget::MemoryBudget::new(config.memory_budget),
    ));
    let (stop_tx, stop_rx) = watch::channel(false);
    let service = UavEnvService::new(
        Arc::clone(&config),
        Arc::clone(&registry),
        step_pool(&config)?,
        stop_rx.clone(),
    )
    .with_metrics(Arc::clone(&metrics));

    let (health_reporter, health) = tonic_health::server::health_reporter();
    health_reporter
        .set_serving::<UavEnvServer<UavEnvService>>()
        .await;
    // Reflection in both versions: grpcurl and current tools speak v1; Python's
    // grpcio-reflection client and older tools only v1alpha.
    let reflection_builder = || {
        tonic_reflection::server::Builder::configure()
            .register_encoded_file_descriptor_set(uav_env_proto::FILE_DESCRIPTOR_SET)
            .register_encoded_file_descriptor_set(tonic_health::pb::FILE_DESCRIPTOR_SET)
    };
    let reflection = reflection_builder().build_v1()?;
    let reflection_v1alpha = reflection_builder().build_v1alpha()?;
    let background = spawn_background(&config, &registry, &metrics, metrics_listener, stop_rx);

    let max = config.max_message_bytes;
    // gzip-compressed requests are accepted (`grpc-encoding: gzip`); responses go
    // uncompressed: tensors of floats gain little from gzip and would pay for it on every step.
    // The size limit applies to a request once decompressed.
    let api = UavEnvServer::new(service)
        .accept_compressed(tonic::codec::CompressionEncoding::Gzip)
        .max_decoding_message_size(max)
        .max_encoding_message_size(max);
    // The API and reflection check the bearer token (a no-op without one); health does not, so
    // probes that cannot send metadata keep working.
    let auth = auth::AuthInterceptor::new(config.auth.clone());
    let api = InterceptedService::new(api, auth.clone());
    let reflection = InterceptedService::new(reflection, auth.clone());
    let reflection_v1alpha = InterceptedService::new(reflection_v1alpha, auth);
    let incoming = connections::incoming(listener, connection_admission(&config), tls);
    let (signal, grace_over) = drain(shutdown, health_reporter, stop_tx, config.shutdown_grace);
    let served = builder
        .layer(metrics::RpcMetricsLayer::new(Arc::clone(&metrics)))
        // Inside the metrics layer, so that metrics count the documented codes.
        .layer(status_codes::StatusCodesLayer)
        .add_service(health)
        .add_service(reflection)
        .add_service(reflection_v1alpha)
        .add_service(api)
        .serve_with_incoming_shutdown(incoming, signal);
    // tonic's graceful shutdown waits for every connection, and a client's stream without a
    // deadline (health Watch, reflection) would hold it forever: past the grace period the
    // server future is dropped, which closes the connections still open.
    let served = tokio::select! {
        served = served => served,
        () = grace_over => {
            tracing::warn!(grace_s = config.shutdown_grace.as_secs_f64(), "grace period over: closing the connections still open");
            Ok(())
        }
    };
    for task in background {
        task.abort();
    }
    tracing::info!("server stopped");
    Ok(served?)
}

/// The transport: large flow-control windows and keepalive pings (TLS is the accept loop's,
/// [`connections`]).
fn transport(config: &ServerConfig) -> Server {
    let builder = Server::builder();
    // Large flow-control windows: a batched Step response is hundreds of kilobytes, and the
    // 64 KiB HTTP/2 default would cost round trips of window updates on every step.
    // Clients may send frames of up to 1 MiB (the Rust client accepts as much, so it gets a
    // batched response in one DATA frame and one write).
    // Keepalive pings reap peers that vanished without closing (a pulled cable, a frozen VM).
    let ping_timeout = config
        .keepalive_interval
        .min(std::time::Duration::from_secs(20));
    // A stream limit per connection: without one hyper admits any number of concurrent calls
    // on one connection (an outside client held 20,000), each with its buffers.
    builder
        .max_concurrent_streams(Some(config.max_streams_per_connection.max(1)))
        .http2_keepalive_interval(Some(config.keepalive_interval))
        .http2_keepalive_timeout(Some(ping_timeout))
        .initial_stream_window_size(Some(8 << 20))
        .initial_connection_window_size(Some(16 << 20))
        .max_frame_size(Some(1 << 20))
}

/// The rayon pool that steps arenas, its threads named `uav-step-N`.
fn step_pool(config: &ServerConfig) -> Result<Arc<rayon::ThreadPool>, RunError> {
    Ok(Arc::new(
        rayon::ThreadPoolBuilder::new()
            .num_threads(config.threads)
            .thread_name(|i| format!("uav-step-{i}"))
            .build()?,
    ))
}

/// The gRPC port's admission settings.
fn connection_admission(config: &ServerConfig) -> connections::Admission {
    connections::Admission {
        max_connections: config.max_connections,
        max_connections_per_ip: config.max_connections_per_ip,
        // Over TLS the handshake and the preface after it, together.
        preface_timeout: Some(config.handshake_timeout),
        tcp_keepalive: Some(config.keepalive_interval),
    }
}

/// The tasks beside the gRPC server: the idle-session reaper and, with a listener, the
/// metrics endpoint. They stop when `stop` turns true; the caller aborts them after the drain.
fn spawn_background(
    config: &ServerConfig,
    registry: &Arc<SessionRegistry>,
    metrics: &Arc<Metrics>,
    metrics_listener: Option<TcpListener>,
    stop: watch::Receiver<bool>,
) -> Vec<tokio::task::JoinHandle<()>> {
    let mut tasks = vec![tokio::spawn(reap_idle_sessions(
        Arc::clone(registry),
        config.session_idle_timeout,
        stop.clone(),
    ))];
    if let Some(listener) = metrics_listener {
        tasks.push(tokio::spawn(metrics::serve(
            listener,
            Arc::clone(metrics),
            Arc::clone(registry),
            stop,
        )));
    }
    tasks
}

/// The drain: the first future completes when `shutdown` does, after turning health
/// NOT_SERVING and telling every stream to stop; the second `grace` later (never, if the
/// server ends before any shutdown began).
fn drain(
    shutdown: impl Future<Output = ()> + Send,
    health_reporter: tonic_health::server::HealthReporter,
    stop_tx: watch::Sender<bool>,
    grace: std::time::Duration,
) -> (
    impl Future<Output = ()> + Send,
    impl Future<Output = ()> + Send,
) {
    // Fires when the drain begins; the grace period counts from then.
    let (draining_tx, draining_rx) = tokio::sync::oneshot::channel::<()>();
    let signal = async move {
        shutdown.await;
        tracing::info!("shutting down: health NOT_SERVING, draining in-flight calls");
        health_reporter
            .set_not_serving::<UavEnvServer<UavEnvService>>()
            .await;
        let _ = stop_tx.send(true);
        let _ = draining_tx.send(());
    };
    let grace_over = async move {
        if draining_rx.await.is_err() {
            // The server ended before any shutdown began: nothing to time.
            std::future::pending::<()>().await;
        }
        tokio::time::sleep(grace).await;
    };
    (signal, grace_over)
}

/// Closes sessions idle for longer than `timeout` (never, if it is zero), checking a few times
/// per timeout.
async fn reap_idle_sessions(
    registry: Arc<SessionRegistry>,
    timeout: std::time::Duration,
    mut stop: watch::Receiver<bool>,
) {
    // Tick at least once a second so memory of closed sessions goes back to the OS promptly;
    // reap every quarter timeout.
    let period = if timeout.is_zero() {
        std::time::Duration::from_secs(1)
    } else {
        (timeout / 4).max(std::time::Duration::from_millis(10))
    };
    let tick_every = period.min(std::time::Duration::from_secs(1));
    let mut tick = tokio::time::interval(tick_every);
    let mut last_reap = tokio::time::Instant::now();
    loop {
        tokio::select! {
            _ = tick.tick() => {}
            _ = stopped(&mut stop) => return,
        }
        let now = tokio::time::Instant::now();
        if now.duration_since(last_reap) >= period {
            last_reap = now;
            if let Some(deadline) = idle_deadline(now, timeout) {
                let n = registry.reap_idle(deadline);
                if n > 0 {
                    tracing::info!(closed = n, "reaped idle sessions");
                }
            }
        }
        if registry.take_freed() {
            memory::release_free_memory();
        }
    }
}

/// Sessions last used before the returned instant are idle at `now`; `None` when nothing is
/// (a zero timeout, which means "never", or a timeout longer than the clock has run).
fn idle_deadline(
    now: tokio::time::Instant,
    timeout: std::time::Duration,
) -> Option<tokio::time::Instant> {
    if timeout.is_zero() {
        return None;
    }
    now.checked_sub(timeout)
}

/// Completes once the server is stopping.
pub(crate) async fn stopped(stop: &mut watch::Receiver<bool>) {
    // The guard `wait_for` returns is not `Send`; drop it here, before any caller awaits.
    let _ = stop.wait_for(|s| *s).await;
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::time::Duration;
    use uav_env_proto::v1 as pb;

    /// A registry holding one freshly created paper-crossing session.
    fn registry_with_a_session() -> Arc<SessionRegistry> {
        let config = ServerConfig::default();
        let registry = Arc::new(SessionRegistry::with_budget(
            8,
            budget::MemoryBudget::new(0),
        ));
        let req = pb::CreateSessionRequest {
            preset: "paper-crossing".into(),
            num_arenas: 1,
            autoreset_mode: pb::AutoresetMode::NextStep as i32,
            agent_done_mode: pb::AgentDoneMode::Wait as i32,
            ..Default::default()
        };
        let (state, spec, preset) =
            admission::create(&config, registry.budget(), &req).expect("admitted");
        let info = session::new_info("s".repeat(32), preset, spec);
        registry.insert(info, state).expect("inserted");
        registry
    }

    /// `--session-idle-timeout 0` means no timeout: an unused session survives an hour.
    #[tokio::test(start_paused = true)]
    async fn a_zero_idle_timeout_never_reaps() {
        let registry = registry_with_a_session();
        let (stop_tx, stop_rx) = watch::channel(false);
        let reaper = tokio::spawn(reap_idle_sessions(
            Arc::clone(&registry),
            Duration::ZERO,
            stop_rx,
        ));
        tokio::time::sleep(Duration::from_secs(3600)).await;
        assert_eq!(registry.list().len(), 1, "the session must not be reaped");
        let _ = stop_tx.send(true);
        reaper.await.expect("the reaper stops");
    }

    /// A nonzero timeout still reaps, once the session has been idle for it.
    #[tokio::test(start_paused = true)]
    async fn an_idle_timeout_reaps_after_it() {
        let registry = registry_with_a_session();
        let (stop_tx, stop_rx) = watch::channel(false);
        let reaper = tokio::spawn(reap_idle_sessions(
            Arc::clone(&registry),
            Duration::from_secs(60),
            stop_rx,
        ));
        tokio::time::sleep(Duration::from_secs(30)).await;
        assert_eq!(registry.list().len(), 1, "not idle for 60 s yet");
        tokio::time::sleep(Duration::from_secs(60)).await;
        assert!(registry.list().is_empty(), "idle for 90 s: reaped");
        let _ = stop_tx.send(true);
        reaper.await.expect("the reaper stops");
    }

    #[test]
    fn idle_deadlines() {
        let now = tokio::time::Instant::now() + Duration::from_secs(100);
        assert_eq!(idle_deadline(now, Duration::ZERO), None);
        assert_eq!(
            idle_deadline(now, Duration::from_secs(10)),
            Some(now - Duration::from_secs(10))
        );
    }
}
