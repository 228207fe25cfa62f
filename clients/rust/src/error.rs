//! The client's error type.

use std::path::PathBuf;
use std::time::Duration;

use uav_env_proto::TensorError;

/// Everything that can go wrong in this crate.
///
/// Server-side refusals keep their gRPC status code and message in
/// [`ClientError::Status`], so callers can branch on the code
/// ([`ClientError::code`]) exactly as the protocol documents it
/// (`NOT_FOUND` for an unknown or closed session, `INVALID_ARGUMENT` for a
/// malformed request, and so on).
#[derive(Debug, thiserror::Error)]
pub enum ClientError {
    /// The server (or the gRPC stack) answered with a non-OK status.
    #[error("{code:?}: {message}")]
    Status {
        /// The gRPC status code.
        code: tonic::Code,
        /// The status message, verbatim.
        message: String,
    },
    /// The address given to [`crate::Client::connect`] is not a valid URI.
    #[error("invalid server address {addr:?}: {reason}")]
    InvalidAddress {
        /// The address as given.
        addr: String,
        /// Why it was rejected.
        reason: String,
    },
    /// A [`crate::ClientOptions`] field cannot be used.
    #[error("invalid client option {option}: {reason}")]
    InvalidOption {
        /// The option's name, e.g. `token`.
        option: &'static str,
        /// Why it was rejected.
        reason: String,
    },
    /// The connection could not be established or broke down.
    #[error("transport error: {0}")]
    Transport(#[from] tonic::transport::Error),
    /// A call did not complete within the configured per-call timeout.
    #[error("{operation} timed out after {after:?}")]
    Timeout {
        /// The RPC (or stream operation) that timed out.
        operation: &'static str,
        /// The timeout that elapsed.
        after: Duration,
    },
    /// A tensor in a response is malformed or does not have the shape the
    /// session's spec promises.
    #[error("response field {field}: {source}")]
    Tensor {
        /// The response field holding the tensor, e.g. `observations`.
        field: &'static str,
        /// What is wrong with it.
        source: TensorError,
    },
    /// A response lacks a field the protocol requires, or is otherwise
    /// inconsistent with the protocol.
    #[error("protocol violation: {0}")]
    Protocol(String),
    /// The step stream was ended (by the server after an error, by a
    /// timeout, or because the connection closed) and can no longer be used.
    #[error("step stream is closed: {0}")]
    StreamClosed(String),
    /// The server binary for [`crate::LocalServer`] was not found.
    #[error(
        "uav-env-server binary not found (set UAV_ENV_SERVER or build it with \
         `cargo build -p uav-env-server`); looked in: {searched:?}"
    )]
    ServerNotFound {
        /// Every path that was tried, in order.
        searched: Vec<PathBuf>,
    },
    /// The server process could not be started or failed during start-up.
    #[error("failed to start {binary:?}: {message}")]
    Spawn {
        /// The binary that was run.
        binary: PathBuf,
        /// What went wrong.
        message: String,
    },
    /// The server process did not announce its address in time.
    #[error("{binary:?} did not print its listening address within {after:?}")]
    StartupTimeout {
        /// The binary that was run.
        binary: PathBuf,
        /// The start-up timeout that elapsed.
        after: Duration,
    },
}

impl ClientError {
    /// The gRPC status code of a [`ClientError::Status`]; `None` for errors
    /// that did not come from a gRPC status.
    #[must_use]
    pub fn code(&self) -> Option<tonic::Code> {
        match self {
            Self::Status { code, .. } => Some(*code),
            _ => None,
        }
    }

    /// The status message of a [`ClientError::Status`].
    #[must_use]
    pub fn status_message(&self) -> Option<&str> {
        match self {
            Self::Status { message, .. } => Some(message),
            _ => None,
        }
    }
}

impl From<tonic::Status> for ClientError {
    fn from(status: tonic::Status) -> Self {
        Self::Status {
            code: status.code(),
            message: status.message().to_owned(),
        }
    }
}

/// Result alias of this crate.
pub type Result<T, E = ClientError> = std::result::Result<T, E>;
