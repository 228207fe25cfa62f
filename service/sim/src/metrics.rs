//! Episode metrics, accumulated per UAV slot without allocation.

/// What a UAV collided with.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum CollisionKind {
    /// A wall, the floor or the ceiling.
    Wall,
    /// A static or moving obstacle.
    Obstacle,
    /// Another UAV.
    Uav,
}

/// How a UAV episode ended.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum EpisodeEnd {
    /// Reached its target (terminated).
    Reached,
    /// Collided, and collisions end episodes (terminated).
    Collided,
    /// Hit the step limit (truncated).
    Truncated,
}

/// Metrics of one UAV episode.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct EpisodeMetrics {
    /// Sum of rewards.
    pub episode_return: f64,
    /// Steps taken.
    pub length: u32,
    /// Reached the target.
    pub reached: bool,
    /// First collision of the episode, if any.
    pub first_collision: Option<CollisionKind>,
    /// Steps on which the UAV was in collision.
    pub collisions: u32,
    /// Smallest centre-to-centre distance to another UAV (metres; infinite when alone).
    pub min_separation: f64,
    /// Smallest distance from the centre to an obstacle or wall (metres).
    pub min_clearance: f64,
    /// Distance flown (metres).
    pub path_length: f64,
    /// Start-to-target distance (metres).
    pub straight_line: f64,
    /// Energy proxy `Σ ‖v‖² dt` (m²/s): flying faster and longer costs more; hovering is free.
    pub energy: f64,
    /// Safety layer (`safety.mode` not `off`): runs of consecutive steps on which the DAA
    /// flagged the command (overridden under `shield`, would have been under `monitor`).
    pub interventions: u32,
    /// Safety layer: steps on which the DAA flagged the command.
    pub intervention_steps: u32,
    /// Safety layer: smallest predicted time to collision (seconds) of the policy's command as
    /// it would fly, against what the UAV sensed; infinite when none was predicted (or the
    /// layer is off).
    pub min_time_to_collision: f64,
    /// Mapping (`mapping.enabled`): what the UAV and its team had mapped when the episode
    /// ended; `None` when mapping is off. See [`crate::mapping`].
    pub mapping: Option<MappingMetrics>,
}

/// What a UAV and its team had mapped when its episode ended (definitions in
/// [`crate::mapping`]). Every field is a fraction in `[0, 1]`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct MappingMetrics {
    /// Of the true free cells, the fraction known in the UAV's fused map.
    pub exploration_rate: f64,
    /// Of the true free cells, the fraction some UAV of the arena observed itself.
    pub team_exploration_rate: f64,
    /// Of the cells some UAV observed itself, the fraction two or more UAVs did.
    pub overlap: f64,
    /// Of the cells known in the UAV's fused map, the fraction in their true state.
    pub map_accuracy: f64,
}

impl EpisodeMetrics {
    /// A fresh accumulator for an episode from a start to a target `straight_line` metres away.
    pub fn start(straight_line: f64) -> Self {
        Self {
            episode_return: 0.0,
            length: 0,
            reached: false,
            first_collision: None,
            collisions: 0,
            min_separation: f64::INFINITY,
            min_clearance: f64::INFINITY,
            path_length: 0.0,
            straight_line,
            energy: 0.0,
            interventions: 0,
            intervention_steps: 0,
            min_time_to_collision: f64::INFINITY,
            mapping: None,
        }
    }

    /// Whether the UAV collided at least once.
    pub fn collided(&self) -> bool {
        self.collisions > 0
    }

    /// Straight-line distance ÷ distance flown when the target was reached, else 0
    /// (success weighted by path length, so failures never look efficient).
    pub fn path_efficiency(&self) -> f64 {
        if self.reached && self.path_length > 0.0 {
            (self.straight_line / self.path_length).min(1.0)
        } else {
            0.0
        }
    }

    /// Seconds to reach the target, when reached.
    pub fn time_to_goal(&self, dt: f64) -> Option<f64> {
        self.reached.then_some(self.length as f64 * dt)
    }
}

/// Metrics of one arena episode (WAIT mode).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct ArenaEpisodeMetrics {
    /// Every UAV reached its target.
    pub all_reached: bool,
    /// Collision steps over all UAVs.
    pub collisions: u32,
    /// Steps the arena episode lasted.
    pub length: u32,
}
