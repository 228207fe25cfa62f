//! The sessions of a server.
//!
//! The map sits behind a `std::sync::Mutex`: every critical section is a hash-map operation that
//! never awaits, so a blocking lock is cheaper than tokio's and cannot be held across an await.
//! Each session's state has its own `tokio::sync::Mutex`, held across the (awaited) step on the
//! rayon pool; it serializes calls on one session in arrival order while other sessions step in
//! parallel.

use std::collections::{HashMap, HashSet, VecDeque};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex, MutexGuard};

use tokio::sync::Mutex as AsyncMutex;
use tokio::time::Instant;
use uav_env_proto::v1 as pb;

use crate::agents::AgentHub;
use crate::budget::MemoryBudget;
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
    /// Learners attached to its UAV slots, and their current barrier round.
    pub agents: AgentHub,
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
    /// What the sessions' charges are counted against.
    budget: Arc<MemoryBudget>,
    /// A session was closed since the last [`SessionRegistry::take_freed`].
    freed: AtomicBool,
}

impl SessionRegistry {
    /// An empty registry holding at most `max_sessions`, with no memory limit.
    pub fn new(max_sessions: usize) -> Self {
        Self::with_budget(max_sessions, MemoryBudget::new(0))
    }

    /// An empty registry holding at most `max_sessions`, whose sessions are charged against
    /// `budget` (each session's [`crate::budget::Charge`] lives in its state, so a closed or
    /// reaped session gives its bytes back when its memory is freed, not before).
    pub fn with_budget(max_sessions: usize, budget: Arc<MemoryBudget>) -> Self {
        Self {
            inner: Mutex::new(Inner::default()),
            max_sessions,
            budget,
            freed: AtomicBool::new(false),
        }
    }

    /// The memory budget new sessions are charged against.
    pub fn budget(&self) -> &Arc<MemoryBudget> {
        &self.budget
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
        let s = &info.spec;
        let agents = AgentHub::new(
            info.barrier,
            s.num_arenas as usize,
            s.uavs_per_arena as usize,
            s.act_dim as usize,
        );
        let entry = Arc::new(Entry {
            agents,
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
            self.freed.store(true, Ordering::Relaxed);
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
        if !idle.is_empty() {
            self.freed.store(true, Ordering::Relaxed);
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

    /// Whether a session was closed since the last call (and clears the flag).
    pub fn take_freed(&self) -> bool {
        self.freed.swap(false, Ordering::Relaxed)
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
        if inner.closed_order.len() > CLOSED_MEMORY
            && let Some(old) = inner.closed_order.pop_front()
        {
            inner.closed.remove(&old);
        }
    }
}

#[cfg(test)]
mod tests {
    use std::time::Duration;

    use super::*;
    use crate::session::{new_info, new_session_id};
    use uav_sim::{AutoresetMode, BatchOptions, DoneMode, scenario};

    fn state() -> SessionState {
        let cfg = scenario::preset("paper-crossing").expect("preset");
        SessionState::new(
            cfg,
            BatchOptions {
                num_arenas: 1,
                seed: 0,
                done_mode: DoneMode::Wait,
                autoreset: AutoresetMode::SameStep,
            },
            MemoryBudget::new(0).charge(0, "test").expect("no limit"),
        )
        .expect("state")
    }

    fn add(r: &SessionRegistry) -> String {
        let id = new_session_id().expect("id");
        r.insert(
            new_info(id.clone(), "paper-crossing".into(), Default::default()),
            state(),
        )
        .expect("insert");
        id
    }

    #[tokio::test(start_paused = true)]
    async fn idle_sessions_are_reaped_and_used_ones_kept() {
        let r = SessionRegistry::new(8);
        let idle = add(&r);
        let busy = add(&r);
        let timeout = Duration::from_secs(60);
        for _ in 0..3 {
            tokio::time::advance(Duration::from_secs(25)).await;
            r.get(&busy).expect("busy is open");
            let deadline = Instant::now() - timeout;
            r.reap_idle(deadline);
        }
        assert!(
            matches!(r.get(&idle), Err(ServiceError::SessionNotFound(_))),
            "75 s idle > 60 s"
        );
        assert!(r.get(&busy).is_ok());
        // A reaped session closes idempotently.
        r.close(&idle).expect("closing a reaped session succeeds");
        assert!(matches!(
            r.close("feedfacefeedfacefeedfacefeedface"),
            Err(ServiceError::SessionNotFound(_))
        ));
    }

    #[tokio::test]
    async fn the_session_limit_is_enforced_and_freed_by_close() {
        let r = SessionRegistry::new(2);
        let a = add(&r);
        add(&r);
        let full = r.insert(
            new_info(
                new_session_id().expect("id"),
                "p".into(),
                Default::default(),
            ),
            state(),
        );
        assert!(matches!(full, Err(ServiceError::ResourceExhausted(_))));
        r.close(&a).expect("close");
        add(&r);
        assert_eq!(r.len(), 2);
    }

    #[tokio::test(start_paused = true)]
    async fn closing_or_reaping_a_session_gives_its_charge_back() {
        let budget = MemoryBudget::new(1 << 30);
        let r = SessionRegistry::with_budget(4, Arc::clone(&budget));
        let config = crate::ServerConfig::default();
        let req = pb::CreateSessionRequest {
            preset: "paper-crossing".into(),
            num_arenas: 4,
            autoreset_mode: pb::AutoresetMode::SameStep as i32,
            agent_done_mode: pb::AgentDoneMode::Wait as i32,
            ..Default::default()
        };
        let mut ids = Vec::new();
        for _ in 0..2 {
            let (state, spec, preset) =
                crate::admission::create(&config, r.budget(), &req).expect("create");
            let id = new_session_id().expect("id");
            r.insert(new_info(id.clone(), preset, spec), state)
                .expect("insert");
            ids.push(id);
        }
        let one = crate::admission::session_memory_bytes(
            &scenario::load(Some("paper-crossing"), None).expect("preset"),
            4,
        );
        assert!(one > 0);
        assert_eq!(budget.used(), 2 * one);
        r.close(&ids[0]).expect("close");
        assert_eq!(budget.used(), one, "closed: charge given back");
        tokio::time::advance(Duration::from_secs(120)).await;
        r.reap_idle(Instant::now() - Duration::from_secs(60));
        assert_eq!(budget.used(), 0, "reaped: charge given back");
    }

    #[test]
    fn ids_are_128_bit_hex_and_distinct() {
        let ids: HashSet<String> = (0..1000).map(|_| new_session_id().expect("id")).collect();
        assert_eq!(ids.len(), 1000);
        assert!(
            ids.iter()
                .all(|i| i.len() == 32 && i.chars().all(|c| c.is_ascii_hexdigit()))
        );
    }
}
