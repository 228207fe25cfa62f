//! The sessions of a server.
//!
//! The map sits behind a `std::sync::Mutex`: every critical section is a hash-map operation that
//! never awaits, so a blocking lock is cheaper than tokio's and cannot be held across an await.
//! Each session's state has its own `tokio::sync::Mutex`, held across the (awaited) step on the
//! rayon pool; it serializes calls on one session in arrival order while other sessions step in
//! parallel.

use std::collections::{HashMap, HashSet, VecDeque};
use std::sync::{Arc, Mutex, MutexGuard};

use tokio::sync::Mutex as AsyncMutex;
use tokio::time::Instant;
use uav_env_proto::v1 as pb;

use crate::error::ServiceError;
use crate::session::{SessionInfo, SessionState};

/// Closed ids remembered so that closing twice succeeds (CloseSession is idempotent).
const CLOSED_MEMORY: usize = 4096;

/// One registered session.
#[derive(Debug)]
pub struct Entry {
    /// Identity, spec, statistics.
    pub info: SessionInfo,
    /// The batch, locked per call.
    pub state: Arc<AsyncMutex<SessionState>>,
}

#[derive(Debug, Default)]
struct Inner {
    open: HashMap<String, Arc<Entry>>,
    closed: HashSet<String>,
    closed_order: VecDeque<String>,
}

/// Every open session of a server.
#[derive(Debug)]
pub struct SessionRegistry {
    inner: Mutex<Inner>,
    max_sessions: usize,
}

impl SessionRegistry {
    /// An empty registry holding at most `max_sessions`.
    pub fn new(max_sessions: usize) -> Self {
        Self {
            inner: Mutex::new(Inner::default()),
            max_sessions,
        }
    }

    fn lock(&self) -> MutexGuard<'_, Inner> {
        // A panic while holding this lock can only come from a hash-map operation; the map is
        // still consistent, so recover the guard instead of poisoning every later call.
        self.inner.lock().unwrap_or_else(|p| p.into_inner())
    }

    /// Registers a session, unless the server is full.
    pub fn insert(
        &self,
        info: SessionInfo,
        state: SessionState,
    ) -> Result<Arc<Entry>, ServiceError> {
        let mut inner = self.lock();
        if inner.open.len() >= self.max_sessions {
            return Err(ServiceError::ResourceExhausted(format!(
                "the server already holds its maximum of {} sessions; close one or try another server",
                self.max_sessions
            )));
        }
        let entry = Arc::new(Entry {
            info,
            state: Arc::new(AsyncMutex::new(state)),
        });
        inner.open.insert(entry.info.id.clone(), Arc::clone(&entry));
        Ok(entry)
    }

    /// The session `id`, marked as used.
    pub fn get(&self, id: &str) -> Result<Arc<Entry>, ServiceError> {
        let entry = self
            .lock()
            .open
            .get(id)
            .cloned()
            .ok_or_else(|| ServiceError::SessionNotFound(id.to_string()))?;
        entry.info.touch();
        Ok(entry)
    }

    /// Closes `id`. Closing a session closed before succeeds; an id never seen is NOT_FOUND.
    pub fn close(&self, id: &str) -> Result<(), ServiceError> {
        let mut inner = self.lock();
        if inner.open.remove(id).is_some() {
            remember_closed(&mut inner, id);
            Ok(())
        } else if inner.closed.contains(id) {
            Ok(())
        } else {
            Err(ServiceError::SessionNotFound(id.to_string()))
        }
    }

    /// Closes every session unused since `deadline`; returns how many.
    pub fn reap_idle(&self, deadline: Instant) -> usize {
        let mut inner = self.lock();
        let idle: Vec<String> = inner
            .open
            .values()
            .filter(|e| e.info.last_used() < deadline)
            .map(|e| e.info.id.clone())
            .collect();
        for id in &idle {
            inner.open.remove(id);
            remember_closed(&mut inner, id);
        }
        idle.len()
    }

    /// Summaries of the open sessions, oldest first.
    pub fn list(&self) -> Vec<pb::SessionInfo> {
        let mut v: Vec<_> = self
            .lock()
            .open
            .values()
            .map(|e| e.info.summary())
            .collect();
        v.sort_by(|a, b| {
            a.created_unix_ms
                .cmp(&b.created_unix_ms)
                .then(a.session_id.cmp(&b.session_id))
        });
        v
    }

    /// Open sessions.
    pub fn len(&self) -> usize {
        self.lock().open.len()
    }

    /// Whether no session is open.
    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }
}

fn remember_closed(inner: &mut Inner, id: &str) {
    if inner.closed.insert(id.to_string()) {
        inner.closed_order.push_back(id.to_string());
        if inner.closed_order.len() > CLOSED_MEMORY {
            if let Some(old) = inner.closed_order.pop_front() {
                inner.closed.remove(&old);
            }
        }
    }
}
