//! Obstacles at run time: a solid, its centre, and a kinematic motion.

use crate::config::{MotionSpec, ObstacleSpec};
use crate::geometry::{Shape, Vec3};

/// Largest number of patrol waypoints (validated in the config).
const MAX_WAYPOINTS: usize = 64;

/// How an obstacle moves, with its running state.
#[derive(Debug, Clone, PartialEq)]
pub enum Motion {
    /// Never moves.
    Static,
    /// Back and forth along a polyline at constant speed.
    Patrol {
        /// The polyline, starting at the obstacle's initial centre.
        points: Vec<Vec3>,
        /// Speed in m/s.
        speed: f64,
        /// Index of the point being headed for.
        next: usize,
        /// +1 forward along `points`, −1 backward.
        forward: bool,
    },
    /// Constant velocity, reflected at the walls.
    Bounce {
        /// Current velocity in m/s.
        velocity: Vec3,
    },
}

/// One obstacle of an arena.
#[derive(Debug, Clone, PartialEq)]
pub struct Obstacle {
    /// Its solid.
    pub shape: Shape,
    /// Centre in world coordinates.
    pub center: Vec3,
    /// Its motion.
    pub motion: Motion,
}

impl Obstacle {
    /// Builds the obstacle of a spec, at its initial state.
    pub fn from_spec(spec: &ObstacleSpec) -> Self {
        let center = Vec3::from_array(spec.center);
        let motion = match &spec.motion {
            MotionSpec::Static => Motion::Static,
            MotionSpec::Patrol { waypoints, speed } => {
                let mut points = Vec::with_capacity(waypoints.len().min(MAX_WAYPOINTS) + 1);
                points.push(center);
                points.extend(
                    waypoints
                        .iter()
                        .take(MAX_WAYPOINTS)
                        .map(|w| Vec3::from_array(*w)),
                );
                Motion::Patrol {
                    points,
                    speed: *speed,
                    next: 1,
                    forward: true,
                }
            }
            MotionSpec::Bounce { velocity } => Motion::Bounce {
                velocity: Vec3::from_array(*velocity),
            },
        };
        Self {
            shape: spec.shape.into(),
            center,
            motion,
        }
    }

    /// Becomes the obstacle of `spec` at its initial state, as [`Obstacle::from_spec`] builds
    /// it, reusing this one's patrol polyline buffer (resets allocate nothing in steady state).
    pub(crate) fn assign_spec(&mut self, spec: &ObstacleSpec) {
        let center = Vec3::from_array(spec.center);
        self.shape = spec.shape.into();
        self.center = center;
        match &spec.motion {
            MotionSpec::Patrol { waypoints, speed } => {
                let waypoints = waypoints
                    .iter()
                    .take(MAX_WAYPOINTS)
                    .map(|w| Vec3::from_array(*w));
                self.set_patrol(waypoints, *speed);
            }
            MotionSpec::Static => self.motion = Motion::Static,
            MotionSpec::Bounce { velocity } => {
                self.motion = Motion::Bounce {
                    velocity: Vec3::from_array(*velocity),
                }
            }
        }
    }

    /// Sets a patrol from the current centre through `waypoints` at `speed`, heading for the
    /// first waypoint; reuses the polyline buffer when the motion already is a patrol.
    pub(crate) fn set_patrol(
        &mut self,
        waypoints: impl ExactSizeIterator<Item = Vec3>,
        speed: f64,
    ) {
        let center = self.center;
        if let Motion::Patrol { points, .. } = &mut self.motion {
            points.clear();
        } else {
            self.motion = Motion::Patrol {
                points: Vec::with_capacity(waypoints.len() + 1),
                speed,
                next: 1,
                forward: true,
            };
        }
        if let Motion::Patrol {
            points,
            speed: s,
            next,
            forward,
        } = &mut self.motion
        {
            points.push(center);
            points.extend(waypoints);
            *s = speed;
            *next = 1;
            *forward = true;
        }
    }

    /// Whether it moves.
    pub fn is_moving(&self) -> bool {
        !matches!(self.motion, Motion::Static)
    }

    /// Current velocity in m/s.
    pub fn velocity(&self) -> Vec3 {
        match &self.motion {
            Motion::Static => Vec3::ZERO,
            Motion::Patrol {
                points,
                speed,
                next,
                ..
            } => {
                let to = points[*next] - self.center;
                let len = to.length();
                if len > 0.0 {
                    to * (*speed / len)
                } else {
                    Vec3::ZERO
                }
            }
            Motion::Bounce { velocity } => *velocity,
        }
    }

    /// Advances the motion by `dt` seconds inside the box `[0, size]`. No allocation.
    pub fn advance(&mut self, dt: f64, size: Vec3) {
        match &mut self.motion {
            Motion::Static => {}
            Motion::Patrol {
                points,
                speed,
                next,
                forward,
            } => {
                if points.len() < 2 {
                    return;
                }
                let mut budget = *speed * dt;
                // A bounded number of legs per step: a tiny polyline and a huge speed must not
                // loop for long.
                for _ in 0..(2 * points.len() + 2) {
                    let to = points[*next] - self.center;
                    let len = to.length();
                    if len > budget {
                        self.center += to * (budget / len);
                        return;
                    }
                    self.center = points[*next];
                    budget -= len;
                    let last = points.len() - 1;
                    if *forward && *next == last {
                        *forward = false;
                    } else if !*forward && *next == 0 {
                        *forward = true;
                    }
                    *next = if *forward { *next + 1 } else { *next - 1 };
                    if budget <= 0.0 {
                        return;
                    }
                }
            }
            Motion::Bounce { velocity } => {
                let half = self.shape.half_extents();
                let mut p = self.center + *velocity * dt;
                for k in 0..3 {
                    let (lo, hi) = (half[k], size[k] - half[k]);
                    if hi <= lo {
                        p[k] = size[k] / 2.0;
                        velocity[k] = 0.0;
                        continue;
                    }
                    // Fold the unfolded coordinate into [lo, hi] with a triangle wave: the
                    // previous centre was inside, so an odd fold means the velocity flipped.
                    let span = hi - lo;
                    let u = (p[k] - lo).rem_euclid(2.0 * span);
                    if u > span {
                        p[k] = lo + 2.0 * span - u;
                        velocity[k] = -velocity[k];
                    } else {
                        p[k] = lo + u;
                    }
                }
                self.center = p;
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::config::ShapeSpec;

    fn sphere(center: [f64; 3], motion: MotionSpec) -> Obstacle {
        Obstacle::from_spec(&ObstacleSpec {
            shape: ShapeSpec::Sphere { radius: 0.5 },
            center,
            motion,
        })
    }

    #[test]
    fn patrol_goes_back_and_forth_at_constant_speed() {
        let mut o = sphere(
            [2.0, 2.0, 2.0],
            MotionSpec::Patrol {
                waypoints: vec![[6.0, 2.0, 2.0]],
                speed: 1.0,
            },
        );
        let size = Vec3::new(20.0, 20.0, 10.0);
        for _ in 0..30 {
            o.advance(0.1, size);
        }
        assert!((o.center.x - 5.0).abs() < 1e-9, "{}", o.center);
        for _ in 0..20 {
            o.advance(0.1, size);
        }
        // 5 m total: 4 m out, 1 m back.
        assert!((o.center.x - 5.0).abs() < 1e-9, "{}", o.center);
        assert!(o.velocity().x < 0.0);
    }

    #[test]
    fn bounce_stays_inside_and_conserves_speed() {
        let size = Vec3::new(20.0, 20.0, 10.0);
        let mut o = sphere(
            [10.0, 10.0, 5.0],
            MotionSpec::Bounce {
                velocity: [3.0, -7.0, 0.5],
            },
        );
        let speed = o.velocity().length();
        for _ in 0..10_000 {
            o.advance(0.1, size);
            for k in 0..3 {
                assert!(o.center[k] >= 0.5 - 1e-9 && o.center[k] <= size[k] - 0.5 + 1e-9);
            }
            assert!((o.velocity().length() - speed).abs() < 1e-9);
        }
    }

    #[test]
    fn bounce_reflects_velocity_at_the_wall() {
        let size = Vec3::new(20.0, 20.0, 10.0);
        let mut o = sphere(
            [19.0, 10.0, 5.0],
            MotionSpec::Bounce {
                velocity: [10.0, 0.0, 0.0],
            },
        );
        o.advance(0.1, size);
        // Would reach 20.0; the wall at 19.5 reflects it back to 19.0.
        assert!((o.center.x - 19.0).abs() < 1e-9, "{}", o.center);
        assert!(o.velocity().x < 0.0);
    }
}
