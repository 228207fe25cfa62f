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
//! intersecting the cones exactly, [`decide`] tries sampled [`candidates`] around the command
//! — headings every [`HEADING_STEP_DEG`] at full and half cruise speed, nearest first — and
//! flies the first safe one; with none safe, hovering if it is safe, else the candidate whose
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

/// Whether velocity `u` keeps clear of every threat for `horizon` seconds, testing the
/// threat at `*blocker` first and leaving there the index of the one that failed it:
/// neighbouring candidates tend to fail on the same threat, so most are rejected by one test.
#[inline]
fn clear_for(u: Vec3, threats: &[Threat], horizon: f64, blocker: &mut usize) -> f64 {
    let ttc = |th: &Threat| time_to_collision(th.rel, u - th.vel, th.radius);
    if let Some(th) = threats.get(*blocker) {
        let t = ttc(th);
        if t < horizon {
            return t;
        }
    }
    let mut best = f64::INFINITY;
    for (k, th) in threats.iter().enumerate() {
        let t = ttc(th);
        if t < best {
            best = t;
            if best < horizon {
                *blocker = k;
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

/// One candidate velocity, relative to the command: a fraction of the cruise speed, a heading
/// change and (spatial actions) an elevation.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Candidate {
    frac: f64,
    cos_dev: f64,
    sin_dev: f64,
    cos_el: f64,
    sin_el: f64,
}

/// The candidates, nearest first: headings every [`HEADING_STEP_DEG`] within
/// `max_deviation_deg` of the command on either side, at each of [`SPEED_FRACTIONS`] of the
/// cruise speed (and each of [`ELEVATIONS_DEG`] when `spatial`), ordered by their distance to
/// a cruise-speed command along the commanded heading; at equal distance counter-clockwise
/// comes first. Built once per arena.
pub fn candidates(spatial: bool, max_deviation_deg: f64) -> Vec<Candidate> {
    let elevations = if spatial {
        &ELEVATIONS_DEG[..]
    } else {
        &ELEVATIONS_DEG[..1]
    };
    let mut out = Vec::new();
    for frac in SPEED_FRACTIONS {
        for k in 0..=SIDE_HEADINGS {
            let dev_deg = k as f64 * HEADING_STEP_DEG;
            if dev_deg > max_deviation_deg + 1e-9 {
                break;
            }
            let sides: &[f64] = if k == 0 || k == SIDE_HEADINGS {
                &[1.0]
            } else {
                &[1.0, -1.0]
            };
            for side in sides {
                let dev = (side * dev_deg).to_radians();
                for el in elevations {
                    let el = el.to_radians();
                    out.push(Candidate {
                        frac,
                        cos_dev: dev.cos(),
                        sin_dev: dev.sin(),
                        cos_el: el.cos(),
                        sin_el: el.sin(),
                    });
                }
            }
        }
    }
    // |u − cmd|² / speed² for a cruise-speed horizontal command; a stable sort keeps the
    // generation order (counter-clockwise first) among equals.
    let cost = |c: &Candidate| 1.0 + c.frac * c.frac - 2.0 * c.frac * c.cos_dev * c.cos_el;
    out.sort_by(|a, b| cost(a).total_cmp(&cost(b)));
    out
}

/// Chooses the velocity to fly for command `cmd` (m/s) from current velocity `v` against
/// `threats`: the command when it is safe, else the first safe of `candidates` (see
/// [`candidates`]), else hovering when that is safe, else the candidate whose conflict is
/// furthest away. Hovering comes last because two UAVs facing each other would otherwise both
/// stop for good. Deterministic: a fixed order, and the first of equals wins.
pub fn decide(
    limits: &DaaLimits,
    candidates: &[Candidate],
    v: Vec3,
    cmd: Vec3,
    threats: &[Threat],
) -> Decision {
    let command_ttc = min_ttc(reached(limits, v, cmd), threats, 0.0);
    let verdict = |velocity: Vec3| Decision {
        velocity,
        command_ttc,
        intervened: velocity != cmd,
    };
    if command_ttc >= limits.horizon {
        return verdict(cmd);
    }
    let unit = |w: Vec3| {
        let l = (w.x * w.x + w.y * w.y).sqrt();
        (l > 1e-9).then(|| (w.x / l, w.y / l))
    };
    let (hx, hy) = unit(cmd).or_else(|| unit(v)).unwrap_or((1.0, 0.0));
    let mut fallback = (command_ttc, cmd);
    let mut blocker = usize::MAX;
    for c in candidates {
        let (x, y) = (
            hx * c.cos_dev - hy * c.sin_dev,
            hy * c.cos_dev + hx * c.sin_dev,
        );
        let u = Vec3::new(x * c.cos_el, y * c.cos_el, c.sin_el) * (c.frac * limits.speed);
        let ttc = clear_for(reached(limits, v, u), threats, limits.horizon, &mut blocker);
        if ttc >= limits.horizon {
            return verdict(u);
        }
        if ttc > fallback.0 {
            fallback = (ttc, u);
        }
    }
    if min_ttc(reached(limits, v, Vec3::ZERO), threats, limits.horizon) >= limits.horizon {
        return verdict(Vec3::ZERO);
    }
    verdict(fallback.1)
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
        }
    }

    #[test]
    fn candidates_are_nearest_first_and_counter_clockwise_first() {
        let c = candidates(false, 180.0);
        assert_eq!(c.len(), 2 * 24);
        assert_eq!((c[0].frac, c[0].cos_dev), (1.0, 1.0));
        assert!(c[1].sin_dev > 0.0 && c[2].sin_dev < 0.0, "{:?}", &c[1..3]);
        assert_eq!(candidates(true, 180.0).len(), 3 * 2 * 24);
        assert_eq!(candidates(false, 30.0).len(), 2 * 5);
    }

    #[test]
    fn a_safe_command_is_kept() {
        let threats = [Threat {
            rel: Vec3::new(0.0, 3.0, 0.0),
            vel: Vec3::ZERO,
            radius: 0.6,
        }];
        let cmd = Vec3::new(2.0, 0.0, 0.0);
        let d = decide(
            &limits(),
            &candidates(false, 180.0),
            Vec3::ZERO,
            cmd,
            &threats,
        );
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
        let d = decide(&limits(), &candidates(false, 180.0), cmd, cmd, &threats);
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
        let d = decide(
            &limits(),
            &candidates(false, 30.0),
            Vec3::ZERO,
            cmd,
            &threats,
        );
        let u = d.velocity;
        assert!(
            u == Vec3::ZERO || u.normalize().dot(Vec3::X) >= 30f64.to_radians().cos() - 1e-9,
            "{u:?}"
        );
    }
}
