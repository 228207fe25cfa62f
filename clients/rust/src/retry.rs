//! Retried Steps that are applied exactly once.
//!
//! A Step whose response never came (a timeout, `UNAVAILABLE`, `DEADLINE_EXCEEDED`) may or may
//! not have been applied. Every Step this crate sends names the step index it advances from
//! (`StepRequest.expected_step_index`, the index of the latest response the session's handles
//! have seen), so sending the same request again is safe: the server steps if the first never
//! arrived, or answers the applied Step again (the same bytes) without stepping. A [`StepIndex`]
//! is that latest index, shared by every clone of a session and its streams; until a Reset or
//! Step response has shown it (a session opened by id) it is unknown, Steps carry none, and
//! they are not retried. Nor are they where the server does not list the
//! `exactly_once_steps` capability (an older server ignores the index and would step twice),
//! which is asked once, at the first retry.

use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::{Arc, OnceLock};
use std::time::Duration;

use uav_env_proto::v1::GetServerInfoRequest;

use crate::error::ClientError;
use crate::raw::RawClient;

/// Attempts of one Step: the first and up to two retries.
pub const STEP_ATTEMPTS: usize = 3;

/// The unknown index's representation (no session steps 2^64 - 1 times).
const UNKNOWN: u64 = u64::MAX;

/// The step index of a session's latest response, shared by its handles, and whether its
/// server applies a Step sent again once.
#[derive(Debug, Clone)]
pub struct StepIndex(Arc<Shared>);

#[derive(Debug)]
struct Shared {
    index: AtomicU64,
    /// The server's answer, once it gave one.
    applies_once: OnceLock<bool>,
}

impl StepIndex {
    fn starting_at(index: u64) -> Self {
        Self(Arc::new(Shared {
            index: AtomicU64::new(index),
            applies_once: OnceLock::new(),
        }))
    }

    /// The index of a new session: 0.
    #[must_use]
    pub fn new_session() -> Self {
        Self::starting_at(0)
    }

    /// An index not known yet (a session opened by id).
    #[must_use]
    pub fn unknown() -> Self {
        Self::starting_at(UNKNOWN)
    }

    /// The index the next Step advances from, if known.
    #[must_use]
    pub fn expected(&self) -> Option<u64> {
        Some(self.0.index.load(Ordering::Acquire)).filter(|&i| i != UNKNOWN)
    }

    /// Records the index a response reported.
    pub fn seen(&self, index: u64) {
        self.0.index.store(index, Ordering::Release);
    }

    /// Whether the server applies a Step sent again once (it lists `exactly_once_steps`),
    /// asked with `client` within `timeout` the first time; `false` while it cannot be asked
    /// (a Step is then never sent twice).
    pub async fn applies_steps_once(
        &self,
        mut client: RawClient,
        timeout: Option<Duration>,
    ) -> bool {
        if let Some(&known) = self.0.applies_once.get() {
            return known;
        }
        let mut request = tonic::Request::new(GetServerInfoRequest {});
        let asked = match timeout {
            Some(after) => {
                request.set_timeout(after);
                tokio::time::timeout(after, client.get_server_info(request))
                    .await
                    .ok()
            }
            None => Some(client.get_server_info(request).await),
        };
        let Some(Ok(info)) = asked else {
            return false;
        };
        let applies = info
            .get_ref()
            .capabilities
            .iter()
            .any(|c| c == uav_env_proto::capabilities::EXACTLY_ONCE_STEPS);
        *self.0.applies_once.get_or_init(|| applies)
    }
}

/// Whether a Step that failed with `error` may have been lost on the way (rather than refused),
/// so that sending it again with its expected index is worth it.
#[must_use]
pub fn worth_retrying(error: &ClientError) -> bool {
    match error {
        ClientError::Timeout { .. } | ClientError::Transport(_) => true,
        ClientError::Status { code, .. } => matches!(
            code,
            tonic::Code::Unavailable | tonic::Code::DeadlineExceeded | tonic::Code::Cancelled
        ),
        ClientError::StreamClosed(_) => true,
        _ => false,
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::time::Duration;

    #[test]
    fn the_index_is_shared_by_clones_and_unknown_until_seen() {
        let unknown = StepIndex::unknown();
        assert_eq!(unknown.expected(), None);
        let clone = unknown.clone();
        clone.seen(4);
        assert_eq!(unknown.expected(), Some(4));
        assert_eq!(StepIndex::new_session().expected(), Some(0));
    }

    #[test]
    fn lost_steps_are_retried_and_refused_ones_are_not() {
        let status = |code| ClientError::Status {
            code,
            message: String::new(),
        };
        assert!(worth_retrying(&ClientError::Timeout {
            operation: "Step",
            after: Duration::from_millis(1),
        }));
        assert!(worth_retrying(&status(tonic::Code::Unavailable)));
        assert!(worth_retrying(&status(tonic::Code::DeadlineExceeded)));
        assert!(!worth_retrying(&status(tonic::Code::InvalidArgument)));
        assert!(!worth_retrying(&status(tonic::Code::FailedPrecondition)));
        assert!(!worth_retrying(&ClientError::Protocol(String::new())));
    }
}
