//! Prometheus metrics (`--metrics-port`): what the server holds, how fast it steps, how it fails.
//!
//! | metric | type | what |
//! |---|---|---|
//! | `uav_env_sessions` | gauge | open sessions |
//! | `uav_env_arenas` | gauge | arenas in the open sessions |
//! | `uav_env_memory_budget_bytes` | gauge | `--memory-budget` (0: no limit) |
//! | `uav_env_memory_charged_bytes` | gauge | bytes the open sessions and shared-memory files are charged against it |
//! | `uav_env_steps_total` | counter | Step calls, StepStream messages and doorbell rings that stepped a session; `rate()` of it is steps per second |
//! | `uav_env_arena_steps_total` | counter | arenas stepped by them (one Step of an A-arena session adds A) |
//! | `uav_env_step_duration_seconds` | histogram | server-side time of one successful step: the wait for the session's lock, the step on the pool, and the encoding of its outputs (on the doorbell the outputs are written into the shared file during the step, and the time ends before the reply frame is written) |
//! | `uav_env_rpcs_total` | counter | finished RPCs by `method` and `code` (OK included) |
//! | `uav_env_rpc_errors_total` | counter | failed RPCs by `method` and `code` (every code but OK) |
//!
//! The gauges are read from the session registry when scraped; the step metrics are counted
//! by the Step handler (the only place that sees every StepStream message); the RPC counters by
//! [`RpcMetricsLayer`], a tower layer in front of every service that reads the `grpc-status` of
//! each response from its headers (an error answered at once) or its trailers (everything else),
//! so errors raised by the auth interceptor and in the middle of a stream are counted too.
//! Method labels come from a fixed list ([`method_label`]): a client cannot make up label values.
//!
//! Files: this one holds [`Metrics`] and its rendering; `rpc_layer.rs` the tower layer and the
//! method labels; `endpoint.rs` the HTTP endpoint.

use std::time::Duration;

use prometheus::{
    Encoder, Histogram, HistogramOpts, IntCounter, IntCounterVec, IntGauge, Opts, Registry,
    TextEncoder,
};
use tonic::Code;

use crate::registry::{Entry, SessionRegistry};

mod endpoint;
mod rpc_layer;

pub use endpoint::serve;
pub use rpc_layer::{ObservedBody, RpcMetrics, RpcMetricsLayer, method_label};

/// Upper bounds of the Step latency buckets, seconds: 50 µs (a small session on loopback) to
/// 2.5 s (thousands of arenas on a busy host).
const STEP_BUCKETS: [f64; 15] = [
    5e-5, 1e-4, 2.5e-4, 5e-4, 1e-3, 2.5e-3, 5e-3, 1e-2, 2.5e-2, 5e-2, 0.1, 0.25, 0.5, 1.0, 2.5,
];

/// The metrics of one server, registered in a registry of its own (two servers in one process,
/// as in the tests, do not mix their numbers).
#[derive(Clone)]
pub struct Metrics {
    registry: Registry,
    sessions: IntGauge,
    arenas: IntGauge,
    budget: IntGauge,
    charged: IntGauge,
    steps: IntCounter,
    arena_steps: IntCounter,
    step_seconds: Histogram,
    rpcs: IntCounterVec,
    errors: IntCounterVec,
}

impl std::fmt::Debug for Metrics {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Metrics")
            .field("steps", &self.steps.get())
            .finish_non_exhaustive()
    }
}

impl Default for Metrics {
    fn default() -> Self {
        Self::new()
    }
}

impl Metrics {
    /// Fresh metrics, all zero.
    ///
    /// # Panics
    /// Never: the names and buckets are constants that prometheus accepts (a unit test builds
    /// them).
    #[must_use]
    pub fn new() -> Self {
        let registry = Registry::new();
        let sessions = IntGauge::new("uav_env_sessions", "Open sessions.").expect("valid metric");
        let arenas =
            IntGauge::new("uav_env_arenas", "Arenas in open sessions.").expect("valid metric");
        let budget = IntGauge::new(
            "uav_env_memory_budget_bytes",
            "The server's memory budget (--memory-budget; 0: no limit).",
        )
        .expect("valid metric");
        let charged = IntGauge::new(
            "uav_env_memory_charged_bytes",
            "Bytes open sessions and shared-memory files are charged against the budget.",
        )
        .expect("valid metric");
        let steps = IntCounter::new(
            "uav_env_steps_total",
            "Step calls and StepStream messages that stepped a session.",
        )
        .expect("valid metric");
        let arena_steps = IntCounter::new(
            "uav_env_arena_steps_total",
            "Arenas stepped (a Step of an A-arena session adds A).",
        )
        .expect("valid metric");
        let step_seconds = Histogram::with_opts(
            HistogramOpts::new(
                "uav_env_step_duration_seconds",
                "Server-side time of one successful Step: session lock wait, step, encoding.",
            )
            .buckets(STEP_BUCKETS.to_vec()),
        )
        .expect("valid metric");
        let rpcs = IntCounterVec::new(
            Opts::new(
                "uav_env_rpcs_total",
                "Finished RPCs by method and status code.",
            ),
            &["method", "code"],
        )
        .expect("valid metric");
        let errors = IntCounterVec::new(
            Opts::new(
                "uav_env_rpc_errors_total",
                "Failed RPCs (status code other than OK) by method and code.",
            ),
            &["method", "code"],
        )
        .expect("valid metric");
        for c in [
            Box::new(sessions.clone()) as Box<dyn prometheus::core::Collector>,
            Box::new(arenas.clone()),
            Box::new(budget.clone()),
            Box::new(charged.clone()),
            Box::new(steps.clone()),
            Box::new(arena_steps.clone()),
            Box::new(step_seconds.clone()),
            Box::new(rpcs.clone()),
            Box::new(errors.clone()),
        ] {
            registry.register(c).expect("distinct metric names");
        }
        Self {
            registry,
            sessions,
            arenas,
            budget,
            charged,
            steps,
            arena_steps,
            step_seconds,
            rpcs,
            errors,
        }
    }

    /// Records one successful step of a session of `arenas` arenas that took `elapsed`.
    pub fn step_done(&self, arenas: u64, elapsed: Duration) {
        self.steps.inc();
        self.arena_steps.inc_by(arenas);
        self.step_seconds.observe(elapsed.as_secs_f64());
    }

    /// Counts a completed step of `entry` that started at `started` (its session's statistics
    /// and these metrics).
    pub fn count_step(&self, entry: &Entry, started: std::time::Instant) {
        entry
            .info
            .steps
            .fetch_add(1, std::sync::atomic::Ordering::Relaxed);
        self.step_done(u64::from(entry.info.spec.num_arenas), started.elapsed());
    }

    /// Steps counted so far.
    #[must_use]
    pub fn steps(&self) -> u64 {
        self.steps.get()
    }

    /// Records a finished RPC.
    pub fn rpc_done(&self, method: &'static str, code: Code) {
        let name = code_name(code);
        self.rpcs.with_label_values(&[method, name]).inc();
        if code != Code::Ok {
            self.errors.with_label_values(&[method, name]).inc();
        }
    }

    /// The Prometheus text exposition of every metric, with the gauges read from `sessions` now.
    #[must_use]
    pub fn render(&self, sessions: &SessionRegistry) -> String {
        let open = sessions.list();
        self.sessions.set(open.len() as i64);
        self.arenas
            .set(open.iter().map(|s| i64::from(s.num_arenas)).sum::<i64>());
        let b = sessions.budget();
        self.budget
            .set(i64::try_from(b.total()).unwrap_or(i64::MAX));
        self.charged
            .set(i64::try_from(b.used()).unwrap_or(i64::MAX));
        let mut out = Vec::new();
        // Encoding into a Vec only fails for metric families prometheus itself would not build.
        if let Err(e) = TextEncoder::new().encode(&self.registry.gather(), &mut out) {
            tracing::error!(error = %e, "cannot encode the metrics");
        }
        String::from_utf8(out).unwrap_or_default()
    }
}

/// The canonical name of a gRPC code, e.g. `NOT_FOUND`.
#[must_use]
pub fn code_name(code: Code) -> &'static str {
    match code {
        Code::Ok => "OK",
        Code::Cancelled => "CANCELLED",
        Code::Unknown => "UNKNOWN",
        Code::InvalidArgument => "INVALID_ARGUMENT",
        Code::DeadlineExceeded => "DEADLINE_EXCEEDED",
        Code::NotFound => "NOT_FOUND",
        Code::AlreadyExists => "ALREADY_EXISTS",
        Code::PermissionDenied => "PERMISSION_DENIED",
        Code::ResourceExhausted => "RESOURCE_EXHAUSTED",
        Code::FailedPrecondition => "FAILED_PRECONDITION",
        Code::Aborted => "ABORTED",
        Code::OutOfRange => "OUT_OF_RANGE",
        Code::Unimplemented => "UNIMPLEMENTED",
        Code::Internal => "INTERNAL",
        Code::Unavailable => "UNAVAILABLE",
        Code::DataLoss => "DATA_LOSS",
        Code::Unauthenticated => "UNAUTHENTICATED",
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn builds_and_renders_every_metric() {
        let m = Metrics::new();
        m.step_done(8, Duration::from_micros(300));
        m.step_done(8, Duration::from_millis(2));
        m.rpc_done("uav_env.v1.UavEnv/Step", Code::Ok);
        m.rpc_done("uav_env.v1.UavEnv/Step", Code::NotFound);
        let text = m.render(&SessionRegistry::new(4));
        for line in [
            "uav_env_sessions 0",
            "uav_env_arenas 0",
            "uav_env_memory_budget_bytes 0",
            "uav_env_memory_charged_bytes 0",
            "uav_env_steps_total 2",
            "uav_env_arena_steps_total 16",
            "uav_env_step_duration_seconds_count 2",
            "uav_env_step_duration_seconds_bucket{le=\"0.0005\"} 1",
            "uav_env_rpcs_total{code=\"OK\",method=\"uav_env.v1.UavEnv/Step\"} 1",
            "uav_env_rpc_errors_total{code=\"NOT_FOUND\",method=\"uav_env.v1.UavEnv/Step\"} 1",
        ] {
            assert!(text.lines().any(|l| l == line), "no `{line}` in\n{text}");
        }
    }

    #[test]
    fn code_names_are_the_canonical_ones() {
        for (i, name) in [
            "OK",
            "CANCELLED",
            "UNKNOWN",
            "INVALID_ARGUMENT",
            "DEADLINE_EXCEEDED",
            "NOT_FOUND",
            "ALREADY_EXISTS",
            "PERMISSION_DENIED",
            "RESOURCE_EXHAUSTED",
            "FAILED_PRECONDITION",
            "ABORTED",
            "OUT_OF_RANGE",
            "UNIMPLEMENTED",
            "INTERNAL",
            "UNAVAILABLE",
            "DATA_LOSS",
            "UNAUTHENTICATED",
        ]
        .into_iter()
        .enumerate()
        {
            assert_eq!(code_name(Code::from_i32(i as i32)), name);
        }
    }
}
