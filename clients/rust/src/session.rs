//! [`Session`]: one batch of arenas on the server, driven by Reset and Step;
//! opening one ([`Client::create_session`] with [`SessionOptions`],
//! [`Client::open_session`]).

use std::sync::Arc;
use std::time::Duration;

use uav_env_proto::v1::{
    AgentDoneMode, ArenaSeed, AutoresetMode, CloseSessionRequest, CreateSessionRequest, EnvSpec,
    GetArenaStateRequest, GetArenaStateResponse, GetSpecRequest, MapSharedMemoryRequest,
    ObservationSegment, ResetRequest, StepRequest, Tensor,
};

use crate::client::Client;
use crate::error::{ClientError, Result};
use crate::output::{
    BatchShape, ResetOutput, StepOutput, actions_tensor, decode_reset, decode_step,
};
use crate::retry::{STEP_ATTEMPTS, StepIndex, worth_retrying};
use crate::shm::{Doorbell, SharedMemory};
use crate::stream::StepStream;

/// Settings of a new session (`CreateSessionRequest`).
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct SessionOptions {
    /// Scenario preset name, e.g. `"paper-crossing"`; may be empty when
    /// `config_json` is given.
    pub preset: String,
    /// Scenario overrides as a JSON object in the simulator's schema, merged
    /// onto the preset.
    pub config_json: Option<String>,
    /// Number of arenas, at least 1.
    pub num_arenas: u32,
    /// Base seed; arena `i` is seeded with `seed + i`.
    pub seed: u64,
    /// When ended episodes are reset.
    pub autoreset: AutoresetMode,
    /// What happens to a UAV whose episode ended.
    pub done_mode: AgentDoneMode,
    /// Barrier of agent-view rounds (independent learners); `None`: the server's default.
    pub agent_barrier: Option<uav_env_proto::v1::AgentBarrier>,
}

impl Default for SessionOptions {
    /// One `paper-crossing` arena, seed 0, `AGENT_DONE_MODE_WAIT` with
    /// `AUTORESET_MODE_SAME_STEP`.
    fn default() -> Self {
        Self {
            preset: "paper-crossing".to_owned(),
            config_json: None,
            num_arenas: 1,
            seed: 0,
            autoreset: AutoresetMode::SameStep,
            done_mode: AgentDoneMode::Wait,
            agent_barrier: None,
        }
    }
}

impl SessionOptions {
    /// Options for `num_arenas` arenas of `preset`, other fields default.
    #[must_use]
    pub fn new(preset: impl Into<String>, num_arenas: u32) -> Self {
        Self {
            preset: preset.into(),
            num_arenas,
            ..Self::default()
        }
    }
}

impl Client {
    /// `CreateSession`: a new batch of arenas. Reset it before the first
    /// Step. The server closes sessions that stay idle too long; close it
    /// explicitly with [`Session::close`] when done.
    ///
    /// # Errors
    /// [`ClientError::Status`] (e.g. `INVALID_ARGUMENT` for an unknown
    /// preset, `RESOURCE_EXHAUSTED` over a limit), [`ClientError::Timeout`],
    /// [`ClientError::Protocol`] if the response has no spec.
    pub async fn create_session(&self, options: SessionOptions) -> Result<Session> {
        let request = CreateSessionRequest {
            preset: options.preset,
            config_json: options.config_json.unwrap_or_default(),
            num_arenas: options.num_arenas,
            seed: options.seed,
            autoreset_mode: options.autoreset as i32,
            agent_done_mode: options.done_mode as i32,
            agent_barrier: options.agent_barrier,
        };
        let response = self
            .unary("CreateSession", request, |mut c, r| async move {
                c.create_session(r).await
            })
            .await?;
        let spec = response
            .spec
            .ok_or_else(|| ClientError::Protocol("CreateSessionResponse has no spec".to_owned()))?;
        Ok(Session::new(
            self.clone(),
            response.session_id,
            spec,
            StepIndex::new_session(),
        ))
    }

    /// Attaches to an existing session by id (`GetSpec`), e.g. one created
    /// by another process.
    ///
    /// # Errors
    /// [`ClientError::Status`] with `NOT_FOUND` for an unknown or closed id,
    /// [`ClientError::Timeout`], [`ClientError::Protocol`].
    pub async fn open_session(&self, session_id: &str) -> Result<Session> {
        let request = GetSpecRequest {
            session_id: session_id.to_owned(),
        };
        let response = self
            .unary(
                "GetSpec",
                request,
                |mut c, r| async move { c.get_spec(r).await },
            )
            .await?;
        let spec = response
            .spec
            .ok_or_else(|| ClientError::Protocol("GetSpecResponse has no spec".to_owned()))?;
        Ok(Session::new(
            self.clone(),
            session_id.to_owned(),
            spec,
            StepIndex::unknown(),
        ))
    }
}

/// A session: its id, its [`EnvSpec`] and the connection it is driven on.
///
/// Cloning is cheap (the spec is shared) and every clone drives the same
/// server-side session; the server executes calls on one session one at a
/// time in arrival order. Dropping a `Session` does not close it on the
/// server (that needs a network call): call [`Session::close`], or let the
/// server's idle timeout reclaim it.
#[derive(Debug, Clone)]
pub struct Session {
    client: Client,
    id: Arc<str>,
    spec: Arc<EnvSpec>,
    shape: BatchShape,
    /// The step index of the latest response, which the next Step advances from.
    step_index: StepIndex,
}

impl Session {
    pub(crate) fn new(client: Client, id: String, spec: EnvSpec, step_index: StepIndex) -> Self {
        Self {
            client,
            id: id.into(),
            shape: BatchShape::of(&spec),
            spec: Arc::new(spec),
            step_index,
        }
    }

    /// The session id (a bearer token: whoever knows it can drive the
    /// session).
    #[must_use]
    pub fn id(&self) -> &str {
        &self.id
    }

    /// The session's environment description, as the server sent it.
    #[must_use]
    pub fn spec(&self) -> &EnvSpec {
        &self.spec
    }

    /// The batch dimensions (A, U, O, D).
    #[must_use]
    pub fn shape(&self) -> BatchShape {
        self.shape
    }

    /// Length of one UAV's observation vector, O.
    #[must_use]
    pub fn obs_dim(&self) -> usize {
        self.shape.obs_dim
    }

    /// Length of one UAV's action vector, D.
    #[must_use]
    pub fn act_dim(&self) -> usize {
        self.shape.act_dim
    }

    /// Number of arenas, A.
    #[must_use]
    pub fn num_arenas(&self) -> usize {
        self.shape.num_arenas
    }

    /// UAV slots per arena, U.
    #[must_use]
    pub fn uavs_per_arena(&self) -> usize {
        self.shape.uavs_per_arena
    }

    /// The observation segment called `name` (e.g. `"target_direction"`,
    /// `"lidar"`), from the spec's `obs_layout`.
    #[must_use]
    pub fn obs_segment(&self, name: &str) -> Option<&ObservationSegment> {
        self.spec.obs_layout.iter().find(|s| s.name == name)
    }

    /// The connection this session is driven on.
    #[must_use]
    pub fn client(&self) -> &Client {
        &self.client
    }

    /// Changes the per-call timeout of this handle (other clones keep
    /// theirs).
    pub fn set_call_timeout(&mut self, timeout: Option<Duration>) {
        self.client = self.client.with_call_timeout(timeout);
    }

    /// `Reset`: starts new episodes in the arenas selected by `mask` (all
    /// when `None`; otherwise exactly A entries), after reseeding the arenas
    /// listed in `seeds` as `(arena, seed)`.
    ///
    /// # Errors
    /// [`ClientError::Status`] (`INVALID_ARGUMENT` for a bad mask or seed
    /// list, `NOT_FOUND` for a closed session), [`ClientError::Timeout`],
    /// [`ClientError::Tensor`]/[`ClientError::Protocol`] for a malformed
    /// response.
    pub async fn reset(&self, mask: Option<&[bool]>, seeds: &[(u32, u64)]) -> Result<ResetOutput> {
        let request = ResetRequest {
            session_id: self.id.to_string(),
            arena_mask: mask.map(<[bool]>::to_vec).unwrap_or_default(),
            seeds: seeds
                .iter()
                .map(|&(arena, seed)| ArenaSeed { arena, seed })
                .collect(),
        };
        let response = self
            .client
            .unary("Reset", request, |mut c, r| async move { c.reset(r).await })
            .await?;
        self.step_index.seen(response.step_index);
        decode_reset(self.shape, &response)
    }

    /// `Step` with `actions`, row-major `[A, U, D]` (all finite; actions of
    /// inactive UAVs are ignored).
    ///
    /// The client does not judge the request: a slice of the wrong length
    /// is sent as it is and the server rejects it with `INVALID_ARGUMENT`
    /// naming the expected shape.
    ///
    /// A Step that times out or meets `UNAVAILABLE`/`DEADLINE_EXCEEDED` is sent again, up to
    /// [`crate::retry::STEP_ATTEMPTS`] attempts in all, with the step index it advances from:
    /// the server applies it exactly once ([`crate::retry`]). The handles of one session share
    /// that index; two of them stepping it at once make one of the Steps fail with
    /// `FAILED_PRECONDITION` instead of both being applied in some order.
    ///
    /// # Errors
    /// [`ClientError::Status`] (`INVALID_ARGUMENT`, `FAILED_PRECONDITION`
    /// before the first Reset, `NOT_FOUND`), [`ClientError::Timeout`],
    /// [`ClientError::Tensor`]/[`ClientError::Protocol`] for a malformed
    /// response.
    pub async fn step(&self, actions: &[f32]) -> Result<StepOutput> {
        self.step_tensor(actions_tensor(self.shape, actions)).await
    }

    /// `Step` with a ready-made `actions` tensor (any dtype or shape; the
    /// server validates it).
    ///
    /// # Errors
    /// As [`Session::step`].
    pub async fn step_tensor(&self, actions: Tensor) -> Result<StepOutput> {
        let expected = self.step_index.expected();
        let request = StepRequest {
            session_id: self.id.to_string(),
            actions: Some(actions),
            shared_memory: false,
            expected_step_index: expected,
        };
        // Without a known index a second attempt could apply the Step twice: one attempt only.
        let attempts = if expected.is_some() { STEP_ATTEMPTS } else { 1 };
        let mut attempt = 1;
        let response = loop {
            let sent = self
                .client
                .unary("Step", request.clone(), |mut c, r| async move {
                    c.step(r).await
                })
                .await;
            match sent {
                Ok(response) => break response,
                Err(e) => {
                    let retry = attempt < attempts
                        && worth_retrying(&e)
                        && self
                            .step_index
                            .applies_steps_once(self.client.raw(), self.client.call_timeout())
                            .await;
                    if !retry {
                        return Err(e);
                    }
                    attempt += 1;
                }
            }
        };
        self.step_index.seen(response.step_index);
        decode_step(self.shape, response)
    }

    /// `GetArenaState`: positions, velocities, targets, obstacles and LiDAR
    /// scans of arena `arena` after the latest Reset/Step, with every UAV's
    /// recent trail if `trails` is set, and every UAV's fused map (`maps`)
    /// when the scenario's mapping is on.
    ///
    /// # Errors
    /// [`ClientError::Status`] (`INVALID_ARGUMENT` for an arena out of
    /// range, `FAILED_PRECONDITION` before its first Reset, `NOT_FOUND`),
    /// [`ClientError::Timeout`].
    pub async fn state(&self, arena: u32, trails: bool) -> Result<GetArenaStateResponse> {
        let request = GetArenaStateRequest {
            session_id: self.id.to_string(),
            arena,
            include_trails: trails,
            max_trail_points: 0,
        };
        self.client
            .unary("GetArenaState", request, |mut c, r| async move {
                c.get_arena_state(r).await
            })
            .await
    }

    /// `CloseSession`: frees the session on the server. Later calls on any
    /// handle of this session fail with `NOT_FOUND`; closing again succeeds
    /// (the RPC is idempotent).
    ///
    /// # Errors
    /// [`ClientError::Status`] (`NOT_FOUND` for an id the server never
    /// issued), [`ClientError::Timeout`].
    pub async fn close(&self) -> Result<()> {
        let request = CloseSessionRequest {
            session_id: self.id.to_string(),
        };
        self.client
            .unary("CloseSession", request, |mut c, r| async move {
                c.close_session(r).await
            })
            .await?;
        Ok(())
    }

    /// Opens a `StepStream` for this session: one bidirectional stream on
    /// which each [`StepStream::step`] sends one request and awaits its
    /// response, saving the per-call HTTP/2 stream set-up of unary Steps.
    ///
    /// Nothing is sent until the first step; a server without the
    /// `step_stream` capability then answers `UNIMPLEMENTED`.
    #[must_use]
    pub fn stream(&self) -> StepStream {
        StepStream::open(
            self.client.raw(),
            self.id.to_string(),
            self.shape,
            self.client.call_timeout(),
            self.step_index.clone(),
        )
    }

    /// A [`Session::stream`] whose steps go through shared memory when this
    /// process runs on the server's host (`MapSharedMemory`): actions and
    /// outputs are copied through a file both processes map, and the
    /// messages carry no tensors; the steps go over the file's doorbell (a
    /// Unix socket: a byte per step, no gRPC call) where the server offers
    /// one ([`StepStream::uses_doorbell`]). Where the server is elsewhere (the file
    /// cannot be opened or holds another token), lacks the `shared_memory`
    /// capability, or cannot create the file, this is a plain
    /// [`Session::stream`]; see [`StepStream::uses_shared_memory`].
    ///
    /// The stream owns the session's shared memory: use one such stream per
    /// session, and no other Step on the session while it is in use.
    ///
    /// # Errors
    /// [`ClientError::Status`] (`NOT_FOUND` for a closed session),
    /// [`ClientError::Timeout`], [`ClientError::Protocol`] for regions that do
    /// not match the session's shape.
    pub async fn stream_shared(&self) -> Result<StepStream> {
        self.stream_shared_with(true).await
    }

    /// [`Session::stream_shared`], over the doorbell only if `doorbell` (else
    /// the steps are `StepStream` messages without tensors).
    ///
    /// # Errors
    /// As [`Session::stream_shared`].
    pub async fn stream_shared_with(&self, doorbell: bool) -> Result<StepStream> {
        let request = MapSharedMemoryRequest {
            session_id: self.id.to_string(),
            doorbell,
        };
        let mapped = self
            .client
            .unary("MapSharedMemory", request, |mut c, r| async move {
                c.map_shared_memory(r).await
            })
            .await;
        let (shared, doorbell) = match mapped {
            Ok(response) => {
                let shared = SharedMemory::open(self.shape, &response)?;
                let doorbell = if shared.is_some() && !response.doorbell_path.is_empty() {
                    Doorbell::connect(&response.doorbell_path).await
                } else {
                    None
                };
                (shared, doorbell)
            }
            // No such RPC, or the server could not make the file (a full /dev/shm): the
            // session still steps over in-message tensors.
            Err(crate::ClientError::Status {
                code:
                    tonic::Code::Unimplemented | tonic::Code::ResourceExhausted | tonic::Code::Internal,
                ..
            }) => (None, None),
            Err(e) => return Err(e),
        };
        Ok(self.stream().with_shared_memory(shared, doorbell))
    }
}
