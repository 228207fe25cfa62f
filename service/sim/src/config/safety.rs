//! The `safety` section: what the detect-and-avoid layer ([`crate::safety`]) does and with which
//! margins.

use serde::{Deserialize, Serialize};

use super::ScenarioConfig;
use super::check::Check;
use crate::error::ConfigError;

/// What the safety layer does.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum SafetyMode {
    /// Nothing runs; outputs are byte-identical to a scenario without a `safety` section.
    #[default]
    Off,
    /// Detect and report, change nothing the UAV does.
    Monitor,
    /// Replace an unsafe command with the nearest safe velocity.
    Shield,
}

/// Which observation segments the safety layer adds (see [`crate::observation`]).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum SafetyObservation {
    /// None.
    #[default]
    None,
    /// `daa_active`.
    Active,
    /// `daa_active` and `daa_correction`.
    Correction,
}

/// The `safety` section of a scenario.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct SafetyConfig {
    /// Off, monitor or shield.
    pub mode: SafetyMode,
    /// Seconds a velocity must stay conflict-free, in `(0, 60]`.
    pub horizon: f64,
    /// Separation margin in metres added to `collision.d_limit`, in `[0, 100]`.
    pub margin: f64,
    /// Largest heading change (degrees, in `(0, 180]`) from the command the shield may make;
    /// slowing down and hovering are always allowed.
    pub max_deviation_deg: f64,
    /// Also avoid the neighbours of the observation (needs `observation.neighbors > 0`).
    pub cooperative: bool,
    /// Observation segments to add.
    pub observe: SafetyObservation,
}

impl Default for SafetyConfig {
    fn default() -> Self {
        Self {
            mode: SafetyMode::Off,
            horizon: 1.0,
            margin: 0.1,
            max_deviation_deg: 180.0,
            cooperative: false,
            observe: SafetyObservation::None,
        }
    }
}

impl SafetyConfig {
    /// Whether this is the default section (skipped when a config is serialized, so configs
    /// without safety serialize as before).
    pub fn is_default(&self) -> bool {
        *self == Self::default()
    }

    /// Checks every field of the section of `cfg`; the error names the first bad one.
    pub fn validate(&self, cfg: &ScenarioConfig) -> Result<(), ConfigError> {
        Check::positive("safety.horizon", self.horizon)?;
        if self.horizon > 60.0 {
            return Err(ConfigError::new(
                "safety.horizon",
                format!("must be <= 60 s, got {}", self.horizon),
            ));
        }
        Check::non_negative("safety.margin", self.margin)?;
        Check::bounded("safety.margin", self.margin, 100.0)?;
        Check::positive("safety.max_deviation_deg", self.max_deviation_deg)?;
        if self.max_deviation_deg > 180.0 {
            return Err(ConfigError::new(
                "safety.max_deviation_deg",
                format!("must be in (0, 180], got {}", self.max_deviation_deg),
            ));
        }
        if self.cooperative && cfg.observation.neighbors == 0 {
            return Err(ConfigError::new(
                "safety.cooperative",
                "needs observation.neighbors > 0: the neighbour states come from the observation",
            ));
        }
        Ok(())
    }
}
