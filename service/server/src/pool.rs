//! The step pool: where session work (create, reset, step) runs, on a few rayon threads and
//! never on the async reactor.

use std::panic::AssertUnwindSafe;
use std::sync::Arc;

use tokio::sync::oneshot;

use crate::deadline::{self, Deadline};
use crate::error::ServiceError;
use crate::registry::Entry;
use crate::session::SessionState;

type Result<T> = std::result::Result<T, ServiceError>;

/// The rayon pool session work runs on, awaited without blocking the reactor.
#[derive(Debug, Clone)]
pub struct StepPool(Arc<rayon::ThreadPool>);

impl StepPool {
    /// Session work on `pool`.
    pub fn new(pool: Arc<rayon::ThreadPool>) -> Self {
        Self(pool)
    }

    /// Runs `f` on `entry`'s state, on the pool, after the calls queued before it; dropped with
    /// DEADLINE_EXCEEDED instead of run if `deadline` has passed by the time the session and a
    /// pool thread are free.
    pub async fn on_entry<R: Send + 'static>(
        &self,
        entry: &Entry,
        deadline: Option<Deadline>,
        f: impl FnOnce(&mut SessionState) -> Result<R> + Send + 'static,
    ) -> Result<R> {
        let mut state = Arc::clone(&entry.state).lock_owned().await;
        let r = self.run(deadline, move || f(&mut state)).await;
        entry.info.touch();
        r
    }

    /// Runs `f` on the pool and awaits its result; it is dropped with DEADLINE_EXCEEDED if
    /// `deadline` has passed when a pool thread takes it.
    pub async fn run<R: Send + 'static>(
        &self,
        deadline: Option<Deadline>,
        f: impl FnOnce() -> Result<R> + Send + 'static,
    ) -> Result<R> {
        let (tx, rx) = oneshot::channel();
        self.0.spawn(move || {
            if let Err(e) = deadline::check(deadline) {
                let _ = tx.send(Err(e));
                return;
            }
            // The sim never panics on validated input; if it ever does, the client gets
            // INTERNAL and the server keeps serving everyone else.
            let r = std::panic::catch_unwind(AssertUnwindSafe(f))
                .unwrap_or_else(|_| Err(ServiceError::Internal("a session call panicked".into())));
            let _ = tx.send(r);
        });
        rx.await
            .map_err(|_| ServiceError::Internal("the step pool dropped a call".into()))?
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[tokio::test]
    async fn a_panicking_call_is_internal_and_the_pool_serves_the_next() {
        let pool = StepPool::new(Arc::new(
            rayon::ThreadPoolBuilder::new()
                .num_threads(1)
                .build()
                .expect("a 1-thread pool"),
        ));
        let r: Result<u32> = pool.run(None, || panic!("a bug in a session call")).await;
        assert!(
            matches!(&r, Err(ServiceError::Internal(m)) if m == "a session call panicked"),
            "{r:?}"
        );
        assert_eq!(pool.run(None, || Ok(7)).await.ok(), Some(7));
    }
}
