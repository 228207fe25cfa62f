//! Trained policies exported to ONNX (`uav-env-export`), flown from Rust with tract, a pure-Rust
//! ONNX runtime (feature `onnx`).
//!
//! An exported policy is the deterministic actor with the training run's observation
//! normalization folded in: input `obs`, float32 `[N, obs_dim]` (N UAVs, any N), output `action`,
//! float32 `[N, act_dim]`, already within the action bounds. The exporter writes the environment
//! the policy was trained for into the model's metadata properties ([`PolicyMetadata`]), and
//! [`Policy::check`] refuses a session whose spec differs, naming what differs.
//!
//! A recurrent policy (the `lstm` family: metadata `uav_env.state` = `lstm`,
//! `uav_env.state_shape` = `layers,hidden`) also takes its state, inputs `state_h` and `state_c`,
//! float32 `[layers, N, hidden]`, and gives the next one back (`state_h_out`, `state_c_out`).
//! Fly it with [`Policy::step`] and a [`PolicyState`] of one column per UAV, zeroing a UAV's
//! column with [`PolicyState::reset`] when its episode starts; [`Policy::act`] refuses it.
//!
//! ```no_run
//! # async fn fly(session: &uav_env_client::Session) -> Result<(), Box<dyn std::error::Error>> {
//! use uav_env_client::Policy;
//! let policy = Policy::load("policy.onnx")?;
//! policy.check(session.spec())?;
//! let reset = session.reset(None, &[]).await?;
//! let actions = policy.act(&reset.observations)?; // one row per UAV of every arena
//! let _step = session.step(&actions).await?;
//! # Ok(()) }
//! ```

use std::ops::Range;
use std::path::Path;
use std::sync::Arc;

use tract_onnx::prelude::{
    Datum, Framework, InferenceFact, InferenceModelExt, IntoRunnable, TDim, Tensor,
    TypedRunnableModel, tvec,
};

use crate::proto::v1::EnvSpec;

/// Metadata key prefix of everything the exporter writes.
pub const METADATA_PREFIX: &str = "uav_env.";
/// Version of the metadata schema this crate reads.
pub const METADATA_FORMAT: &str = "1";

/// Errors of loading, checking or running a policy.
#[derive(Debug, thiserror::Error)]
pub enum PolicyError {
    /// The file could not be read or is not an ONNX model tract can run.
    #[error("{path}: {message}")]
    Load {
        /// The model's path (or `<bytes>`).
        path: String,
        /// What tract or the file system said.
        message: String,
    },
    /// A metadata property is missing or malformed: the model was not written by
    /// `uav-env-export` (or by an incompatible version of it).
    #[error("model metadata `{key}`: {reason} (export the policy with uav-env-export)")]
    Metadata {
        /// The full metadata key, e.g. `uav_env.obs_dim`.
        key: String,
        /// What is wrong with it.
        reason: String,
    },
    /// The session's environment is not the one the policy was exported for.
    #[error(
        "the policy was exported for {what} {model}, the session has {session}: fly it on the \
         scenario it was trained on (same observation layout and action bounds)"
    )]
    Mismatch {
        /// Which property differs, e.g. `observation layout`.
        what: &'static str,
        /// The policy's value.
        model: String,
        /// The session's value.
        session: String,
    },
    /// `act` was given observations that are not whole rows of `obs_dim`.
    #[error("observations: {len} values are not a whole number of rows of obs_dim {obs_dim}")]
    Rows {
        /// Number of values given.
        len: usize,
        /// The policy's observation length.
        obs_dim: usize,
    },
    /// A recurrent policy was asked to act without its state, or given a state of another
    /// number of rows.
    #[error("recurrent state: {0}")]
    State(String),
    /// Inference failed or returned an unexpected shape.
    #[error("inference: {0}")]
    Run(String),
}

/// The environment a policy was exported for, read from the ONNX metadata properties
/// (`uav_env.*` keys).
#[derive(Debug, Clone, PartialEq)]
pub struct PolicyMetadata {
    /// Per-UAV observation length (`uav_env.obs_dim`).
    pub obs_dim: usize,
    /// Per-UAV action length (`uav_env.act_dim`).
    pub act_dim: usize,
    /// The observation layout, as [`layout_signature`] writes it (`uav_env.obs_layout`).
    pub obs_layout: String,
    /// Action bounds, `act_dim` values each (`uav_env.action_low`, `uav_env.action_high`).
    pub action_low: Vec<f32>,
    /// See `action_low`.
    pub action_high: Vec<f32>,
    /// The scenario preset trained on (`uav_env.scenario`); informational: a policy may fly any
    /// scenario with the same layout and bounds (generalization).
    pub scenario: String,
    /// What produced the policy, e.g. `sb3`, `torchrl`, `independent[2]` (`uav_env.source`).
    pub source: String,
    /// A recurrent policy's state `(layers, hidden)` (`uav_env.state_shape`, with
    /// `uav_env.state` = `lstm`); `None` for a policy without a state.
    pub state_shape: Option<(usize, usize)>,
}

/// A recurrent policy's state for `rows` UAVs: `h` and `c`, each row-major
/// `[layers, rows, hidden]` (column r is UAV r's). Empty for a policy without a state.
#[derive(Debug, Clone, PartialEq)]
pub struct PolicyState {
    layers: usize,
    rows: usize,
    hidden: usize,
    h: Vec<f32>,
    c: Vec<f32>,
}

impl PolicyState {
    /// The number of UAVs (rows) the state is for.
    pub fn rows(&self) -> usize {
        self.rows
    }

    /// Zeroes the state of `rows` (UAVs whose episodes start); rows past the end are ignored.
    pub fn reset(&mut self, rows: Range<usize>) {
        let (start, end) = (rows.start.min(self.rows), rows.end.min(self.rows));
        for layer in 0..self.layers {
            let span =
                (layer * self.rows + start) * self.hidden..(layer * self.rows + end) * self.hidden;
            self.h[span.clone()].fill(0.0);
            self.c[span].fill(0.0);
        }
    }

    /// `h` and `c`, each `[layers, rows, hidden]` row-major.
    pub fn values(&self) -> (&[f32], &[f32]) {
        (&self.h, &self.c)
    }
}

/// A loaded policy: an optimized tract plan plus the metadata it was exported with.
#[derive(Debug, Clone)]
pub struct Policy {
    plan: Arc<TypedRunnableModel>,
    metadata: PolicyMetadata,
}

/// The observation layout of a spec as one line: `name:offset:length` per segment, in order,
/// joined by `;`. The exporter writes the same string for the spec it trained on, so a policy
/// and a session agree on the layout exactly when the two strings are equal.
pub fn layout_signature(spec: &EnvSpec) -> String {
    spec.obs_layout
        .iter()
        .map(|s| format!("{}:{}:{}", s.name, s.offset, s.length))
        .collect::<Vec<_>>()
        .join(";")
}

impl Policy {
    /// Loads an exported policy from an `.onnx` file.
    pub fn load(path: impl AsRef<Path>) -> Result<Policy, PolicyError> {
        let path = path.as_ref();
        let bytes = std::fs::read(path).map_err(|e| PolicyError::Load {
            path: path.display().to_string(),
            message: e.to_string(),
        })?;
        Self::from_bytes(&bytes).map_err(|e| match e {
            PolicyError::Load { message, .. } => PolicyError::Load {
                path: path.display().to_string(),
                message,
            },
            other => other,
        })
    }

    /// Loads an exported policy from the bytes of an ONNX model.
    pub fn from_bytes(bytes: &[u8]) -> Result<Policy, PolicyError> {
        let load = |e: tract_onnx::prelude::TractError| PolicyError::Load {
            path: "<bytes>".into(),
            message: format!("{e:#}"),
        };
        let mut model = tract_onnx::onnx()
            .model_for_read(&mut &*bytes)
            .map_err(load)?;
        let metadata = read_metadata(&model.properties)?;
        let batch = model.symbols.sym("N");
        let shape = [TDim::from(batch.clone()), TDim::from(metadata.obs_dim)];
        let fact = InferenceFact::dt_shape(f32::datum_type(), shape);
        model.set_input_fact(0, fact).map_err(load)?;
        if let Some((layers, hidden)) = metadata.state_shape {
            for input in 1..=2 {
                let shape = [
                    TDim::from(layers),
                    TDim::from(batch.clone()),
                    TDim::from(hidden),
                ];
                let fact = InferenceFact::dt_shape(f32::datum_type(), shape);
                model.set_input_fact(input, fact).map_err(load)?;
            }
        }
        let plan = model
            .into_optimized()
            .and_then(|m| m.into_runnable())
            .map_err(load)?;
        Ok(Policy { plan, metadata })
    }

    /// The metadata the policy was exported with.
    pub fn metadata(&self) -> &PolicyMetadata {
        &self.metadata
    }

    /// Per-UAV observation length the policy takes.
    pub fn obs_dim(&self) -> usize {
        self.metadata.obs_dim
    }

    /// Per-UAV action length the policy returns.
    pub fn act_dim(&self) -> usize {
        self.metadata.act_dim
    }

    /// Refuses a session whose observation layout, action length or action bounds differ from
    /// the ones the policy was exported for.
    pub fn check(&self, spec: &EnvSpec) -> Result<(), PolicyError> {
        let m = &self.metadata;
        let mismatch = |what, model: String, session: String| {
            Err(PolicyError::Mismatch {
                what,
                model,
                session,
            })
        };
        if spec.obs_dim as usize != m.obs_dim {
            return mismatch("obs_dim", m.obs_dim.to_string(), spec.obs_dim.to_string());
        }
        let layout = layout_signature(spec);
        if layout != m.obs_layout {
            return mismatch("observation layout", m.obs_layout.clone(), layout);
        }
        if spec.act_dim as usize != m.act_dim {
            return mismatch("act_dim", m.act_dim.to_string(), spec.act_dim.to_string());
        }
        if spec.action_low != m.action_low || spec.action_high != m.action_high {
            return mismatch(
                "action bounds",
                format!("{:?}..{:?}", m.action_low, m.action_high),
                format!("{:?}..{:?}", spec.action_low, spec.action_high),
            );
        }
        Ok(())
    }

    /// Whether the policy carries a state from step to step (fly it with [`Policy::step`]).
    pub fn is_recurrent(&self) -> bool {
        self.metadata.state_shape.is_some()
    }

    /// The zero state for `rows` UAVs (every episode's start); empty without a state.
    pub fn initial_state(&self, rows: usize) -> PolicyState {
        let (layers, hidden) = self.metadata.state_shape.unwrap_or((0, 0));
        PolicyState {
            layers,
            rows,
            hidden,
            h: vec![0.0; layers * rows * hidden],
            c: vec![0.0; layers * rows * hidden],
        }
    }

    /// Actions for `obs`, row-major `[N, obs_dim]` (N UAVs, e.g. every UAV of every arena as a
    /// session's `obs`), as row-major `[N, act_dim]`. A recurrent policy is refused: use
    /// [`Policy::step`].
    pub fn act(&self, obs: &[f32]) -> Result<Vec<f32>, PolicyError> {
        if self.is_recurrent() {
            return Err(PolicyError::State(
                "the policy is recurrent: fly it with Policy::step and a PolicyState".into(),
            ));
        }
        let mut none = self.initial_state(0);
        self.run(obs, &mut none)
    }

    /// Actions for `obs` as [`Policy::act`], a recurrent policy's `state` (one column per row,
    /// from [`Policy::initial_state`]) moved on one step; a policy without a state ignores it.
    pub fn step(&self, obs: &[f32], state: &mut PolicyState) -> Result<Vec<f32>, PolicyError> {
        self.run(obs, state)
    }

    fn run(&self, obs: &[f32], state: &mut PolicyState) -> Result<Vec<f32>, PolicyError> {
        let (obs_dim, act_dim) = (self.metadata.obs_dim, self.metadata.act_dim);
        if obs_dim == 0 || !obs.len().is_multiple_of(obs_dim) {
            return Err(PolicyError::Rows {
                len: obs.len(),
                obs_dim,
            });
        }
        let rows = obs.len() / obs_dim;
        let recurrent = self.metadata.state_shape;
        if let Some((layers, hidden)) = recurrent {
            if (state.layers, state.hidden) != (layers, hidden) {
                return Err(PolicyError::State(format!(
                    "a state of {} layers x {} cells for a policy of {layers} x {hidden}",
                    state.layers, state.hidden
                )));
            }
            if state.rows != rows {
                return Err(PolicyError::State(format!(
                    "a state of {} rows for {rows} rows of observations",
                    state.rows
                )));
            }
        }
        if rows == 0 {
            return Ok(Vec::new());
        }
        let run = |e: tract_onnx::prelude::TractError| PolicyError::Run(format!("{e:#}"));
        let input = Tensor::from_shape(&[rows, obs_dim], obs).map_err(run)?;
        let mut inputs = tvec!(input.into());
        let state_dims = [state.layers, rows, state.hidden];
        if recurrent.is_some() {
            inputs.push(
                Tensor::from_shape(&state_dims, &state.h)
                    .map_err(run)?
                    .into(),
            );
            inputs.push(
                Tensor::from_shape(&state_dims, &state.c)
                    .map_err(run)?
                    .into(),
            );
        }
        let outputs = self.plan.run(inputs).map_err(run)?;
        let values = |k: usize, shape: &[usize]| -> Result<Vec<f32>, PolicyError> {
            let out = outputs
                .get(k)
                .ok_or_else(|| PolicyError::Run(format!("the model has no output {k}")))?;
            if out.shape() != shape {
                return Err(PolicyError::Run(format!(
                    "output {k} shape {:?}, expected {shape:?}",
                    out.shape()
                )));
            }
            let v = out
                .try_as_plain_ram()
                .and_then(|v| v.as_slice::<f32>().map(<[f32]>::to_vec));
            v.map_err(run)
        };
        let actions = values(0, &[rows, act_dim])?;
        if recurrent.is_some() {
            state.h = values(1, &state_dims)?;
            state.c = values(2, &state_dims)?;
        }
        Ok(actions)
    }
}

/// Reads and validates the `uav_env.*` metadata of a parsed model.
fn read_metadata(
    properties: &std::collections::HashMap<String, Arc<Tensor>>,
) -> Result<PolicyMetadata, PolicyError> {
    let get = |key: &str| -> Result<String, PolicyError> {
        let full = format!("{METADATA_PREFIX}{key}");
        let missing = || PolicyError::Metadata {
            key: full.clone(),
            reason: "missing".into(),
        };
        let tensor = properties
            .get(&format!("onnx.metadata_props.{full}"))
            .ok_or_else(missing)?;
        let text = tensor
            .try_as_plain_ram()
            .and_then(|v| v.to_scalar::<String>().cloned());
        text.map_err(|_| missing())
    };
    let bad = |key: &str, reason: String| PolicyError::Metadata {
        key: format!("{METADATA_PREFIX}{key}"),
        reason,
    };
    let format = get("format")?;
    if format != METADATA_FORMAT {
        return Err(bad(
            "format",
            format!("version {format:?}, this crate reads {METADATA_FORMAT:?}"),
        ));
    }
    let dim = |key: &str| -> Result<usize, PolicyError> {
        let text = get(key)?;
        match text.parse::<usize>() {
            Ok(n) if n > 0 => Ok(n),
            _ => Err(bad(key, format!("{text:?} is not a positive integer"))),
        }
    };
    let (obs_dim, act_dim) = (dim("obs_dim")?, dim("act_dim")?);
    let bounds = |key: &str| -> Result<Vec<f32>, PolicyError> {
        let text = get(key)?;
        let values = text
            .split(',')
            .map(|v| v.trim().parse::<f32>())
            .collect::<Result<Vec<_>, _>>()
            .map_err(|e| bad(key, format!("{text:?}: {e}")))?;
        if values.len() != act_dim {
            return Err(bad(
                key,
                format!("{} values, act_dim is {act_dim}", values.len()),
            ));
        }
        Ok(values)
    };
    let state_shape = match get("state") {
        Err(_) => None,
        Ok(kind) if kind == "lstm" => {
            let text = get("state_shape")?;
            let parts: Vec<_> = text.split(',').map(|v| v.trim().parse::<usize>()).collect();
            match parts.as_slice() {
                [Ok(layers), Ok(hidden)] if *layers > 0 && *hidden > 0 => Some((*layers, *hidden)),
                _ => {
                    return Err(bad(
                        "state_shape",
                        format!("{text:?} is not `layers,hidden` (positive integers)"),
                    ));
                }
            }
        }
        Ok(kind) => {
            return Err(bad(
                "state",
                format!("{kind:?}: this crate runs `lstm` states only"),
            ));
        }
    };
    Ok(PolicyMetadata {
        obs_dim,
        act_dim,
        obs_layout: get("obs_layout")?,
        action_low: bounds("action_low")?,
        action_high: bounds("action_high")?,
        scenario: get("scenario")?,
        source: get("source")?,
        state_shape,
    })
}
