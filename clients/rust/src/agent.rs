//! Agent views: one independent learner's attachment to one UAV slot of a
//! shared session (`AttachAgent`, `AgentReset`, `AgentStep`, `DetachAgent`;
//! protocol_minor 1, capability `agent_view`).
//!
//! Each learner sends only its own UAV's actions `[A, D]`; the server applies
//! a round once every UAV slot's learner has called (a barrier with the
//! session's deadline) and answers each with its UAV's slice. Reset and step
//! calls wait for the other learners, so they carry no client-side timeout:
//! the server's barrier deadline bounds them.
//!
//! ```no_run
//! # async fn f(client: uav_env_client::Client, session_id: &str) -> uav_env_client::Result<()> {
//! let view = uav_env_client::AgentView::attach(&client, session_id, 2).await?;
//! let first = view.reset().await?;
//! let out = view.step(&vec![0.0; view.num_arenas() * view.act_dim()]).await?;
//! view.detach().await?;
//! # Ok(()) }
//! ```

use uav_env_proto::v1::{
    AgentResetRequest, AgentResetResponse, AgentStepRequest, AgentStepResponse, AttachAgentRequest,
    DetachAgentRequest, EnvSpec,
};

use crate::client::Client;
use crate::error::{ClientError, Result};
use crate::output::f32_tensor_or_flat;

/// One learner's attachment to UAV slot `uav` of a session.
#[derive(Debug, Clone)]
pub struct AgentView {
    client: Client,
    session_id: String,
    attachment_id: String,
    uav: u32,
    spec: EnvSpec,
}

impl AgentView {
    /// `AttachAgent`: attaches to UAV slot `uav` of session `session_id`.
    ///
    /// # Errors
    /// [`ClientError::Status`]: NOT_FOUND (session), INVALID_ARGUMENT (`uav`
    /// out of range), FAILED_PRECONDITION (the slot is taken);
    /// [`ClientError::Protocol`] if the response has no spec.
    pub async fn attach(client: &Client, session_id: &str, uav: u32) -> Result<Self> {
        let request = AttachAgentRequest {
            session_id: session_id.to_owned(),
            uav,
        };
        let response = client
            .unary("AttachAgent", request, |mut c, r| async move {
                c.attach_agent(r).await
            })
            .await?;
        let spec = response
            .spec
            .ok_or_else(|| ClientError::Protocol("AttachAgentResponse has no spec".to_owned()))?;
        Ok(Self {
            client: client.clone(),
            session_id: session_id.to_owned(),
            attachment_id: response.attachment_id,
            uav,
            spec,
        })
    }

    /// The UAV slot this learner drives.
    #[must_use]
    pub fn uav(&self) -> u32 {
        self.uav
    }

    /// The session's spec.
    #[must_use]
    pub fn spec(&self) -> &EnvSpec {
        &self.spec
    }

    /// Number of arenas, A.
    #[must_use]
    pub fn num_arenas(&self) -> usize {
        self.spec.num_arenas as usize
    }

    /// Length of this UAV's action in one arena, D.
    #[must_use]
    pub fn act_dim(&self) -> usize {
        self.spec.act_dim as usize
    }

    /// `AgentReset`: this learner's part of a reset of every arena.
    ///
    /// # Errors
    /// [`ClientError::Status`]: DEADLINE_EXCEEDED when the round timed out
    /// waiting for other learners, FAILED_PRECONDITION when they are making
    /// another call.
    pub async fn reset(&self) -> Result<AgentResetResponse> {
        let request = AgentResetRequest {
            session_id: self.session_id.clone(),
            attachment_id: self.attachment_id.clone(),
        };
        Ok(self.client.raw().agent_reset(request).await?.into_inner())
    }

    /// `AgentStep` with this UAV's actions, `[A, D]` row-major.
    ///
    /// # Errors
    /// [`ClientError::Status`] as [`AgentView::reset`], plus
    /// INVALID_ARGUMENT for a wrong length or non-finite values.
    pub async fn step(&self, actions: &[f32]) -> Result<AgentStepResponse> {
        // As for Session::step, a wrong length goes to the server as a flat tensor, which
        // rejects it with its INVALID_ARGUMENT message naming the expected shape.
        let shape = [self.spec.num_arenas as u64, self.spec.act_dim as u64];
        let actions = f32_tensor_or_flat(&shape, actions);
        let request = AgentStepRequest {
            session_id: self.session_id.clone(),
            attachment_id: self.attachment_id.clone(),
            actions: Some(actions),
        };
        Ok(self.client.raw().agent_step(request).await?.into_inner())
    }

    /// `DetachAgent` (idempotent): rounds stop waiting for this UAV, which
    /// hovers.
    ///
    /// # Errors
    /// [`ClientError::Status`] (NOT_FOUND for a closed session),
    /// [`ClientError::Timeout`].
    pub async fn detach(&self) -> Result<()> {
        let request = DetachAgentRequest {
            session_id: self.session_id.clone(),
            attachment_id: self.attachment_id.clone(),
        };
        self.client
            .unary("DetachAgent", request, |mut c, r| async move {
                c.detach_agent(r).await
            })
            .await?;
        Ok(())
    }
}
