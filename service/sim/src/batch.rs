//! A batch of arenas sharing one scenario, stepped in parallel with rayon into contiguous
//! caller-provided buffers.
//!
//! Buffers are row-major: observations `[A, U, obs_dim]`, rewards and flags `[A, U]`,
//! `arena_done` `[A]`. Arena `i` seeds its RNG streams with `seed + i` (wrapping), so a batch
//! split over several servers reproduces one big batch when each part gets the right offset.
//! Arenas never share state, so results are bit-identical whatever rayon's thread count.

use std::sync::Arc;

use rayon::prelude::*;

use crate::arena::{Arena, ArenaOutput, AutoresetMode, DoneMode, Readiness, Template};
use crate::config::ScenarioConfig;
use crate::error::{ConfigError, StepError};

/// Largest number of arenas in one batch.
pub const MAX_ARENAS: usize = 1 << 16;

/// How a batch is built.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct BatchOptions {
    /// Number of arenas.
    pub num_arenas: usize,
    /// Base seed: arena `i` uses `seed + i`.
    pub seed: u64,
    /// What a UAV does when its episode ends before its arena's.
    pub done_mode: DoneMode,
    /// When ended episodes restart.
    pub autoreset: AutoresetMode,
}

/// Mutable views of a step's outputs.
pub struct StepOutputs<'a> {
    /// `[A, U, obs_dim]`.
    pub obs: &'a mut [f32],
    /// `[A, U]`.
    pub reward: &'a mut [f32],
    /// `[A, U]`: the UAV's episode ended by reaching its target or colliding.
    pub terminated: &'a mut [bool],
    /// `[A, U]`: the UAV's episode was cut at `max_steps`.
    pub truncated: &'a mut [bool],
    /// `[A, U]`: the UAV was in the world and acted on this step.
    pub active: &'a mut [bool],
    /// `[A, U]`: the returned observation is the first of a new episode (an autoreset or a
    /// respawn happened on this step).
    pub episode_start: &'a mut [bool],
    /// `[A]`: the arena's episode ended on this step (WAIT mode).
    pub arena_done: &'a mut [bool],
}

/// Owned output buffers of the right sizes for a batch.
#[derive(Debug, Clone, Default)]
pub struct StepBuffers {
    /// `[A, U, obs_dim]`.
    pub obs: Vec<f32>,
    /// `[A, U]`.
    pub reward: Vec<f32>,
    /// `[A, U]`.
    pub terminated: Vec<bool>,
    /// `[A, U]`.
    pub truncated: Vec<bool>,
    /// `[A, U]`.
    pub active: Vec<bool>,
    /// `[A, U]`.
    pub episode_start: Vec<bool>,
    /// `[A]`.
    pub arena_done: Vec<bool>,
}

impl StepBuffers {
    /// Buffers for `batch`.
    pub fn new(batch: &ArenaBatch) -> Self {
        let a = batch.num_arenas();
        let u = batch.template().uavs();
        Self {
            obs: vec![0.0; a * u * batch.template().obs_dim()],
            reward: vec![0.0; a * u],
            terminated: vec![false; a * u],
            truncated: vec![false; a * u],
            active: vec![false; a * u],
            episode_start: vec![false; a * u],
            arena_done: vec![false; a],
        }
    }

    /// Mutable views for [`ArenaBatch::step`].
    pub fn outputs(&mut self) -> StepOutputs<'_> {
        StepOutputs {
            obs: &mut self.obs,
            reward: &mut self.reward,
            terminated: &mut self.terminated,
            truncated: &mut self.truncated,
            active: &mut self.active,
            episode_start: &mut self.episode_start,
            arena_done: &mut self.arena_done,
        }
    }
}

/// A batch of arenas.
#[derive(Debug)]
pub struct ArenaBatch {
    template: Arc<Template>,
    arenas: Vec<Arena>,
}

/// Checks a buffer length. `shape` builds the message only on error: a step must not allocate.
fn check_len(
    name: &'static str,
    got: usize,
    expected: usize,
    shape: impl FnOnce() -> String,
) -> Result<(), StepError> {
    if got == expected {
        Ok(())
    } else {
        Err(StepError::BufferLength {
            name,
            got,
            expected,
            shape: shape(),
        })
    }
}

impl ArenaBatch {
    /// Validates `cfg` and builds `options.num_arenas` arenas. They must be reset before they
    /// step.
    pub fn new(cfg: ScenarioConfig, options: BatchOptions) -> Result<Self, ConfigError> {
        cfg.validate()?;
        if options.num_arenas == 0 || options.num_arenas > MAX_ARENAS {
            return Err(ConfigError::new(
                "num_arenas",
                format!("must be in [1, {MAX_ARENAS}], got {}", options.num_arenas),
            ));
        }
        if options.done_mode == DoneMode::Respawn && options.autoreset == AutoresetMode::Disabled {
            return Err(ConfigError::new(
                "agent_done_mode",
                "RESPAWN restarts UAV episodes by itself; it needs autoreset NEXT_STEP or SAME_STEP, not DISABLED",
            ));
        }
        let template = Arc::new(Template::new(cfg, options.done_mode, options.autoreset));
        let arenas = (0..options.num_arenas)
            .map(|i| Arena::new(Arc::clone(&template), options.seed.wrapping_add(i as u64)))
            .collect();
        Ok(Self { template, arenas })
    }

    /// The shared template: config, layout, ray pattern.
    pub fn template(&self) -> &Arc<Template> {
        &self.template
    }

    /// Number of arenas.
    pub fn num_arenas(&self) -> usize {
        self.arenas.len()
    }

    /// Arena `i`.
    pub fn arena(&self, i: usize) -> Option<&Arena> {
        self.arenas.get(i)
    }

    /// Every arena.
    pub fn arenas(&self) -> &[Arena] {
        &self.arenas
    }

    /// Mutable access to arena `i` (tests and hand-made scenes).
    pub fn arena_mut(&mut self, i: usize) -> Option<&mut Arena> {
        self.arenas.get_mut(i)
    }

    fn shape(&self, last: &str) -> String {
        format!(
            "[A={}, U={}{last}]",
            self.arenas.len(),
            self.template.uavs()
        )
    }

    /// Resets the arenas selected by `mask` (all when `None`), after reseeding those listed in
    /// `seeds` as `(arena, seed)`. Writes every arena's current observation into `obs`
    /// (`[A, U, obs_dim]`) and presence into `active` (`[A, U]`).
    pub fn reset(
        &mut self,
        mask: Option<&[bool]>,
        seeds: &[(usize, u64)],
        obs: &mut [f32],
        active: &mut [bool],
    ) -> Result<(), StepError> {
        self.reset_in_rounds(mask, seeds, obs, active, |_| usize::MAX)
    }

    /// As [`ArenaBatch::reset`], with the arenas reset in consecutive rounds (each one in
    /// parallel), sized by `round(done)` as in [`ArenaBatch::step_in_rounds`]: the caller can
    /// pace a long Reset and do other work between two rounds. Checks everything before
    /// changing anything; the outputs are the same bytes whatever the rounds (arenas are
    /// independent, and every reseed is applied before the first round).
    pub fn reset_in_rounds(
        &mut self,
        mask: Option<&[bool]>,
        seeds: &[(usize, u64)],
        obs: &mut [f32],
        active: &mut [bool],
        mut round: impl FnMut(usize) -> usize,
    ) -> Result<(), StepError> {
        let (a, u, od) = (
            self.arenas.len(),
            self.template.uavs(),
            self.template.obs_dim(),
        );
        if let Some(m) = mask {
            check_len("arena_mask", m.len(), a, || format!("[A={a}]"))?;
        }
        for &(i, _) in seeds {
            if i >= a {
                return Err(StepError::ArenaIndex {
                    name: "seeds",
                    arena: i,
                    num_arenas: a,
                });
            }
        }
        check_len("observations", obs.len(), a * u * od, || {
            self.shape(&format!(", obs_dim={od}"))
        })?;
        check_len("active", active.len(), a * u, || self.shape(""))?;
        for &(i, s) in seeds {
            self.arenas[i].reseed(s);
        }
        let mut done = 0;
        while done < a {
            let to = done + round(done).clamp(1, a - done);
            (
                self.arenas[done..to].par_iter_mut(),
                obs[done * u * od..to * u * od].par_chunks_mut(u * od),
                active[done * u..to * u].par_chunks_mut(u),
            )
                .into_par_iter()
                .enumerate()
                .for_each(|(k, (arena, obs, active))| {
                    if mask.is_none_or(|m| m[done + k]) {
                        arena.reset(obs);
                    } else {
                        arena.current_observation(obs);
                    }
                    active.copy_from_slice(arena.present());
                });
            done = to;
        }
        Ok(())
    }

    /// Steps every arena with `actions` (`[A, U, act_dim]`, finite). Checks everything before
    /// changing anything: on error the batch is as it was.
    pub fn step(&mut self, actions: &[f32], out: StepOutputs<'_>) -> Result<(), StepError> {
        self.step_in_rounds(actions, out, |_| usize::MAX)
    }

    /// As [`ArenaBatch::step`], with the arenas stepped in consecutive rounds (each one in
    /// parallel): before each round `round(done)` says how many arenas it takes (at least one),
    /// given the number already stepped. The caller can pace a long step with it, and do other
    /// work between two rounds; the outputs are the same bytes whatever the rounds (arenas are
    /// independent).
    pub fn step_in_rounds(
        &mut self,
        actions: &[f32],
        mut out: StepOutputs<'_>,
        mut round: impl FnMut(usize) -> usize,
    ) -> Result<(), StepError> {
        self.check_step(actions, &out)?;
        let a = self.arenas.len();
        let mut done = 0;
        while done < a {
            let to = done + round(done).clamp(1, a - done);
            self.step_round(done..to, actions, &mut out);
            done = to;
        }
        Ok(())
    }

    /// Every buffer of the right length, every action finite, every arena ready to step.
    fn check_step(&self, actions: &[f32], out: &StepOutputs<'_>) -> Result<(), StepError> {
        let (a, u, od, ad) = (
            self.arenas.len(),
            self.template.uavs(),
            self.template.obs_dim(),
            self.template.act_dim(),
        );
        check_len("actions", actions.len(), a * u * ad, || {
            self.shape(&format!(", act_dim={ad}"))
        })?;
        check_len("observations", out.obs.len(), a * u * od, || {
            self.shape(&format!(", obs_dim={od}"))
        })?;
        for (name, len) in [
            ("rewards", out.reward.len()),
            ("terminated", out.terminated.len()),
            ("truncated", out.truncated.len()),
            ("active", out.active.len()),
            ("episode_start", out.episode_start.len()),
        ] {
            check_len(name, len, a * u, || self.shape(""))?;
        }
        check_len("arena_done", out.arena_done.len(), a, || format!("[A={a}]"))?;
        if let Some(k) = actions.iter().position(|x| !x.is_finite()) {
            return Err(StepError::NonFiniteAction {
                arena: k / (u * ad),
                uav: (k / ad) % u,
                component: k % ad,
                value: actions[k],
            });
        }
        for (i, arena) in self.arenas.iter().enumerate() {
            match arena.readiness() {
                Readiness::Ready => {}
                Readiness::NotReset => return Err(StepError::NotReset { arena: i }),
                Readiness::Ended => return Err(StepError::EpisodeEnded { arena: i }),
            }
        }
        Ok(())
    }

    /// Steps arenas `arenas` in parallel, each into its own slices of `out`. Checked already.
    fn step_round(
        &mut self,
        arenas: std::ops::Range<usize>,
        actions: &[f32],
        out: &mut StepOutputs<'_>,
    ) {
        let (u, od, ad) = (
            self.template.uavs(),
            self.template.obs_dim(),
            self.template.act_dim(),
        );
        let (from, to) = (arenas.start, arenas.end);
        let slots = from * u..to * u;
        (
            self.arenas[from..to].par_iter_mut(),
            actions[from * u * ad..to * u * ad].par_chunks(u * ad),
            out.obs[from * u * od..to * u * od].par_chunks_mut(u * od),
            out.reward[slots.clone()].par_chunks_mut(u),
            out.terminated[slots.clone()].par_chunks_mut(u),
            out.truncated[slots.clone()].par_chunks_mut(u),
            out.active[slots.clone()].par_chunks_mut(u),
            out.episode_start[slots].par_chunks_mut(u),
            out.arena_done[from..to].par_iter_mut(),
        )
            .into_par_iter()
            .for_each(
                |(arena, act, obs, reward, terminated, truncated, active, episode_start, done)| {
                    *done = arena.step(
                        act,
                        ArenaOutput {
                            obs,
                            reward,
                            terminated,
                            truncated,
                            active,
                            episode_start,
                        },
                    );
                },
            );
    }
}
