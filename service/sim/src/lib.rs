//! `uav-sim`: deterministic multi-UAV collision-avoidance arenas for reinforcement learning.
//!
//! It replaces the Gazebo/PX4 world of *"Reinforcement Learning for Optimization of Collision
//! Avoidance in Multiple Autonomous Aerial Robots Systems"* (sections III and IV-B) with a pure,
//! synchronous, seeded simulation that runs thousands of arenas per second per core.
//!
//! # A tour
//! - [`config`]: [`ScenarioConfig`], one serde struct for everything, validated field by field.
//! - [`scenario`]: named presets (`paper-crossing`, `dense-static`, `dynamic`, `swarm-16`,
//!   `city-3d`, `open`) and loading from a preset plus JSON/TOML overrides.
//! - [`geometry`]: shapes, point distances (collisions), cross-sections (planar LiDAR).
//! - [`obstacle`]: static and kinematic obstacles (patrol, bounce).
//! - [`lidar`]: ray patterns, the planar fast path, the general parry3d path, sensor noise
//!   and faults.
//! - [`reward`]: the `paper` and `shaped` reward presets, term by term.
//! - [`safety`]: the detect-and-avoid layer between the policy and the UAV (`off`, `monitor`,
//!   `shield`), on what each UAV senses.
//! - [`mapping`]: each UAV's occupancy grid from its measured scans, and the lossy,
//!   decentralized map exchange between UAVs (off by default).
//! - [`observation`]: the named observation layout that clients receive in the spec.
//! - [`global_state`]: the opt-in per-arena global state (every UAV's and obstacle's true
//!   state) for centralized critics, with its named layout; never part of an observation.
//! - [`metrics`]: per-episode metrics (success, collisions, separation, efficiency, energy,
//!   exploration).
//! - [`arena`]: one arena and its step, phase by phase; [`batch`]: many arenas stepped in
//!   parallel.
//! - [`footprint`]: what an arena and a batch allocate and what a step costs, for a server to
//!   admit a session before building it.
//!
//! # Example
//! ```
//! use uav_sim::{ArenaBatch, AutoresetMode, BatchOptions, DoneMode, StepBuffers, scenario};
//!
//! let cfg = scenario::preset("paper-crossing").expect("known preset");
//! let mut batch = ArenaBatch::new(cfg, BatchOptions {
//!     num_arenas: 8,
//!     seed: 42,
//!     done_mode: DoneMode::Wait,
//!     autoreset: AutoresetMode::SameStep,
//! })?;
//! let t = batch.template().clone();
//! let mut out = StepBuffers::new(&batch);
//! batch.reset(None, &[], &mut out.obs, &mut out.active)?;
//!
//! // Fly every UAV straight at its target: the first `act_dim` observation entries are the
//! // unit direction to it.
//! let target = t.layout.segment("target_direction").expect("always present").offset;
//! let mut actions = vec![0.0_f32; batch.num_arenas() * t.uavs() * t.act_dim()];
//! for step in 0..50 {
//!     for (k, a) in actions.chunks_mut(t.act_dim()).enumerate() {
//!         let obs = &out.obs[k * t.obs_dim()..];
//!         a.copy_from_slice(&obs[target..target + t.act_dim()]);
//!     }
//!     batch.step(&actions, out.outputs())?;
//!     assert!(out.obs.iter().all(|x| x.is_finite()), "step {step}");
//! }
//! # Ok::<(), Box<dyn std::error::Error>>(())
//! ```

pub mod arena;
pub mod batch;
pub mod config;
pub mod error;
pub mod footprint;
pub mod geometry;
pub mod global_state;
pub mod lidar;
pub mod mapping;
pub mod metrics;
pub mod observation;
pub mod obstacle;
pub mod reward;
pub mod safety;
pub mod scenario;
mod spawn;

pub use arena::{Arena, AutoresetMode, DoneMode, Finished, Readiness, Template};
pub use batch::{ArenaBatch, BatchOptions, StepBuffers, StepOutputs};
pub use config::{CollisionConfig, ScenarioConfig};
pub use error::{ConfigError, StepError};
pub use global_state::{StateLayout, StateShape};
pub use metrics::{ArenaEpisodeMetrics, CollisionKind, EpisodeEnd, EpisodeMetrics, MappingMetrics};
pub use observation::{ObsLayout, Segment};
pub use reward::RewardConfig;
