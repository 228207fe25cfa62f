//! The `lidar.faults` section: sensor failures beyond noise, each off when absent. What each
//! fault does to a scan, and in which order, is [`crate::lidar::faults`].

use serde::{Deserialize, Serialize};

use super::check::Check;
use crate::error::ConfigError;

/// Longest fault episode (frozen or blackout), in steps.
pub const MAX_FAULT_STEPS: u32 = 1_000_000;

/// Sensor faults; each is off when absent (`null`).
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct LidarFaults {
    /// The sensor repeats its last scan for a while.
    pub frozen: Option<EpisodicFault>,
    /// The sensor reports nothing for a while.
    pub blackout: Option<Blackout>,
    /// A contiguous arc of rays never sees anything.
    pub blind_sector: Option<BlindSector>,
    /// Some rays keep reporting one value.
    pub stuck: Option<StuckRays>,
}

/// A fault that starts with some probability on each scan and lasts a number of scans.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct EpisodicFault {
    /// Probability per scan that the fault starts, in `[0, 1]`.
    pub probability: f64,
    /// Scans the fault lasts once started (the starting scan included), at least 1.
    pub steps: u32,
}

impl Default for EpisodicFault {
    fn default() -> Self {
        Self {
            probability: 0.05,
            steps: 5,
        }
    }
}

/// A full blackout: an [`EpisodicFault`] during which every ray reads `reads`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct Blackout {
    /// Probability per scan that a blackout starts, in `[0, 1]`.
    pub probability: f64,
    /// Scans a blackout lasts (the starting scan included), at least 1.
    pub steps: u32,
    /// What every ray reads during it.
    pub reads: FaultReading,
}

impl Default for Blackout {
    fn default() -> Self {
        Self {
            probability: 0.05,
            steps: 5,
            reads: FaultReading::MaxRange,
        }
    }
}

/// A blind arc of azimuths.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct BlindSector {
    /// Azimuth where the arc starts, degrees counter-clockwise from +x, in `[0, 360)`.
    pub start_deg: f64,
    /// Width of the arc in degrees, in `(0, 360]`.
    pub width_deg: f64,
    /// What the blind rays read.
    pub reads: FaultReading,
}

impl Default for BlindSector {
    fn default() -> Self {
        Self {
            start_deg: 0.0,
            width_deg: 45.0,
            reads: FaultReading::MaxRange,
        }
    }
}

/// Rays stuck at the value of the first scan of each episode.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct StuckRays {
    /// Probability that a ray is stuck for an episode, in `[0, 1]`.
    pub probability: f64,
}

impl Default for StuckRays {
    fn default() -> Self {
        Self { probability: 0.1 }
    }
}

/// What a faulty ray reads.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum FaultReading {
    /// `lidar.max_range`: "no return", as a real sensor reports a lost echo.
    MaxRange,
    /// 0 m: "something touching the sensor", the worst case for an avoidance layer.
    Zero,
}

fn check_probability(path: &str, p: f64) -> Result<(), ConfigError> {
    Check::finite(path, p)?;
    if (0.0..=1.0).contains(&p) {
        Ok(())
    } else {
        Err(ConfigError::new(
            path,
            format!("must be a probability in [0, 1], got {p}"),
        ))
    }
}

impl LidarFaults {
    /// Whether no fault is configured (the section is skipped when a config is serialized).
    pub fn is_off(&self) -> bool {
        !self.any()
    }

    /// Whether any fault is configured.
    pub fn any(&self) -> bool {
        self.frozen.is_some()
            || self.blackout.is_some()
            || self.blind_sector.is_some()
            || self.stuck.is_some()
    }

    /// Checks every field; the error names the path of the first bad one.
    pub fn validate(&self) -> Result<(), ConfigError> {
        if let Some(f) = &self.frozen {
            check_probability("lidar.faults.frozen.probability", f.probability)?;
            Check::count("lidar.faults.frozen.steps", f.steps, 1, MAX_FAULT_STEPS)?;
        }
        if let Some(b) = &self.blackout {
            check_probability("lidar.faults.blackout.probability", b.probability)?;
            Check::count("lidar.faults.blackout.steps", b.steps, 1, MAX_FAULT_STEPS)?;
        }
        if let Some(s) = &self.blind_sector {
            Check::finite("lidar.faults.blind_sector.start_deg", s.start_deg)?;
            if !(0.0..360.0).contains(&s.start_deg) {
                return Err(ConfigError::new(
                    "lidar.faults.blind_sector.start_deg",
                    format!("must be in [0, 360), got {}", s.start_deg),
                ));
            }
            Check::positive("lidar.faults.blind_sector.width_deg", s.width_deg)?;
            if s.width_deg > 360.0 {
                return Err(ConfigError::new(
                    "lidar.faults.blind_sector.width_deg",
                    format!("must be in (0, 360], got {}", s.width_deg),
                ));
            }
        }
        if let Some(s) = &self.stuck {
            check_probability("lidar.faults.stuck.probability", s.probability)?;
        }
        Ok(())
    }
}
