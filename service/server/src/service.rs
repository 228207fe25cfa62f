//! The `uav_env.v1.UavEnv` handlers. Each one validates, then delegates to the registry and the
//! session; CPU work (reset, step) runs on the rayon pool, never on the async reactor.

use std::pin::Pin;
use std::sync::Arc;

use tokio::sync::{mpsc, watch};
use tokio_stream::Stream;
use tokio_stream::wrappers::ReceiverStream;
use tonic::{Request, Response, Status, Streaming};
use uav_env_proto::v1 as pb;
use uav_env_proto::v1::uav_env_server::UavEnv;

use crate::admission;
use crate::agent_rounds::{self, AgentRounds};
use crate::agents::{self, Kind};
use crate::config::ServerConfig;
use crate::convert;
use crate::deadline::{self, Deadline};
use crate::doorbell;
use crate::error::ServiceError;
use crate::exactly_once::Verdict;
use crate::metrics::Metrics;
use crate::pool::StepPool;
use crate::redact;
use crate::registry::{Entry, SessionRegistry};
use crate::session::{self, StepInput};

/// The service state shared by every connection.
#[derive(Debug, Clone)]
pub struct UavEnvService {
    registry: Arc<SessionRegistry>,
    pool: StepPool,
    config: Arc<ServerConfig>,
    shutdown: watch::Receiver<bool>,
    metrics: Arc<Metrics>,
    rounds: AgentRounds,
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
        Self::assemble(
            config,
            registry,
            StepPool::new(pool),
            shutdown,
            Arc::default(),
        )
    }

    /// The same service, counting its steps into `metrics`.
    #[must_use]
    pub fn with_metrics(self, metrics: Arc<Metrics>) -> Self {
        Self::assemble(
            self.config,
            self.registry,
            self.pool,
            self.shutdown,
            metrics,
        )
    }

    fn assemble(
        config: Arc<ServerConfig>,
        registry: Arc<SessionRegistry>,
        pool: StepPool,
        shutdown: watch::Receiver<bool>,
        metrics: Arc<Metrics>,
    ) -> Self {
        let rounds = AgentRounds::new(
            Arc::clone(&registry),
            pool.clone(),
            Arc::clone(&metrics),
            shutdown.clone(),
        );
        Self {
            registry,
            pool,
            config,
            shutdown,
            metrics,
            rounds,
        }
    }

    /// One Step of session `id` with `input`, from step_index `expected` when given (else
    /// whatever the index; see [`crate::exactly_once`]): the one step path of the Step RPC (with
    /// its deadline), StepStream and the doorbell. A retry answered with the last Step again
    /// is not counted as a step. `answer` gets the outcome on the pool thread
    /// that stepped, counted already, so that a reply can leave without a hand-off back to the
    /// reactor; what it returns comes back as `Ok`. An error before the step ran (an unknown
    /// session, learners attached, a passed deadline) is the `Err`, with `answer` never called.
    async fn step_session<T: Send + 'static>(
        &self,
        id: &str,
        input: StepInput,
        expected: Option<u64>,
        deadline: Option<Deadline>,
        answer: impl FnOnce(Result<pb::StepResponse>) -> T + Send + 'static,
    ) -> Result<T> {
        let started = std::time::Instant::now();
        let entry = self.registry.get(id)?;
        refuse_if_attached(&entry)?;
        let (metrics, counted) = (Arc::clone(&self.metrics), Arc::clone(&entry));
        self.pool
            .on_entry(&entry, deadline, move |s| {
                let r = s.step_once(&input, expected).map(|(response, verdict)| {
                    if verdict == Verdict::Apply {
                        metrics.count_step(&counted, started);
                    }
                    response
                });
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
        let expected = req.expected_step_index;
        self.step_session(&req.session_id, input, expected, deadline, |r| r)
            .await?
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
        self.step_session(id, input, None, None, answer)
    }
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

type StepStreamOut =
    Pin<Box<dyn Stream<Item = std::result::Result<pb::StepResponse, Status>> + Send>>;

#[tonic::async_trait]
impl UavEnv for UavEnvService {
    async fn get_server_info(
        &self,
        _req: Request<pb::GetServerInfoRequest>,
    ) -> std::result::Result<Response<pb::GetServerInfoResponse>, Status> {
        Ok(Response::new(convert::server_info(&self.config)))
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
            .pool
            .run(deadline, move || admission::create(&config, &budget, &req))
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
            .pool
            .on_entry(&entry, deadline, move |s| s.reset(&req))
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
        let entry = self.registry.get(&req.session_id)?;
        let r = self
            .pool
            .on_entry(&entry, None, move |s| s.arena_state(&req))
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
            spec: Some(convert::agent_spec(&entry.info.spec)),
        }))
    }

    async fn agent_reset(
        &self,
        req: Request<pb::AgentResetRequest>,
    ) -> std::result::Result<Response<pb::AgentResetResponse>, Status> {
        let req = req.into_inner();
        let (uav, outcome) = self
            .rounds
            .join(&req.session_id, &req.attachment_id, Kind::Reset, |_| {
                Ok(Vec::new())
            })
            .await?;
        Ok(Response::new(agent_rounds::reset_view(&outcome, uav)?))
    }

    async fn agent_step(
        &self,
        req: Request<pb::AgentStepRequest>,
    ) -> std::result::Result<Response<pb::AgentStepResponse>, Status> {
        let req = req.into_inner();
        let tensor = req.actions;
        let (uav, outcome) = self
            .rounds
            .join(&req.session_id, &req.attachment_id, Kind::Step, |spec| {
                agent_rounds::step_actions(tensor.as_ref(), spec)
            })
            .await?;
        Ok(Response::new(agent_rounds::step_view(&outcome, uav)?))
    }

    async fn detach_agent(
        &self,
        req: Request<pb::DetachAgentRequest>,
    ) -> std::result::Result<Response<pb::DetachAgentResponse>, Status> {
        let req = req.into_inner();
        self.rounds.detach(&req.session_id, &req.attachment_id)?;
        Ok(Response::new(pb::DetachAgentResponse {}))
    }

    async fn map_shared_memory(
        &self,
        req: Request<pb::MapSharedMemoryRequest>,
    ) -> std::result::Result<Response<pb::MapSharedMemoryResponse>, Status> {
        let req = req.into_inner();
        let entry = self.registry.get(&req.session_id)?;
        let (mut r, replaced) = self
            .pool
            .on_entry(&entry, None, |s| s.map_shared_memory())
            .await?;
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
