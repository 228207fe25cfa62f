//! The detect-and-avoid geometry: time to collision of a velocity against what a UAV sensed,
//! and the search for the nearest safe velocity (a sampled velocity-obstacle method).
//!
//! Every sensed body is a *threat*: a point (a LiDAR hit, or a neighbour's centre) at a
//! relative position, moving at a known velocity (zero for hit points: a scan measures no
//! velocity), inflated by a radius. Flying at velocity `u`, the UAV is in conflict with a
//! threat when the relative motion `r − (u − v)·t` enters the radius; the time to collision
//! (TTC) is the first such `t ≥ 0`. A UAV already inside a radius is in conflict only while it
//! approaches the point (`r · (u − v) > 0`), so escaping is always allowed.
//!
//! A velocity is *safe* when its TTC against every threat is at least the horizon: it lies
//! outside every truncated velocity obstacle (Fiorini & Shiller 1998; the time-truncated form
//! of van den Berg et al., "Reciprocal n-body collision avoidance", ISRR 2009). Instead of
//! intersecting the cones exactly, [`decide`] samples candidate velocities around the command
//! — headings every [`HEADING_STEP_DEG`] at full and half cruise speed — and takes the safe
//! one nearest the command; with none safe, hovering if it is safe, else the candidate whose
//! collision is furthest away. Candidates are scored by the velocity the UAV actually reaches in one step
//! (the `max_accel` rate limit applied), so the shield never counts on an unreachable escape.

use crate::geometry::Vec3;

/// Angle between neighbouring candidate headings, degrees.
pub const HEADING_STEP_DEG: f64 = 15.0;

/// Candidate headings on each side of the command (so they cover the full circle).
const SIDE_HEADINGS: usize = (180.0 / HEADING_STEP_DEG) as usize;

/// Fractions of the cruise speed tried at each heading.
const SPEED_FRACTIONS: [f64; 2] = [1.0, 0.5];

/// Candidate elevations for spatial actions, degrees (planar actions use 0 only).
const ELEVATIONS_DEG: [f64; 3] = [0.0, 30.0, -30.0];

/// One sensed body.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Threat {
    /// Position relative to the UAV centre, metres, world frame.
    pub rel: Vec3,
    /// Its velocity, m/s, world frame (zero for LiDAR hits: a scan measures no velocity).
    pub vel: Vec3,
    /// Distance from the UAV centre to the point that counts as a conflict, metres.
    pub radius: f64,
}

/// Time (seconds) until relative position `rel` comes within `radius` when the UAV moves at
/// `w` relative to it; infinite when it never does. Zero when already inside and approaching;
/// infinite when inside and not approaching.
#[inline]
pub fn time_to_collision(rel: Vec3, w: Vec3, radius: f64) -> f64 {
    let b = rel.dot(w);
    if b <= 0.0 {
        return f64::INFINITY;
    }
    let c = rel.length_squared() - radius * radius;
    if c <= 0.0 {
        return 0.0;
    }
    let disc = b * b - w.length_squared() * c;
    if disc < 0.0 {
        return f64::INFINITY;
    }
    // The smaller root of |w|² t² − 2 b t + c = 0, in the cancellation-free form.
    c / (b + disc.sqrt())
}

/// The smallest TTC of velocity `u` against all `threats`; stops early below `stop`.
#[inline]
pub fn min_ttc(u: Vec3, threats: &[Threat], stop: f64) -> f64 {
    let mut best = f64::INFINITY;
    for th in threats {
        let t = time_to_collision(th.rel, u - th.vel, th.radius);
        if t < best {
            best = t;
            if best < stop {
                break;
            }
        }
    }
    best
}

/// What the DAA needs about the UAV and its limits.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct DaaLimits {
    /// Seconds a velocity must stay conflict-free to be safe.
    pub horizon: f64,
    /// Cruise speed, m/s (the largest commanded speed).
    pub speed: f64,
    /// Largest velocity change per step (m/s), when the acceleration is bounded.
    pub max_dv: Option<f64>,
    /// Cosine of the largest heading change from the command the shield may make.
    pub min_cos_deviation: f64,
    /// Whether candidates may climb or descend (spatial actions).
    pub spatial: bool,
}

/// The DAA's verdict on one command.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Decision {
    /// The velocity to command (m/s): the command itself when it is safe.
    pub velocity: Vec3,
    /// TTC of the command as it would fly (seconds; infinite when no conflict is predicted).
    pub command_ttc: f64,
    /// Whether `velocity` differs from the command.
    pub intervened: bool,
}

/// The velocity the UAV reaches in one step when commanded `u` from `v` (the rate limit).
#[inline]
pub fn reached(limits: &DaaLimits, v: Vec3, u: Vec3) -> Vec3 {
    let mut dv = u - v;
    if let Some(m) = limits.max_dv {
        let l = dv.length();
        if l > m {
            dv *= m / l;
        }
    }
    v + dv
}

/// Keeps the safe candidate nearest to the command, or else the one with the latest conflict.
struct Best {
    safe: Option<(f64, Vec3)>,
    fallback: (f64, f64, Vec3),
}

impl Best {
    fn offer(&mut self, limits: &DaaLimits, v: Vec3, cmd: Vec3, u: Vec3, threats: &[Threat]) {
        let cost = (u - cmd).length_squared();
        if self.safe.is_some_and(|(c, _)| cost >= c) {
            return;
        }
        let ttc = min_ttc(reached(limits, v, u), threats, limits.horizon);
        if ttc >= limits.horizon {
            self.safe = Some((cost, u));
        } else if ttc > self.fallback.0 || (ttc == self.fallback.0 && cost < self.fallback.1) {
            self.fallback = (ttc, cost, u);
        }
    }
}

/// Chooses the velocity to fly for command `cmd` (m/s) from current velocity `v` against
/// `threats`. Deterministic: candidates are tried in a fixed order (counter-clockwise before
/// clockwise at equal deviation), and the first of equal cost wins.
pub fn decide(limits: &DaaLimits, v: Vec3, cmd: Vec3, threats: &[Threat]) -> Decision {
    let command_ttc = min_ttc(reached(limits, v, cmd), threats, 0.0);
    if command_ttc >= limits.horizon {
        return Decision {
            velocity: cmd,
            command_ttc,
            intervened: false,
        };
    }
    let mut best = Best {
        safe: None,
        fallback: (command_ttc, 0.0, cmd),
    };
    let heading_of = |w: Vec3| (w.x * w.x + w.y * w.y > 1e-18).then(|| w.y.atan2(w.x));
    let (base, restricted) = match heading_of(cmd) {
        Some(h) => (h, true),
        None => (heading_of(v).unwrap_or(0.0), false),
    };
    let step = HEADING_STEP_DEG.to_radians();
    let elevations = if limits.spatial {
        &ELEVATIONS_DEG[..]
    } else {
        &ELEVATIONS_DEG[..1]
    };
    for frac in SPEED_FRACTIONS {
        let s = frac * limits.speed;
        for k in 0..=SIDE_HEADINGS {
            let dev = k as f64 * step;
            if restricted && dev.cos() < limits.min_cos_deviation - 1e-12 {
                break;
            }
            let sides: &[f64] = if k == 0 || k == SIDE_HEADINGS {
                &[1.0]
            } else {
                &[1.0, -1.0]
            };
            for side in sides {
                let h = base + side * dev;
                for el in elevations {
                    let el = el.to_radians();
                    let u = Vec3::new(el.cos() * h.cos(), el.cos() * h.sin(), el.sin()) * s;
                    best.offer(limits, v, cmd, u, threats);
                }
            }
        }
    }
    // Hovering is the last resort: when a moving candidate is safe, stopping would only
    // trade a conflict for a deadlock (two UAVs facing each other would both stop for good).
    if best.safe.is_none() {
        best.offer(limits, v, cmd, Vec3::ZERO, threats);
    }
    let velocity = best.safe.map_or(best.fallback.2, |(_, u)| u);
    Decision {
        velocity,
        command_ttc,
        intervened: velocity != cmd,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// TTC by marching time in small steps: the first t with |rel − w t| < radius.
    fn ttc_marching(rel: Vec3, w: Vec3, radius: f64) -> f64 {
        let dt = 1e-4;
        for k in 0..200_000 {
            let t = k as f64 * dt;
            if (rel - w * t).length() < radius {
                return t;
            }
        }
        f64::INFINITY
    }

    #[test]
    fn ttc_matches_time_marching() {
        let cases = [
            (Vec3::new(5.0, 0.0, 0.0), Vec3::new(2.0, 0.0, 0.0), 0.5),
            (Vec3::new(5.0, 0.4, 0.0), Vec3::new(2.0, 0.0, 0.0), 0.5),
            (Vec3::new(5.0, 0.6, 0.0), Vec3::new(2.0, 0.0, 0.0), 0.5),
            (Vec3::new(3.0, 3.0, 1.0), Vec3::new(1.0, 1.2, 0.3), 0.8),
            (Vec3::new(-3.0, 0.0, 0.0), Vec3::new(2.0, 0.0, 0.0), 0.5),
        ];
        for (rel, w, r) in cases {
            let want = ttc_marching(rel, w, r);
            let got = time_to_collision(rel, w, r);
            if want.is_infinite() {
                assert!(got.is_infinite(), "{rel:?} {w:?}: {got}");
            } else {
                assert!((got - want).abs() < 2e-4, "{rel:?} {w:?}: {got} vs {want}");
            }
        }
        // Inside: conflict only while approaching.
        let rel = Vec3::new(0.3, 0.0, 0.0);
        assert_eq!(time_to_collision(rel, Vec3::new(1.0, 0.0, 0.0), 0.5), 0.0);
        assert!(time_to_collision(rel, Vec3::new(-1.0, 0.0, 0.0), 0.5).is_infinite());
    }

    fn limits() -> DaaLimits {
        DaaLimits {
            horizon: 1.0,
            speed: 2.0,
            max_dv: None,
            min_cos_deviation: -1.0,
            spatial: false,
        }
    }

    #[test]
    fn a_safe_command_is_kept() {
        let threats = [Threat {
            rel: Vec3::new(0.0, 3.0, 0.0),
            vel: Vec3::ZERO,
            radius: 0.6,
        }];
        let cmd = Vec3::new(2.0, 0.0, 0.0);
        let d = decide(&limits(), Vec3::ZERO, cmd, &threats);
        assert!(!d.intervened);
        assert_eq!(d.velocity, cmd);
    }

    #[test]
    fn a_head_on_point_is_avoided_counter_clockwise_first() {
        let threats = [Threat {
            rel: Vec3::new(1.5, 0.0, 0.0),
            vel: Vec3::ZERO,
            radius: 0.6,
        }];
        let cmd = Vec3::new(2.0, 0.0, 0.0);
        let d = decide(&limits(), cmd, cmd, &threats);
        assert!(d.intervened);
        assert!((d.command_ttc - 0.45).abs() < 1e-12, "{}", d.command_ttc);
        assert!(min_ttc(d.velocity, &threats, 0.0) >= 1.0);
        assert!(
            d.velocity.y > 0.0,
            "counter-clockwise first: {:?}",
            d.velocity
        );
    }

    #[test]
    fn max_deviation_bounds_the_heading_change() {
        let threats = [Threat {
            rel: Vec3::new(1.0, 0.0, 0.0),
            vel: Vec3::ZERO,
            radius: 0.6,
        }];
        let cmd = Vec3::new(2.0, 0.0, 0.0);
        let l = DaaLimits {
            min_cos_deviation: 30f64.to_radians().cos(),
            ..limits()
        };
        let d = decide(&l, Vec3::ZERO, cmd, &threats);
        let u = d.velocity;
        assert!(
            u == Vec3::ZERO || u.normalize().dot(Vec3::X) >= 30f64.to_radians().cos() - 1e-9,
            "{u:?}"
        );
    }
}
