//! The `uav_env.v1.UavEnv` handlers. Each one validates, then delegates to the registry and the
//! session; CPU work (reset, step) runs on the rayon pool, never on the async reactor.

use std::panic::AssertUnwindSafe;
use std::pin::Pin;
use std::sync::Arc;
use std::sync::atomic::Ordering;

use tokio::sync::{mpsc, oneshot, watch};
use tokio_stream::Stream;
use tokio_stream::wrappers::ReceiverStream;
use tonic::{Request, Response, Status, Streaming};
use uav_env_proto::v1 as pb;
use uav_env_proto::v1::uav_env_server::UavEnv;
use uav_sim::scenario;

use crate::agents::{self, Kind, Outcome, ReadyRound, slice_uav};
use crate::config::ServerConfig;
use crate::convert;
use crate::deadline::{self, Deadline};
use crate::doorbell;
use crate::error::ServiceError;
use crate::metrics::Metrics;
use crate::redact;
use crate::registry::{Entry, SessionRegistry};
use crate::session::{self, SessionState, StepInput};

/// The service state shared by every connection.
#[derive(Debug, Clone)]
pub struct UavEnvService {
    registry: Arc<SessionRegistry>,
    pool: Arc<rayon::ThreadPool>,
    config: Arc<ServerConfig>,
    shutdown: watch::Receiver<bool>,
    metrics: Arc<Metrics>,
}

type Result<T> = std::result::Result<T, ServiceError>;

impl UavEnvService {
    /// A service over `registry`, stepping on `pool`. `shutdown` turns true when the server
    /// stops; open streams then end with UNAVAILABLE.
    pub fn new(
        config: Arc<ServerConfig>,
        registry: Arc<SessionRegistry>,
        pool: Arc<rayon::ThreadPool>,
        shutdown: watch::Receiver<bool>,
    ) -> Self {
        Self {
            registry,
            pool,
            config,
            shutdown,
            metrics: Arc::new(Metrics::new()),
        }
    }

    /// The same service, counting its steps into `metrics`.
    #[must_use]
    pub fn with_metrics(self, metrics: Arc<Metrics>) -> Self {
        Self { metrics, ..self }
    }

    /// Runs `f` on session `id`'s state, on the rayon pool, after the calls queued before it.
    async fn on_session<R: Send + 'static>(
        &self,
        id: &str,
        f: impl FnOnce(&mut SessionState) -> Result<R> + Send + 'static,
    ) -> Result<R> {
        let entry = self.registry.get(id)?;
        self.on_entry(&entry, f).await
    }

    async fn on_entry<R: Send + 'static>(
        &self,
        entry: &Entry,
        f: impl FnOnce(&mut SessionState) -> Result<R> + Send + 'static,
    ) -> Result<R> {
        self.on_entry_by(entry, None, f).await
    }

    /// As [`Self::on_entry`], dropped with DEADLINE_EXCEEDED instead of run if `deadline` has
    /// passed by the time the session and a pool thread are free.
    async fn on_entry_by<R: Send + 'static>(
        &self,
        entry: &Entry,
        deadline: Option<Deadline>,
        f: impl FnOnce(&mut SessionState) -> Result<R> + Send + 'static,
    ) -> Result<R> {
        let mut state = Arc::clone(&entry.state).lock_owned().await;
        let r = self.on_pool(deadline, move || f(&mut state)).await;
        entry.info.touch();
        r
    }

    /// Runs `f` on the rayon pool and awaits its result without blocking the reactor; it is
    /// dropped with DEADLINE_EXCEEDED if `deadline` has passed when a pool thread takes it.
    async fn on_pool<R: Send + 'static>(
        &self,
        deadline: Option<Deadline>,
        f: impl FnOnce() -> Result<R> + Send + 'static,
    ) -> Result<R> {
        let (tx, rx) = oneshot::channel();
        self.pool.spawn(move || {
            if let Err(e) = deadline::check(deadline) {
                let _ = tx.send(Err(e));
                return;
            }
            // The sim never panics on validated input; if it ever does, the client gets
            // INTERNAL and the server keeps serving everyone else.
            let r = std::panic::catch_unwind(AssertUnwindSafe(f))
                .unwrap_or_else(|_| Err(ServiceError::Internal("a session call panicked".into())));
            let _ = tx.send(r);
        });
        rx.await
            .map_err(|_| ServiceError::Internal("the step pool dropped a call".into()))?
    }

    /// One Step of session `id` with `input`: the one step path of the Step RPC (with its
    /// deadline), StepStream and the doorbell. `answer` gets the outcome on the pool thread
    /// that stepped, counted already, so that a reply can leave without a hand-off back to the
    /// reactor; what it returns comes back as `Ok`. An error before the step ran (an unknown
    /// session, learners attached, a passed deadline) is the `Err`, with `answer` never called.
    async fn step_session<T: Send + 'static>(
        &self,
        id: &str,
        input: StepInput,
        deadline: Option<Deadline>,
        answer: impl FnOnce(Result<pb::StepResponse>) -> T + Send + 'static,
    ) -> Result<T> {
        let started = std::time::Instant::now();
        let entry = self.registry.get(id)?;
        refuse_if_attached(&entry)?;
        let (metrics, counted) = (Arc::clone(&self.metrics), Arc::clone(&entry));
        self.on_entry_by(&entry, deadline, move |s| {
            let r = s.step(&input);
            if r.is_ok() {
                count_step(&metrics, &counted, started);
            }
            Ok(answer(r))
        })
        .await
    }

    /// One Step of a Step RPC or StepStream message, answered on the reactor.
    async fn step_request(
        &self,
        req: pb::StepRequest,
        deadline: Option<Deadline>,
    ) -> Result<pb::StepResponse> {
        let input = StepInput::from_request(req.actions, req.shared_memory);
        self.step_session(&req.session_id, input, deadline, |r| r)
            .await?
    }

    /// Applies a complete agent round to the session, on a task of its own (so that no
    /// learner's cancelled call can strand the others), and sends every learner the outcome.
    fn apply_round(&self, entry: Arc<Entry>, mut round: ReadyRound) {
        let this = self.clone();
        tokio::spawn(async move {
            let outcome = this.run_round(&entry, &mut round).await;
            round.finish(outcome);
        });
    }

    async fn run_round(&self, entry: &Arc<Entry>, round: &mut ReadyRound) -> Result<Outcome> {
        // The session may have been closed while the round gathered.
        self.registry.get(&entry.info.id)?;
        match round.kind {
            Kind::Reset => {
                let req = pb::ResetRequest {
                    session_id: entry.info.id.clone(),
                    ..Default::default()
                };
                let r = self.on_entry(entry, move |s| s.reset(&req)).await?;
                Ok(Outcome::Reset(r))
            }
            Kind::Step => {
                let started = std::time::Instant::now();
                let actions = std::mem::take(&mut round.actions);
                let r = self
                    .on_entry(entry, move |s| s.step_values(&actions))
                    .await?;
                count_step(&self.metrics, entry, started);
                Ok(Outcome::Step(
                    Box::new(r),
                    std::mem::take(&mut round.hovered),
                ))
            }
        }
    }

    /// Joins learner `attachment`'s call to its session's round and waits for the outcome.
    async fn agent_round(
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
            self.apply_round(Arc::clone(&entry), ready);
        }
        // A round may wait up to its deadline (minutes, for training): a stopping server does
        // not wait that long for it, the learners get UNAVAILABLE instead.
        let mut shutdown = self.shutdown.clone();
        let outcome = tokio::select! {
            r = entry
                .agents
                .wait(ticket, |ready| self.apply_round(Arc::clone(&entry), ready)) => r?,
            _ = crate::stopped(&mut shutdown) => return Err(ServiceError::ShuttingDown),
        };
        Ok((uav, outcome))
    }
}

impl doorbell::Stepper for UavEnvService {
    fn step_shared<T: Send + 'static>(
        &self,
        id: &str,
        token: Vec<u8>,
        answer: impl FnOnce(Result<pb::StepResponse>) -> T + Send + 'static,
    ) -> impl Future<Output = Result<T>> + Send {
        let input = StepInput::SharedMemory {
            token: Some(token),
            stray_actions: false,
        };
        self.step_session(id, input, None, answer)
    }
}

/// A limit as `ServerLimits` reports it: 0 for none (`usize::MAX`, or more than the field holds).
fn wire_limit<T: TryFrom<usize> + Default>(limit: usize) -> T {
    if limit == usize::MAX {
        return T::default();
    }
    T::try_from(limit).unwrap_or_default()
}

/// Counts a completed step of `entry` (session statistics and metrics).
fn count_step(metrics: &Metrics, entry: &Entry, started: std::time::Instant) {
    entry.info.steps.fetch_add(1, Ordering::Relaxed);
    metrics.step_done(u64::from(entry.info.spec.num_arenas), started.elapsed());
}

/// Plain Reset and Step would race the learners' rounds: refuse them while any is attached.
fn refuse_if_attached(entry: &Entry) -> Result<()> {
    if entry.agents.attached() {
        return Err(ServiceError::FailedPrecondition(
            "this session has learners attached (AttachAgent): it is reset and stepped by their \
             AgentReset and AgentStep calls; detach them first"
                .into(),
        ));
    }
    Ok(())
}

/// The `[A, D]` actions of an AgentStep request, checked against the session's spec.
fn agent_actions(t: Option<&pb::Tensor>, spec: &pb::EnvSpec) -> Result<Vec<f32>> {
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

fn outcome_mismatch() -> ServiceError {
    ServiceError::Internal("an agent round produced the other kind of outcome".into())
}

type StepStreamOut =
    Pin<Box<dyn Stream<Item = std::result::Result<pb::StepResponse, Status>> + Send>>;

#[tonic::async_trait]
impl UavEnv for UavEnvService {
    async fn get_server_info(
        &self,
        _req: Request<pb::GetServerInfoRequest>,
    ) -> std::result::Result<Response<pb::GetServerInfoResponse>, Status> {
        let c = &self.config;
        Ok(Response::new(pb::GetServerInfoResponse {
            server_version: env!("CARGO_PKG_VERSION").to_string(),
            protocol_version: uav_env_proto::PROTOCOL_VERSION.to_string(),
            protocol_minor: uav_env_proto::PROTOCOL_MINOR,
            limits: Some(pb::ServerLimits {
                max_sessions: wire_limit(c.max_sessions),
                max_arenas_per_session: wire_limit(c.max_arenas_per_session),
                max_uavs_per_arena: c.max_uavs_per_arena as u32,
                max_lidar_rays: c.max_lidar_rays as u32,
                max_obstacles: c.max_obstacles as u32,
                max_message_bytes: wire_limit(c.max_message_bytes),
                session_idle_timeout_s: c.session_idle_timeout.as_secs(),
            }),
            capabilities: [
                uav_env_proto::capabilities::STEP_STREAM,
                uav_env_proto::capabilities::LIDAR_3D,
                uav_env_proto::capabilities::MOVING_OBSTACLES,
                uav_env_proto::capabilities::AGENT_VIEW,
                uav_env_proto::capabilities::SHARED_MEMORY,
            ]
            .map(str::to_string)
            .to_vec(),
            presets: scenario::PRESETS
                .iter()
                .map(|p| pb::PresetInfo {
                    name: p.name.to_string(),
                    description: p.description.to_string(),
                })
                .collect(),
        }))
    }

    async fn create_session(
        &self,
        req: Request<pb::CreateSessionRequest>,
    ) -> std::result::Result<Response<pb::CreateSessionResponse>, Status> {
        let deadline = deadline::of(&req);
        let req = req.into_inner();
        // Building arenas allocates and validates: CPU work, so it runs on the step pool. Keeping
        // every session allocation on those few threads (not tokio's many blocking threads)
        // also lets the allocator reuse the memory of closed sessions.
        let barrier = agents::Barrier::from_request(req.agent_barrier.as_ref())?;
        let config = Arc::clone(&self.config);
        let budget = Arc::clone(self.registry.budget());
        let (state, spec, preset) = self
            .on_pool(deadline, move || session::create(&config, &budget, &req))
            .await?;
        let id = session::new_session_id()?;
        let mut info = session::new_info(id.clone(), preset, spec.clone());
        info.barrier = barrier;
        self.registry.insert(info, state)?;
        tracing::info!(session = %redact::session_id(&id), arenas = spec.num_arenas, uavs = spec.uavs_per_arena, "session created");
        Ok(Response::new(pb::CreateSessionResponse {
            session_id: id,
            spec: Some(spec),
        }))
    }

    async fn get_spec(
        &self,
        req: Request<pb::GetSpecRequest>,
    ) -> std::result::Result<Response<pb::GetSpecResponse>, Status> {
        let entry = self.registry.get(&req.get_ref().session_id)?;
        Ok(Response::new(pb::GetSpecResponse {
            spec: Some(entry.info.spec.clone()),
        }))
    }

    async fn reset(
        &self,
        req: Request<pb::ResetRequest>,
    ) -> std::result::Result<Response<pb::ResetResponse>, Status> {
        let deadline = deadline::of(&req);
        let req = req.into_inner();
        let entry = self.registry.get(&req.session_id)?;
        refuse_if_attached(&entry)?;
        let r = self
            .on_entry_by(&entry, deadline, move |s| s.reset(&req))
            .await?;
        Ok(Response::new(r))
    }

    async fn step(
        &self,
        req: Request<pb::StepRequest>,
    ) -> std::result::Result<Response<pb::StepResponse>, Status> {
        let deadline = deadline::of(&req);
        Ok(Response::new(
            self.step_request(req.into_inner(), deadline).await?,
        ))
    }

    type StepStreamStream = StepStreamOut;

    async fn step_stream(
        &self,
        req: Request<Streaming<pb::StepRequest>>,
    ) -> std::result::Result<Response<Self::StepStreamStream>, Status> {
        let mut inbound = req.into_inner();
        let (tx, rx) = mpsc::channel(4);
        let this = self.clone();
        let mut shutdown = self.shutdown.clone();
        tokio::spawn(async move {
            loop {
                let next = tokio::select! {
                    m = inbound.message() => m,
                    _ = crate::stopped(&mut shutdown) => {
                        let _ = tx.send(Err(ServiceError::ShuttingDown.into())).await;
                        return;
                    }
                };
                let reply = match next {
                    Ok(Some(msg)) => this.step_request(msg, None).await.map_err(Status::from),
                    // The client closed its side: free the stream.
                    Ok(None) => return,
                    // A message that could not be read (too large, undecodable) ends the stream
                    // with its status; a broken connection has nobody to tell.
                    Err(status) => Err(crate::status_codes::documented(status)),
                };
                let failed = reply.is_err();
                if tx.send(reply).await.is_err() || failed {
                    return;
                }
            }
        });
        Ok(Response::new(Box::pin(ReceiverStream::new(rx))))
    }

    async fn get_arena_state(
        &self,
        req: Request<pb::GetArenaStateRequest>,
    ) -> std::result::Result<Response<pb::GetArenaStateResponse>, Status> {
        let req = req.into_inner();
        let id = req.session_id.clone();
        let r = self
            .on_session(&id, move |s| {
                let n = s.batch().num_arenas();
                let arena = s.batch().arena(req.arena as usize).ok_or_else(|| {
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
                Ok(convert::arena_state(
                    req.arena as usize,
                    arena,
                    req.include_trails,
                    req.max_trail_points as usize,
                    s.step_index(),
                ))
            })
            .await?;
        Ok(Response::new(r))
    }

    async fn close_session(
        &self,
        req: Request<pb::CloseSessionRequest>,
    ) -> std::result::Result<Response<pb::CloseSessionResponse>, Status> {
        let id = &req.get_ref().session_id;
        self.registry.close(id)?;
        tracing::info!(session = %redact::session_id(id), "session closed");
        Ok(Response::new(pb::CloseSessionResponse {}))
    }

    async fn list_sessions(
        &self,
        _req: Request<pb::ListSessionsRequest>,
    ) -> std::result::Result<Response<pb::ListSessionsResponse>, Status> {
        Ok(Response::new(pb::ListSessionsResponse {
            sessions: self.registry.list(),
        }))
    }

    async fn attach_agent(
        &self,
        req: Request<pb::AttachAgentRequest>,
    ) -> std::result::Result<Response<pb::AttachAgentResponse>, Status> {
        let req = req.into_inner();
        let entry = self.registry.get(&req.session_id)?;
        let token = entry.agents.attach(req.uav, session::new_session_id()?)?;
        entry.info.touch();
        tracing::info!(session = %redact::session_id(&entry.info.id), uav = req.uav, "learner attached");
        Ok(Response::new(pb::AttachAgentResponse {
            attachment_id: token,
            spec: Some(entry.info.spec.clone()),
        }))
    }

    async fn agent_reset(
        &self,
        req: Request<pb::AgentResetRequest>,
    ) -> std::result::Result<Response<pb::AgentResetResponse>, Status> {
        let req = req.into_inner();
        let (uav, outcome) = self
            .agent_round(&req.session_id, &req.attachment_id, Kind::Reset, |_| {
                Ok(Vec::new())
            })
            .await?;
        let Outcome::Reset(r) = outcome.as_ref() else {
            return Err(outcome_mismatch().into());
        };
        Ok(Response::new(pb::AgentResetResponse {
            observations: Some(slice_uav(r.observations.as_ref(), uav)?),
            active: Some(slice_uav(r.active.as_ref(), uav)?),
            step_index: r.step_index,
        }))
    }

    async fn agent_step(
        &self,
        req: Request<pb::AgentStepRequest>,
    ) -> std::result::Result<Response<pb::AgentStepResponse>, Status> {
        let req = req.into_inner();
        let tensor = req.actions;
        let (uav, outcome) = self
            .agent_round(&req.session_id, &req.attachment_id, Kind::Step, |spec| {
                agent_actions(tensor.as_ref(), spec)
            })
            .await?;
        let Outcome::Step(r, hovered) = outcome.as_ref() else {
            return Err(outcome_mismatch().into());
        };
        Ok(Response::new(pb::AgentStepResponse {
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
        }))
    }

    async fn detach_agent(
        &self,
        req: Request<pb::DetachAgentRequest>,
    ) -> std::result::Result<Response<pb::DetachAgentResponse>, Status> {
        let req = req.into_inner();
        let entry = self.registry.get(&req.session_id)?;
        if let Some(ready) = entry.agents.detach(&req.attachment_id) {
            self.apply_round(Arc::clone(&entry), ready);
        }
        Ok(Response::new(pb::DetachAgentResponse {}))
    }

    async fn map_shared_memory(
        &self,
        req: Request<pb::MapSharedMemoryRequest>,
    ) -> std::result::Result<Response<pb::MapSharedMemoryResponse>, Status> {
        let req = req.into_inner();
        let entry = self.registry.get(&req.session_id)?;
        let (mut r, replaced) = self.on_entry(&entry, |s| s.map_shared_memory()).await?;
        if req.doorbell {
            r.doorbell_path = doorbell::open(
                self.clone(),
                req.session_id,
                &r,
                self.shutdown.clone(),
                replaced,
            )?;
        }
        Ok(Response::new(r))
    }
}
