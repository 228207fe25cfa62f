//! Flies a policy exported by `uav-env-export` (ONNX, run with tract) over the network and prints
//! the same statistics table as `uav-env-eval`, on the same evaluation episodes.
//!
//! The protocol is `uav-env-eval`'s: arenas run with `AGENT_DONE_MODE_WAIT` and autoreset
//! disabled; evaluation episode k is an arena reset with seed `--seed + k` (the seed fixes the
//! layout, the obstacles and the sensor noise), whichever arena runs it, so both commands fly the
//! same episodes. Each UAV acts on its own observation (decentralized execution). A recurrent
//! policy (`--policy lstm`) carries one state per UAV, zeroed when the UAV's arena starts an
//! episode, as `uav-env-eval` does.
//!
//! ```text
//! uav-env-export --model runs/quickstart --out policy.onnx
//! cargo run --release -p uav-env-client --features onnx --example fly -- \
//!     --policy policy.onnx --preset paper-crossing --episodes 100
//! ```
//!
//! An independent run (one learner per UAV slot) is exported as `policy_uav0.onnx`,
//! `policy_uav1.onnx`, …: give `--policy` once per slot, in slot order, and slot k's UAVs act on
//! the k-th (`--policy policy_uav0.onnx --policy policy_uav1.onnx …`).
//!
//! `--scenario FILE` flies the resolved scenario a run saved (`scenario.json`) instead of a preset;
//! `--transport` picks the path (`unary`, `stream`, `shm`: shared memory, `doorbell`); `--json`
//! writes every episode's per-UAV outcome.

use std::path::PathBuf;
use std::time::Instant;

use anyhow::{Context, bail};
use clap::{Parser, ValueEnum};
use uav_env_client::{
    AgentDoneMode, AutoresetMode, Client, EpisodeMetrics, LocalServer, Policy, PolicyState,
    Session, SessionOptions, StepOutput, StepStream,
};

/// Base seed of evaluation episodes, `uav-env-eval`'s default.
const DEFAULT_EVAL_SEED: u64 = 1_000_000;

/// Command-line arguments.
#[derive(Debug, Parser)]
#[command(about = "Fly an exported ONNX policy over uav-env and print uav-env-eval's table")]
struct Args {
    /// The exported policy (`uav-env-export --out`); once per UAV slot, in slot order, for an
    /// independent run (its `*_uav<k>.onnx` files).
    #[arg(long, required = true)]
    policy: Vec<PathBuf>,
    /// Scenario preset (ignored with --scenario).
    #[arg(long, default_value = "paper-crossing")]
    preset: String,
    /// A resolved scenario file (a run's `scenario.json`), flown instead of the preset.
    #[arg(long)]
    scenario: Option<PathBuf>,
    /// Evaluation episodes (arena episodes).
    #[arg(long, default_value_t = 100)]
    episodes: usize,
    /// Arenas stepped together.
    #[arg(long, default_value_t = 16)]
    arenas: u32,
    /// Base seed: episode k is reset with seed + k.
    #[arg(long, default_value_t = DEFAULT_EVAL_SEED)]
    seed: u64,
    /// Server address (host:port); without it a LocalServer is spawned.
    #[arg(long)]
    server: Option<String>,
    /// How Step travels.
    #[arg(long, value_enum, default_value_t = Transport::Unary)]
    transport: Transport,
    /// Write every episode's per-UAV outcome here (JSON).
    #[arg(long)]
    json: Option<PathBuf>,
    /// Write the observations and actions of the first `RECORDED_STEPS` steps here (JSON), to
    /// compare the Rust actor's actions with another runtime's on the same inputs.
    #[arg(long)]
    record: Option<PathBuf>,
}

/// Steps whose observations and actions `--record` keeps.
const RECORDED_STEPS: usize = 5;

/// What `--record` writes: row-major observations `[N, obs_dim]` and actions `[N, act_dim]`.
#[derive(Default)]
struct Recording {
    obs: Vec<f32>,
    actions: Vec<f32>,
}

/// `--transport` values.
#[derive(Debug, Clone, Copy, PartialEq, Eq, ValueEnum)]
enum Transport {
    /// One Step RPC per step.
    Unary,
    /// The StepStream RPC.
    Stream,
    /// StepStream over shared memory (same host).
    Shm,
    /// Shared memory with the doorbell socket (same host).
    Doorbell,
}

/// The stepping path of one session.
enum Stepper {
    Unary,
    Stream(Box<StepStream>),
}

impl Stepper {
    async fn open(session: &Session, transport: Transport) -> anyhow::Result<Stepper> {
        Ok(match transport {
            Transport::Unary => Stepper::Unary,
            Transport::Stream => Stepper::Stream(Box::new(session.stream())),
            Transport::Shm => Stepper::Stream(Box::new(session.stream_shared_with(false).await?)),
            Transport::Doorbell => {
                Stepper::Stream(Box::new(session.stream_shared_with(true).await?))
            }
        })
    }

    async fn step(&mut self, session: &Session, actions: &[f32]) -> anyhow::Result<StepOutput> {
        Ok(match self {
            Stepper::Unary => session.step(actions).await?,
            Stepper::Stream(stream) => stream.step(actions).await?,
        })
    }

    async fn close(self) -> anyhow::Result<()> {
        if let Stepper::Stream(stream) = self {
            stream.close().await?;
        }
        Ok(())
    }
}

/// The policies that fly: one for every UAV, or one per UAV slot (an independent run), each
/// with its recurrent state (empty for a policy without one): one column per row it flies.
struct Pilots {
    policies: Vec<Policy>,
    states: Vec<PolicyState>,
    uavs: usize,
}

impl Pilots {
    /// Loads `paths` and checks each against `spec`: one shared policy, or one per UAV slot,
    /// for `arenas` arenas.
    fn load(
        paths: &[PathBuf],
        spec: &uav_env_client::EnvSpec,
        arenas: usize,
    ) -> anyhow::Result<Pilots> {
        let uavs = spec.uavs_per_arena as usize;
        if paths.len() != 1 && paths.len() != uavs {
            bail!(
                "--policy given {} times: give it once (one policy for every UAV) or once per \
                 UAV slot ({uavs}, an independent run's *_uav<k>.onnx in slot order)",
                paths.len()
            );
        }
        let mut policies = Vec::with_capacity(paths.len());
        for path in paths {
            let policy = Policy::load(path).with_context(|| path.display().to_string())?;
            policy
                .check(spec)
                .with_context(|| path.display().to_string())?;
            policies.push(policy);
        }
        let rows = if policies.len() == 1 {
            arenas * uavs
        } else {
            arenas
        };
        let states = policies.iter().map(|p| p.initial_state(rows)).collect();
        Ok(Pilots {
            policies,
            states,
            uavs,
        })
    }

    /// Arena `arena` starts an episode: its UAVs' recurrent states are zeroed.
    fn episode_started(&mut self, arena: usize) {
        let rows = if self.policies.len() == 1 {
            arena * self.uavs..(arena + 1) * self.uavs
        } else {
            arena..arena + 1
        };
        for state in &mut self.states {
            state.reset(rows.clone());
        }
    }

    fn first(&self) -> &Policy {
        &self.policies[0]
    }

    /// Actions `[A·U, act_dim]` for observations `[A·U, obs_dim]` (arena-major): UAV slot k's
    /// rows through policy k, or every row through the one policy.
    fn act(&mut self, obs: &[f32]) -> anyhow::Result<Vec<f32>> {
        if let ([policy], [state]) = (self.policies.as_slice(), self.states.as_mut_slice()) {
            return Ok(policy.step(obs, state)?);
        }
        let (od, ad, uavs) = (
            self.first().obs_dim(),
            self.first().act_dim(),
            self.policies.len(),
        );
        let rows = obs.len() / od;
        let mut actions = vec![0.0; rows * ad];
        let mut slot_obs = Vec::with_capacity(rows.div_ceil(uavs) * od);
        for (k, (policy, state)) in self.policies.iter().zip(&mut self.states).enumerate() {
            slot_obs.clear();
            for row in (k..rows).step_by(uavs) {
                slot_obs.extend_from_slice(&obs[row * od..(row + 1) * od]);
            }
            let slot_actions = policy.step(&slot_obs, state)?;
            for (j, row) in (k..rows).step_by(uavs).enumerate() {
                actions[row * ad..(row + 1) * ad]
                    .copy_from_slice(&slot_actions[j * ad..(j + 1) * ad]);
            }
        }
        Ok(actions)
    }
}

/// One evaluation episode: its index, seed, steps and every UAV's metrics by slot.
struct Episode {
    index: usize,
    seed: u64,
    steps: u32,
    uavs: Vec<EpisodeMetrics>,
}

/// Flies `args.episodes` evaluation episodes with `policy` on `session`.
async fn fly(
    session: &Session,
    policy: &mut Pilots,
    args: &Args,
    recording: &mut Recording,
) -> anyhow::Result<Vec<Episode>> {
    let arenas = session.num_arenas();
    let mut stepper = Stepper::open(session, args.transport).await?;
    let mut assigned: Vec<usize> = (0..arenas).collect();
    let mut next = arenas;
    let seeds: Vec<(u32, u64)> = (0..arenas)
        .map(|a| (a as u32, args.seed + a as u64))
        .collect();
    let mut obs = session.reset(None, &seeds).await?.observations;
    let mut pending: Vec<Vec<(u32, EpisodeMetrics)>> = vec![Vec::new(); arenas];
    let mut steps = vec![0u32; arenas];
    let mut done: Vec<Option<Episode>> = (0..args.episodes).map(|_| None).collect();
    let mut finished_count = 0;
    let mut step = 0;
    while finished_count < args.episodes {
        let actions = policy.act(&obs)?;
        if step < RECORDED_STEPS {
            recording.obs.extend_from_slice(&obs);
            recording.actions.extend_from_slice(&actions);
        }
        step += 1;
        let out = stepper.step(session, &actions).await?;
        for end in &out.episode_ends {
            if let (Some(list), Some(m)) = (pending.get_mut(end.arena as usize), end.metrics) {
                list.push((end.uav, m));
            }
        }
        let mut mask = vec![false; arenas];
        let mut reseed = Vec::new();
        for arena in 0..arenas {
            steps[arena] += 1;
            if !out.arena_done.get(arena).copied().unwrap_or(false) {
                continue;
            }
            let k = assigned[arena];
            let mut uavs = std::mem::take(&mut pending[arena]);
            uavs.sort_by_key(|&(uav, _)| uav);
            if k < args.episodes {
                let seed = args.seed + k as u64;
                let uavs = uavs.into_iter().map(|(_, m)| m).collect();
                done[k] = Some(Episode {
                    index: k,
                    seed,
                    steps: steps[arena],
                    uavs,
                });
                finished_count += 1;
            }
            steps[arena] = 0;
            assigned[arena] = next;
            next += 1;
            mask[arena] = true;
            policy.episode_started(arena);
            reseed.push((arena as u32, args.seed + assigned[arena] as u64));
        }
        obs = if reseed.is_empty() {
            out.observations
        } else {
            session.reset(Some(&mask), &reseed).await?.observations
        };
    }
    stepper.close().await?;
    Ok(done.into_iter().flatten().collect())
}

/// A point estimate with its 95% interval (`uav-env-eval`'s `Estimate`).
#[derive(Debug, Clone, Copy)]
struct Estimate {
    value: f64,
    low: f64,
    high: f64,
}

impl Estimate {
    const NONE: Estimate = Estimate {
        value: f64::NAN,
        low: f64::NAN,
        high: f64::NAN,
    };

    fn format(self, digits: usize, scale: f64) -> String {
        if !self.value.is_finite() {
            return "—".into();
        }
        let (v, lo, hi) = (self.value * scale, self.low * scale, self.high * scale);
        format!("{v:.digits$} [{lo:.digits$}, {hi:.digits$}]")
    }
}

/// Two-sided 95% normal quantile.
const Z95: f64 = 1.959_963_984_540_054;

/// A share with its Wilson score interval.
fn wilson(successes: usize, n: usize) -> Estimate {
    if n == 0 {
        return Estimate::NONE;
    }
    let (p, n) = (successes as f64 / n as f64, n as f64);
    let z2 = Z95 * Z95;
    let centre = (p + z2 / (2.0 * n)) / (1.0 + z2 / n);
    let half = Z95 * (p * (1.0 - p) / n + z2 / (4.0 * n * n)).sqrt() / (1.0 + z2 / n);
    Estimate {
        value: p,
        low: (centre - half).max(0.0),
        high: (centre + half).min(1.0),
    }
}

/// Mean ± t·s/√n over the finite values; all-zero counts get the rule-of-three bound [0, 3/n].
fn mean_interval(values: impl IntoIterator<Item = f64>, counts: bool) -> Estimate {
    use statrs::distribution::{ContinuousCDF, StudentsT};
    let v: Vec<f64> = values.into_iter().filter(|x| x.is_finite()).collect();
    let n = v.len();
    if n == 0 {
        return Estimate::NONE;
    }
    let mean = v.iter().sum::<f64>() / n as f64;
    if counts && v.iter().all(|&x| x == 0.0) {
        return Estimate {
            value: 0.0,
            low: 0.0,
            high: 3.0 / n as f64,
        };
    }
    if n == 1 {
        return Estimate {
            value: mean,
            low: f64::NAN,
            high: f64::NAN,
        };
    }
    let var = v.iter().map(|x| (x - mean).powi(2)).sum::<f64>() / (n - 1) as f64;
    let t = StudentsT::new(0.0, 1.0, (n - 1) as f64).map_or(f64::NAN, |t| t.inverse_cdf(0.975));
    let half = t * var.sqrt() / (n as f64).sqrt();
    let low = if counts {
        (mean - half).max(0.0)
    } else {
        mean - half
    };
    Estimate {
        value: mean,
        low,
        high: mean + half,
    }
}

/// The table's columns: (title, digits, scale, statistic).
fn statistics(episodes: &[Episode]) -> Vec<(&'static str, usize, f64, Estimate)> {
    let uavs: Vec<&EpisodeMetrics> = episodes.iter().flat_map(|e| &e.uavs).collect();
    let reached: Vec<&&EpisodeMetrics> = uavs.iter().filter(|m| m.reached).collect();
    let all = episodes
        .iter()
        .filter(|e| e.uavs.iter().all(|m| m.reached))
        .count();
    let separation = |e: &Episode| {
        let finite = e
            .uavs
            .iter()
            .map(|m| m.min_separation_m)
            .filter(|s| s.is_finite());
        finite.fold(f64::NAN, f64::min)
    };
    let collisions = episodes
        .iter()
        .map(|e| e.uavs.iter().map(|m| f64::from(m.collisions)).sum());
    vec![
        ("success %", 1, 100.0, wilson(reached.len(), uavs.len())),
        ("all reached %", 1, 100.0, wilson(all, episodes.len())),
        ("collisions/ep", 3, 1.0, mean_interval(collisions, true)),
        (
            "path eff.",
            3,
            1.0,
            mean_interval(reached.iter().map(|m| m.path_efficiency), false),
        ),
        (
            "time to goal s",
            2,
            1.0,
            mean_interval(
                reached.iter().map(|m| m.time_to_goal_s.unwrap_or(f64::NAN)),
                false,
            ),
        ),
        (
            "min sep. m",
            2,
            1.0,
            mean_interval(episodes.iter().map(separation), false),
        ),
        (
            "energy m²/s",
            1,
            1.0,
            mean_interval(reached.iter().map(|m| m.energy), false),
        ),
    ]
}

/// `uav-env-eval`'s text table for one row.
fn table(name: &str, stats: &[(&'static str, usize, f64, Estimate)]) -> String {
    let header: Vec<String> = std::iter::once("policy".to_owned())
        .chain(stats.iter().map(|s| s.0.to_owned()))
        .collect();
    let body: Vec<String> = std::iter::once(name.to_owned())
        .chain(stats.iter().map(|&(_, d, scale, e)| e.format(d, scale)))
        .collect();
    let widths: Vec<usize> = header
        .iter()
        .zip(&body)
        .map(|(h, b)| h.chars().count().max(b.chars().count()))
        .collect();
    let pad = |row: &[String]| {
        row.iter()
            .zip(&widths)
            .enumerate()
            .map(|(i, (c, &w))| {
                let fill = " ".repeat(w - c.chars().count());
                if i == 0 {
                    format!("{c}{fill}")
                } else {
                    format!("{fill}{c}")
                }
            })
            .collect::<Vec<_>>()
            .join("  ")
    };
    let rule = widths
        .iter()
        .map(|&w| "-".repeat(w))
        .collect::<Vec<_>>()
        .join("  ");
    format!("{}\n{rule}\n{}", pad(&header), pad(&body))
}

/// Every episode's outcome as JSON (for comparing with `uav-env-eval` episode by episode).
fn episodes_json(episodes: &[Episode]) -> serde_json::Value {
    let uav = |m: &EpisodeMetrics| {
        serde_json::json!({
            "reached": m.reached, "collided": m.collided, "collisions": m.collisions,
            "length": m.length, "episode_return": m.episode_return,
            "path_efficiency": m.path_efficiency,
        })
    };
    serde_json::Value::Array(
        episodes
            .iter()
            .map(|e| {
                serde_json::json!({
                    "index": e.index, "seed": e.seed, "steps": e.steps,
                    "uavs": e.uavs.iter().map(uav).collect::<Vec<_>>(),
                })
            })
            .collect(),
    )
}

#[tokio::main]
async fn main() -> anyhow::Result<()> {
    let args = Args::parse();
    if args.episodes == 0 {
        bail!("--episodes must be at least 1");
    }
    let (preset, config_json) = match &args.scenario {
        Some(path) => (
            String::new(),
            Some(std::fs::read_to_string(path).with_context(|| path.display().to_string())?),
        ),
        None => (args.preset.clone(), None),
    };
    let _server;
    let addr = match &args.server {
        Some(addr) => addr.clone(),
        None => {
            let server = LocalServer::start()?;
            let addr = server.addr().to_owned();
            _server = server;
            addr
        }
    };
    let client = Client::connect(&addr).await?;
    let arenas = args
        .arenas
        .clamp(1, args.episodes.min(u32::MAX as usize) as u32);
    let session = client
        .create_session(SessionOptions {
            preset,
            config_json,
            num_arenas: arenas,
            seed: args.seed,
            autoreset: AutoresetMode::Disabled,
            done_mode: AgentDoneMode::Wait,
            agent_barrier: None,
        })
        .await?;
    let mut policy = Pilots::load(&args.policy, session.spec(), session.num_arenas())?;
    let names: Vec<String> = args
        .policy
        .iter()
        .map(|p| p.display().to_string())
        .collect();
    eprintln!(
        "fly: {} arena episodes of {} ({}), seeds {}..{}",
        args.episodes,
        names.join(", "),
        policy.first().metadata().source,
        args.seed,
        args.seed + args.episodes as u64 - 1
    );
    let started = Instant::now();
    let mut recording = Recording::default();
    let episodes = fly(&session, &mut policy, &args, &mut recording).await;
    session.close().await?;
    let episodes = episodes?;
    eprintln!("  onnx: {:.1} s", started.elapsed().as_secs_f64());
    println!("{}", table("onnx", &statistics(&episodes)));
    if let Some(path) = &args.json {
        let text = serde_json::to_string_pretty(&episodes_json(&episodes))?;
        std::fs::write(path, text + "\n").with_context(|| path.display().to_string())?;
    }
    if let Some(path) = &args.record {
        let value = serde_json::json!({
            "obs_dim": policy.first().obs_dim(), "act_dim": policy.first().act_dim(),
            "obs": recording.obs, "actions": recording.actions,
        });
        std::fs::write(path, value.to_string()).with_context(|| path.display().to_string())?;
    }
    Ok(())
}
