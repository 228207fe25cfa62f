//! One batch of arenas spread over many servers: [`ShardedSession`] (the
//! servers of a `dns:///` target are [`resolve`]d by [`crate::address`]).
//!
//! A session's state lives on the one server that created it, so a batch
//! over N servers is N sessions, each pinned to its server's own connection
//! (no load balancer may move a Step to another server). Server `k` holds the
//! global arenas `[offset_k, offset_k + n_k)` in a session seeded with
//! `seed + offset_k`; the server seeds arena `i` of a session with
//! `session seed + i`, so every arena gets the seed, and therefore the
//! episodes, it would get if one server held the whole batch. Each step sends
//! every server its slice of the actions at once and concatenates the
//! answers in server order.

use futures::future::join_all;
use uav_env_proto::v1::EnvSpec;

pub use crate::address::{dns_name, resolve};
use crate::client::Client;
use crate::error::{ClientError, Result};
use crate::output::{BatchShape, ResetOutput, StepOutput};
use crate::session::{Session, SessionOptions};

/// Arena counts per server: as even as possible, the first servers taking
/// the extra ones (the Python client splits the same way).
#[must_use]
pub fn split_arenas(num_arenas: u32, num_servers: usize) -> Vec<u32> {
    let n = u32::try_from(num_servers.max(1)).unwrap_or(u32::MAX);
    let (base, extra) = (num_arenas / n, num_arenas % n);
    (0..n).map(|k| base + u32::from(k < extra)).collect()
}

/// One server's share of a [`ShardedSession`].
#[derive(Debug, Clone)]
pub struct Shard {
    /// The session on that server.
    pub session: Session,
    /// Global index of its first arena.
    pub offset: usize,
}

/// A batch of arenas spread over several servers, driven as one: the same
/// observations, rewards and episode ends, byte for byte, as one session of
/// all the arenas on one server with the same seed.
///
/// # Example
/// ```no_run
/// use uav_env_client::{Client, ClientOptions, SessionOptions, ShardedSession};
///
/// # async fn run() -> Result<(), uav_env_client::ClientError> {
/// // Every pod behind a headless Service, or a list of host:port.
/// let clients = Client::connect_all(&["dns:///uav-env:50051"], ClientOptions::default()).await?;
/// let batch = ShardedSession::create(&clients, SessionOptions::new("paper-crossing", 256)).await?;
/// let first = batch.reset(None, &[]).await?;
/// let out = batch.step(&vec![0.0; batch.shape().action_len()]).await?;
/// assert_eq!(out.observations.len(), first.observations.len());
/// batch.close().await?;
/// # Ok(()) }
/// ```
#[derive(Debug, Clone)]
pub struct ShardedSession {
    shards: Vec<Shard>,
    shape: BatchShape,
    spec: EnvSpec,
}

impl ShardedSession {
    /// Creates one session per client holding its share of
    /// `options.num_arenas` ([`split_arenas`]; a client left with none gets
    /// no session), arena `i` of the batch seeded with `options.seed + i`.
    ///
    /// # Errors
    /// [`ClientError::InvalidOption`] without clients; the first error of
    /// the `CreateSession` calls (sessions already created are closed);
    /// [`ClientError::Protocol`] if the servers disagree on the scenario.
    pub async fn create(clients: &[Client], options: SessionOptions) -> Result<Self> {
        if clients.is_empty() {
            return Err(ClientError::InvalidOption {
                option: "clients",
                reason: "a sharded session needs at least one server".to_owned(),
            });
        }
        let mut offset = 0u32;
        let mut plans = Vec::new();
        for (client, count) in clients
            .iter()
            .zip(split_arenas(options.num_arenas, clients.len()))
        {
            if count > 0 {
                let shard_options = SessionOptions {
                    num_arenas: count,
                    seed: options.seed.wrapping_add(u64::from(offset)),
                    ..options.clone()
                };
                plans.push((client, offset as usize, shard_options));
                offset += count;
            }
        }
        let created = join_all(
            plans
                .iter()
                .map(|(client, _, o)| client.create_session(o.clone())),
        )
        .await;
        let mut shards = Vec::new();
        let mut error = None;
        for ((_, offset, _), session) in plans.iter().zip(created) {
            match session {
                Ok(session) => shards.push(Shard {
                    session,
                    offset: *offset,
                }),
                Err(e) => error = error.or(Some(e)),
            }
        }
        let merged = match error {
            Some(e) => Err(e),
            None => merge_specs(&shards, options.num_arenas, options.seed),
        };
        match merged {
            Ok(spec) => Ok(Self {
                shape: BatchShape::of(&spec),
                spec,
                shards,
            }),
            Err(e) => {
                // Best effort: the sessions would otherwise wait for the idle reaper.
                join_all(shards.iter().map(|s| s.session.close())).await;
                Err(e)
            }
        }
    }

    /// The shards, in server order.
    #[must_use]
    pub fn shards(&self) -> &[Shard] {
        &self.shards
    }

    /// The whole batch's dimensions.
    #[must_use]
    pub fn shape(&self) -> BatchShape {
        self.shape
    }

    /// The first shard's spec with `num_arenas` and `seed` of the whole batch.
    #[must_use]
    pub fn spec(&self) -> &EnvSpec {
        &self.spec
    }

    /// `Reset` on every shard at once: `mask` has one entry per arena of the
    /// batch (all when `None`), `seeds` are `(global arena, seed)`.
    ///
    /// # Errors
    /// [`ClientError::InvalidOption`] for a mask of the wrong length or a
    /// seed of an arena out of range; otherwise the first error of the shards'
    /// calls (every call is awaited).
    pub async fn reset(&self, mask: Option<&[bool]>, seeds: &[(u32, u64)]) -> Result<ResetOutput> {
        let a = self.shape.num_arenas;
        if mask.is_some_and(|m| m.len() != a) {
            return Err(ClientError::InvalidOption {
                option: "mask",
                reason: format!("needs num_arenas = {a} entries"),
            });
        }
        if let Some((arena, _)) = seeds.iter().find(|(arena, _)| *arena as usize >= a) {
            return Err(ClientError::InvalidOption {
                option: "seeds",
                reason: format!("arena {arena} is out of range 0..{a}"),
            });
        }
        let calls = self.shards.iter().map(|shard| {
            let range = shard.offset..shard.offset + shard.session.num_arenas();
            let local_mask = mask.map(|m| m[range.clone()].to_vec());
            let local_seeds: Vec<(u32, u64)> = seeds
                .iter()
                .filter(|(arena, _)| range.contains(&(*arena as usize)))
                .map(|&(arena, seed)| (arena - shard.offset as u32, seed))
                .collect();
            async move {
                shard
                    .session
                    .reset(local_mask.as_deref(), &local_seeds)
                    .await
            }
        });
        let outputs = first_error(join_all(calls).await)?;
        let mut out = ResetOutput {
            shape: self.shape,
            observations: Vec::with_capacity(self.shape.num_agents() * self.shape.obs_dim),
            active: Vec::with_capacity(self.shape.num_agents()),
            step_index: outputs.first().map_or(0, |o| o.step_index),
        };
        for o in outputs {
            out.observations.extend_from_slice(&o.observations);
            out.active.extend_from_slice(&o.active);
        }
        Ok(out)
    }

    /// `Step` on every shard at once with `actions`, row-major `[A, U, D]`
    /// over the whole batch; the outputs are concatenated in arena order and
    /// episode ends carry global arena indices.
    ///
    /// # Errors
    /// [`ClientError::InvalidOption`] for actions of the wrong length;
    /// otherwise the first error of the shards' calls (every call is
    /// awaited; shards that succeeded have stepped).
    pub async fn step(&self, actions: &[f32]) -> Result<StepOutput> {
        let per_arena = self.shape.uavs_per_arena * self.shape.act_dim;
        if actions.len() != self.shape.action_len() {
            return Err(ClientError::InvalidOption {
                option: "actions",
                reason: format!(
                    "has {} values, expected A x U x D = {}",
                    actions.len(),
                    self.shape.action_len()
                ),
            });
        }
        let calls = self.shards.iter().map(|shard| {
            let start = shard.offset * per_arena;
            let len = shard.session.num_arenas() * per_arena;
            shard.session.step(&actions[start..start + len])
        });
        let outputs = first_error(join_all(calls).await)?;
        let agents = self.shape.num_agents();
        let mut out = StepOutput {
            shape: self.shape,
            observations: Vec::with_capacity(agents * self.shape.obs_dim),
            rewards: Vec::with_capacity(agents),
            terminated: Vec::with_capacity(agents),
            truncated: Vec::with_capacity(agents),
            active: Vec::with_capacity(agents),
            episode_start: Vec::with_capacity(agents),
            arena_done: Vec::with_capacity(self.shape.num_arenas),
            safety_overrides: Vec::with_capacity(agents),
            episode_ends: Vec::new(),
            step_index: outputs.first().map_or(0, |o| o.step_index),
        };
        for (shard, o) in self.shards.iter().zip(outputs) {
            out.observations.extend_from_slice(&o.observations);
            out.rewards.extend_from_slice(&o.rewards);
            out.terminated.extend_from_slice(&o.terminated);
            out.truncated.extend_from_slice(&o.truncated);
            out.active.extend_from_slice(&o.active);
            out.episode_start.extend_from_slice(&o.episode_start);
            out.arena_done.extend_from_slice(&o.arena_done);
            out.safety_overrides.extend_from_slice(&o.safety_overrides);
            out.episode_ends
                .extend(o.episode_ends.into_iter().map(|mut end| {
                    end.arena += shard.offset as u32;
                    end
                }));
        }
        Ok(out)
    }

    /// Closes every shard's session.
    ///
    /// # Errors
    /// The first error of the `CloseSession` calls (every call is made).
    pub async fn close(&self) -> Result<()> {
        first_error(join_all(self.shards.iter().map(|s| s.session.close())).await).map(|_| ())
    }
}

fn first_error<T>(results: Vec<Result<T>>) -> Result<Vec<T>> {
    results.into_iter().collect()
}

fn merge_specs(shards: &[Shard], num_arenas: u32, seed: u64) -> Result<EnvSpec> {
    let Some(first) = shards.first() else {
        return Err(ClientError::InvalidOption {
            option: "num_arenas",
            reason: "must be at least 1".to_owned(),
        });
    };
    let f = first.session.spec();
    for shard in &shards[1..] {
        let s = shard.session.spec();
        if (s.uavs_per_arena, s.obs_dim, s.act_dim, &s.scenario_json)
            != (f.uavs_per_arena, f.obs_dim, f.act_dim, &f.scenario_json)
        {
            return Err(ClientError::Protocol(format!(
                "server {} runs a different scenario than {}",
                shard.session.client().addr(),
                first.session.client().addr()
            )));
        }
    }
    Ok(EnvSpec {
        num_arenas,
        seed,
        ..f.clone()
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn splits_like_the_python_client() {
        assert_eq!(split_arenas(10, 3), vec![4, 3, 3]);
        assert_eq!(split_arenas(2, 3), vec![1, 1, 0]);
        assert_eq!(split_arenas(9, 1), vec![9]);
    }
}
