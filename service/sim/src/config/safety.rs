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

/// `safety.hit_speed`: `"auto"` (the default) or a speed in m/s, in `[0, 100]` (0: scan hits
/// at rest, grown by one step of the scenario's fastest mover only).
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub enum HitSpeed {
    /// Half the top speed of the scenario's moving obstacles (0 without any): the growth
    /// that measured best on `dynamic` (BENCHMARKS.md, "A hit speed for moving obstacles").
    /// The UAV re-plans every step, so the worst case held over the whole horizon (the full
    /// top speed) over-covers: UAVs wait it out and time out.
    #[default]
    Auto,
    /// This speed, m/s.
    Fixed(f64),
}

impl HitSpeed {
    /// Fraction of the moving obstacles' top speed that `Auto` takes.
    pub const AUTO_FRACTION: f64 = 0.5;

    /// The speed in m/s, given the top speed of the scenario's moving obstacles.
    pub fn resolve(self, fastest_obstacle: f64) -> f64 {
        match self {
            Self::Auto => Self::AUTO_FRACTION * fastest_obstacle,
            Self::Fixed(v) => v,
        }
    }
}

impl Serialize for HitSpeed {
    fn serialize<S: serde::Serializer>(&self, s: S) -> Result<S::Ok, S::Error> {
        match self {
            Self::Auto => s.serialize_str("auto"),
            Self::Fixed(v) => s.serialize_f64(*v),
        }
    }
}

impl<'de> Deserialize<'de> for HitSpeed {
    fn deserialize<D: serde::Deserializer<'de>>(d: D) -> Result<Self, D::Error> {
        struct Visitor;
        impl serde::de::Visitor<'_> for Visitor {
            type Value = HitSpeed;
            fn expecting(&self, f: &mut std::fmt::Formatter) -> std::fmt::Result {
                f.write_str("\"auto\" or a speed in m/s")
            }
            fn visit_str<E: serde::de::Error>(self, v: &str) -> Result<HitSpeed, E> {
                match v {
                    "auto" => Ok(HitSpeed::Auto),
                    _ => Err(E::invalid_value(serde::de::Unexpected::Str(v), &self)),
                }
            }
            fn visit_f64<E: serde::de::Error>(self, v: f64) -> Result<HitSpeed, E> {
                Ok(HitSpeed::Fixed(v))
            }
            fn visit_i64<E: serde::de::Error>(self, v: i64) -> Result<HitSpeed, E> {
                Ok(HitSpeed::Fixed(v as f64))
            }
            fn visit_u64<E: serde::de::Error>(self, v: u64) -> Result<HitSpeed, E> {
                Ok(HitSpeed::Fixed(v as f64))
            }
        }
        d.deserialize_any(Visitor)
    }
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
    /// How fast a scan hit may close in: a scan measures no velocity, so every hit's radius
    /// grows by `hit_speed · t` over the horizon (a moving obstacle is seen only as hits).
    pub hit_speed: HitSpeed,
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
            hit_speed: HitSpeed::Auto,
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
        if let HitSpeed::Fixed(v) = self.hit_speed {
            Check::non_negative("safety.hit_speed", v)?;
            Check::bounded("safety.hit_speed", v, 100.0)?;
        }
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
