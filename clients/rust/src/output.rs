//! Decoded Reset/Step results: plain row-major `Vec`s checked against the
//! session's shape.

use uav_env_proto::v1::{EnvSpec, EpisodeEnd, ResetResponse, StepResponse, Tensor};

use crate::error::{ClientError, Result};

/// The dimensions of a session's batch, taken from its
/// [`EnvSpec`].
///
/// Per-UAV tensors are row-major `[A, U, ...]`: UAV `u` of arena `a` is
/// row `a * uavs_per_arena + u`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub struct BatchShape {
    /// Number of arenas, A.
    pub num_arenas: usize,
    /// UAV slots per arena, U.
    pub uavs_per_arena: usize,
    /// Length of one UAV's observation, O.
    pub obs_dim: usize,
    /// Length of one UAV's action, D.
    pub act_dim: usize,
}

impl BatchShape {
    /// The shape of `spec`.
    #[must_use]
    pub fn of(spec: &EnvSpec) -> Self {
        Self {
            num_arenas: spec.num_arenas as usize,
            uavs_per_arena: spec.uavs_per_arena as usize,
            obs_dim: spec.obs_dim as usize,
            act_dim: spec.act_dim as usize,
        }
    }

    /// Number of UAV slots in the whole batch, A × U.
    #[must_use]
    pub fn num_agents(&self) -> usize {
        self.num_arenas * self.uavs_per_arena
    }

    /// Flat row index of UAV `uav` of arena `arena` in `[A, U, ...]` tensors.
    #[must_use]
    pub fn row(&self, arena: usize, uav: usize) -> usize {
        arena * self.uavs_per_arena + uav
    }

    /// Number of action values a Step takes, A × U × D.
    #[must_use]
    pub fn action_len(&self) -> usize {
        self.num_agents() * self.act_dim
    }

    /// `[A, U, D]` as sent in `StepRequest.actions`.
    #[must_use]
    pub fn action_shape(&self) -> [u64; 3] {
        [
            self.num_arenas as u64,
            self.uavs_per_arena as u64,
            self.act_dim as u64,
        ]
    }

    fn agents_shape(&self) -> [u64; 2] {
        [self.num_arenas as u64, self.uavs_per_arena as u64]
    }

    fn obs_shape(&self) -> [u64; 3] {
        [
            self.num_arenas as u64,
            self.uavs_per_arena as u64,
            self.obs_dim as u64,
        ]
    }
}

/// The result of a Reset.
#[derive(Debug, Clone, PartialEq)]
pub struct ResetOutput {
    /// Batch dimensions.
    pub shape: BatchShape,
    /// `[A, U, O]` row-major: every UAV's current observation.
    pub observations: Vec<f32>,
    /// `[A, U]`: whether the UAV's action will be applied by the next Step.
    pub active: Vec<bool>,
    /// Session step counter (Reset does not change it).
    pub step_index: u64,
}

impl ResetOutput {
    /// Observation of UAV `uav` of arena `arena` (`O` values).
    ///
    /// # Panics
    /// If the indices are out of range.
    #[must_use]
    pub fn obs(&self, arena: usize, uav: usize) -> &[f32] {
        obs_row(&self.observations, self.shape, arena, uav)
    }
}

/// The result of a Step.
///
/// See `StepResponse` in `uav_env.proto` for the exact meaning of each field
/// under the session's autoreset and agent-done modes.
#[derive(Debug, Clone, PartialEq)]
pub struct StepOutput {
    /// Batch dimensions.
    pub shape: BatchShape,
    /// `[A, U, O]` row-major: every UAV's observation after the step.
    pub observations: Vec<f32>,
    /// `[A, U]`: reward earned during the step (0 where inactive).
    pub rewards: Vec<f32>,
    /// `[A, U]`: the UAV's episode reached a terminal state on this step.
    pub terminated: Vec<bool>,
    /// `[A, U]`: the UAV's episode was cut off by the step limit.
    pub truncated: Vec<bool>,
    /// `[A, U]`: the UAV's action was applied during this step; a
    /// transition is meaningful for learning iff this is set.
    pub active: Vec<bool>,
    /// `[A, U]`: the observation is the first of an automatically started
    /// episode.
    pub episode_start: Vec<bool>,
    /// `[A]`: the arena's episode ended on this step.
    pub arena_done: Vec<bool>,
    /// One entry per UAV episode that ended on this step, ordered by
    /// (arena, uav), with its final observation and metrics.
    pub episode_ends: Vec<EpisodeEnd>,
    /// Session step counter including this step (the first Step returns 1).
    pub step_index: u64,
    /// `[A, U]`: the scenario's safety layer flagged the UAV's command on
    /// this step (`StepResponse.safety_overrides`): under `safety.mode`
    /// `"shield"` it flew the nearest safe velocity instead of its action,
    /// under `"monitor"` it would have. All false when the layer is off.
    pub safety_overrides: Vec<bool>,
}

impl StepOutput {
    /// Observation of UAV `uav` of arena `arena` (`O` values).
    ///
    /// # Panics
    /// If the indices are out of range.
    #[must_use]
    pub fn obs(&self, arena: usize, uav: usize) -> &[f32] {
        obs_row(&self.observations, self.shape, arena, uav)
    }
}

fn obs_row(obs: &[f32], shape: BatchShape, arena: usize, uav: usize) -> &[f32] {
    assert!(arena < shape.num_arenas && uav < shape.uavs_per_arena);
    let start = shape.row(arena, uav) * shape.obs_dim;
    &obs[start..start + shape.obs_dim]
}

fn required<'a>(field: &'static str, tensor: Option<&'a Tensor>) -> Result<&'a Tensor> {
    tensor.ok_or_else(|| ClientError::Protocol(format!("response lacks the `{field}` tensor")))
}

fn f32s(field: &'static str, tensor: Option<&Tensor>, shape: &[u64]) -> Result<Vec<f32>> {
    let tensor = required(field, tensor)?;
    tensor
        .check_shape(shape)
        .and_then(|()| tensor.to_f32_vec())
        .map_err(|source| ClientError::Tensor { field, source })
}

fn bools(field: &'static str, tensor: Option<&Tensor>, shape: &[u64]) -> Result<Vec<bool>> {
    let tensor = required(field, tensor)?;
    tensor
        .check_shape(shape)
        .and_then(|()| tensor.to_bool_vec())
        .map_err(|source| ClientError::Tensor { field, source })
}

/// `StepResponse.safety_overrides` (flat `arena * U + uav` indices) as `[A, U]` flags.
pub(crate) fn override_flags(shape: BatchShape, flat: &[u32]) -> Result<Vec<bool>> {
    let mut flags = vec![false; shape.num_agents()];
    for &i in flat {
        let slot = flags.get_mut(i as usize).ok_or_else(|| {
            ClientError::Protocol(format!(
                "safety_overrides lists UAV {i}, beyond A x U = {}",
                shape.num_agents()
            ))
        })?;
        *slot = true;
    }
    Ok(flags)
}

pub(crate) fn decode_reset(shape: BatchShape, r: &ResetResponse) -> Result<ResetOutput> {
    Ok(ResetOutput {
        shape,
        observations: f32s("observations", r.observations.as_ref(), &shape.obs_shape())?,
        active: bools("active", r.active.as_ref(), &shape.agents_shape())?,
        step_index: r.step_index,
    })
}

pub(crate) fn decode_step(shape: BatchShape, r: StepResponse) -> Result<StepOutput> {
    let agents = shape.agents_shape();
    Ok(StepOutput {
        shape,
        observations: f32s("observations", r.observations.as_ref(), &shape.obs_shape())?,
        rewards: f32s("rewards", r.rewards.as_ref(), &agents)?,
        terminated: bools("terminated", r.terminated.as_ref(), &agents)?,
        truncated: bools("truncated", r.truncated.as_ref(), &agents)?,
        active: bools("active", r.active.as_ref(), &agents)?,
        episode_start: bools("episode_start", r.episode_start.as_ref(), &agents)?,
        arena_done: bools(
            "arena_done",
            r.arena_done.as_ref(),
            &[shape.num_arenas as u64],
        )?,
        safety_overrides: override_flags(shape, &r.safety_overrides)?,
        episode_ends: r.episode_ends,
        step_index: r.step_index,
    })
}

/// Builds the `actions` tensor. A slice of the right length gets shape
/// `[A, U, D]`; any other length is sent as a 1-D tensor so that the server,
/// the single judge of request validity, rejects it with `INVALID_ARGUMENT`
/// naming the expected shape.
pub(crate) fn actions_tensor(shape: BatchShape, actions: &[f32]) -> Tensor {
    f32_tensor_or_flat(&shape.action_shape(), actions)
}

/// `values` as a float32 tensor of `shape` when the lengths agree, else as a 1-D tensor (for
/// the server to reject with a message naming the expected shape).
pub(crate) fn f32_tensor_or_flat(shape: &[u64], values: &[f32]) -> Tensor {
    let dims: Vec<u64> = if values.len() as u64 == shape.iter().product::<u64>() {
        shape.to_vec()
    } else {
        vec![values.len() as u64]
    };
    let mut data = Vec::with_capacity(values.len() * 4);
    for value in values {
        data.extend_from_slice(&value.to_le_bytes());
    }
    Tensor {
        dtype: uav_env_proto::v1::DType::DtypeFloat32 as i32,
        shape: dims,
        data,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn shape() -> BatchShape {
        BatchShape {
            num_arenas: 2,
            uavs_per_arena: 3,
            obs_dim: 4,
            act_dim: 2,
        }
    }

    #[test]
    fn actions_of_the_right_length_get_the_batch_shape() {
        let t = actions_tensor(shape(), &[0.5; 12]);
        assert_eq!(t.shape, vec![2, 3, 2]);
        assert_eq!(t.to_f32_vec(), Ok(vec![0.5; 12]));
        let wrong = actions_tensor(shape(), &[0.5; 5]);
        assert_eq!(wrong.shape, vec![5]);
        assert_eq!(wrong.data.len(), 20);
    }

    #[test]
    fn step_responses_are_checked_against_the_shape() -> Result<(), Box<dyn std::error::Error>> {
        let s = shape();
        let obs: Vec<f32> = (0..24).map(|i| i as f32).collect();
        let agents = [false; 6];
        let mut response = StepResponse {
            observations: Some(Tensor::from_f32(vec![2, 3, 4], &obs)?),
            rewards: Some(Tensor::from_f32(vec![2, 3], &[1.0; 6])?),
            terminated: Some(Tensor::from_bool(vec![2, 3], &agents)?),
            truncated: Some(Tensor::from_bool(vec![2, 3], &agents)?),
            active: Some(Tensor::from_bool(vec![2, 3], &[true; 6])?),
            episode_start: Some(Tensor::from_bool(vec![2, 3], &agents)?),
            arena_done: Some(Tensor::from_bool(vec![2], &[false, true])?),
            episode_ends: Vec::new(),
            step_index: 7,
            shared_memory: false,
            safety_overrides: vec![1, 3],
            states: None,
        };
        let out = decode_step(s, response.clone())?;
        assert_eq!(out.obs(1, 2), &[20.0, 21.0, 22.0, 23.0]);
        assert_eq!(out.arena_done, vec![false, true]);
        assert_eq!(out.step_index, 7);
        // Flat 1 = (arena 0, uav 1), 3 = (arena 1, uav 0).
        let flagged = [false, true, false, true, false, false];
        assert_eq!(out.safety_overrides, flagged);

        response.safety_overrides = vec![6];
        assert!(matches!(
            decode_step(s, response.clone()),
            Err(ClientError::Protocol(m)) if m.contains("safety_overrides")
        ));
        response.safety_overrides.clear();

        response.rewards = Some(Tensor::from_f32(vec![6], &[1.0; 6])?);
        let err = decode_step(s, response.clone()).err();
        assert!(
            matches!(
                err,
                Some(ClientError::Tensor {
                    field: "rewards",
                    ..
                })
            ),
            "{err:?}"
        );
        response.rewards = None;
        assert!(matches!(
            decode_step(s, response),
            Err(ClientError::Protocol(_))
        ));
        Ok(())
    }
}
