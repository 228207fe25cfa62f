//! The scenario configuration: one serde struct that can set everything an arena does.
//!
//! Every field has a default (the `paper-crossing` world), so a JSON or TOML override only names
//! what it changes. [`ScenarioConfig::validate`] checks every field and names the path of the
//! first bad one; an arena is only ever built from a validated config.
//!
//! World frame: right-handed, x east, y north, z up, metres. The arena box spans
//! `[0, X] × [0, Y] × [0, Z]`.

use serde::{Deserialize, Serialize};

use crate::error::ConfigError;
use crate::reward::RewardConfig;

/// Largest number of UAVs in one arena.
pub const MAX_UAVS: u32 = 256;
/// Largest number of LiDAR rays per UAV.
pub const MAX_RAYS: u32 = 4096;
/// Largest number of obstacles (fixed + random) per arena.
pub const MAX_OBSTACLES: u32 = 1024;
/// Largest observation history (stacked frames).
pub const MAX_HISTORY: u32 = 16;
/// Largest number of neighbours in the cooperative observation segment.
pub const MAX_NEIGHBORS: u32 = 16;
/// Largest world box side, metres.
pub const MAX_WORLD_SIZE: f64 = 10_000.0;
/// Largest distance of any other kind (coordinates, ranges, radii, noise), metres: ten world
/// boxes, so that every squared distance and sum stays far from overflow.
pub const MAX_LENGTH: f64 = 100_000.0;
/// Largest speed (UAVs, obstacles), m/s.
pub const MAX_SPEED: f64 = 1_000.0;
/// Largest acceleration bound, m/s².
pub const MAX_ACCEL: f64 = 100_000.0;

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
        }
    }
}

impl Default for CollisionConfig {
    fn default() -> Self {
        Self {
            d_limit: 0.3,
            ends_episode: true,
        }
    }
}

impl Default for ObservationConfig {
    fn default() -> Self {
        Self {
            neighbors: 0,
            history: 1,
        }
    }
}

/// Field checks with paths, accumulated in one place so every message has the same form.
struct Check;

impl Check {
    fn finite(path: &str, v: f64) -> Result<(), ConfigError> {
        if v.is_finite() {
            Ok(())
        } else {
            Err(ConfigError::new(path, format!("must be finite, got {v}")))
        }
    }
    fn positive(path: &str, v: f64) -> Result<(), ConfigError> {
        Self::finite(path, v)?;
        if v > 0.0 {
            Ok(())
        } else {
            Err(ConfigError::new(path, format!("must be > 0, got {v}")))
        }
    }
    fn non_negative(path: &str, v: f64) -> Result<(), ConfigError> {
        Self::finite(path, v)?;
        if v >= 0.0 {
            Ok(())
        } else {
            Err(ConfigError::new(path, format!("must be >= 0, got {v}")))
        }
    }
    /// Finite and `|v| <= max` (a physical bound, so that no valid config overflows).
    fn bounded(path: &str, v: f64, max: f64) -> Result<(), ConfigError> {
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
    fn range(path: &str, v: [f64; 2], min: f64) -> Result<(), ConfigError> {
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
    fn count(path: &str, v: u32, min: u32, max: u32) -> Result<(), ConfigError> {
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

impl ScenarioConfig {
    /// Checks every field; the error names the path of the first bad one.
    pub fn validate(&self) -> Result<(), ConfigError> {
        let [sx, sy, sz] = self.world.size;
        for (i, s) in [sx, sy, sz].into_iter().enumerate() {
            Check::positive(&format!("world.size[{i}]"), s)?;
            Check::bounded(&format!("world.size[{i}]"), s, MAX_WORLD_SIZE)?;
        }
        Check::positive("dt", self.dt)?;
        if self.dt > 10.0 {
            return Err(ConfigError::new(
                "dt",
                format!("must be <= 10 s, got {}", self.dt),
            ));
        }
        Check::count("max_steps", self.max_steps, 1, 1_000_000)?;

        let u = &self.uav;
        Check::count("uav.count", u.count, 1, MAX_UAVS)?;
        Check::positive("uav.radius", u.radius)?;
        Check::bounded("uav.radius", u.radius, MAX_LENGTH)?;
        Check::positive("uav.speed", u.speed)?;
        Check::bounded("uav.speed", u.speed, MAX_SPEED)?;
        if let Some(a) = u.max_accel {
            Check::positive("uav.max_accel", a)?;
            Check::bounded("uav.max_accel", a, MAX_ACCEL)?;
        }
        Check::range("uav.altitude", u.altitude, 0.0)?;
        let need = self.collision.d_limit.max(u.radius);
        if u.altitude[0] < need || u.altitude[1] > sz - need {
            return Err(ConfigError::new(
                "uav.altitude",
                format!(
                    "must lie in [{need}, {}] so UAVs start clear of floor and ceiling, got [{}, {}]",
                    sz - need,
                    u.altitude[0],
                    u.altitude[1]
                ),
            ));
        }

        Check::non_negative("collision.d_limit", self.collision.d_limit)?;
        Check::bounded("collision.d_limit", self.collision.d_limit, MAX_LENGTH)?;
        Check::positive("goal_radius", self.goal_radius)?;
        Check::bounded("goal_radius", self.goal_radius, MAX_LENGTH)?;
        self.validate_layout()?;
        self.validate_obstacles()?;
        self.validate_lidar()?;
        self.reward.validate()?;
        Check::count(
            "observation.neighbors",
            self.observation.neighbors,
            0,
            MAX_NEIGHBORS.min(u.count.saturating_sub(1)),
        )?;
        Check::count(
            "observation.history",
            self.observation.history,
            1,
            MAX_HISTORY,
        )?;
        Ok(())
    }

    /// Distance kept between UAV centres and walls at spawn: a UAV never starts in collision.
    pub(crate) fn spawn_wall_margin(&self) -> f64 {
        self.collision.d_limit.max(self.uav.radius) + 0.05
    }

    /// Smallest allowed centre-to-centre distance between two spawned UAVs.
    pub(crate) fn spawn_uav_spacing(&self) -> f64 {
        self.uav.radius + self.collision.d_limit + 0.1
    }

    fn validate_layout(&self) -> Result<(), ConfigError> {
        let [sx, sy, _] = self.world.size;
        let n = self.uav.count as f64;
        let wall = self.spawn_wall_margin();
        match self.layout {
            LayoutConfig::Circle {
                radius,
                jitter,
                random_rotation: _,
            } => {
                Check::positive("layout.radius", radius)?;
                Check::non_negative("layout.jitter", jitter)?;
                Check::bounded("layout.jitter", jitter, std::f64::consts::TAU)?;
                let fits = sx.min(sy) / 2.0 - wall;
                if radius > fits {
                    return Err(ConfigError::new(
                        "layout.radius",
                        format!(
                            "circle of radius {radius} m does not fit the box: must be <= {fits:.3}"
                        ),
                    ));
                }
                // Neighbouring starts are 2R sin(π/n) apart; jitter can bring them closer.
                let gap = if self.uav.count > 1 {
                    2.0 * radius * ((std::f64::consts::PI / n) - jitter).max(0.0).sin()
                } else {
                    f64::INFINITY
                };
                if gap < self.spawn_uav_spacing() {
                    return Err(ConfigError::new(
                        "uav.count",
                        format!(
                            "{} UAVs do not fit on a circle of radius {radius} m with jitter {jitter}: \
                             neighbours would start {gap:.3} m apart, need >= {:.3}",
                            self.uav.count,
                            self.spawn_uav_spacing()
                        ),
                    ));
                }
                if 2.0 * radius <= self.goal_radius {
                    return Err(ConfigError::new(
                        "layout.radius",
                        "targets would lie inside the goal radius of the start",
                    ));
                }
            }
            LayoutConfig::Random {
                margin,
                min_spacing,
                min_travel,
            } => {
                Check::non_negative("layout.margin", margin)?;
                Check::non_negative("layout.min_spacing", min_spacing)?;
                Check::non_negative("layout.min_travel", min_travel)?;
                let m = margin.max(wall);
                let (w, h) = (sx - 2.0 * m, sy - 2.0 * m);
                if w <= 0.0 || h <= 0.0 {
                    return Err(ConfigError::new(
                        "layout.margin",
                        format!("margin {m} m leaves no room in a {sx} × {sy} m box"),
                    ));
                }
                if min_travel >= (w * w + h * h).sqrt() {
                    return Err(ConfigError::new(
                        "layout.min_travel",
                        format!("{min_travel} m is longer than the usable box diagonal"),
                    ));
                }
                // Random sequential packing reliably reaches ~50% of the densest disc packing.
                let spacing = min_spacing.max(self.spawn_uav_spacing());
                let disc = std::f64::consts::PI * (spacing / 2.0).powi(2);
                if n * disc > 0.4 * w * h {
                    return Err(ConfigError::new(
                        "uav.count",
                        format!(
                            "{} UAVs spaced {spacing:.3} m apart do not fit the {w:.2} × {h:.2} m spawn area",
                            self.uav.count
                        ),
                    ));
                }
            }
        }
        Ok(())
    }

    fn validate_obstacles(&self) -> Result<(), ConfigError> {
        let o = &self.obstacles;
        let total =
            o.fixed.len() as u64 + o.random.static_count as u64 + o.random.moving_count as u64;
        if total > MAX_OBSTACLES as u64 {
            return Err(ConfigError::new(
                "obstacles",
                format!("{total} obstacles in all, at most {MAX_OBSTACLES} are allowed"),
            ));
        }
        for (i, spec) in o.fixed.iter().enumerate() {
            let p = format!("obstacles.fixed[{i}]");
            validate_shape(&format!("{p}.shape"), &spec.shape)?;
            for (k, c) in spec.center.iter().enumerate() {
                Check::bounded(&format!("{p}.center[{k}]"), *c, MAX_LENGTH)?;
            }
            match &spec.motion {
                MotionSpec::Static => {}
                MotionSpec::Patrol { waypoints, speed } => {
                    Check::positive(&format!("{p}.motion.speed"), *speed)?;
                    Check::bounded(&format!("{p}.motion.speed"), *speed, MAX_SPEED)?;
                    if waypoints.is_empty() || waypoints.len() > 64 {
                        return Err(ConfigError::new(
                            format!("{p}.motion.waypoints"),
                            format!("must hold 1 to 64 points, got {}", waypoints.len()),
                        ));
                    }
                    for (w, pt) in waypoints.iter().enumerate() {
                        for (k, c) in pt.iter().enumerate() {
                            Check::bounded(
                                &format!("{p}.motion.waypoints[{w}][{k}]"),
                                *c,
                                MAX_LENGTH,
                            )?;
                        }
                    }
                }
                MotionSpec::Bounce { velocity } => {
                    for (k, c) in velocity.iter().enumerate() {
                        Check::bounded(&format!("{p}.motion.velocity[{k}]"), *c, MAX_SPEED)?;
                    }
                }
            }
        }
        let r = &o.random;
        if (r.static_count + r.moving_count) > 0 && r.kinds.is_empty() {
            return Err(ConfigError::new(
                "obstacles.random.kinds",
                "must name at least one shape (box, cylinder, sphere) when obstacles are drawn",
            ));
        }
        Check::range("obstacles.random.size", r.size, 0.0)?;
        Check::positive("obstacles.random.size[0]", r.size[0])?;
        Check::range("obstacles.random.height", r.height, 0.0)?;
        Check::positive("obstacles.random.height[0]", r.height[0])?;
        Check::range("obstacles.random.speed", r.speed, 0.0)?;
        Check::bounded("obstacles.random.speed[1]", r.speed[1], MAX_SPEED)?;
        Check::bounded("obstacles.random.height[1]", r.height[1], MAX_LENGTH)?;
        Check::non_negative("obstacles.random.clearance", r.clearance)?;
        Check::bounded("obstacles.random.clearance", r.clearance, MAX_LENGTH)?;
        let [sx, sy, _] = self.world.size;
        if 2.0 * r.size[1] >= sx.min(sy) {
            return Err(ConfigError::new(
                "obstacles.random.size[1]",
                format!("obstacles of size {} m do not fit the box", r.size[1]),
            ));
        }
        Ok(())
    }

    fn validate_lidar(&self) -> Result<(), ConfigError> {
        let l = &self.lidar;
        match l.pattern {
            LidarPattern::Planar { rays } => Check::count("lidar.pattern.rays", rays, 1, MAX_RAYS)?,
            LidarPattern::Volumetric {
                rows,
                cols,
                vfov_deg,
            } => {
                Check::count("lidar.pattern.rows", rows, 1, 128)?;
                Check::count("lidar.pattern.cols", cols, 1, MAX_RAYS)?;
                Check::count("lidar.pattern", rows.saturating_mul(cols), 1, MAX_RAYS).map_err(
                    |_| {
                        ConfigError::new(
                            "lidar.pattern",
                            format!(
                                "rows × cols = {} rays, at most {MAX_RAYS}",
                                rows as u64 * cols as u64
                            ),
                        )
                    },
                )?;
                Check::range("lidar.pattern.vfov_deg", vfov_deg, -90.0)?;
                if vfov_deg[1] > 90.0 {
                    return Err(ConfigError::new(
                        "lidar.pattern.vfov_deg[1]",
                        format!("must be <= 90, got {}", vfov_deg[1]),
                    ));
                }
            }
        }
        Check::positive("lidar.max_range", l.max_range)?;
        Check::bounded("lidar.max_range", l.max_range, MAX_LENGTH)?;
        Check::non_negative("lidar.noise_std", l.noise_std)?;
        Check::bounded("lidar.noise_std", l.noise_std, MAX_LENGTH)?;
        Check::bounded("lidar.bias", l.bias, MAX_LENGTH)?;
        Check::finite("lidar.dropout", l.dropout)?;
        if !(0.0..=1.0).contains(&l.dropout) {
            return Err(ConfigError::new(
                "lidar.dropout",
                format!("must be a probability in [0, 1], got {}", l.dropout),
            ));
        }
        Ok(())
    }
}

fn validate_shape(path: &str, shape: &ShapeSpec) -> Result<(), ConfigError> {
    match *shape {
        ShapeSpec::Box { half_extents } => {
            for (k, h) in half_extents.iter().enumerate() {
                Check::positive(&format!("{path}.half_extents[{k}]"), *h)?;
                Check::bounded(&format!("{path}.half_extents[{k}]"), *h, MAX_LENGTH)?;
            }
        }
        ShapeSpec::Cylinder {
            radius,
            half_height,
        } => {
            Check::positive(&format!("{path}.radius"), radius)?;
            Check::bounded(&format!("{path}.radius"), radius, MAX_LENGTH)?;
            Check::positive(&format!("{path}.half_height"), half_height)?;
            Check::bounded(&format!("{path}.half_height"), half_height, MAX_LENGTH)?;
        }
        ShapeSpec::Sphere { radius } => {
            Check::positive(&format!("{path}.radius"), radius)?;
            Check::bounded(&format!("{path}.radius"), radius, MAX_LENGTH)?;
        }
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    fn err_path(c: &ScenarioConfig) -> String {
        c.validate().expect_err("config should be rejected").path
    }

    #[test]
    fn default_is_valid() {
        ScenarioConfig::default()
            .validate()
            .expect("default config is valid");
    }

    #[test]
    fn bad_fields_are_named() {
        let mut c = ScenarioConfig::default();
        c.uav.radius = -1.0;
        assert_eq!(err_path(&c), "uav.radius");

        let mut c = ScenarioConfig::default();
        c.lidar.pattern = LidarPattern::Planar { rays: 0 };
        assert_eq!(err_path(&c), "lidar.pattern.rays");

        let mut c = ScenarioConfig::default();
        c.uav.count = 40;
        assert_eq!(err_path(&c), "uav.count");

        let c = ScenarioConfig {
            dt: f64::NAN,
            ..ScenarioConfig::default()
        };
        assert_eq!(err_path(&c), "dt");

        let mut c = ScenarioConfig::default();
        c.lidar.dropout = 1.5;
        assert_eq!(err_path(&c), "lidar.dropout");

        let mut c = ScenarioConfig::default();
        c.obstacles.fixed.push(ObstacleSpec {
            shape: ShapeSpec::Sphere { radius: 0.0 },
            center: [1.0, 1.0, 1.0],
            motion: MotionSpec::Static,
        });
        assert_eq!(err_path(&c), "obstacles.fixed[0].shape.radius");

        let mut c = ScenarioConfig::default();
        c.uav.altitude = [0.1, 0.1];
        assert_eq!(err_path(&c), "uav.altitude");

        let c = ScenarioConfig {
            layout: LayoutConfig::Circle {
                radius: 30.0,
                jitter: 0.0,
                random_rotation: false,
            },
            ..ScenarioConfig::default()
        };
        assert_eq!(err_path(&c), "layout.radius");

        let mut c = ScenarioConfig::default();
        c.observation.history = 0;
        assert_eq!(err_path(&c), "observation.history");

        let mut c = ScenarioConfig::default();
        c.reward.proximity_radius = -2.0;
        assert_eq!(err_path(&c), "reward.proximity_radius");
    }

    #[test]
    fn messages_state_the_expected_range() {
        let c = ScenarioConfig {
            max_steps: 0,
            ..ScenarioConfig::default()
        };
        let e = c.validate().expect_err("zero max_steps");
        assert!(e.message.contains("[1, 1000000]"), "{}", e.message);
        assert!(e.to_string().contains("`max_steps`"));
    }
}
