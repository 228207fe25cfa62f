//! Field checks with paths, in one place so every message has the same form.

use crate::error::ConfigError;

/// Field checks with paths, accumulated in one place so every message has the same form.
pub(crate) struct Check;

impl Check {
    pub(crate) fn finite(path: &str, v: f64) -> Result<(), ConfigError> {
        if v.is_finite() {
            Ok(())
        } else {
            Err(ConfigError::new(path, format!("must be finite, got {v}")))
        }
    }
    pub(crate) fn positive(path: &str, v: f64) -> Result<(), ConfigError> {
        Self::finite(path, v)?;
        if v > 0.0 {
            Ok(())
        } else {
            Err(ConfigError::new(path, format!("must be > 0, got {v}")))
        }
    }
    pub(crate) fn non_negative(path: &str, v: f64) -> Result<(), ConfigError> {
        Self::finite(path, v)?;
        if v >= 0.0 {
            Ok(())
        } else {
            Err(ConfigError::new(path, format!("must be >= 0, got {v}")))
        }
    }
    /// Finite and `|v| <= max` (a physical bound, so that no valid config overflows).
    pub(crate) fn bounded(path: &str, v: f64, max: f64) -> Result<(), ConfigError> {
        Self::finite(path, v)?;
        if v.abs() <= max {
            Ok(())
        } else {
            Err(ConfigError::new(
                path,
                format!("must be within ±{max}, got {v}"),
            ))
        }
    }
    pub(crate) fn range(path: &str, v: [f64; 2], min: f64) -> Result<(), ConfigError> {
        Self::finite(&format!("{path}[0]"), v[0])?;
        Self::finite(&format!("{path}[1]"), v[1])?;
        if v[0] < min {
            return Err(ConfigError::new(
                format!("{path}[0]"),
                format!("must be >= {min}, got {}", v[0]),
            ));
        }
        if v[1] < v[0] {
            return Err(ConfigError::new(
                path,
                format!(
                    "must be [min, max] with min <= max, got [{}, {}]",
                    v[0], v[1]
                ),
            ));
        }
        Ok(())
    }
    pub(crate) fn count(path: &str, v: u32, min: u32, max: u32) -> Result<(), ConfigError> {
        if (min..=max).contains(&v) {
            Ok(())
        } else {
            Err(ConfigError::new(
                path,
                format!("must be in [{min}, {max}], got {v}"),
            ))
        }
    }
}
