//! Exactly-once Steps: what a Step does with the `expected_step_index` it carries.
//!
//! A client whose Step got no response (its deadline passed, the connection broke) cannot know
//! whether the server applied it: sent again, a plain Step would either be applied twice or,
//! had the first never arrived, once. With the index the Step advances from, the server tells
//! the two apart: the session's own index means "not applied yet" (step), the index its last
//! Step advanced from means "applied, the response was lost" (answer that Step again, step
//! nothing), anything else is a client that lost count (FAILED_PRECONDITION, both indices
//! named).
//!
//! The answer sent again is rebuilt from what the last Step left in the session: its output
//! buffers, its arenas' ended episodes and safety flags, its global states. Nothing else
//! writes them before the next Step, and the response is built by the same code from the same
//! values, so the bytes are the same; and the session keeps no copy of a response (no memory
//! per session beyond what it already has, and none to charge against the budget). A Reset or
//! MapSharedMemory changes those values, so after either the last Step can no longer be
//! answered again ([`LastStep`] is forgotten). Nor can a "retry" with other actions: the session
//! still holds the actions its last Step applied, and a retry must carry the same ones.

use crate::error::ServiceError;

/// The last Step a session applied, which a retry may be answered with again.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct LastStep {
    /// The step_index it advanced from.
    pub from: u64,
    /// Its outputs went to the shared-memory file (its response carries no tensors).
    pub shared_memory: bool,
}

/// What a Step does.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Verdict {
    /// Step the session as usual.
    Apply,
    /// Answer the last Step again, stepping nothing.
    Repeat,
}

/// What a Step of a session at `current`, whose last Step was `last`, does with
/// `expected` (`StepRequest.expected_step_index`) and `shared_memory` (the request's
/// `shared_memory`).
pub fn judge(
    expected: Option<u64>,
    shared_memory: bool,
    current: u64,
    last: Option<LastStep>,
) -> Result<Verdict, ServiceError> {
    let Some(expected) = expected else {
        return Ok(Verdict::Apply);
    };
    if expected == current {
        return Ok(Verdict::Apply);
    }
    match last {
        Some(last) if last.from == expected && last.shared_memory == shared_memory => {
            Ok(Verdict::Repeat)
        }
        Some(last) if last.from == expected => Err(ServiceError::FailedPrecondition(format!(
            "expected_step_index is {expected}, the Step from which was applied with \
             shared_memory = {}, but this retry has shared_memory = {shared_memory}: retry it \
             as it was sent (the session's step_index is {current})",
            last.shared_memory
        ))),
        _ if expected.checked_add(1) == Some(current) => {
            Err(ServiceError::FailedPrecondition(format!(
                "expected_step_index is {expected}, but the session's step_index is {current} \
                 and the Step from {expected} can no longer be answered again (a Reset or \
                 MapSharedMemory came after it)"
            )))
        }
        _ => Err(ServiceError::FailedPrecondition(format!(
            "expected_step_index is {expected}, but the session's step_index is {current}: \
             send {current} to step, or {} to retry the last Step",
            current.saturating_sub(1)
        ))),
    }
}

/// The refusal of a retry of the last Step (from `expected`) that carries other actions than
/// that Step did: two different Steps from one index, which only one could be.
pub fn other_actions(expected: u64, current: u64) -> ServiceError {
    ServiceError::FailedPrecondition(format!(
        "expected_step_index is {expected}, but the Step from {expected} was applied with other \
         actions (the session's step_index is {current}): a retry must repeat its Step as it was \
         sent"
    ))
}

/// Whether little-endian float32 `bytes` are `values`, bit for bit.
pub fn same_values(bytes: &[u8], values: &[f32]) -> bool {
    bytes.len() == 4 * values.len()
        && bytes
            .chunks_exact(4)
            .zip(values)
            .all(|(b, v)| b == v.to_le_bytes())
}

#[cfg(test)]
mod tests {
    use super::*;

    fn last(from: u64) -> Option<LastStep> {
        Some(LastStep {
            from,
            shared_memory: false,
        })
    }

    fn refusal(r: Result<Verdict, ServiceError>) -> String {
        match r {
            Err(ServiceError::FailedPrecondition(m)) => m,
            other => panic!("expected FAILED_PRECONDITION, got {other:?}"),
        }
    }

    #[test]
    fn unset_or_current_applies_and_the_last_ones_origin_repeats() {
        assert_eq!(judge(None, false, 7, last(6)).ok(), Some(Verdict::Apply));
        assert_eq!(judge(None, false, 0, None).ok(), Some(Verdict::Apply));
        assert_eq!(judge(Some(7), false, 7, last(6)).ok(), Some(Verdict::Apply));
        assert_eq!(judge(Some(0), false, 0, None).ok(), Some(Verdict::Apply));
        assert_eq!(
            judge(Some(6), false, 7, last(6)).ok(),
            Some(Verdict::Repeat)
        );
    }

    #[test]
    fn values_compare_bit_for_bit() {
        let v = [1.0f32, -0.5, 0.0];
        let bytes: Vec<u8> = v.iter().flat_map(|x| x.to_le_bytes()).collect();
        assert!(same_values(&bytes, &v));
        assert!(
            !same_values(&bytes, &[1.0, -0.5, -0.0]),
            "-0 is another action"
        );
        assert!(!same_values(&bytes[..8], &v));
        assert!(!same_values(&bytes, &v[..2]));
    }

    #[test]
    fn any_other_index_is_refused_naming_both() {
        for (expected, current, last_step) in [(5, 7, last(6)), (8, 7, last(6)), (3, 0, None)] {
            let m = refusal(judge(Some(expected), false, current, last_step));
            assert!(
                m.contains(&format!("expected_step_index is {expected}"))
                    && m.contains(&format!("step_index is {current}")),
                "{m}"
            );
        }
        // The last Step's origin, once a Reset forgot it.
        let m = refusal(judge(Some(6), false, 7, None));
        assert!(m.contains("no longer") && m.contains("is 7"), "{m}");
        // The same Step retried over the other path.
        let m = refusal(judge(Some(6), true, 7, last(6)));
        assert!(m.contains("shared_memory"), "{m}");
        let m = match other_actions(6, 7) {
            ServiceError::FailedPrecondition(m) => m,
            e => panic!("{e:?}"),
        };
        assert!(m.contains("is 6") && m.contains("is 7"), "{m}");
        // No overflow at the ends of the range.
        refusal(judge(Some(u64::MAX), false, 0, None));
        refusal(judge(Some(0), false, u64::MAX, None));
    }
}
