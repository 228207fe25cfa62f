//! Errors of the simulation crate. Every variant names the offending field or index so a
//! caller (the gRPC server) can pass the message straight to the client.

use thiserror::Error;

/// A scenario or batch configuration that cannot be simulated.
#[derive(Debug, Clone, PartialEq, Error)]
#[error("invalid scenario config at `{path}`: {message}")]
pub struct ConfigError {
    /// Dotted path of the bad field inside the scenario JSON, e.g. `uav.radius` or
    /// `obstacles.fixed[2].shape.radius`.
    pub path: String,
    /// What is wrong and what range or shape is expected.
    pub message: String,
}

impl ConfigError {
    /// A config error at `path`.
    pub fn new(path: impl Into<String>, message: impl Into<String>) -> Self {
        Self {
            path: path.into(),
            message: message.into(),
        }
    }
}

/// A Step or Reset request that the batch refuses. The batch is unchanged when one is returned.
#[derive(Debug, Clone, PartialEq, Error)]
pub enum StepError {
    /// A buffer handed to the batch has the wrong number of elements.
    #[error("`{name}` has {got} elements, expected {expected} ({shape})")]
    BufferLength {
        /// Which buffer (`actions`, `observations`, ...).
        name: &'static str,
        /// Elements given.
        got: usize,
        /// Elements expected.
        expected: usize,
        /// The expected shape in words, e.g. `[A=4, U=4, act_dim=2]`.
        shape: String,
    },
    /// An action component is NaN or infinite.
    #[error("actions[{arena}, {uav}, {component}] is {value}; actions must be finite")]
    NonFiniteAction {
        /// Arena index.
        arena: usize,
        /// UAV index inside the arena.
        uav: usize,
        /// Action component.
        component: usize,
        /// The offending value.
        value: f32,
    },
    /// Step was called on an arena that was never reset.
    #[error("arena {arena} has not been reset; call Reset before Step")]
    NotReset {
        /// Arena index.
        arena: usize,
    },
    /// Autoreset is disabled and the arena's episode has ended: it must be reset first.
    #[error("arena {arena} episode has ended and autoreset is DISABLED; reset it before stepping")]
    EpisodeEnded {
        /// Arena index.
        arena: usize,
    },
    /// A reset mask or seed list refers to an arena that does not exist.
    #[error("`{name}` refers to arena {arena}, but the batch has {num_arenas} arenas")]
    ArenaIndex {
        /// Which field.
        name: &'static str,
        /// The bad index.
        arena: usize,
        /// Arenas in the batch.
        num_arenas: usize,
    },
}
