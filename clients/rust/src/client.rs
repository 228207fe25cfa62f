//! The connection to a server: [`Client`] and its [`ClientOptions`]; the
//! calls that are about no one session (`GetServerInfo`, `ListSessions`).
//! Opening a session is [`crate::session`]'s.

use std::future::Future;
use std::time::Duration;

use tonic::transport::{Certificate, ClientTlsConfig, Endpoint, Identity};
use uav_env_proto::v1::uav_env_client::UavEnvClient;
use uav_env_proto::v1::{
    GetServerInfoRequest, GetServerInfoResponse, ListSessionsRequest, SessionInfo,
};

use crate::address;
use crate::error::{ClientError, Result};
use crate::raw::{BearerToken, RawClient};

/// The largest HTTP/2 DATA frame this client accepts (the protocol's default is 16 KiB).
const MAX_FRAME_BYTES: u32 = 1 << 20;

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
    /// PEM CA certificate(s) to verify the server with: connect over TLS.
    /// `None` connects in plaintext (an `https://` address then fails).
    pub tls_ca: Option<Vec<u8>>,
    /// The name the server's certificate must carry; `None` uses the host of
    /// the address (or, for a `dns:///name:port` target resolved by
    /// [`Client::connect_all`], `name`).
    pub tls_domain: Option<String>,
    /// PEM client certificate chain and key, for servers that require
    /// mutual TLS (`--tls-client-ca`).
    pub tls_identity: Option<(Vec<u8>, Vec<u8>)>,
    /// Bearer token sent as `authorization: Bearer <token>` on every call,
    /// for servers started with `--auth-token-file`.
    pub token: Option<String>,
}

impl Default for ClientOptions {
    fn default() -> Self {
        Self {
            connect_timeout: Duration::from_secs(10),
            call_timeout: Some(Duration::from_secs(60)),
            max_message_bytes: 256 * 1024 * 1024,
            tls_ca: None,
            tls_domain: None,
            tls_identity: None,
            token: None,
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
    inner: RawClient,
    call_timeout: Option<Duration>,
    addr: std::sync::Arc<str>,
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

    /// Connects to `addr` (`host:port`, `http://host:port`, or
    /// `https://host:port` with [`ClientOptions::tls_ca`]), over TLS when
    /// `options.tls_ca` is set.
    ///
    /// A `dns:///name:port` target names many servers: use
    /// [`Client::connect_all`] for it.
    ///
    /// # Errors
    /// [`ClientError::InvalidAddress`], [`ClientError::InvalidOption`] or
    /// [`ClientError::Transport`].
    pub async fn connect_with(addr: &str, options: ClientOptions) -> Result<Self> {
        if addr.starts_with("dns:") {
            return Err(ClientError::InvalidAddress {
                addr: addr.to_owned(),
                reason: "a dns: target may resolve to many servers; use Client::connect_all"
                    .to_owned(),
            });
        }
        let tls = options.tls_ca.is_some();
        let url = if addr.contains("://") {
            addr.to_owned()
        } else {
            format!("{}://{addr}", if tls { "https" } else { "http" })
        };
        if url.starts_with("https://") && !tls {
            return Err(ClientError::InvalidOption {
                option: "tls_ca",
                reason: format!("`{addr}` is https, so the CA to verify it with is needed"),
            });
        }
        let token = BearerToken::new(options.token.as_deref())?;
        let mut endpoint = Endpoint::from_shared(url)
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
            .initial_connection_window_size(Some(16 * 1024 * 1024))
            // ... in one DATA frame: with HTTP/2's 16 KiB default a batched response
            // of a few hundred KiB is many frames, each its own writev on the server
            // (the writev counts before and after: BENCHMARKS.md, "The service over
            // loopback").
            .max_frame_size(Some(MAX_FRAME_BYTES));
        if let Some(ca) = &options.tls_ca {
            let mut config = ClientTlsConfig::new().ca_certificate(Certificate::from_pem(ca));
            if let Some(domain) = &options.tls_domain {
                config = config.domain_name(domain.clone());
            }
            if let Some((cert, key)) = &options.tls_identity {
                config = config.identity(Identity::from_pem(cert, key));
            }
            endpoint = endpoint.tls_config(config)?;
        }
        let channel = endpoint.connect().await?;
        let inner = UavEnvClient::with_interceptor(channel, token)
            .max_decoding_message_size(options.max_message_bytes)
            .max_encoding_message_size(options.max_message_bytes);
        Ok(Self {
            inner,
            call_timeout: options.call_timeout,
            addr: addr.into(),
        })
    }

    /// Connects to every server `targets` name, in order: each target is a
    /// `host:port` (or URL) or a `dns:///name:port` that resolves to many
    /// addresses, one client each (see [`crate::address::resolve`]), e.g. a
    /// Kubernetes headless Service. With TLS and no
    /// [`ClientOptions::tls_domain`], servers found through `dns:///name`
    /// are verified against `name`.
    ///
    /// Spread a batch over them with [`crate::ShardedSession::create`].
    ///
    /// # Errors
    /// [`ClientError::InvalidAddress`] (also for a name that resolves to
    /// nothing) and the errors of [`Client::connect_with`].
    pub async fn connect_all<S: AsRef<str>>(
        targets: &[S],
        options: ClientOptions,
    ) -> Result<Vec<Self>> {
        let mut clients = Vec::new();
        for target in targets {
            let target = target.as_ref();
            let mut options = options.clone();
            if options.tls_domain.is_none() {
                options.tls_domain = address::dns_name(target).map(str::to_owned);
            }
            for addr in address::resolve(target).await? {
                clients.push(Self::connect_with(&addr, options.clone()).await?);
            }
        }
        if clients.is_empty() {
            return Err(ClientError::InvalidAddress {
                addr: String::new(),
                reason: "no server address given".to_owned(),
            });
        }
        Ok(clients)
    }

    /// The address this client was connected to.
    #[must_use]
    pub fn addr(&self) -> &str {
        &self.addr
    }

    /// A client on the same connection with another per-call timeout.
    #[must_use]
    pub fn with_call_timeout(&self, timeout: Option<Duration>) -> Self {
        Self {
            inner: self.inner.clone(),
            call_timeout: timeout,
            addr: std::sync::Arc::clone(&self.addr),
        }
    }

    /// The per-call timeout in use.
    #[must_use]
    pub fn call_timeout(&self) -> Option<Duration> {
        self.call_timeout
    }

    /// The generated tonic client, for calls this crate does not wrap (it
    /// sends the bearer token too).
    #[must_use]
    pub fn raw(&self) -> RawClient {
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
        F: FnOnce(RawClient, tonic::Request<Req>) -> Fut,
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
}
