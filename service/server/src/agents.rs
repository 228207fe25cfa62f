//! Agent views: independent learners driving one session together, one UAV slot each.
//!
//! A session's [`AgentHub`] holds its attachments (at most one per UAV slot) and the current
//! barrier *round*: an AgentReset or an AgentStep that every attached learner joins with its own
//! call. The call that completes a round (or the first one whose deadline passes, under
//! [`OnMissing::Hover`]) takes the round out of the hub; the service then applies it to the
//! session on a task of its own, so a learner that disconnects cannot strand the others, and
//! sends every waiting learner the shared outcome, from which each one cuts its UAV's slice.
//!
//! The hub's lock is a `std::sync::Mutex` held only for bookkeeping, never across an await.

use std::sync::atomic::{AtomicUsize, Ordering};
use std::sync::{Arc, Mutex, MutexGuard};
use std::time::Duration;

use tokio::sync::oneshot;
use tokio::time::Instant;
use uav_env_proto::v1 as pb;

use crate::error::ServiceError;

/// Round deadline when the session does not set one.
pub const DEFAULT_TIMEOUT: Duration = Duration::from_secs(10);
/// Longest round deadline a session may ask for.
pub const MAX_TIMEOUT: Duration = Duration::from_secs(600);

/// What a round does about a learner that has not called by the deadline.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum OnMissing {
    /// Abandon the round: every waiting learner gets DEADLINE_EXCEEDED.
    Fail,
    /// Go ahead with a zero action for the missing UAVs, and stop waiting for them.
    Hover,
}

/// The barrier settings of a session.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Barrier {
    /// How long a round waits, from its first call.
    pub timeout: Duration,
    /// What happens then.
    pub on_missing: OnMissing,
}

impl Default for Barrier {
    fn default() -> Self {
        Self {
            timeout: DEFAULT_TIMEOUT,
            on_missing: OnMissing::Fail,
        }
    }
}

impl Barrier {
    /// The settings of `CreateSessionRequest.agent_barrier` (defaults when absent).
    pub fn from_request(b: Option<&pb::AgentBarrier>) -> Result<Self, ServiceError> {
        let Some(b) = b else {
            return Ok(Self::default());
        };
        let timeout = match b.timeout_ms {
            0 => DEFAULT_TIMEOUT,
            ms => Duration::from_millis(u64::from(ms)),
        };
        if timeout > MAX_TIMEOUT {
            return Err(ServiceError::invalid(
                "agent_barrier.timeout_ms",
                format!(
                    "is {}, must be at most {}",
                    b.timeout_ms,
                    MAX_TIMEOUT.as_millis()
                ),
            ));
        }
        let on_missing = match pb::MissingAgentPolicy::try_from(b.on_missing) {
            Ok(pb::MissingAgentPolicy::Fail) => OnMissing::Fail,
            Ok(pb::MissingAgentPolicy::Hover) => OnMissing::Hover,
            _ => {
                return Err(ServiceError::invalid(
                    "agent_barrier.on_missing",
                    format!(
                        "is {}, expected MISSING_AGENT_POLICY_FAIL or MISSING_AGENT_POLICY_HOVER",
                        b.on_missing
                    ),
                ));
            }
        };
        Ok(Self {
            timeout,
            on_missing,
        })
    }
}

/// Which call a round is made of.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Kind {
    /// AgentReset: reset every arena.
    Reset,
    /// AgentStep: step every arena.
    Step,
}

impl Kind {
    fn name(self) -> &'static str {
        match self {
            Self::Reset => "AgentReset",
            Self::Step => "AgentStep",
        }
    }
}

/// What a completed round produced, shared by every learner in it.
#[derive(Debug)]
pub enum Outcome {
    /// The session's reset response.
    Reset(pb::ResetResponse),
    /// The session's step response and the UAV slots that hovered.
    Step(Box<pb::StepResponse>, Vec<u32>),
}

type Reply = Result<Arc<Outcome>, ServiceError>;

/// A round taken out of the hub, to be applied to the session.
#[derive(Debug)]
pub struct ReadyRound {
    /// Reset or step.
    pub kind: Kind,
    /// `[A, U, D]` actions, zeros for the UAVs that hover.
    pub actions: Vec<f32>,
    /// UAV slots that hover (no learner, or a missing one).
    pub hovered: Vec<u32>,
    waiters: Vec<oneshot::Sender<Reply>>,
}

impl ReadyRound {
    /// Sends the outcome (or the error) to every learner of the round.
    pub fn finish(self, outcome: Result<Outcome, ServiceError>) {
        let shared = outcome.map(Arc::new);
        for w in self.waiters {
            let _ = w.send(match &shared {
                Ok(o) => Ok(Arc::clone(o)),
                Err(e) => Err(e.duplicate()),
            });
        }
    }
}

/// One UAV slot's learner.
#[derive(Debug)]
struct Slot {
    /// The attachment's token, while one is attached.
    token: Option<String>,
    /// Rounds wait for this slot's call. True from the start (a slot nobody has attached to
    /// yet is waited for, so learners that start at different times meet in their first
    /// round), false once detached, or after missing a deadline under [`OnMissing::Hover`]
    /// (until its learner calls again).
    awaited: bool,
}

#[derive(Debug)]
struct Round {
    id: u64,
    kind: Kind,
    deadline: Instant,
    actions: Vec<f32>,
    sent: Vec<bool>,
    waiters: Vec<oneshot::Sender<Reply>>,
}

#[derive(Debug, Default)]
struct Inner {
    slots: Vec<Slot>,
    round: Option<Round>,
    next_round: u64,
}

/// A learner's place in a round: wait for its outcome.
#[derive(Debug)]
pub struct Ticket {
    /// The learner's UAV slot.
    pub uav: usize,
    /// The round, complete: the caller applies it (then waits like everyone else).
    pub ready: Option<ReadyRound>,
    round: u64,
    deadline: Instant,
    rx: oneshot::Receiver<Reply>,
}

/// The attachments and the current round of one session.
#[derive(Debug)]
pub struct AgentHub {
    barrier: Barrier,
    arenas: usize,
    uavs: usize,
    act_dim: usize,
    inner: Mutex<Inner>,
    /// Attached learners, kept beside the slots (changed under the lock) so that plain Steps
    /// check for attachments without taking it.
    attached: AtomicUsize,
}

impl AgentHub {
    /// A hub for a session of `arenas` x `uavs` UAV slots with `act_dim` actions.
    pub fn new(barrier: Barrier, arenas: usize, uavs: usize, act_dim: usize) -> Self {
        let inner = Inner {
            slots: (0..uavs)
                .map(|_| Slot {
                    token: None,
                    awaited: true,
                })
                .collect(),
            ..Inner::default()
        };
        Self {
            barrier,
            arenas,
            uavs,
            act_dim,
            inner: Mutex::new(inner),
            attached: AtomicUsize::new(0),
        }
    }

    fn lock(&self) -> MutexGuard<'_, Inner> {
        // Every critical section leaves the bookkeeping consistent; recover from a poisoned lock.
        self.inner.lock().unwrap_or_else(|p| p.into_inner())
    }

    /// Whether any learner is attached (plain Reset and Step are then refused).
    pub fn attached(&self) -> bool {
        self.attached.load(Ordering::Relaxed) > 0
    }

    /// Attaches a learner to UAV slot `uav` and returns its token.
    pub fn attach(&self, uav: u32, token: String) -> Result<String, ServiceError> {
        let mut inner = self.lock();
        let n = self.uavs;
        let slot = inner.slots.get_mut(uav as usize).ok_or_else(|| {
            ServiceError::invalid("uav", format!("is {uav}, must be < uavs_per_arena = {n}"))
        })?;
        if slot.token.is_some() {
            return Err(ServiceError::FailedPrecondition(format!(
                "uav {uav} already has a learner attached; detach it first"
            )));
        }
        *slot = Slot {
            token: Some(token.clone()),
            awaited: true,
        };
        self.attached.fetch_add(1, Ordering::Relaxed);
        Ok(token)
    }

    fn uav_of(inner: &Inner, token: &str) -> Result<usize, ServiceError> {
        inner
            .slots
            .iter()
            .position(|s| s.token.as_deref() == Some(token))
            .ok_or_else(|| {
                ServiceError::invalid(
                    "attachment_id",
                    "is not an attachment of this session (detached, or never issued)",
                )
            })
    }

    /// Ends the attachment `token` (unknown tokens are fine: detaching is idempotent). Returns
    /// the round if the detach completed it.
    pub fn detach(&self, token: &str) -> Option<ReadyRound> {
        let mut inner = self.lock();
        let uav = Self::uav_of(&inner, token).ok()?;
        inner.slots[uav] = Slot {
            token: None,
            awaited: false,
        };
        self.attached.fetch_sub(1, Ordering::Relaxed);
        self.take_if_complete(&mut inner)
    }

    /// Joins learner `token`'s call to the current round (starting one if none is open).
    /// `actions` are its UAV's `[A, D]` actions (for a step).
    pub fn join(&self, token: &str, kind: Kind, actions: &[f32]) -> Result<Ticket, ServiceError> {
        let mut inner = self.lock();
        let uav = Self::uav_of(&inner, token)?;
        inner.slots[uav].awaited = true; // (again, if it had lapsed)
        let (arenas, uavs, d) = (self.arenas, self.uavs, self.act_dim);
        if inner.round.is_none() {
            let id = inner.next_round;
            inner.next_round += 1;
            inner.round = Some(Round {
                id,
                kind,
                deadline: Instant::now() + self.barrier.timeout,
                actions: vec![0.0; arenas * uavs * d],
                sent: vec![false; uavs],
                waiters: Vec::new(),
            });
        }
        let round = inner
            .round
            .as_mut()
            .ok_or_else(|| ServiceError::Internal("agent round vanished".into()))?;
        if round.kind != kind {
            return Err(ServiceError::FailedPrecondition(format!(
                "uav {uav} sent {} while the other learners' round is an {}; every attached \
                 learner must make the same call",
                kind.name(),
                round.kind.name()
            )));
        }
        if round.sent[uav] {
            return Err(ServiceError::FailedPrecondition(format!(
                "uav {uav} already sent its {} for this round; wait for its response",
                kind.name()
            )));
        }
        round.sent[uav] = true;
        if kind == Kind::Step {
            for a in 0..arenas {
                let dst = (a * uavs + uav) * d;
                round.actions[dst..dst + d].copy_from_slice(&actions[a * d..(a + 1) * d]);
            }
        }
        let (tx, rx) = oneshot::channel();
        round.waiters.push(tx);
        let (id, deadline) = (round.id, round.deadline);
        let ready = self.take_if_complete(&mut inner);
        Ok(Ticket {
            uav,
            ready,
            round: id,
            deadline,
            rx,
        })
    }

    /// Takes the round out if every awaited slot has joined it.
    fn take_if_complete(&self, inner: &mut Inner) -> Option<ReadyRound> {
        let round = inner.round.as_ref()?;
        let complete = inner
            .slots
            .iter()
            .zip(&round.sent)
            .all(|(slot, &sent)| sent || !slot.awaited);
        complete.then(|| self.take(inner))?
    }

    fn take(&self, inner: &mut Inner) -> Option<ReadyRound> {
        let round = inner.round.take()?;
        let hovered = (0..self.uavs)
            .filter(|&u| !round.sent[u])
            .map(|u| u as u32)
            .collect();
        Some(ReadyRound {
            kind: round.kind,
            actions: round.actions,
            hovered,
            waiters: round.waiters,
        })
    }

    /// Called when `ticket`'s deadline passed: if its round is still open, abandons it
    /// ([`OnMissing::Fail`]) or takes it with the missing UAVs hovering ([`OnMissing::Hover`]).
    fn expire(&self, round_id: u64) -> Option<ReadyRound> {
        let mut inner = self.lock();
        let round = inner.round.as_ref().filter(|r| r.id == round_id)?;
        let missing: Vec<usize> = inner
            .slots
            .iter()
            .enumerate()
            .filter(|(u, s)| s.awaited && !round.sent[*u])
            .map(|(u, _)| u)
            .collect();
        match self.barrier.on_missing {
            OnMissing::Fail => {
                let round = inner.round.take()?;
                let unattached: Vec<usize> = missing
                    .iter()
                    .copied()
                    .filter(|&u| inner.slots[u].token.is_none())
                    .collect();
                let message = format!(
                    "the {} round timed out after {} ms waiting for the learners of uav {:?} \
                     (never attached: {:?}); nothing was applied",
                    round.kind.name(),
                    self.barrier.timeout.as_millis(),
                    missing,
                    unattached
                );
                for w in round.waiters {
                    let _ = w.send(Err(ServiceError::DeadlineExceeded(message.clone())));
                }
                None
            }
            OnMissing::Hover => {
                for u in missing {
                    inner.slots[u].awaited = false;
                }
                self.take(&mut inner)
            }
        }
    }

    /// Waits for `ticket`'s outcome. When the deadline passes first, the round expires, and the
    /// returned round (under [`OnMissing::Hover`]) must be applied by the caller, via `apply`.
    pub async fn wait(
        &self,
        mut ticket: Ticket,
        apply: impl FnOnce(ReadyRound),
    ) -> Result<Arc<Outcome>, ServiceError> {
        let closed = || ServiceError::Internal("an agent round ended without an outcome".into());
        match tokio::time::timeout_at(ticket.deadline, &mut ticket.rx).await {
            Ok(r) => r.map_err(|_| closed())?,
            Err(_) => {
                if let Some(ready) = self.expire(ticket.round) {
                    apply(ready);
                }
                ticket.rx.await.map_err(|_| closed())?
            }
        }
    }
}

/// UAV `uav`'s slice of a `[A, U, ...]` tensor: `[A, ...]`.
pub fn slice_uav(t: Option<&pb::Tensor>, uav: usize) -> Result<pb::Tensor, ServiceError> {
    let t = t.ok_or_else(|| ServiceError::Internal("response tensor missing".into()))?;
    let (a, u) = match t.shape.as_slice() {
        [a, u, ..] => (*a as usize, *u as usize),
        _ => {
            return Err(ServiceError::Internal(
                "response tensor has no UAV axis".into(),
            ));
        }
    };
    if a * u == 0 || uav >= u {
        return Err(ServiceError::Internal("UAV index out of the tensor".into()));
    }
    let row = t.data.len() / (a * u);
    let mut data = Vec::with_capacity(a * row);
    for arena in 0..a {
        let start = (arena * u + uav) * row;
        data.extend_from_slice(&t.data[start..start + row]);
    }
    let mut shape = t.shape.clone();
    shape.remove(1);
    Ok(pb::Tensor {
        dtype: t.dtype,
        shape,
        data,
    })
}
