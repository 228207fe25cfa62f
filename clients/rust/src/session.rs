//! [`Session`]: one batch of arenas on the server, driven by Reset and Step.

use std::sync::Arc;
use std::time::Duration;

use uav_env_proto::v1::{
    ArenaSeed, CloseSessionRequest, EnvSpec, GetArenaStateRequest, GetArenaStateResponse,
    MapSharedMemoryRequest, ObservationSegment, ResetRequest, StepRequest, Tensor,
};

use crate::client::Client;
#[cfg(doc)]
use crate::error::ClientError;
use crate::error::Result;
use crate::output::{
    BatchShape, ResetOutput, StepOutput, actions_tensor, decode_reset, decode_step,
};
use crate::shm::{Doorbell, SharedMemory};
use crate::stream::StepStream;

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
}

impl Session {
    pub(crate) fn new(client: Client, id: String, spec: EnvSpec) -> Self {
        Self {
            client,
            id: id.into(),
            shape: BatchShape::of(&spec),
            spec: Arc::new(spec),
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
        decode_reset(self.shape, &response)
    }

    /// `Step` with `actions`, row-major `[A, U, D]` (all finite; actions of
    /// inactive UAVs are ignored).
    ///
    /// The client does not judge the request: a slice of the wrong length
    /// is sent as it is and the server rejects it with `INVALID_ARGUMENT`
    /// naming the expected shape.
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
        let request = StepRequest {
            session_id: self.id.to_string(),
            actions: Some(actions),
            shared_memory: false,
        };
        let response = self
            .client
            .unary("Step", request, |mut c, r| async move { c.step(r).await })
            .await?;
        decode_step(self.shape, response)
    }

    /// `GetArenaState`: positions, velocities, targets, obstacles and LiDAR
    /// scans of arena `arena` after the latest Reset/Step, with every UAV's
    /// recent trail if `trails` is set.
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
