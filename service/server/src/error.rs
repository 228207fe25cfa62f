//! The server's errors and the one place they become gRPC statuses.

use tonic::{Code, Status};
use uav_env_proto::TensorError;
use uav_sim::{ConfigError, StepError};

/// Everything a request can fail with.
#[derive(Debug, thiserror::Error)]
pub enum ServiceError {
    /// The session id is unknown or the session was closed (NOT_FOUND).
    #[error("session `{0}` not found: it is unknown, was closed, or was reaped after being idle")]
    SessionNotFound(String),
    /// A request field is malformed (INVALID_ARGUMENT); the message names the field.
    #[error("{field}: {message}")]
    InvalidArgument {
        /// Field path in the request.
        field: String,
        /// What is wrong and what is expected.
        message: String,
    },
    /// The scenario config is invalid (INVALID_ARGUMENT), naming the config path as the proto
    /// documents it: `config_json: uav.radius: ...` (a request field such as `preset` or
    /// `num_arenas` is named alone).
    #[error("{}", config_message(.0))]
    Config(#[from] ConfigError),
    /// A server limit would be exceeded (RESOURCE_EXHAUSTED).
    #[error("{0}")]
    ResourceExhausted(String),
    /// The call is not allowed in the session's current state (FAILED_PRECONDITION).
    #[error("{0}")]
    FailedPrecondition(String),
    /// A deadline inside the server passed, e.g. an agent-view round's (DEADLINE_EXCEEDED).
    #[error("{0}")]
    DeadlineExceeded(String),
    /// The server is shutting down (UNAVAILABLE).
    #[error("the server is shutting down")]
    ShuttingDown,
    /// A bug. The detail is logged, the client sees a generic message (INTERNAL).
    #[error("internal error: {0}")]
    Internal(String),
}

impl ServiceError {
    /// An INVALID_ARGUMENT for `field`.
    pub fn invalid(field: impl Into<String>, message: impl Into<String>) -> Self {
        Self::InvalidArgument {
            field: field.into(),
            message: message.into(),
        }
    }

    /// An INVALID_ARGUMENT for a tensor field.
    pub fn tensor(field: &str, e: TensorError) -> Self {
        Self::invalid(field, e.to_string())
    }

    /// An error with the same code and message (for sending one failure to several callers).
    pub fn duplicate(&self) -> Self {
        match self {
            Self::SessionNotFound(id) => Self::SessionNotFound(id.clone()),
            Self::InvalidArgument { field, message } => {
                Self::invalid(field.clone(), message.clone())
            }
            Self::Config(e) => Self::Config(e.clone()),
            Self::ResourceExhausted(m) => Self::ResourceExhausted(m.clone()),
            Self::FailedPrecondition(m) => Self::FailedPrecondition(m.clone()),
            Self::DeadlineExceeded(m) => Self::DeadlineExceeded(m.clone()),
            Self::ShuttingDown => Self::ShuttingDown,
            Self::Internal(m) => Self::Internal(m.clone()),
        }
    }

    /// Its gRPC code.
    pub fn code(&self) -> Code {
        match self {
            Self::SessionNotFound(_) => Code::NotFound,
            Self::InvalidArgument { .. } | Self::Config(_) => Code::InvalidArgument,
            Self::ResourceExhausted(_) => Code::ResourceExhausted,
            Self::FailedPrecondition(_) => Code::FailedPrecondition,
            Self::DeadlineExceeded(_) => Code::DeadlineExceeded,
            Self::ShuttingDown => Code::Unavailable,
            Self::Internal(_) => Code::Internal,
        }
    }
}

/// Fields of CreateSessionRequest itself that the simulator's config checks may name; every
/// other path is inside `config_json`.
const REQUEST_FIELDS: [&str; 4] = ["preset", "num_arenas", "agent_done_mode", "autoreset_mode"];

/// A config error as the client reads it: `config_json: <path>: <what>`, `config_json: <what>`
/// for the document as a whole, or `<field>: <what>` for a request field.
fn config_message(e: &ConfigError) -> String {
    if e.path.is_empty() {
        format!("config_json: {}", e.message)
    } else if REQUEST_FIELDS.contains(&e.path.as_str()) {
        format!("{}: {}", e.path, e.message)
    } else {
        format!("config_json: {}: {}", e.path, e.message)
    }
}

impl From<StepError> for ServiceError {
    fn from(e: StepError) -> Self {
        match &e {
            StepError::BufferLength { name, .. } => Self::invalid(*name, e.to_string()),
            StepError::NonFiniteAction { .. } => Self::invalid("actions", e.to_string()),
            StepError::ArenaIndex { name, .. } => Self::invalid(*name, e.to_string()),
            StepError::NotReset { .. } | StepError::EpisodeEnded { .. } => {
                Self::FailedPrecondition(e.to_string())
            }
        }
    }
}

impl From<ServiceError> for Status {
    fn from(e: ServiceError) -> Self {
        let code = e.code();
        if let ServiceError::Internal(detail) = &e {
            tracing::error!(%detail, "internal error");
            return Status::internal("internal error; see the server log");
        }
        // Client strings in the message (ids, keys, names) are echoed only as bounded prefixes.
        Status::new(code, crate::redact::bounded(&e.to_string()))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The proto's example: "`config_json` followed by the dotted path inside the scenario JSON
    /// (e.g. `config_json: uav.radius: ...`)".
    #[test]
    fn config_errors_read_as_the_proto_documents() {
        let msg =
            |path: &str| ServiceError::from(ConfigError::new(path, "must be > 0")).to_string();
        assert_eq!(msg("uav.radius"), "config_json: uav.radius: must be > 0");
        assert_eq!(
            msg("obstacles.fixed[2].shape.radius"),
            "config_json: obstacles.fixed[2].shape.radius: must be > 0"
        );
        assert_eq!(msg(""), "config_json: must be > 0");
        assert_eq!(msg("preset"), "preset: must be > 0");
        assert_eq!(msg("num_arenas"), "num_arenas: must be > 0");
        let e = ServiceError::from(ConfigError::new("uav.radius", "must be > 0"));
        assert_eq!(e.code(), Code::InvalidArgument);
        assert_eq!(e.duplicate().to_string(), e.to_string());
        assert_eq!(
            Status::from(e).message(),
            "config_json: uav.radius: must be > 0"
        );
    }
}
