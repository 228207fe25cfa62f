//! The responses of a session's Steps, built from what the last Step left in the session (its
//! output buffers, its arenas' ended episodes and safety flags, its global states). A Step
//! answered again ([`crate::exactly_once`]) is built here too, by the same code from the same
//! values: the same bytes.

use uav_env_proto::v1 as pb;

use super::SessionState;
use crate::convert;
use crate::error::ServiceError;

impl SessionState {
    /// Reads every arena's global state as it is now into the session's buffer and returns it
    /// as the `[A, S]` tensor of a response; `None` (nothing done) when the scenario has none.
    pub(super) fn global_states(&mut self) -> Result<Option<pb::Tensor>, ServiceError> {
        if self.states.is_empty() {
            return Ok(None);
        }
        self.batch.write_global_states(&mut self.states)?;
        let a = self.batch.num_arenas();
        let s = self.states.len() / a;
        pb::Tensor::from_f32(vec![a as u64, s as u64], &self.states)
            .map(Some)
            .map_err(|e| ServiceError::Internal(e.to_string()))
    }

    /// The response of the last Step through the shared-memory file (its tensors are there).
    pub(super) fn shared_response(&mut self) -> Result<pb::StepResponse, ServiceError> {
        let episode_ends = self.episode_ends()?;
        // The file has no states region: they are small ([A, S]) and travel in the message.
        let states = self.global_states()?;
        Ok(pb::StepResponse {
            episode_ends,
            step_index: self.step_index,
            shared_memory: true,
            safety_overrides: self.safety_overrides(),
            states,
            ..Default::default()
        })
    }

    /// The episodes that ended on the last step.
    pub(super) fn episode_ends(&self) -> Result<Vec<pb::EpisodeEnd>, ServiceError> {
        let dt = self.batch.template().cfg.dt;
        let mut episode_ends = Vec::new();
        for (i, arena) in self.batch.arenas().iter().enumerate() {
            for f in arena.finished() {
                episode_ends.push(convert::episode_end(i, &f, dt)?);
            }
        }
        Ok(episode_ends)
    }

    /// The UAVs the safety layer flagged on the last step, as flat `arena * U + uav` indices
    /// (empty, without allocating, when the layer is off).
    pub(super) fn safety_overrides(&self) -> Vec<u32> {
        let u = self.batch.template().uavs();
        let mut flagged = Vec::new();
        for (a, arena) in self.batch.arenas().iter().enumerate() {
            for (i, f) in arena.safety_flags().iter().enumerate() {
                if *f {
                    flagged.push((a * u + i) as u32);
                }
            }
        }
        flagged
    }

    /// The response of the last Step, its tensors built from the session's buffers.
    pub(super) fn message_response(&mut self) -> Result<pb::StepResponse, ServiceError> {
        let episode_ends = self.episode_ends()?;
        let states = self.global_states()?;
        let (a, u) = self.dims();
        let od = self.batch.template().obs_dim() as u64;
        let internal = |e: uav_env_proto::TensorError| ServiceError::Internal(e.to_string());
        let o = &self.out;
        Ok(pb::StepResponse {
            observations: Some(pb::Tensor::from_f32(vec![a, u, od], &o.obs).map_err(internal)?),
            rewards: Some(pb::Tensor::from_f32(vec![a, u], &o.reward).map_err(internal)?),
            terminated: Some(pb::Tensor::from_bool(vec![a, u], &o.terminated).map_err(internal)?),
            truncated: Some(pb::Tensor::from_bool(vec![a, u], &o.truncated).map_err(internal)?),
            active: Some(pb::Tensor::from_bool(vec![a, u], &o.active).map_err(internal)?),
            arena_done: Some(pb::Tensor::from_bool(vec![a], &o.arena_done).map_err(internal)?),
            episode_ends,
            step_index: self.step_index,
            episode_start: Some(
                pb::Tensor::from_bool(vec![a, u], &o.episode_start).map_err(internal)?,
            ),
            shared_memory: false,
            safety_overrides: self.safety_overrides(),
            states,
        })
    }
}
