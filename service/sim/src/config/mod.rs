//! The scenario configuration: one serde struct that can set everything an arena does.
//!
//! Every field has a default (the `paper-crossing` world), so a JSON or TOML override only names
//! what it changes. [`ScenarioConfig::validate`] checks every field and names the path of the
//! first bad one; an arena is only ever built from a validated config.
//!
//! World frame: right-handed, x east, y north, z up, metres. The arena box spans
//! `[0, X] × [0, Y] × [0, Z]`.

use serde::{Deserialize, Serialize};

mod check;
mod faults;
mod limits;
mod mapping;
mod reward;
mod safety;
mod validate;

pub(crate) use check::Check;
pub use faults::{
    Blackout, BlindSector, EpisodicFault, FaultReading, LidarFaults, MAX_FAULT_STEPS, StuckRays,
};
pub use limits::*;
pub use mapping::{
    GridShape, MAX_MAP_BYTES, MAX_MAP_CELLS, MAX_MAP_CROP, MAX_MAP_OVERVIEW, MAX_MAP_STEPS,
    MAX_OVERVIEW_BLOCK, MappingConfig,
};
pub use reward::RewardConfig;
pub use safety::{HitSpeed, SafetyConfig, SafetyMode, SafetyObservation};

/// Everything that defines an arena. Serialized as JSON or TOML.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct ScenarioConfig {
    /// Free-form name, reported in the spec.
    pub name: String,
    /// The arena box.
    pub world: WorldConfig,
    /// Simulation time step in seconds.
    pub dt: f64,
    /// Steps after which a UAV episode is truncated (the paper uses 300).
    pub max_steps: u32,
    /// The UAVs.
    pub uav: UavConfig,
    /// 2-D (`planar`, the paper's) or 3-D (`spatial`) actions.
    pub action: ActionMode,
    /// Where UAVs start and where their targets are.
    pub layout: LayoutConfig,
    /// Static and moving obstacles.
    pub obstacles: ObstaclesConfig,
    /// The LiDAR every UAV carries.
    pub lidar: LidarConfig,
    /// What counts as a collision and what it does.
    pub collision: CollisionConfig,
    /// A UAV has reached its target when its centre is closer than this (metres).
    pub goal_radius: f64,
    /// Reward terms and weights.
    pub reward: RewardConfig,
    /// Optional observation segments.
    pub observation: ObservationConfig,
    /// The detect-and-avoid safety layer; off by default. See [`crate::safety`].
    #[serde(skip_serializing_if = "SafetyConfig::is_default")]
    pub safety: SafetyConfig,
    /// Occupancy mapping and map sharing; off by default. See [`crate::mapping`].
    #[serde(skip_serializing_if = "MappingConfig::is_default")]
    pub mapping: MappingConfig,
}

/// The arena box.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct WorldConfig {
    /// Box size `[X, Y, Z]` in metres; the box spans `[0, X] × [0, Y] × [0, Z]`.
    pub size: [f64; 3],
}

/// The UAVs of an arena; all share these parameters.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct UavConfig {
    /// UAVs per arena.
    pub count: u32,
    /// Body radius in metres (UAVs are spheres).
    pub radius: f64,
    /// Cruise speed in m/s: an action of norm 1 commands this speed.
    pub speed: f64,
    /// Optional bound on ‖Δv‖/dt in m/s²; `null` means velocity follows the action at once.
    pub max_accel: Option<f64>,
    /// Flight altitude `[min, max]` in metres. Planar scenarios use `min == max`; starts and
    /// targets are drawn uniformly in this band.
    pub altitude: [f64; 2],
}

/// Action dimensionality.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum ActionMode {
    /// `{dx, dy}`: altitude stays at the start altitude (the paper's setting).
    Planar,
    /// `{dx, dy, dz}` (the paper's future work).
    Spatial,
}

impl ActionMode {
    /// Number of action (and velocity) components.
    pub fn dims(self) -> usize {
        match self {
            Self::Planar => 2,
            Self::Spatial => 3,
        }
    }
}

/// How starts and targets are drawn at every reset and respawn.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(tag = "type", rename_all = "snake_case", deny_unknown_fields)]
pub enum LayoutConfig {
    /// Starts evenly spaced on a horizontal circle around the box centre, each target
    /// diametrically opposite its start, so all straight paths cross at the centre.
    Circle {
        /// Circle radius in metres.
        radius: f64,
        /// Uniform angular jitter per UAV, in radians (± this value).
        jitter: f64,
        /// Rotate the whole circle by a uniformly random angle at each reset.
        random_rotation: bool,
    },
    /// Given starts and targets, the same at every reset: UAV `i` starts at `starts[i]` and
    /// flies to `targets[i]` (world frame, metres; one of each per UAV). A UAV that respawns
    /// starts again from its own start.
    Fixed {
        /// Start positions `[x, y, z]`.
        starts: Vec<[f64; 3]>,
        /// Target positions `[x, y, z]`.
        targets: Vec<[f64; 3]>,
    },
    /// Starts and targets uniform in the box (minus `margin`), with spacing constraints.
    Random {
        /// Distance in metres kept from every wall.
        margin: f64,
        /// Smallest start-to-start and target-to-target distance in metres.
        min_spacing: f64,
        /// Smallest start-to-target distance in metres.
        min_travel: f64,
    },
}

/// Static and moving obstacles.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
#[derive(Default)]
pub struct ObstaclesConfig {
    /// Obstacles placed exactly as given, in every episode.
    pub fixed: Vec<ObstacleSpec>,
    /// Obstacles drawn at random at every arena reset.
    pub random: RandomObstacles,
}

/// One explicitly placed obstacle.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ObstacleSpec {
    /// Its shape.
    pub shape: ShapeSpec,
    /// Centre in world coordinates (metres).
    pub center: [f64; 3],
    /// How it moves; static when omitted.
    #[serde(default)]
    pub motion: MotionSpec,
}

/// An obstacle shape. Boxes are axis-aligned; cylinders are vertical (axis = z).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(tag = "type", rename_all = "snake_case", deny_unknown_fields)]
pub enum ShapeSpec {
    /// Axis-aligned box.
    Box {
        /// Half sizes along x, y, z in metres.
        half_extents: [f64; 3],
    },
    /// Vertical cylinder.
    Cylinder {
        /// Radius in metres.
        radius: f64,
        /// Half height in metres.
        half_height: f64,
    },
    /// Sphere.
    Sphere {
        /// Radius in metres.
        radius: f64,
    },
}

/// How an obstacle moves. Moving obstacles are kinematic: nothing pushes them.
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
#[serde(tag = "type", rename_all = "snake_case", deny_unknown_fields)]
pub enum MotionSpec {
    /// It never moves.
    #[default]
    Static,
    /// Back and forth along the polyline through `waypoints` (the centre starts at `center`
    /// and heads to the first waypoint), at constant speed.
    Patrol {
        /// Points the centre visits in order, then in reverse order, forever.
        waypoints: Vec<[f64; 3]>,
        /// Speed in m/s.
        speed: f64,
    },
    /// Constant velocity, reflected by the walls (the obstacle's extent stays in the box).
    Bounce {
        /// Initial velocity in m/s.
        velocity: [f64; 3],
    },
}

/// Obstacles drawn at every arena reset.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct RandomObstacles {
    /// How many static obstacles.
    pub static_count: u32,
    /// How many moving obstacles (half patrol, half bounce, alternating).
    pub moving_count: u32,
    /// Shapes to draw from, uniformly.
    pub kinds: Vec<ShapeKind>,
    /// Radius (cylinders, spheres) or horizontal half size (boxes), `[min, max]` metres.
    pub size: [f64; 2],
    /// Height of boxes and cylinders `[min, max]` in metres; they stand on the floor.
    /// Spheres float at the flight altitude band.
    pub height: [f64; 2],
    /// Speed of moving obstacles `[min, max]` in m/s.
    pub speed: [f64; 2],
    /// Free distance (metres) kept between an obstacle's surface and every start and target.
    pub clearance: f64,
}

/// Obstacle shape kinds for random generation.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum ShapeKind {
    /// Axis-aligned box standing on the floor.
    Box,
    /// Vertical cylinder standing on the floor.
    Cylinder,
    /// Sphere in the flight band.
    Sphere,
}

/// The LiDAR.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct LidarConfig {
    /// Ray pattern.
    pub pattern: LidarPattern,
    /// Maximum range in metres; a ray that hits nothing reads this.
    pub max_range: f64,
    /// Standard deviation of additive Gaussian range noise, metres.
    pub noise_std: f64,
    /// Probability that a ray drops out and reads `max_range`.
    pub dropout: f64,
    /// Constant range bias in metres (added before clipping to `[0, max_range]`).
    pub bias: f64,
    /// Sensor failures (frozen scans, blind sectors, stuck rays, blackouts); none by default.
    /// See [`crate::lidar::faults`].
    #[serde(skip_serializing_if = "LidarFaults::is_off")]
    pub faults: LidarFaults,
}

/// LiDAR ray pattern. Rays are in the world frame (the UAVs have no attitude).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(tag = "type", rename_all = "snake_case", deny_unknown_fields)]
pub enum LidarPattern {
    /// Horizontal 360° scan: ray `k` points at azimuth `2πk/rays` counter-clockwise from +x.
    Planar {
        /// Number of rays.
        rays: u32,
    },
    /// Multi-channel scan, row-major: ray `row * cols + col` has azimuth `2π col / cols`
    /// and elevation linearly spaced over `vfov_deg` from the lowest row (row 0) to the highest.
    Volumetric {
        /// Channels (rows).
        rows: u32,
        /// Rays per channel.
        cols: u32,
        /// Vertical field of view `[lowest, highest]` elevation in degrees.
        vfov_deg: [f64; 2],
    },
}

impl LidarPattern {
    /// Rays per scan.
    pub fn num_rays(&self) -> usize {
        match *self {
            Self::Planar { rays } => rays as usize,
            Self::Volumetric { rows, cols, .. } => rows as usize * cols as usize,
        }
    }
}

/// Collisions (paper section III).
///
/// A UAV collides when the Euclidean distance from its centre to the closest point of another
/// body is below `d_limit`. The other bodies are: every obstacle (its solid, so a centre inside
/// it has distance 0), every wall plane of the box (floor and ceiling included; a centre outside
/// the box has negative distance), and every other UAV in the world (its sphere of radius
/// `uav.radius`, so two UAVs collide when their centres are closer than `radius + d_limit`).
/// With `d_limit = uav.radius` (the default) a collision means the bodies touch.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct CollisionConfig {
    /// Threshold distance in metres.
    pub d_limit: f64,
    /// What the distance to an obstacle or another UAV is measured to, for collisions and for
    /// the reward's proximity terms. Walls are planes: their distance is always to the plane.
    #[serde(skip_serializing_if = "DistanceTo::is_surface")]
    pub distance_to: DistanceTo,
    /// Whether a collision ends the UAV's episode (terminated). If false the UAV flies on and
    /// every collision step is counted.
    pub ends_episode: bool,
}

/// Optional observation segments.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct ObservationConfig {
    /// Include the k nearest other UAVs (within LiDAR range): relative position and velocity.
    /// Cooperative information, off (0) by default.
    pub neighbors: u32,
    /// Stack the last H frames, newest first (the paper's "historical trajectory data").
    pub history: u32,
    /// Add the `lidar_rate` segment: each ray's range rate, from the UAV's own last two scans
    /// (motion seen by the sensor, never other bodies' true velocities). Off by default.
    #[serde(skip_serializing_if = "std::ops::Not::not")]
    pub range_rate: bool,
    /// Also write each arena's global state (every UAV's and obstacle's true position and
    /// velocity, see [`crate::global_state`]) beside the observations, for a centralized
    /// critic. It never enters a UAV's observation. Off by default.
    #[serde(skip_serializing_if = "std::ops::Not::not")]
    pub global_state: bool,
}

impl Default for ScenarioConfig {
    fn default() -> Self {
        Self {
            name: "paper-crossing".into(),
            world: WorldConfig::default(),
            dt: 0.1,
            max_steps: 300,
            uav: UavConfig::default(),
            action: ActionMode::Planar,
            layout: LayoutConfig::Circle {
                radius: 8.0,
                jitter: 0.15,
                random_rotation: true,
            },
            obstacles: ObstaclesConfig::default(),
            lidar: LidarConfig::default(),
            collision: CollisionConfig::default(),
            goal_radius: 0.5,
            reward: RewardConfig::paper(),
            observation: ObservationConfig::default(),
            safety: SafetyConfig::default(),
            mapping: MappingConfig::default(),
        }
    }
}

impl Default for WorldConfig {
    fn default() -> Self {
        Self {
            size: [20.0, 20.0, 10.0],
        }
    }
}

impl Default for UavConfig {
    fn default() -> Self {
        Self {
            count: 4,
            radius: 0.3,
            speed: 2.0,
            max_accel: None,
            altitude: [2.5, 2.5],
        }
    }
}

impl Default for RandomObstacles {
    fn default() -> Self {
        Self {
            static_count: 4,
            moving_count: 0,
            kinds: vec![ShapeKind::Cylinder, ShapeKind::Box],
            size: [0.4, 1.0],
            height: [4.0, 8.0],
            speed: [0.5, 1.0],
            clearance: 1.0,
        }
    }
}

impl Default for LidarConfig {
    fn default() -> Self {
        Self {
            pattern: LidarPattern::Planar { rays: 64 },
            max_range: 10.0,
            noise_std: 0.0,
            dropout: 0.0,
            bias: 0.0,
            faults: LidarFaults::default(),
        }
    }
}

/// What a distance between a UAV and another body is measured to.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum DistanceTo {
    /// The body's surface: an obstacle's solid (0 inside it), another UAV's sphere of
    /// `uav.radius`.
    #[default]
    Surface,
    /// The body's centre (its pose): §III of the paper read literally, "the Euclidean distance
    /// [...] between the UAV pose and the obstacle pose".
    Centre,
}

impl DistanceTo {
    /// Whether this is the default (skipped when a config is serialized).
    pub fn is_surface(&self) -> bool {
        *self == Self::Surface
    }
}

impl Default for CollisionConfig {
    fn default() -> Self {
        Self {
            d_limit: 0.3,
            distance_to: DistanceTo::Surface,
            ends_episode: true,
        }
    }
}

impl Default for ObservationConfig {
    fn default() -> Self {
        Self {
            neighbors: 0,
            history: 1,
            range_rate: false,
            global_state: false,
        }
    }
}
