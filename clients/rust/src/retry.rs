//! Retried Steps that are applied exactly once.
//!
//! A Step whose response never came (a timeout, `UNAVAILABLE`, `DEADLINE_EXCEEDED`) may or may
//! not have been applied. Every Step this crate sends names the step index it advances from
//! (`StepRequest.expected_step_index`, the index of the latest response the session's handles
//! have seen), so sending the same request again is safe: the server steps if the first never
//! arrived, or answers the applied Step again (the same bytes) without stepping. A [`StepIndex`]
//! is that latest index, shared by every clone of a session and its streams; until a Reset or
//! Step response has shown it (a session opened by id) it is unknown, Steps carry none, and
//! they are not retried.

use std::sync::Arc;
use std::sync::atomic::{AtomicU64, Ordering};

use crate::error::ClientError;

/// Attempts of one Step: the first and up to two retries.
pub const STEP_ATTEMPTS: usize = 3;

/// The unknown index's representation (no session steps 2^64 - 1 times).
const UNKNOWN: u64 = u64::MAX;

/// The step index of a session's latest response, shared by its handles.
#[derive(Debug, Clone)]
pub struct StepIndex(Arc<AtomicU64>);

impl StepIndex {
    /// The index of a new session: 0.
    #[must_use]
    pub fn new_session() -> Self {
        Self(Arc::new(AtomicU64::new(0)))
    }

    /// An index not known yet (a session opened by id).
    #[must_use]
    pub fn unknown() -> Self {
        Self(Arc::new(AtomicU64::new(UNKNOWN)))
    }

    /// The index the next Step advances from, if known.
    #[must_use]
    pub fn expected(&self) -> Option<u64> {
        Some(self.0.load(Ordering::Acquire)).filter(|&i| i != UNKNOWN)
    }

    /// Records the index a response reported.
    pub fn seen(&self, index: u64) {
        self.0.store(index, Ordering::Release);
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
