//! Sharing the step pool fairly between sessions.
//!
//! Every session's calls run on one rayon pool, and rayon has no priorities: a job another
//! session queued waits until a thread runs out of work, and a large batched step keeps every
//! thread busy until its last arena is done. Before this module a 1-arena session's p99 round
//! trip grew by hundreds of times beside one 512-arena `city-3d` session (BENCHMARKS.md, "A
//! heavy neighbour"), and no per-session cap helps when one step alone is that long.
//!
//! So a step is cut into rounds of about one [`Pacer`] quantum of wall time each (the batch
//! steps a round's arenas in parallel, [`uav_sim::ArenaBatch::step_in_rounds`]), and between two
//! rounds the stepping thread runs whatever job waits in the pool first (`rayon::yield_now`):
//! another session's call starts within about one quantum however large its neighbours'
//! steps are, and the pool's queue is first-in first-out, so waiting sessions take turns.
//! A step shorter than a quantum is a single round, so small sessions pay nothing; outputs are
//! the same bytes whatever the rounds. Resets are paced the same way
//! ([`uav_sim::ArenaBatch::reset_in_rounds`]): a full Reset of a large batch costs as much as
//! a step of it, or more.

use std::time::{Duration, Instant};

/// Sizes the rounds of one step so each takes about `quantum`, and lets waiting work run
/// between them.
#[derive(Debug)]
pub struct Pacer {
    quantum: Duration,
    /// When the current round began and how many arenas were done then.
    round: Option<(Instant, usize)>,
    /// Arenas in the next round.
    next: usize,
}

impl Pacer {
    /// A pacer for one step. The first round takes one arena per pool thread, which times the
    /// arenas; `Duration::ZERO` turns pacing off (one round).
    pub fn new(quantum: Duration) -> Self {
        let next = if quantum.is_zero() {
            usize::MAX
        } else {
            rayon::current_num_threads().max(1)
        };
        Self {
            quantum,
            round: None,
            next,
        }
    }

    /// The size of the next round once `done` arenas are stepped (the argument of
    /// [`uav_sim::ArenaBatch::step_in_rounds`]); after the first round it first runs one job
    /// that waits in the pool, if any.
    pub fn next_round(&mut self, done: usize) -> usize {
        if let Some((began, from)) = self.round.take() {
            let took = began.elapsed().as_secs_f64().max(1e-7);
            let arenas = done.saturating_sub(from).max(1) as f64;
            self.next = ((arenas * self.quantum.as_secs_f64() / took) as usize).max(1);
            rayon::yield_now();
        }
        if self.next != usize::MAX {
            self.round = Some((Instant::now(), done));
        }
        self.next
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn rounds_grow_to_fill_the_quantum_and_zero_is_one_round() {
        let mut off = Pacer::new(Duration::ZERO);
        assert_eq!(off.next_round(0), usize::MAX);
        assert_eq!(off.next_round(7), usize::MAX);

        let pool = rayon::ThreadPoolBuilder::new()
            .num_threads(2)
            .build()
            .expect("pool");
        pool.install(|| {
            let mut p = Pacer::new(Duration::from_millis(50));
            assert_eq!(p.next_round(0), 2, "one arena per thread first");
            // A round of 2 arenas that took ~5 ms: the next one aims at 50 ms, ~20 arenas.
            std::thread::sleep(Duration::from_millis(5));
            let n = p.next_round(2);
            assert!((2..=20).contains(&n), "next round {n}");
        });
    }
}
