//! The `reward` section: one weight per term; the terms, and why the presets set them as they
//! do, are [`crate::reward`].

use serde::{Deserialize, Serialize};

use super::limits::MAX_LENGTH;
use crate::error::ConfigError;

/// Reward weights. Every term is a weight times a feature; set a weight to 0 to drop the term.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct RewardConfig {
    /// Preset this config started from (`paper`, `shaped`, `paper-literal`, `coverage` or
    /// `custom`); informative only.
    pub preset: String,
    /// Paid on a step where the target distance decreased.
    pub approach_reward: f64,
    /// Charged on a step where the target distance increased.
    pub retreat_penalty: f64,
    /// Paid per metre of target distance gained (negative when lost).
    pub progress_weight: f64,
    /// Charged per unit of ‖aₜ − aₜ₋₁‖ (clipped actions).
    pub smoothness_weight: f64,
    /// Charged on every step.
    pub time_penalty: f64,
    /// Distance (metres, from the centre to another body) that counts as "close".
    pub proximity_radius: f64,
    /// Charged on every step closer than `proximity_radius` to another UAV or an obstacle.
    pub proximity_penalty: f64,
    /// Charged as `proximity_ramp × (1 − d / proximity_radius)` when closer than the radius.
    pub proximity_ramp: f64,
    /// Whether walls count for the proximity terms (the paper names only UAVs and obstacles).
    pub proximity_includes_walls: bool,
    /// Paid on the step the target is reached.
    pub reach_reward: f64,
    /// Charged on each step with a collision.
    pub collision_penalty: f64,
    /// Charged on each step the safety layer flags the command (`safety.mode` `shield` or
    /// `monitor`), so a policy can learn not to need the shield. 0 in both presets (and then
    /// left out when the config is serialized).
    #[serde(skip_serializing_if = "is_zero")]
    pub intervention_penalty: f64,
    /// Paid per grid cell a UAV's scan observed on this step that no UAV of the team had
    /// observed before the step (`mapping` on; [`crate::mapping`]): the coverage reward.
    #[serde(skip_serializing_if = "is_zero")]
    pub discovery_reward: f64,
    /// Charged per grid cell a UAV's scan observed on this step for the first time in its
    /// arena episode that another UAV had observed before the step: duplicated effort.
    #[serde(skip_serializing_if = "is_zero")]
    pub overlap_penalty: f64,
}

impl Default for RewardConfig {
    fn default() -> Self {
        Self::paper()
    }
}

impl RewardConfig {
    /// The paper's terms, section IV-B.
    pub fn paper() -> Self {
        Self {
            preset: "paper".into(),
            approach_reward: 10.0,
            retreat_penalty: 5.0,
            progress_weight: 0.0,
            smoothness_weight: 0.1,
            time_penalty: 0.0,
            proximity_radius: 2.0,
            proximity_penalty: 5.0,
            proximity_ramp: 0.0,
            proximity_includes_walls: false,
            reach_reward: 10.0,
            collision_penalty: 0.0,
            intervention_penalty: 0.0,
            discovery_reward: 0.0,
            overlap_penalty: 0.0,
        }
    }

    /// Our dense, potential-based preset (see the module docs for the reasons).
    pub fn shaped() -> Self {
        Self {
            preset: "shaped".into(),
            approach_reward: 0.0,
            retreat_penalty: 0.0,
            progress_weight: 5.0,
            smoothness_weight: 0.05,
            time_penalty: 0.01,
            proximity_radius: 2.0,
            proximity_penalty: 0.0,
            proximity_ramp: 1.0,
            proximity_includes_walls: false,
            reach_reward: 10.0,
            collision_penalty: 10.0,
            intervention_penalty: 0.0,
            discovery_reward: 0.0,
            overlap_penalty: 0.0,
        }
    }

    /// The paper's terms read literally (see [`crate::reward`]): a constant −0.1 on every step
    /// instead of −0.1 × ‖Δa‖, and nothing else changed. Centre-to-centre distances for the
    /// proximity term are `collision.distance_to = centre` (the `paper-literal` scenario sets
    /// both).
    pub fn paper_literal() -> Self {
        Self {
            preset: "paper-literal".into(),
            smoothness_weight: 0.0,
            time_penalty: 0.1,
            ..Self::paper()
        }
    }

    /// The coverage task's weights (`explore-4`; needs `mapping`): 0.05 per cell the team had
    /// not observed, −0.025 per cell another UAV had (half: seeing known ground is wasted,
    /// not harmful), `reach_reward` 10 to every UAV when the team's coverage reaches the goal,
    /// the `shaped` collision penalty, smoothness and a proximity ramp within 1 m (the box is
    /// crowded and mapping near obstacles is the task); every target term 0.
    pub fn coverage() -> Self {
        Self {
            preset: "coverage".into(),
            approach_reward: 0.0,
            retreat_penalty: 0.0,
            progress_weight: 0.0,
            time_penalty: 0.0,
            proximity_radius: 1.0,
            discovery_reward: 0.05,
            overlap_penalty: 0.025,
            ..Self::shaped()
        }
    }

    /// The names [`RewardConfig::preset`] knows.
    pub const PRESETS: &[&str] = &["paper", "shaped", "paper-literal", "coverage"];

    /// A preset by name.
    pub fn preset(name: &str) -> Option<Self> {
        match name {
            "paper" => Some(Self::paper()),
            "shaped" => Some(Self::shaped()),
            "paper-literal" => Some(Self::paper_literal()),
            "coverage" => Some(Self::coverage()),
            _ => None,
        }
    }

    /// Checks every weight is finite and the radius positive.
    pub fn validate(&self) -> Result<(), ConfigError> {
        let weights = [
            ("reward.approach_reward", self.approach_reward),
            ("reward.retreat_penalty", self.retreat_penalty),
            ("reward.progress_weight", self.progress_weight),
            ("reward.smoothness_weight", self.smoothness_weight),
            ("reward.time_penalty", self.time_penalty),
            ("reward.proximity_penalty", self.proximity_penalty),
            ("reward.proximity_ramp", self.proximity_ramp),
            ("reward.reach_reward", self.reach_reward),
            ("reward.collision_penalty", self.collision_penalty),
            ("reward.intervention_penalty", self.intervention_penalty),
            ("reward.discovery_reward", self.discovery_reward),
            ("reward.overlap_penalty", self.overlap_penalty),
        ];
        for (path, w) in weights {
            if !w.is_finite() || w.abs() > 1e6 {
                return Err(ConfigError::new(
                    path,
                    format!("must be finite with |w| <= 1e6, got {w}"),
                ));
            }
        }
        let r = self.proximity_radius;
        if !(r.is_finite() && r > 0.0 && r <= MAX_LENGTH) {
            return Err(ConfigError::new(
                "reward.proximity_radius",
                format!("must be finite, > 0 and <= {}, got {r}", MAX_LENGTH),
            ));
        }
        Ok(())
    }
}

fn is_zero(w: &f64) -> bool {
    *w == 0.0
}
