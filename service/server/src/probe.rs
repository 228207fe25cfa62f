//! `uav-env-server probe`: asks a server's gRPC health service whether it serves a service, for
//! container HEALTHCHECKs and exec probes. Exit status 0 means SERVING, anything else not.

use std::time::Duration;

use tonic::transport::{Certificate, ClientTlsConfig, Endpoint, Identity};
use tonic_health::pb::HealthCheckRequest;
use tonic_health::pb::health_check_response::ServingStatus;
use tonic_health::pb::health_client::HealthClient;

/// The service a probe asks about unless told otherwise.
pub const DEFAULT_SERVICE: &str = "uav_env.v1.UavEnv";

/// What to probe and how.
#[derive(Debug, Clone)]
pub struct ProbeOptions {
    /// `host:port` (or a URL) of the server.
    pub addr: String,
    /// The service name asked about; empty asks about the server as a whole.
    pub service: String,
    /// Deadline of connecting plus the call.
    pub timeout: Duration,
    /// PEM CA to verify the server's certificate with; `None` connects in plaintext.
    pub tls_ca_pem: Option<Vec<u8>>,
    /// The name the server's certificate must carry (default: the host of `addr`).
    pub tls_server_name: Option<String>,
    /// Client certificate chain and key (PEM), for servers that require mutual TLS.
    pub tls_identity: Option<(Vec<u8>, Vec<u8>)>,
}

/// Why a probe did not get an answer.
#[derive(Debug, thiserror::Error)]
pub enum ProbeError {
    /// The address is not a valid URI.
    #[error("invalid address `{addr}`: {reason}")]
    Address {
        /// As given.
        addr: String,
        /// Why.
        reason: String,
    },
    /// Connecting (TCP, TLS) failed; the reason is in the error's sources.
    #[error("cannot connect")]
    Connect(#[from] tonic::transport::Error),
    /// The health call failed (e.g. NOT_FOUND for a service the server does not know).
    #[error("health check failed: {code:?}: {message}")]
    Status {
        /// The call's status code.
        code: tonic::Code,
        /// Its message.
        message: String,
    },
    /// No answer within the timeout.
    #[error("no answer within {0:?}")]
    Timeout(Duration),
}

/// Asks the server's health service about `options.service`; returns its serving status.
///
/// # Errors
/// [`ProbeError`] when no status could be read.
pub async fn check(options: &ProbeOptions) -> Result<ServingStatus, ProbeError> {
    let timeout = options.timeout;
    tokio::time::timeout(timeout, ask(options))
        .await
        .map_err(|_| ProbeError::Timeout(timeout))?
}

async fn ask(options: &ProbeOptions) -> Result<ServingStatus, ProbeError> {
    let tls = options.tls_ca_pem.is_some();
    let url = if options.addr.contains("://") {
        options.addr.clone()
    } else {
        format!("{}://{}", if tls { "https" } else { "http" }, options.addr)
    };
    let bad = |reason: String| ProbeError::Address {
        addr: options.addr.clone(),
        reason,
    };
    let mut endpoint = Endpoint::from_shared(url)
        .map_err(|e| bad(e.to_string()))?
        .connect_timeout(options.timeout)
        .timeout(options.timeout);
    if let Some(ca) = &options.tls_ca_pem {
        let mut config = ClientTlsConfig::new().ca_certificate(Certificate::from_pem(ca));
        if let Some(name) = &options.tls_server_name {
            config = config.domain_name(name.clone());
        }
        if let Some((cert, key)) = &options.tls_identity {
            config = config.identity(Identity::from_pem(cert, key));
        }
        endpoint = endpoint.tls_config(config)?;
    }
    let channel = endpoint.connect().await?;
    let response = HealthClient::new(channel)
        .check(HealthCheckRequest {
            service: options.service.clone(),
        })
        .await
        .map_err(|s| ProbeError::Status {
            code: s.code(),
            message: s.message().to_owned(),
        })?;
    Ok(response.into_inner().status())
}
