//! Typed async Rust client of **uav-env**, the gRPC service that hosts
//! batched multi-UAV collision-avoidance reinforcement-learning arenas
//! (protocol `uav_env.v1`, crate [`uav_env_proto`]).
//!
//! # A tour
//! - [`Client`] ([`client`]): one HTTP/2 connection (tonic 0.14, TCP_NODELAY,
//!   large flow-control windows and message limits), with a per-call
//!   timeout ([`ClientOptions`]); `GetServerInfo`, `ListSessions`.
//! - [`RawClient`], [`BearerToken`] ([`raw`]): the generated client every
//!   call goes through, behind the interceptor that sends the token.
//! - [`Session`] ([`session`]): a session id plus its [`EnvSpec`];
//!   `CreateSession` ([`Client::create_session`], [`SessionOptions`]) and
//!   attaching by id ([`Client::open_session`]); `reset`, `step`, `state`
//!   (`GetArenaState`) and `close`.
//! - [`StepStream`] ([`stream`]): Step over the bidirectional `StepStream`
//!   RPC, one request and one response at a time; with
//!   [`Session::stream_shared`] its tensors go through a file shared with a
//!   server on the same host ([`shm`]).
//! - [`ResetOutput`], [`StepOutput`], [`BatchShape`] ([`output`]): decoded
//!   results.
//! - [`ClientError`] ([`error`]): gRPC statuses keep their code and message.
//! - [`retry`]: every Step names the step index it advances from, so a lost
//!   Step is sent again and applied exactly once.
//! - [`LocalServer`] ([`local_server`]): runs a `uav-env-server` child
//!   process on an ephemeral port for examples and tests.
//! - [`ShardedSession`] ([`sharded`]): one batch spread over many servers
//!   ([`Client::connect_all`] takes a list of addresses or a
//!   `dns:///name:port` target, resolved by [`address`]), stepped on all of
//!   them at once.
//! - [`AgentView`] ([`agent`]): one learner attached to one UAV slot.
//! - `Policy` (`policy`, feature `onnx`): a trained policy exported by
//!   `uav-env-export` (ONNX), run with the pure-Rust runtime tract; it
//!   refuses a session whose observation layout or action bounds differ
//!   from the ones it was exported for.
//!
//! The modules form layers without circles: [`error`] and [`output`] at the
//! bottom; [`address`], [`raw`] and [`shm`] above them; [`retry`] over [`raw`]; then [`client`],
//! [`stream`]; [`session`] over those; [`sharded`] and [`agent`] on top;
//! `policy` needs only the proto types.
//!
//! # Security
//! [`ClientOptions::tls_ca`] connects over TLS (rustls), with
//! [`ClientOptions::tls_identity`] for mutual TLS;
//! [`ClientOptions::token`] sends `authorization: Bearer <token>` on every
//! call, for servers started with `--auth-token-file`.
//!
//! # Tensors
//! Observations, rewards and flags are plain `Vec<f32>` / `Vec<bool>` in
//! row-major order, with the dimensions in [`BatchShape`]: observations are
//! `[A, U, obs_dim]` (A arenas, U UAVs per arena), per-UAV values `[A, U]`,
//! per-arena values `[A]`, actions `[A, U, act_dim]`. UAV `u` of arena `a`
//! is row `a * U + u` ([`BatchShape::row`], [`StepOutput::obs`]). The crate
//! deliberately has no `ndarray` (or other array) dependency: a flat `Vec` is
//! what the wire carries (little-endian bytes, decoded in one pass), what
//! learners hand to their own tensor library, and it keeps the client's
//! dependency tree small. Wrap it with `ndarray::ArrayView3::from_shape`
//! where you need one.
//!
//! Every response tensor is checked against the session's shape and dtype
//! ([`ClientError::Tensor`]); requests are not judged here: the server is
//! the single authority on validity and answers `INVALID_ARGUMENT` with the
//! field path and expected shape.
//!
//! # Example
//! ```no_run
//! use uav_env_client::{Client, LocalServer, SessionOptions};
//!
//! # #[tokio::main(flavor = "current_thread")]
//! # async fn main() -> Result<(), uav_env_client::ClientError> {
//! let server = LocalServer::start()?; // or connect to a running server
//! let client = Client::connect(server.addr()).await?;
//! let session = client
//!     .create_session(SessionOptions { num_arenas: 4, seed: 7, ..SessionOptions::default() })
//!     .await?;
//! let target = session.obs_segment("target_direction").map(|s| s.offset as usize);
//! let mut obs = session.reset(None, &[]).await?.observations;
//! let (o, d) = (session.obs_dim(), session.act_dim());
//! for _ in 0..100 {
//!     // Fly straight at the target: the action is the target direction.
//!     let actions: Vec<f32> = obs
//!         .chunks(o)
//!         .flat_map(|row| target.map_or(vec![0.0; d], |t| row[t..t + d].to_vec()))
//!         .collect();
//!     let out = session.step(&actions).await?;
//!     for end in &out.episode_ends {
//!         println!("arena {} uav {}: {:?}", end.arena, end.uav, end.metrics);
//!     }
//!     obs = out.observations;
//! }
//! session.close().await?;
//! # Ok(()) }
//! ```

pub mod address;
pub mod agent;
pub mod client;
pub mod error;
pub mod local_server;
pub mod output;
#[cfg(feature = "onnx")]
pub mod policy;
pub mod raw;
pub mod retry;
pub mod session;
pub mod sharded;
pub mod shm;
pub mod stream;

pub use agent::AgentView;
pub use client::{Client, ClientOptions};
pub use error::{ClientError, Result};
pub use local_server::{LocalServer, LocalServerOptions};
pub use output::{BatchShape, ResetOutput, StepOutput};
#[cfg(feature = "onnx")]
pub use policy::{Policy, PolicyError, PolicyMetadata, PolicyState};
pub use raw::{BearerToken, RawClient};
pub use session::{Session, SessionOptions};
pub use sharded::{Shard, ShardedSession};
pub use stream::StepStream;

/// The gRPC status code kept in [`ClientError::Status`].
pub use tonic::Code;
/// The protocol crate, re-exported so users need not depend on it directly.
pub use uav_env_proto as proto;
/// The proto types most users touch. Episode ends and arena states are the wire's own types, so
/// the mapping additions of protocol_minor 4 arrive as they are: `EpisodeMetrics::mapping`
/// ([`MappingMetrics`], `None` when the scenario's mapping is off) and
/// `GetArenaStateResponse::maps` ([`ArenaMaps`]).
pub use uav_env_proto::v1::{
    AgentDoneMode, ArenaMaps, AutoresetMode, EnvSpec, EpisodeEnd, EpisodeMetrics,
    GetArenaStateResponse, GetServerInfoResponse, MappingMetrics,
};
