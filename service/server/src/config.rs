//! Server settings: limits, resources and security. The binary fills it from flags; tests build
//! it.

use std::time::Duration;

use crate::auth::AuthTokens;
use crate::tls::TlsSettings;

/// The default cap of a session's step work (`--max-step-work`): about 200 ms of one core of
/// the machine [`uav_sim::footprint::STEP_WORK_PER_MS`] was calibrated on.
pub const DEFAULT_MAX_STEP_WORK: u64 = 200 * uav_sim::footprint::STEP_WORK_PER_MS;

/// What a server allows and uses.
#[derive(Debug, Clone, PartialEq)]
pub struct ServerConfig {
    /// Open sessions at most. `usize::MAX` is no limit (the binary's `--max-sessions 0`), and
    /// so for the other limits that `ServerLimits` reports.
    pub max_sessions: usize,
    /// Arenas per session at most.
    pub max_arenas_per_session: usize,
    /// UAVs per arena at most.
    pub max_uavs_per_arena: usize,
    /// LiDAR rays per UAV at most.
    pub max_lidar_rays: usize,
    /// Obstacles per arena at most.
    pub max_obstacles: usize,
    /// Largest request or response message, bytes. A session whose Step responses could be
    /// larger is refused at creation.
    pub max_message_bytes: usize,
    /// Heap memory one session may hold, bytes (estimated before it is allocated).
    pub max_session_bytes: usize,
    /// Bytes every session and shared-memory file together may hold (estimated and charged
    /// before they are allocated; see [`crate::budget`]); 0 means no limit. The default derives
    /// from the cgroup's memory limit or the machine's memory.
    pub memory_budget: u64,
    /// Work one Step of a session may take, in [`uav_sim::footprint::step_work`] units summed over
    /// its arenas (refused at CreateSession); 0 means no limit.
    pub max_step_work: u64,
    /// Sessions unused for this long are closed; zero means never (the binary's
    /// `--session-idle-timeout 0`, reported as 0 in `ServerLimits`).
    pub session_idle_timeout: Duration,
    /// Threads of the rayon pool that steps arenas (0: one per core).
    pub threads: usize,
    /// Wall time of one round of a long step: between two rounds the pool runs other
    /// sessions' waiting calls (see `pacing`). Zero steps each call in one go.
    pub step_quantum: Duration,
    /// After shutdown begins, how long in-flight calls and open streams may take to end;
    /// whatever is still open then (a health `Watch` or reflection stream without a deadline)
    /// is closed, so a drain always ends.
    pub shutdown_grace: Duration,
    /// Connections open at once on the gRPC port, at most; more wait in the listen backlog.
    pub max_connections: usize,
    /// Connections open at once from one client address, at most; more are reset as they are
    /// accepted (see `per_address`). `None`: no limit per address. The binary's default is a
    /// quarter of `max_connections`.
    pub max_connections_per_ip: Option<usize>,
    /// HTTP/2 streams (calls) one connection may have open at once, advertised to the client
    /// as SETTINGS_MAX_CONCURRENT_STREAMS; a stream past it is refused (RST_STREAM
    /// REFUSED_STREAM) without reaching a handler. gRPC clients queue calls past it instead of
    /// sending them. At least 1.
    pub max_streams_per_connection: u32,
    /// Time a new connection gets for its TLS handshake and (plaintext) its HTTP/2 preface
    /// before it is closed.
    pub handshake_timeout: Duration,
    /// HTTP/2 keepalive ping interval and TCP keepalive idle time: a peer that stops answering
    /// pings for `min(interval, 20 s)` is disconnected.
    pub keepalive_interval: Duration,
    /// TLS on the gRPC port; `None` serves plaintext.
    pub tls: Option<TlsSettings>,
    /// Bearer tokens the API and reflection require; `None` lets every call in. Health is
    /// always open.
    pub auth: Option<AuthTokens>,
}

impl Default for ServerConfig {
    fn default() -> Self {
        Self {
            max_sessions: 64,
            max_arenas_per_session: 4096,
            max_uavs_per_arena: uav_sim::config::MAX_UAVS as usize,
            max_lidar_rays: uav_sim::config::MAX_RAYS as usize,
            max_obstacles: uav_sim::config::MAX_OBSTACLES as usize,
            max_message_bytes: 64 << 20,
            max_session_bytes: 2 << 30,
            memory_budget: crate::budget::default_memory_budget(),
            max_step_work: DEFAULT_MAX_STEP_WORK,
            session_idle_timeout: Duration::from_secs(600),
            threads: 0,
            step_quantum: Duration::from_micros(100),
            shutdown_grace: Duration::from_secs(5),
            max_connections: 1024,
            max_connections_per_ip: Some(crate::per_address::default_limit(1024)),
            max_streams_per_connection: 64,
            handshake_timeout: Duration::from_secs(5),
            keepalive_interval: Duration::from_secs(60),
            tls: None,
            auth: None,
        }
    }
}
