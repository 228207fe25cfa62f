//! Validation of a [`ScenarioConfig`]: every field is checked and the error names the path of
//! the first bad one, so an arena is only ever built from a config it can simulate.

use super::*;
use crate::error::ConfigError;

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
        self.safety.validate(self)?;
        self.mapping.validate(self)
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
        match self.layout {
            LayoutConfig::Circle { radius, jitter, .. } => {
                self.validate_circle_layout(radius, jitter)
            }
            LayoutConfig::Random {
                margin,
                min_spacing,
                min_travel,
            } => self.validate_random_layout(margin, min_spacing, min_travel),
            LayoutConfig::Fixed {
                ref starts,
                ref targets,
            } => self.validate_fixed_layout(starts, targets),
        }
    }

    /// Given starts and targets: one of each per UAV, inside the box clear of the walls, starts
    /// and targets spaced as spawned UAVs are, each target outside its start's goal radius.
    fn validate_fixed_layout(
        &self,
        starts: &[[f64; 3]],
        targets: &[[f64; 3]],
    ) -> Result<(), ConfigError> {
        let wall = self.spawn_wall_margin();
        let spacing = self.spawn_uav_spacing();
        for (name, points) in [("layout.starts", starts), ("layout.targets", targets)] {
            if points.len() != self.uav.count as usize {
                return Err(ConfigError::new(
                    name,
                    format!(
                        "needs one point per UAV: {} for uav.count {}",
                        points.len(),
                        self.uav.count
                    ),
                ));
            }
            for (i, p) in points.iter().enumerate() {
                for (k, c) in p.iter().enumerate() {
                    let path = format!("{name}[{i}][{k}]");
                    Check::finite(&path, *c)?;
                    let side = self.world.size[k];
                    if *c < wall || *c > side - wall {
                        return Err(ConfigError::new(
                            path,
                            format!(
                                "{c} m is not inside the box clear of the walls: must be in [{wall:.3}, {:.3}]",
                                side - wall
                            ),
                        ));
                    }
                }
                for (j, q) in points[..i].iter().enumerate() {
                    let d = distance(p, q);
                    if d < spacing {
                        return Err(ConfigError::new(
                            format!("{name}[{i}]"),
                            format!("{d:.3} m from {name}[{j}]: must be >= {spacing:.3}"),
                        ));
                    }
                }
            }
        }
        for (i, (s, t)) in starts.iter().zip(targets).enumerate() {
            let d = distance(s, t);
            if d < self.goal_radius {
                return Err(ConfigError::new(
                    format!("layout.targets[{i}]"),
                    format!(
                        "{d:.3} m from its start, within goal_radius {}",
                        self.goal_radius
                    ),
                ));
            }
        }
        Ok(())
    }

    /// Starts on a circle: it fits the box, neighbours keep their spacing, targets lie outside
    /// the goal radius of the start.
    fn validate_circle_layout(&self, radius: f64, jitter: f64) -> Result<(), ConfigError> {
        let [sx, sy, _] = self.world.size;
        let n = self.uav.count as f64;
        let wall = self.spawn_wall_margin();
        Check::positive("layout.radius", radius)?;
        Check::non_negative("layout.jitter", jitter)?;
        Check::bounded("layout.jitter", jitter, std::f64::consts::TAU)?;
        let fits = sx.min(sy) / 2.0 - wall;
        if radius > fits {
            return Err(ConfigError::new(
                "layout.radius",
                format!("circle of radius {radius} m does not fit the box: must be <= {fits:.3}"),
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
        Ok(())
    }

    /// Random starts and targets: the spawn area exists, the travel fits its diagonal, and the
    /// UAVs can be packed at their spacing.
    fn validate_random_layout(
        &self,
        margin: f64,
        min_spacing: f64,
        min_travel: f64,
    ) -> Result<(), ConfigError> {
        let [sx, sy, _] = self.world.size;
        let n = self.uav.count as f64;
        let wall = self.spawn_wall_margin();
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
        l.faults.validate()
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

/// Euclidean distance between two points.
fn distance(a: &[f64; 3], b: &[f64; 3]) -> f64 {
    a.iter()
        .zip(b)
        .map(|(x, y)| (x - y) * (x - y))
        .sum::<f64>()
        .sqrt()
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
