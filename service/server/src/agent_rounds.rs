//! Agent rounds: each learner's AgentReset or AgentStep joins its session's round (gathered
//! by [`crate::agents`]), and a complete round runs once, on the step pool, for all of them;
//! each learner then gets its own UAV's view of the outcome.

use std::sync::Arc;

use tokio::sync::watch;
use uav_env_proto::v1 as pb;

use crate::agents::{Kind, Outcome, ReadyRound, slice_uav};
use crate::error::ServiceError;
use crate::metrics::Metrics;
use crate::pool::StepPool;
use crate::registry::{Entry, SessionRegistry};

type Result<T> = std::result::Result<T, ServiceError>;

/// The agent rounds of every session of a server.
#[derive(Debug, Clone)]
pub struct AgentRounds {
    registry: Arc<SessionRegistry>,
    pool: StepPool,
    metrics: Arc<Metrics>,
    shutdown: watch::Receiver<bool>,
}

impl AgentRounds {
    /// Rounds of the sessions of `registry`, run on `pool` and counted into `metrics`; a round
    /// still gathering when `shutdown` turns true ends with UNAVAILABLE.
    pub fn new(
        registry: Arc<SessionRegistry>,
        pool: StepPool,
        metrics: Arc<Metrics>,
        shutdown: watch::Receiver<bool>,
    ) -> Self {
        Self {
            registry,
            pool,
            metrics,
            shutdown,
        }
    }

    /// Joins learner `attachment`'s call to its session's round and waits for the outcome;
    /// returns the learner's UAV with it. `actions` gives the call's actions, checked against
    /// the session's spec.
    pub async fn join(
        &self,
        session_id: &str,
        attachment: &str,
        kind: Kind,
        actions: impl FnOnce(&pb::EnvSpec) -> Result<Vec<f32>>,
    ) -> Result<(usize, Arc<Outcome>)> {
        let entry = self.registry.get(session_id)?;
        let values = actions(&entry.info.spec)?;
        let mut ticket = entry.agents.join(attachment, kind, &values)?;
        entry.info.touch();
        let uav = ticket.uav;
        if let Some(ready) = ticket.ready.take() {
            self.apply(Arc::clone(&entry), ready);
        }
        // A round may wait up to its deadline (minutes, for training): a stopping server does
        // not wait that long for it, the learners get UNAVAILABLE instead.
        let mut shutdown = self.shutdown.clone();
        let outcome = tokio::select! {
            r = entry
                .agents
                .wait(ticket, |ready| self.apply(Arc::clone(&entry), ready)) => r?,
            _ = crate::stopped(&mut shutdown) => return Err(ServiceError::ShuttingDown),
        };
        Ok((uav, outcome))
    }

    /// Detaches learner `attachment` from session `session_id`; a round that waited only for
    /// it runs now.
    pub fn detach(&self, session_id: &str, attachment: &str) -> Result<()> {
        let entry = self.registry.get(session_id)?;
        if let Some(ready) = entry.agents.detach(attachment) {
            self.apply(entry, ready);
        }
        Ok(())
    }

    /// Applies a complete agent round to the session, on a task of its own (so that no
    /// learner's cancelled call can strand the others), and sends every learner the outcome.
    fn apply(&self, entry: Arc<Entry>, mut round: ReadyRound) {
        let this = self.clone();
        tokio::spawn(async move {
            let outcome = this.run(&entry, &mut round).await;
            round.finish(outcome);
        });
    }

    async fn run(&self, entry: &Arc<Entry>, round: &mut ReadyRound) -> Result<Outcome> {
        // The session may have been closed while the round gathered.
        self.registry.get(&entry.info.id)?;
        match round.kind {
            Kind::Reset => {
                let req = pb::ResetRequest {
                    session_id: entry.info.id.clone(),
                    ..Default::default()
                };
                let r = self
                    .pool
                    .on_entry(entry, None, move |s| s.reset(&req))
                    .await?;
                Ok(Outcome::Reset(r))
            }
            Kind::Step => {
                let started = std::time::Instant::now();
                let actions = std::mem::take(&mut round.actions);
                let r = self
                    .pool
                    .on_entry(entry, None, move |s| s.step_values(&actions))
                    .await?;
                self.metrics.count_step(entry, started);
                Ok(Outcome::Step(
                    Box::new(r),
                    std::mem::take(&mut round.hovered),
                ))
            }
        }
    }
}

/// The `[A, D]` actions of an AgentStep request, checked against the session's spec.
pub fn step_actions(t: Option<&pb::Tensor>, spec: &pb::EnvSpec) -> Result<Vec<f32>> {
    let (a, d) = (u64::from(spec.num_arenas), u64::from(spec.act_dim));
    let t = t.ok_or_else(|| {
        ServiceError::invalid(
            "actions",
            format!("is missing; expected a float32 tensor of shape [A={a}, act_dim={d}]"),
        )
    })?;
    if t.shape != [a, d] {
        return Err(ServiceError::invalid(
            "actions.shape",
            format!("is {:?}, expected [A={a}, act_dim={d}]", t.shape),
        ));
    }
    t.to_f32_vec_finite()
        .map_err(|e| ServiceError::tensor("actions", e))
}

/// UAV `uav`'s view of a reset round's outcome.
pub fn reset_view(outcome: &Outcome, uav: usize) -> Result<pb::AgentResetResponse> {
    let Outcome::Reset(r) = outcome else {
        return Err(outcome_mismatch());
    };
    Ok(pb::AgentResetResponse {
        observations: Some(slice_uav(r.observations.as_ref(), uav)?),
        active: Some(slice_uav(r.active.as_ref(), uav)?),
        step_index: r.step_index,
    })
}

/// UAV `uav`'s view of a step round's outcome.
pub fn step_view(outcome: &Outcome, uav: usize) -> Result<pb::AgentStepResponse> {
    let Outcome::Step(r, hovered) = outcome else {
        return Err(outcome_mismatch());
    };
    Ok(pb::AgentStepResponse {
        observations: Some(slice_uav(r.observations.as_ref(), uav)?),
        rewards: Some(slice_uav(r.rewards.as_ref(), uav)?),
        terminated: Some(slice_uav(r.terminated.as_ref(), uav)?),
        truncated: Some(slice_uav(r.truncated.as_ref(), uav)?),
        active: Some(slice_uav(r.active.as_ref(), uav)?),
        episode_start: Some(slice_uav(r.episode_start.as_ref(), uav)?),
        arena_done: r.arena_done.clone(),
        episode_ends: r
            .episode_ends
            .iter()
            .filter(|e| e.uav as usize == uav)
            .cloned()
            .collect(),
        step_index: r.step_index,
        hovered_uavs: hovered.clone(),
        safety_overrides: uav_overrides(r, uav)?,
    })
}

/// The arenas, ascending, whose flat `arena * U + uav` index is among the step's
/// `safety_overrides` (themselves ascending, so the arenas come out in order).
fn uav_overrides(r: &pb::StepResponse, uav: usize) -> Result<Vec<u32>> {
    let uavs = match r.active.as_ref().map(|t| t.shape.as_slice()) {
        Some([_, u]) if *u > 0 => *u as usize,
        _ => {
            return Err(ServiceError::Internal(
                "step response's active tensor is not [A, U]".into(),
            ));
        }
    };
    Ok(r.safety_overrides
        .iter()
        .filter(|&&flat| flat as usize % uavs == uav)
        .map(|&flat| (flat as usize / uavs) as u32)
        .collect())
}

fn outcome_mismatch() -> ServiceError {
    ServiceError::Internal("an agent round produced the other kind of outcome".into())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_uav_sees_the_arenas_where_it_was_overridden() {
        // A = 3, U = 2: flat 1 = (arena 0, uav 1), 2 = (1, 0), 5 = (2, 1).
        let r = pb::StepResponse {
            active: Some(pb::Tensor::from_bool(vec![3, 2], &[true; 6]).expect("tensor")),
            safety_overrides: vec![1, 2, 5],
            ..Default::default()
        };
        assert_eq!(uav_overrides(&r, 0).expect("uav 0"), vec![1]);
        assert_eq!(uav_overrides(&r, 1).expect("uav 1"), vec![0, 2]);
        let no_active = pb::StepResponse::default();
        assert!(uav_overrides(&no_active, 0).is_err());
    }
}
