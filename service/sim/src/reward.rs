//! Reward terms. One [`RewardConfig`] holds every weight; the `paper` and `shaped` presets are
//! two settings of it.
//!
//! # The `paper` preset (section IV-B, read literally)
//! - `+10` on a step where the distance to the target decreased (`approach_reward`);
//! - `−5` on a step where it increased (`retreat_penalty`); a step that leaves it unchanged
//!   (hovering) earns neither;
//! - smoothness: `−0.1 × ‖aₜ − aₜ₋₁‖` (`smoothness_weight`). The paper lists "−0.1 per step to
//!   encourage stable motion" under "abrupt trajectory changes"; a constant −0.1 on every step
//!   would not depend on the motion at all, so we read it as a per-step penalty proportional to
//!   the change of the commanded direction (at most 0.2, for a full reversal). A constant
//!   per-step cost is available separately as `time_penalty` (0 in the paper preset);
//! - `−5` on every step where the UAV's centre is within 2.0 m of another UAV's body or an
//!   obstacle's surface (`proximity_penalty`, `proximity_radius`; the distance is the one used
//!   for collisions, see [`crate::CollisionConfig`]);
//! - `+10` on the step the target is reached (`reach_reward`).
//!
//! # The `shaped` preset (ours, to train faster)
//! - potential-based progress `5 × (dₜ₋₁ − dₜ)` per metre gained (`progress_weight`): it is
//!   dense, proportional, and as a potential difference it does not change the optimal policy
//!   (Ng et al., 1999), unlike the paper's ±constants which pay the same for a tiny and a full
//!   step and make hovering-then-approaching loops profitable;
//! - a linear proximity ramp `−1 × (1 − d / 2.0)` inside 2.0 m (`proximity_ramp`), so the
//!   gradient points away from the obstacle instead of a flat −5 cliff;
//! - a terminal collision penalty `−10` (`collision_penalty`) plus reaching `+10`;
//! - a small smoothness term `−0.05 × ‖Δa‖` and a time cost `−0.01` per step.

pub use crate::config::RewardConfig;

/// Per-step quantities of one UAV that the reward depends on.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct RewardInputs {
    /// Target distance before the step (metres).
    pub prev_distance: f64,
    /// Target distance after the step (metres).
    pub distance: f64,
    /// ‖aₜ − aₜ₋₁‖ of the clipped actions.
    pub action_change: f64,
    /// Smallest distance from the centre to another UAV body or obstacle (and walls when
    /// `proximity_includes_walls`), metres.
    pub proximity: f64,
    /// The target was reached on this step.
    pub reached: bool,
    /// A collision happened on this step.
    pub collided: bool,
    /// The safety layer flagged the command on this step.
    pub intervened: bool,
}

impl RewardConfig {
    /// The reward of one step, the sum of every term.
    pub fn reward(&self, x: &RewardInputs) -> f64 {
        self.approach(x)
            + self.progress(x)
            + self.smoothness(x)
            + self.time(x)
            + self.proximity(x)
            + self.reach(x)
            + self.collision(x)
            + self.intervention(x)
    }

    /// `+approach_reward` if the distance decreased, `−retreat_penalty` if it increased.
    pub fn approach(&self, x: &RewardInputs) -> f64 {
        if x.distance < x.prev_distance {
            self.approach_reward
        } else if x.distance > x.prev_distance {
            -self.retreat_penalty
        } else {
            0.0
        }
    }

    /// `progress_weight × (d_prev − d)`.
    pub fn progress(&self, x: &RewardInputs) -> f64 {
        self.progress_weight * (x.prev_distance - x.distance)
    }

    /// `−smoothness_weight × ‖Δa‖`.
    pub fn smoothness(&self, x: &RewardInputs) -> f64 {
        -self.smoothness_weight * x.action_change
    }

    /// `−time_penalty`.
    pub fn time(&self, _x: &RewardInputs) -> f64 {
        -self.time_penalty
    }

    /// Flat and ramped proximity penalties inside `proximity_radius`.
    pub fn proximity(&self, x: &RewardInputs) -> f64 {
        if x.proximity < self.proximity_radius {
            let closeness = 1.0 - (x.proximity.max(0.0) / self.proximity_radius);
            -self.proximity_penalty - self.proximity_ramp * closeness
        } else {
            0.0
        }
    }

    /// `+reach_reward` on the step the target is reached.
    pub fn reach(&self, x: &RewardInputs) -> f64 {
        if x.reached { self.reach_reward } else { 0.0 }
    }

    /// `−intervention_penalty` on a step the safety layer flagged the command.
    pub fn intervention(&self, x: &RewardInputs) -> f64 {
        if x.intervened {
            -self.intervention_penalty
        } else {
            0.0
        }
    }

    /// `discovery_reward × discovered − overlap_penalty × overlapped`: the coverage terms, paid
    /// for the cells a UAV's scans of the step added to the team's record
    /// ([`crate::mapping::ScanGain`]), after the scans (so outside [`RewardConfig::reward`]).
    pub fn coverage_terms(&self, discovered: u32, overlapped: u32) -> f64 {
        self.discovery_reward * f64::from(discovered) - self.overlap_penalty * f64::from(overlapped)
    }

    /// `−collision_penalty` on a collision step.
    pub fn collision(&self, x: &RewardInputs) -> f64 {
        if x.collided {
            -self.collision_penalty
        } else {
            0.0
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn far() -> RewardInputs {
        RewardInputs {
            prev_distance: 10.0,
            distance: 10.0,
            action_change: 0.0,
            proximity: 100.0,
            reached: false,
            collided: false,
            intervened: false,
        }
    }

    #[test]
    fn paper_approach_and_retreat() {
        let r = RewardConfig::paper();
        let closer = RewardInputs {
            distance: 9.8,
            ..far()
        };
        let away = RewardInputs {
            distance: 10.2,
            ..far()
        };
        assert_eq!(r.reward(&closer), 10.0);
        assert_eq!(r.reward(&away), -5.0);
        assert_eq!(r.reward(&far()), 0.0, "hovering earns nothing");
    }

    #[test]
    fn paper_smoothness_is_proportional_to_action_change() {
        let r = RewardConfig::paper();
        let x = RewardInputs {
            action_change: 2.0,
            ..far()
        };
        assert!((r.reward(&x) + 0.2).abs() < 1e-12);
        assert_eq!(r.smoothness(&far()), 0.0);
    }

    #[test]
    fn paper_proximity_is_flat_inside_two_metres() {
        let r = RewardConfig::paper();
        for d in [0.0, 0.5, 1.99] {
            let x = RewardInputs {
                proximity: d,
                ..far()
            };
            assert_eq!(r.reward(&x), -5.0, "d = {d}");
        }
        let x = RewardInputs {
            proximity: 2.0,
            ..far()
        };
        assert_eq!(r.reward(&x), 0.0, "exactly 2.0 m is not within 2.0 m");
    }

    #[test]
    fn paper_reach_bonus_adds_to_approach() {
        let r = RewardConfig::paper();
        let x = RewardInputs {
            distance: 0.4,
            prev_distance: 0.6,
            reached: true,
            ..far()
        };
        assert_eq!(r.reward(&x), 20.0);
        assert_eq!(r.reach(&x), 10.0);
    }

    #[test]
    fn paper_has_no_terminal_collision_term() {
        let r = RewardConfig::paper();
        let x = RewardInputs {
            collided: true,
            intervened: false,
            proximity: 0.1,
            ..far()
        };
        assert_eq!(r.collision(&x), 0.0);
        assert_eq!(r.reward(&x), -5.0);
    }

    #[test]
    fn shaped_terms() {
        let r = RewardConfig::shaped();
        let x = RewardInputs {
            prev_distance: 10.0,
            distance: 9.8,
            ..far()
        };
        assert!((r.progress(&x) - 1.0).abs() < 1e-12);
        assert!((r.reward(&x) - (1.0 - 0.01)).abs() < 1e-12);
        let near = RewardInputs {
            proximity: 0.5,
            ..far()
        };
        assert!((r.proximity(&near) + 0.75).abs() < 1e-12);
        let hit = RewardInputs {
            collided: true,
            intervened: false,
            ..far()
        };
        assert_eq!(r.collision(&hit), -10.0);
    }

    #[test]
    fn progress_telescopes_to_total_distance_gained() {
        // Potential-based shaping: the sum over an episode depends only on the end points.
        let r = RewardConfig::shaped();
        let ds = [10.0, 9.0, 9.5, 7.0, 3.0, 3.2, 1.0];
        let total: f64 = ds
            .windows(2)
            .map(|w| {
                r.progress(&RewardInputs {
                    prev_distance: w[0],
                    distance: w[1],
                    ..far()
                })
            })
            .sum();
        assert!((total - 5.0 * (10.0 - 1.0)).abs() < 1e-9);
    }

    #[test]
    fn non_finite_weight_is_rejected() {
        let mut r = RewardConfig::paper();
        r.reach_reward = f64::INFINITY;
        assert_eq!(r.validate().expect_err("inf").path, "reward.reach_reward");
    }
}
