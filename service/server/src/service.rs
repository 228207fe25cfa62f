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

use crate::config::ServerConfig;
use crate::convert;
use crate::error::ServiceError;
use crate::metrics::Metrics;
use crate::registry::{Entry, SessionRegistry};
use crate::session::{self, SessionState};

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
        let mut state = Arc::clone(&entry.state).lock_owned().await;
        let r = self.on_pool(move || f(&mut state)).await;
        entry.info.touch();
        r
    }

    /// Runs `f` on the rayon pool and awaits its result without blocking the reactor.
    async fn on_pool<R: Send + 'static>(
        &self,
        f: impl FnOnce() -> Result<R> + Send + 'static,
    ) -> Result<R> {
        let (tx, rx) = oneshot::channel();
        self.pool.spawn(move || {
            // The sim never panics on validated input; if it ever does, the client gets
            // INTERNAL and the server keeps serving everyone else.
            let r = std::panic::catch_unwind(AssertUnwindSafe(f))
                .unwrap_or_else(|_| Err(ServiceError::Internal("a session call panicked".into())));
            let _ = tx.send(r);
        });
        rx.await
            .map_err(|_| ServiceError::Internal("the step pool dropped a call".into()))?
    }

    async fn step(&self, req: pb::StepRequest) -> Result<pb::StepResponse> {
        let started = std::time::Instant::now();
        let entry = self.registry.get(&req.session_id)?;
        let r = self
            .on_entry(&entry, move |s| s.step(req.actions.as_ref()))
            .await?;
        entry.info.steps.fetch_add(1, Ordering::Relaxed);
        self.metrics
            .step_done(u64::from(entry.info.spec.num_arenas), started.elapsed());
        Ok(r)
    }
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
                max_sessions: c.max_sessions as u32,
                max_arenas_per_session: c.max_arenas_per_session as u32,
                max_uavs_per_arena: c.max_uavs_per_arena as u32,
                max_lidar_rays: c.max_lidar_rays as u32,
                max_obstacles: c.max_obstacles as u32,
                max_message_bytes: c.max_message_bytes as u64,
                session_idle_timeout_s: c.session_idle_timeout.as_secs(),
            }),
            capabilities: [
                uav_env_proto::capabilities::STEP_STREAM,
                uav_env_proto::capabilities::LIDAR_3D,
                uav_env_proto::capabilities::MOVING_OBSTACLES,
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
        let req = req.into_inner();
        // Building arenas allocates and validates: CPU work, so it runs on the step pool. Keeping
        // every session allocation on those few threads (not tokio's many blocking threads)
        // also lets the allocator reuse the memory of closed sessions.
        let config = Arc::clone(&self.config);
        let (state, spec, preset) = self.on_pool(move || session::create(&config, &req)).await?;
        let id = session::new_session_id()?;
        let info = session::new_info(id.clone(), preset, spec.clone());
        self.registry.insert(info, state)?;
        tracing::info!(session = %id, arenas = spec.num_arenas, uavs = spec.uavs_per_arena, "session created");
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
        let req = req.into_inner();
        let id = req.session_id.clone();
        let r = self.on_session(&id, move |s| s.reset(&req)).await?;
        Ok(Response::new(r))
    }

    async fn step(
        &self,
        req: Request<pb::StepRequest>,
    ) -> std::result::Result<Response<pb::StepResponse>, Status> {
        Ok(Response::new(
            UavEnvService::step(self, req.into_inner()).await?,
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
                    Ok(Some(msg)) => this.step(msg).await.map_err(Status::from),
                    // The client closed its side, or the connection broke: free the stream.
                    Ok(None) | Err(_) => return,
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
        tracing::info!(session = %id, "session closed");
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
}
