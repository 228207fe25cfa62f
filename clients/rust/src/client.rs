//! The connection to a server: [`Client`], its [`ClientOptions`] and the
//! [`SessionOptions`] of `CreateSession`.

use std::future::Future;
use std::time::Duration;

use tonic::transport::{Channel, Endpoint};
use uav_env_proto::v1::uav_env_client::UavEnvClient;
use uav_env_proto::v1::{
    AgentDoneMode, AutoresetMode, CreateSessionRequest, GetServerInfoRequest,
    GetServerInfoResponse, GetSpecRequest, ListSessionsRequest, SessionInfo,
};

use crate::error::{ClientError, Result};
use crate::session::Session;

/// Connection settings.
#[derive(Debug, Clone)]
pub struct ClientOptions {
    /// How long [`Client::connect_with`] waits for the TCP/HTTP-2 connection.
    pub connect_timeout: Duration,
    /// Deadline of every unary call and of every [`crate::StepStream::step`]
    /// (sent to the server as `grpc-timeout` and enforced locally). `None`
    /// waits forever.
    pub call_timeout: Option<Duration>,
    /// Largest message the client encodes or decodes, in bytes. Batched
    /// responses are big (256 arenas × 4 UAVs × 70 floats is ~290 KiB), so
    /// this is far above gRPC's 4 MiB default.
    pub max_message_bytes: usize,
}

impl Default for ClientOptions {
    fn default() -> Self {
        Self {
            connect_timeout: Duration::from_secs(10),
            call_timeout: Some(Duration::from_secs(60)),
            max_message_bytes: 256 * 1024 * 1024,
        }
    }
}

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

/// A connection to a `uav-env-server`.
///
/// Cheap to clone: clones share one HTTP/2 connection, on which calls are
/// multiplexed, so concurrent calls from several tasks are fine.
///
/// # Example
/// ```no_run
/// use uav_env_client::{Client, SessionOptions};
///
/// # async fn run() -> Result<(), uav_env_client::ClientError> {
/// let client = Client::connect("127.0.0.1:50051").await?;
/// let session = client.create_session(SessionOptions::new("paper-crossing", 8)).await?;
/// let first = session.reset(None, &[]).await?;
/// let actions = vec![0.0; session.shape().action_len()];
/// let out = session.step(&actions).await?;
/// assert_eq!(out.observations.len(), first.observations.len());
/// session.close().await?;
/// # Ok(()) }
/// ```
#[derive(Debug, Clone)]
pub struct Client {
    inner: UavEnvClient<Channel>,
    call_timeout: Option<Duration>,
}

impl Client {
    /// Connects to `addr` (`host:port` or `http://host:port`) with
    /// [`ClientOptions::default`].
    ///
    /// # Errors
    /// [`ClientError::InvalidAddress`] or [`ClientError::Transport`].
    pub async fn connect(addr: &str) -> Result<Self> {
        Self::connect_with(addr, ClientOptions::default()).await
    }

    /// Connects to `addr` (`host:port` or `http://host:port`).
    ///
    /// # Errors
    /// [`ClientError::InvalidAddress`] or [`ClientError::Transport`].
    pub async fn connect_with(addr: &str, options: ClientOptions) -> Result<Self> {
        let url = if addr.contains("://") {
            addr.to_owned()
        } else {
            format!("http://{addr}")
        };
        let endpoint = Endpoint::from_shared(url)
            .map_err(|e| ClientError::InvalidAddress {
                addr: addr.to_owned(),
                reason: e.to_string(),
            })?
            // Step round trips are small messages where Nagle's algorithm
            // would add tens of milliseconds.
            .tcp_nodelay(true)
            .connect_timeout(options.connect_timeout)
            // Large flow-control windows so a batched response of a few
            // hundred KiB arrives without waiting for WINDOW_UPDATE frames.
            .initial_stream_window_size(Some(8 * 1024 * 1024))
            .initial_connection_window_size(Some(16 * 1024 * 1024));
        let channel = endpoint.connect().await?;
        let inner = UavEnvClient::new(channel)
            .max_decoding_message_size(options.max_message_bytes)
            .max_encoding_message_size(options.max_message_bytes);
        Ok(Self {
            inner,
            call_timeout: options.call_timeout,
        })
    }

    /// A client on the same connection with another per-call timeout.
    #[must_use]
    pub fn with_call_timeout(&self, timeout: Option<Duration>) -> Self {
        Self {
            inner: self.inner.clone(),
            call_timeout: timeout,
        }
    }

    /// The per-call timeout in use.
    #[must_use]
    pub fn call_timeout(&self) -> Option<Duration> {
        self.call_timeout
    }

    /// The generated tonic client, for calls this crate does not wrap.
    #[must_use]
    pub fn raw(&self) -> UavEnvClient<Channel> {
        self.inner.clone()
    }

    /// Runs one unary call with the per-call timeout, both as a
    /// `grpc-timeout` for the server and as a local deadline.
    pub(crate) async fn unary<Req, Resp, F, Fut>(
        &self,
        operation: &'static str,
        message: Req,
        call: F,
    ) -> Result<Resp>
    where
        F: FnOnce(UavEnvClient<Channel>, tonic::Request<Req>) -> Fut,
        Fut: Future<Output = Result<tonic::Response<Resp>, tonic::Status>>,
    {
        let mut request = tonic::Request::new(message);
        match self.call_timeout {
            Some(after) => {
                request.set_timeout(after);
                match tokio::time::timeout(after, call(self.inner.clone(), request)).await {
                    Ok(response) => Ok(response?.into_inner()),
                    Err(_) => Err(ClientError::Timeout { operation, after }),
                }
            }
            None => Ok(call(self.inner.clone(), request).await?.into_inner()),
        }
    }

    /// `GetServerInfo`: versions, limits, capabilities and presets.
    ///
    /// # Errors
    /// [`ClientError::Status`], [`ClientError::Timeout`].
    pub async fn server_info(&self) -> Result<GetServerInfoResponse> {
        self.unary(
            "GetServerInfo",
            GetServerInfoRequest {},
            |mut c, r| async move { c.get_server_info(r).await },
        )
        .await
    }

    /// `ListSessions`: every open session on the server (an operator's view:
    /// the ids are redacted to a prefix and cannot be used to open them).
    ///
    /// # Errors
    /// [`ClientError::Status`], [`ClientError::Timeout`].
    pub async fn list_sessions(&self) -> Result<Vec<SessionInfo>> {
        let response = self
            .unary(
                "ListSessions",
                ListSessionsRequest {},
                |mut c, r| async move { c.list_sessions(r).await },
            )
            .await?;
        Ok(response.sessions)
    }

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
        };
        let response = self
            .unary("CreateSession", request, |mut c, r| async move {
                c.create_session(r).await
            })
            .await?;
        let spec = response
            .spec
            .ok_or_else(|| ClientError::Protocol("CreateSessionResponse has no spec".to_owned()))?;
        Ok(Session::new(self.clone(), response.session_id, spec))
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
        Ok(Session::new(self.clone(), session_id.to_owned(), spec))
    }
}
