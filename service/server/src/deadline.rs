//! A call's deadline, from the `grpc-timeout` header its client sent.
//!
//! tonic stops waiting for a handler once the client's deadline has passed, but work the
//! handler already queued on the step pool would still run: a Step the client gave up on
//! would advance the session anyway, and take the pool from calls still wanted. The handlers
//! of Step, Reset and CreateSession read the deadline here and the pool drops their work, with
//! DEADLINE_EXCEEDED, if it comes up after it.

use std::time::{Duration, Instant};

use tonic::Request;

use crate::error::ServiceError;

/// When a call must be done by, and when it arrived.
#[derive(Debug, Clone, Copy)]
pub struct Deadline {
    at: Instant,
    received: Instant,
}

/// The deadline `grpc-timeout` names, counted from now; `None` without a valid header.
pub fn of<T>(req: &Request<T>) -> Option<Deadline> {
    let value = req.metadata().get("grpc-timeout")?.to_str().ok()?;
    let received = Instant::now();
    Some(Deadline {
        at: received.checked_add(parse(value)?)?,
        received,
    })
}

/// `grpc-timeout`'s value: at most 8 ASCII digits and a unit (H, M, S, m, u or n), as the gRPC
/// HTTP/2 protocol defines it.
fn parse(value: &str) -> Option<Duration> {
    if !value.is_ascii() {
        return None;
    }
    let (digits, unit) = value.split_at(value.len().checked_sub(1)?);
    if digits.is_empty() || digits.len() > 8 || !digits.bytes().all(|b| b.is_ascii_digit()) {
        return None;
    }
    let n: u64 = digits.parse().ok()?;
    Some(match unit {
        "H" => Duration::from_secs(n * 3600),
        "M" => Duration::from_secs(n * 60),
        "S" => Duration::from_secs(n),
        "m" => Duration::from_millis(n),
        "u" => Duration::from_micros(n),
        "n" => Duration::from_nanos(n),
        _ => return None,
    })
}

/// DEADLINE_EXCEEDED if `deadline` has passed: called on the pool, before the work starts.
pub fn check(deadline: Option<Deadline>) -> Result<(), ServiceError> {
    match deadline {
        Some(d) if Instant::now() >= d.at => Err(ServiceError::DeadlineExceeded(format!(
            "the call's deadline passed after it waited {:.1} ms for its session and a step \
             thread; it was not run (the session is as it was)",
            d.received.elapsed().as_secs_f64() * 1e3
        ))),
        _ => Ok(()),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn grpc_timeout_values_parse_as_the_protocol_defines_them() {
        assert_eq!(parse("1H"), Some(Duration::from_secs(3600)));
        assert_eq!(parse("2M"), Some(Duration::from_secs(120)));
        assert_eq!(parse("3S"), Some(Duration::from_secs(3)));
        assert_eq!(parse("250m"), Some(Duration::from_millis(250)));
        assert_eq!(parse("99999999u"), Some(Duration::from_micros(99_999_999)));
        assert_eq!(parse("5n"), Some(Duration::from_nanos(5)));
        for bad in [
            "",
            "S",
            "10",
            "123456789S",
            "1.5S",
            "-1S",
            "1s",
            "1 S",
            "١S",
            "1١",
        ] {
            assert_eq!(parse(bad), None, "{bad:?}");
        }
    }

    #[test]
    fn only_a_passed_deadline_refuses() {
        let received = Instant::now();
        let by = |at| Some(Deadline { at, received });
        assert!(check(None).is_ok());
        assert!(check(by(received + Duration::from_secs(60))).is_ok());
        let e = check(by(received)).expect_err("passed");
        assert!(matches!(e, ServiceError::DeadlineExceeded(_)), "{e:?}");
    }
}
