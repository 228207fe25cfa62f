//! One session: a batch of arenas plus its reusable buffers, and the synchronous Reset and Step
//! that the service runs on the rayon pool.

use std::sync::Arc;
use std::sync::atomic::{AtomicU64, Ordering};

use tokio::time::Instant;
use uav_env_proto::v1 as pb;
use uav_sim::{ArenaBatch, BatchOptions, ScenarioConfig, StepBuffers};

use crate::budget::{Charge, MemoryBudget};
use crate::convert;
use crate::error::ServiceError;
use crate::exactly_once::{self, LastStep, Verdict};

mod responses;

/// A session's identity, spec and statistics; its mutable state sits behind a lock in the
/// registry entry.
#[derive(Debug)]
pub struct SessionInfo {
    /// The unguessable id (32 hex digits, 128 random bits).
    pub id: String,
    /// Preset the scenario started from.
    pub preset: String,
    /// The spec sent to clients.
    pub spec: pb::EnvSpec,
    /// Wall-clock creation time, Unix milliseconds.
    pub created_unix_ms: u64,
    created: Instant,
    /// Milliseconds after `created` of the last call.
    last_used_ms: AtomicU64,
    /// Step calls completed.
    pub steps: AtomicU64,
    /// Barrier settings of agent-view rounds.
    pub barrier: crate::agents::Barrier,
}

impl SessionInfo {
    /// Marks the session used now.
    pub fn touch(&self) {
        let ms = self.created.elapsed().as_millis() as u64;
        self.last_used_ms.fetch_max(ms, Ordering::Relaxed);
    }

    /// When it was last used.
    pub fn last_used(&self) -> Instant {
        self.created + std::time::Duration::from_millis(self.last_used_ms.load(Ordering::Relaxed))
    }

    /// The wire summary. The id is redacted to its first 8 hex digits: the full id is the
    /// session's only credential, and ListSessions answers anyone.
    pub fn summary(&self) -> pb::SessionInfo {
        pb::SessionInfo {
            session_id: format!("{}…", &self.id[..8.min(self.id.len())]),
            num_arenas: self.spec.num_arenas,
            uavs_per_arena: self.spec.uavs_per_arena,
            preset: self.preset.clone(),
            created_unix_ms: self.created_unix_ms,
            last_used_unix_ms: self.created_unix_ms + self.last_used_ms.load(Ordering::Relaxed),
            steps: self.steps.load(Ordering::Relaxed),
        }
    }
}

/// A 128-bit random session id in hex.
pub fn new_session_id() -> Result<String, ServiceError> {
    let mut bytes = [0u8; 16];
    getrandom::fill(&mut bytes).map_err(|e| ServiceError::Internal(format!("getrandom: {e}")))?;
    Ok(bytes.iter().map(|b| format!("{b:02x}")).collect())
}

/// A session's mutable state. Calls on one session run one at a time (the registry's lock).
#[derive(Debug)]
pub struct SessionState {
    batch: ArenaBatch,
    out: StepBuffers,
    /// `[A, S]` global states (empty when the scenario has none: no cost when off).
    states: Vec<f32>,
    actions: Vec<f32>,
    step_index: u64,
    /// The last Step, while its response can be sent again ([`crate::exactly_once`]).
    last_step: Option<LastStep>,
    /// The same-host shared-memory file, once the client asked for one.
    shared: Option<crate::shm::SharedStep>,
    /// Dropping it ends the doorbell task of the current file (when the file is replaced or the
    /// session goes).
    doorbell_stop: Option<tokio::sync::oneshot::Sender<()>>,
    /// Wall time of one round of a step ([`crate::pacing::Pacer`]).
    quantum: std::time::Duration,
    /// The shared-memory file's bytes, charged against the server's budget while it exists.
    shared_charge: Option<Charge>,
    /// The session's bytes, charged against the server's budget before they were allocated;
    /// given back when the state (its memory) is dropped.
    charge: Charge,
}

fn tensor_err(field: &str) -> impl Fn(uav_env_proto::TensorError) -> ServiceError + '_ {
    move |e| ServiceError::tensor(field, e)
}

impl SessionState {
    /// Builds the batch of a validated scenario, whose bytes `charge` paid for.
    pub fn new(
        cfg: ScenarioConfig,
        options: BatchOptions,
        charge: Charge,
    ) -> Result<Self, ServiceError> {
        let batch = ArenaBatch::new(cfg, options)?;
        let out = StepBuffers::new(&batch);
        let t = batch.template();
        let actions = vec![0.0; batch.num_arenas() * t.uavs() * t.act_dim()];
        let states = vec![0.0; batch.num_arenas() * uav_sim::StateShape::new(&t.cfg).dim()];
        Ok(Self {
            batch,
            out,
            states,
            actions,
            step_index: 0,
            last_step: None,
            shared: None,
            doorbell_stop: None,
            quantum: std::time::Duration::ZERO,
            shared_charge: None,
            charge,
        })
    }

    /// The same state, stepping and resetting in rounds of about `quantum` that let other
    /// sessions' calls in between (see [`crate::pacing`]); zero steps in one round.
    #[must_use]
    pub fn paced(self, quantum: std::time::Duration) -> Self {
        Self { quantum, ..self }
    }

    /// The budget this session is charged against.
    pub fn budget(&self) -> &Arc<MemoryBudget> {
        self.charge.budget()
    }

    /// The bytes charged for this session and for its shared-memory file.
    pub fn charged_bytes(&self) -> u64 {
        self.charge.bytes() + self.shared_charge.as_ref().map_or(0, Charge::bytes)
    }

    /// The batch.
    pub fn batch(&self) -> &ArenaBatch {
        &self.batch
    }

    /// Step calls completed.
    pub fn step_index(&self) -> u64 {
        self.step_index
    }

    fn dims(&self) -> (u64, u64) {
        (
            self.batch.num_arenas() as u64,
            self.batch.template().uavs() as u64,
        )
    }

    /// Resets the arenas the request selects.
    pub fn reset(&mut self, req: &pb::ResetRequest) -> Result<pb::ResetResponse, ServiceError> {
        // Even a refused Reset forgets the last Step: the rule stays simple to state.
        self.last_step = None;
        let a = self.batch.num_arenas();
        let mask = match req.arena_mask.len() {
            0 => None,
            n if n == a => Some(req.arena_mask.as_slice()),
            n => {
                return Err(ServiceError::invalid(
                    "arena_mask",
                    format!(
                        "has {n} entries; it must be empty (reset all) or have num_arenas = {a}"
                    ),
                ));
            }
        };
        let mut seeds = Vec::with_capacity(req.seeds.len());
        // Where each arena was first listed, to refuse duplicates in linear time.
        let mut listed: Vec<Option<usize>> = if req.seeds.is_empty() {
            Vec::new()
        } else {
            vec![None; a]
        };
        for (k, s) in req.seeds.iter().enumerate() {
            let i = s.arena as usize;
            if i >= a {
                return Err(ServiceError::invalid(
                    format!("seeds[{k}].arena"),
                    format!("is {}, must be < num_arenas = {a}", s.arena),
                ));
            }
            if let Some(first) = listed[i] {
                return Err(ServiceError::invalid(
                    format!("seeds[{k}].arena"),
                    format!("is {i} again (seeds[{first}]); each arena may be listed once"),
                ));
            }
            listed[i] = Some(k);
            if mask.is_some_and(|m| !m[i]) {
                return Err(ServiceError::invalid(
                    format!("seeds[{k}].arena"),
                    format!("is {i}, but arena_mask[{i}] is false: only reset arenas take seeds"),
                ));
            }
            seeds.push((i, s.seed));
        }
        // Paced like a Step: a large batch's Reset would otherwise hold the pool for its whole
        // duration (see crate::pacing).
        let mut pacer = crate::pacing::Pacer::new(self.quantum);
        self.batch.reset_in_rounds(
            mask,
            &seeds,
            &mut self.out.obs,
            &mut self.out.active,
            |done| pacer.next_round(done),
        )?;
        let (a, u) = self.dims();
        let od = self.batch.template().obs_dim() as u64;
        Ok(pb::ResetResponse {
            observations: Some(
                pb::Tensor::from_f32(vec![a, u, od], &self.out.obs)
                    .map_err(|e| ServiceError::Internal(e.to_string()))?,
            ),
            active: Some(
                pb::Tensor::from_bool(vec![a, u], &self.out.active)
                    .map_err(|e| ServiceError::Internal(e.to_string()))?,
            ),
            step_index: self.step_index,
            states: self.global_states()?,
        })
    }

    /// Steps every arena with the actions `input` names, or answers the last Step again,
    /// as `expected` (`StepRequest.expected_step_index`) says ([`crate::exactly_once`]); the
    /// verdict tells which.
    pub fn step_once(
        &mut self,
        input: &StepInput,
        expected: Option<u64>,
    ) -> Result<(pb::StepResponse, Verdict), ServiceError> {
        let shared = matches!(input, StepInput::SharedMemory { .. });
        match exactly_once::judge(expected, shared, self.step_index, self.last_step)? {
            Verdict::Apply => Ok((self.step(input)?, Verdict::Apply)),
            Verdict::Repeat => {
                self.check_token(input)?;
                if !self.repeats_actions(input) {
                    let current = self.step_index;
                    return Err(exactly_once::other_actions(
                        current.saturating_sub(1),
                        current,
                    ));
                }
                let response = if shared {
                    self.shared_response()?
                } else {
                    self.message_response()?
                };
                Ok((response, Verdict::Repeat))
            }
        }
    }

    /// Whether `input` carries the actions the last Step applied (`self.actions` still).
    fn repeats_actions(&self, input: &StepInput) -> bool {
        match input {
            StepInput::Message(Some(t)) => {
                t.dtype == pb::DType::DtypeFloat32 as i32
                    && exactly_once::same_values(&t.data, &self.actions)
            }
            StepInput::Message(None) => false,
            StepInput::SharedMemory { stray_actions, .. } => {
                !stray_actions
                    && self
                        .shared
                        .as_ref()
                        .is_some_and(|f| f.holds_actions(&self.actions))
            }
        }
    }

    /// Steps every arena with the actions `input` names: a message's tensor, or the session's
    /// shared memory (the outputs then go there too).
    pub fn step(&mut self, input: &StepInput) -> Result<pb::StepResponse, ServiceError> {
        match input {
            StepInput::Message(actions) => self.step_message(actions.as_ref()),
            StepInput::SharedMemory { stray_actions, .. } => {
                self.check_token(input)?;
                self.step_shared(*stray_actions)
            }
        }
    }

    /// Refuses a doorbell's Step whose file was replaced since.
    fn check_token(&self, input: &StepInput) -> Result<(), ServiceError> {
        if let StepInput::SharedMemory {
            token: Some(token), ..
        } = input
            && self.shared_token() != Some(token.as_slice())
        {
            return Err(ServiceError::FailedPrecondition(
                "this doorbell's shared memory was replaced by a later MapSharedMemory: \
                 use the new file and its doorbell"
                    .into(),
            ));
        }
        Ok(())
    }

    /// A Step with the actions of a message.
    fn step_message(
        &mut self,
        actions: Option<&pb::Tensor>,
    ) -> Result<pb::StepResponse, ServiceError> {
        let (a, u) = self.dims();
        let t = self.batch.template();
        let ad = t.act_dim() as u64;
        let tensor = actions.ok_or_else(|| {
            ServiceError::invalid(
                "actions",
                format!(
                    "is missing; expected a float32 tensor of shape [A={a}, U={u}, act_dim={ad}]"
                ),
            )
        })?;
        if tensor.dtype != pb::DType::DtypeFloat32 as i32 {
            return Err(ServiceError::invalid(
                "actions.dtype",
                format!(
                    "is {}, expected DTYPE_FLOAT32",
                    pb::DType::try_from(tensor.dtype)
                        .map(|d| d.as_str_name().to_string())
                        .unwrap_or_else(|_| tensor.dtype.to_string())
                ),
            ));
        }
        if tensor.shape != [a, u, ad] {
            return Err(ServiceError::invalid(
                "actions.shape",
                format!(
                    "is {:?}, expected [A={a}, U={u}, act_dim={ad}]",
                    tensor.shape
                ),
            ));
        }
        tensor.validate().map_err(tensor_err("actions"))?;
        for (dst, src) in self.actions.iter_mut().zip(tensor.data.chunks_exact(4)) {
            *dst = f32::from_le_bytes([src[0], src[1], src[2], src[3]]);
        }
        self.advance()
    }

    /// A Step through the shared-memory file.
    fn step_shared(&mut self, has_actions: bool) -> Result<pb::StepResponse, ServiceError> {
        if has_actions {
            return Err(ServiceError::invalid(
                "actions",
                "must be unset when shared_memory is true (the actions are read from the shared-memory actions region)",
            ));
        }
        let shared = self.shared.as_mut().ok_or_else(|| {
            ServiceError::FailedPrecondition(
                "shared_memory is true but this session has no shared memory: call MapSharedMemory first".into(),
            )
        })?;
        // The client has mapped the file by now: its name is no longer needed.
        shared.forget_name();
        shared.read_actions(&mut self.actions);
        self.last_step = None;
        let mut pacer = crate::pacing::Pacer::new(self.quantum);
        self.batch
            .step_in_rounds(&self.actions, shared.outputs(&mut self.out), |done| {
                pacer.next_round(done)
            })?;
        shared.finish(&self.out);
        self.count_step(true);
        self.shared_response()
    }

    /// What GetArenaState answers for `req` (its session id already resolved to this one).
    pub fn arena_state(
        &self,
        req: &pb::GetArenaStateRequest,
    ) -> Result<pb::GetArenaStateResponse, ServiceError> {
        let n = self.batch().num_arenas();
        let arena = self.batch().arena(req.arena as usize).ok_or_else(|| {
            ServiceError::invalid(
                "arena",
                format!("is {}, must be < num_arenas = {n}", req.arena),
            )
        })?;
        if arena.readiness() == uav_sim::arena::Readiness::NotReset {
            return Err(ServiceError::FailedPrecondition(format!(
                "arena {} has never been reset; call Reset first",
                req.arena
            )));
        }
        convert::arena_state(
            req.arena as usize,
            arena,
            req.include_trails,
            req.max_trail_points as usize,
            self.step_index(),
        )
    }

    /// The token of the session's shared-memory file, if it has one.
    pub fn shared_token(&self) -> Option<&[u8]> {
        self.shared.as_ref().map(crate::shm::SharedStep::token)
    }

    /// Creates (or replaces) the session's shared-memory file and describes it, with the
    /// signal that ends a doorbell of this file: it resolves when the file is replaced or the
    /// session goes (so a session has one doorbell at most).
    pub fn map_shared_memory(
        &mut self,
    ) -> Result<
        (
            pb::MapSharedMemoryResponse,
            tokio::sync::oneshot::Receiver<()>,
        ),
        ServiceError,
    > {
        let (a, u) = self.dims();
        let t = self.batch.template();
        let (od, ad) = (t.obs_dim() as u64, t.act_dim() as u64);
        // The old file goes first: its charge is given back before the new one is made.
        // The last Step's outputs in it go too: that Step cannot be answered again.
        self.last_step = None;
        self.shared = None;
        self.doorbell_stop = None;
        self.shared_charge = None;
        let charge = self.budget().charge(
            crate::shm::file_bytes(a, u, od, ad),
            "this session's shared-memory file",
        )?;
        let (shared, response) = crate::shm::SharedStep::create(a, u, od, ad)?;
        self.shared = Some(shared);
        self.shared_charge = Some(charge);
        let (stop, stopped) = tokio::sync::oneshot::channel();
        self.doorbell_stop = Some(stop);
        Ok((response, stopped))
    }

    /// Steps every arena with `[A, U, D]` actions already checked for shape (the values are
    /// checked by the simulator: NaN or infinity is INVALID_ARGUMENT).
    pub fn step_values(&mut self, actions: &[f32]) -> Result<pb::StepResponse, ServiceError> {
        if actions.len() != self.actions.len() {
            return Err(ServiceError::Internal(format!(
                "{} action values for {} slots",
                actions.len(),
                self.actions.len()
            )));
        }
        self.actions.copy_from_slice(actions);
        self.advance()
    }

    /// Counts a step just taken (its outputs in the shared-memory file or not), which a retry
    /// may now be answered with again.
    fn count_step(&mut self, shared_memory: bool) {
        self.last_step = Some(LastStep {
            from: self.step_index,
            shared_memory,
        });
        self.step_index += 1;
    }

    /// Steps the batch with `self.actions` into the session's own buffers and answers with
    /// them as tensors.
    fn advance(&mut self) -> Result<pb::StepResponse, ServiceError> {
        self.last_step = None;
        let mut pacer = crate::pacing::Pacer::new(self.quantum);
        self.batch
            .step_in_rounds(&self.actions, self.out.outputs(), |done| {
                pacer.next_round(done)
            })?;
        self.count_step(false);
        self.message_response()
    }
}

/// What a Step steps with.
#[derive(Debug, Clone)]
pub enum StepInput {
    /// The `[A, U, D]` actions tensor of a message (`StepRequest.actions`; missing is
    /// INVALID_ARGUMENT).
    Message(Option<pb::Tensor>),
    /// The actions region of the session's shared-memory file.
    SharedMemory {
        /// The file's token (a doorbell's): the step is refused if the session's file has been
        /// replaced since. `None` steps whatever file is mapped now.
        token: Option<Vec<u8>>,
        /// The request carried an actions tensor too: INVALID_ARGUMENT.
        stray_actions: bool,
    },
}

impl StepInput {
    /// What a `StepRequest` with these `actions` and `shared_memory` fields steps with.
    pub fn from_request(actions: Option<pb::Tensor>, shared_memory: bool) -> Self {
        if shared_memory {
            Self::SharedMemory {
                token: None,
                stray_actions: actions.is_some(),
            }
        } else {
            Self::Message(actions)
        }
    }
}

/// Builds the info part of a new session.
pub fn new_info(id: String, preset: String, spec: pb::EnvSpec) -> SessionInfo {
    let created_unix_ms = std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map(|d| d.as_millis() as u64)
        .unwrap_or(0);
    SessionInfo {
        id,
        preset,
        spec,
        created_unix_ms,
        created: Instant::now(),
        last_used_ms: AtomicU64::new(0),
        steps: AtomicU64::new(0),
        barrier: crate::agents::Barrier::default(),
    }
}
