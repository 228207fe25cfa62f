//! The detect-and-avoid search: the nearest safe velocity to a command, against the threats a
//! UAV sensed ([`super::threats`]: what a threat is, and its time to collision, TTC), by a
//! sampled velocity-obstacle method.
//!
//! A velocity is *safe* when its TTC against every threat is at least the horizon: it lies
//! outside every truncated velocity obstacle (Fiorini & Shiller 1998; the time-truncated form
//! of van den Berg et al., "Reciprocal n-body collision avoidance", ISRR 2009). Instead of
//! intersecting the cones exactly, [`decide`] tries sampled [`candidates`] around the command
//! — headings every [`HEADING_STEP_DEG`] at full and half cruise speed, nearest first — and
//! flies the first safe one; with none safe, hovering if it is safe, else the candidate whose
//! collision is furthest away. Candidates are scored by the velocity the UAV actually reaches in one step
//! (the `max_accel` rate limit applied), so the shield never counts on an unreachable escape.

use super::threats::{LANES, Threats, Velocities};
use crate::geometry::Vec3;

/// Angle between neighbouring candidate headings, degrees.
pub const HEADING_STEP_DEG: f64 = 15.0;

/// Candidate headings on each side of the command (so they cover the full circle).
const SIDE_HEADINGS: usize = (180.0 / HEADING_STEP_DEG) as usize;

/// Fractions of the cruise speed tried at each heading.
const SPEED_FRACTIONS: [f64; 2] = [1.0, 0.5];

/// Candidate elevations for spatial actions, degrees (planar actions use 0 only).
const ELEVATIONS_DEG: [f64; 3] = [0.0, 30.0, -30.0];

/// How many of the threats that rejected candidates in a check [`decide`] tries on the
/// candidates left (the latest ones).
const BLOCKERS: usize = 3;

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
/// furthest away (the command when none is further than its own). Hovering comes last because
/// two UAVs facing each other would otherwise both stop for good. Deterministic: a fixed
/// order, and the first of equals wins; the verdict depends neither on the threats' order nor
/// on `rejected_by`.
///
/// `rejected_by` (as long as `candidates`) holds per candidate the index of a threat that
/// rejected it on the UAV's last check (any value: a hint only, `u32::MAX` for none); it is
/// tried first and updated.
pub fn decide(
    limits: &DaaLimits,
    candidates: &[Candidate],
    v: Vec3,
    cmd: Vec3,
    threats: &Threats,
    rejected_by: &mut [u32],
) -> Decision {
    let (command_ttc, nearest) = threats.nearest(reached(limits, v, cmd));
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
    let velocity = |c: &Candidate| {
        let (x, y) = (
            hx * c.cos_dev - hy * c.sin_dev,
            hy * c.cos_dev + hx * c.sin_dev,
        );
        Vec3::new(x * c.cos_el, y * c.cos_el, c.sin_el) * (c.frac * limits.speed)
    };
    // A candidate is rejected by one threat it conflicts with. The candidates go by blocks:
    // first each against the threat that rejected it on the last check (which sees much the
    // same world, so the same index is likely the same or a neighbouring hit), a block at
    // once; then the ones left against the threats that rejected candidates in this check
    // (the command's nearest at first), each against the whole block. Only a candidate they
    // all let through gets the full pass, whose nearest threat joins them.
    let mut blockers = Blockers::default();
    blockers.push(nearest);
    let h = limits.horizon;
    for (block, memo) in candidates.chunks(LANES).zip(rejected_by.chunks_mut(LANES)) {
        let (mut u, mut w, mut last) = (
            [Vec3::ZERO; LANES],
            Velocities::default(),
            [usize::MAX; LANES],
        );
        for (l, c) in block.iter().enumerate() {
            u[l] = velocity(c);
            w.set(l, reached(limits, v, u[l]));
            last[l] = memo[l] as usize;
        }
        let mut open = (1u32 << block.len()) - 1;
        if last.iter().any(|&k| k < threats.len()) {
            open &= !threats.conflicts_each(&last, &w, h);
        }
        // Closes the open lanes `k` conflicts with (and `also`), noting `k` for them.
        let mut reject = |open: &mut u32, k: usize, also: u32| {
            let mut hit = (threats.conflicts(k, &w, h) | also) & *open;
            *open &= !hit;
            while hit != 0 {
                memo[hit.trailing_zeros() as usize] = k as u32;
                hit &= hit - 1;
            }
        };
        for &k in blockers.iter() {
            if open == 0 {
                break;
            }
            reject(&mut open, k, 0);
        }
        while open != 0 {
            let l = open.trailing_zeros() as usize;
            let (t, k) = threats.nearest(w.get(l));
            if t >= h {
                return verdict(u[l]);
            }
            reject(&mut open, k, 1 << l);
            blockers.push(k);
        }
    }
    if threats.min_ttc(reached(limits, v, Vec3::ZERO)) >= limits.horizon {
        return verdict(Vec3::ZERO);
    }
    // Nothing is safe (rare): every candidate's conflict, in full.
    let mut fallback = (command_ttc, cmd);
    for c in candidates {
        let u = velocity(c);
        let t = threats.min_ttc(reached(limits, v, u));
        if t > fallback.0 {
            fallback = (t, u);
        }
    }
    verdict(fallback.1)
}

/// The threats that rejected candidates in one check, as indices into its [`Threats`]: the
/// latest [`BLOCKERS`] of them.
#[derive(Debug, Default)]
struct Blockers {
    at: [usize; BLOCKERS],
    len: usize,
    next: usize,
}

impl Blockers {
    /// Adds `k` (unless held already), in place of the oldest when full.
    fn push(&mut self, k: usize) {
        if self.iter().any(|&b| b == k) {
            return;
        }
        self.at[self.next] = k;
        self.next = (self.next + 1) % BLOCKERS;
        self.len = (self.len + 1).min(BLOCKERS);
    }

    /// The ones held.
    fn iter(&self) -> impl Iterator<Item = &usize> {
        self.at[..self.len].iter()
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::safety::threats::{Threat, time_to_collision};

    /// `threats` by columns: at rest as points, the others as moving, in their order.
    fn columns(threats: &[Threat]) -> Threats {
        let mut t = Threats::new(threats.len(), threats.len(), 0.0);
        for th in threats {
            if th.vel == Vec3::ZERO {
                t.push_point(th.rel, th.radius);
            } else {
                t.push_moving(*th);
            }
        }
        t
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
            &columns(&threats),
            &mut [u32::MAX; 48],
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
        let d = decide(
            &limits(),
            &candidates(false, 180.0),
            cmd,
            cmd,
            &columns(&threats),
            &mut [u32::MAX; 48],
        );
        assert!(d.intervened);
        assert!((d.command_ttc - 0.45).abs() < 1e-12, "{}", d.command_ttc);
        let th = threats[0];
        assert!(time_to_collision(th.rel, d.velocity, th.radius) >= 1.0);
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
            &columns(&threats),
            &mut [u32::MAX; 48],
        );
        let u = d.velocity;
        assert!(
            u == Vec3::ZERO || u.normalize().dot(Vec3::X) >= 30f64.to_radians().cos() - 1e-9,
            "{u:?}"
        );
    }

    /// The verdict by brute force: every candidate in order against every threat alone.
    fn brute_force(
        limits: &DaaLimits,
        candidates: &[Candidate],
        v: Vec3,
        cmd: Vec3,
        threats: &[Threat],
        hit_speed: f64,
    ) -> Vec3 {
        let ttc = |u: Vec3| {
            let one = |th: &Threat| {
                let mut t = Threats::new(1, 1, hit_speed);
                if th.vel == Vec3::ZERO {
                    t.push_point(th.rel, th.radius);
                } else {
                    t.push_moving(*th);
                }
                t.min_ttc(u)
            };
            threats.iter().map(one).fold(f64::INFINITY, f64::min)
        };
        let first = ttc(reached(limits, v, cmd));
        if first >= limits.horizon {
            return cmd;
        }
        let (hx, hy) = {
            let l = (cmd.x * cmd.x + cmd.y * cmd.y).sqrt();
            if l > 1e-9 {
                (cmd.x / l, cmd.y / l)
            } else {
                (1.0, 0.0)
            }
        };
        let all: Vec<Vec3> = candidates
            .iter()
            .map(|c| {
                let x = hx * c.cos_dev - hy * c.sin_dev;
                let y = hy * c.cos_dev + hx * c.sin_dev;
                Vec3::new(x * c.cos_el, y * c.cos_el, c.sin_el) * (c.frac * limits.speed)
            })
            .collect();
        if let Some(u) = all
            .iter()
            .find(|u| ttc(reached(limits, v, **u)) >= limits.horizon)
        {
            return *u;
        }
        if ttc(reached(limits, v, Vec3::ZERO)) >= limits.horizon {
            return Vec3::ZERO;
        }
        let mut best = (first, cmd);
        for u in all {
            let t = ttc(reached(limits, v, u));
            if t > best.0 {
                best = (t, u);
            }
        }
        best.1
    }

    #[test]
    fn the_verdict_is_the_brute_force_one_whatever_the_memo_holds() {
        use rand::{RngExt, SeedableRng};
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(5);
        let mut searched = 0;
        for case in 0..300 {
            let spatial = case % 3 == 0;
            let hit_speed = if case % 2 == 0 { 0.0 } else { 0.6 };
            let limits = DaaLimits {
                horizon: 1.0,
                speed: 2.0,
                max_dv: (case % 4 == 1).then_some(0.4),
            };
            let table = candidates(spatial, if case % 5 == 0 { 60.0 } else { 180.0 });
            let mut t = Threats::new(24, 3, hit_speed);
            // A memo carried from check to check (as a UAV's is), and one of garbage.
            let mut carried = vec![u32::MAX; table.len()];
            for _ in 0..6 {
                let threats: Vec<Threat> = (0..rng.random_range(1..24))
                    .map(|k| Threat {
                        rel: Vec3::new(
                            rng.random_range(-3.0..3.0),
                            rng.random_range(-3.0..3.0),
                            if spatial {
                                rng.random_range(-1.0..1.0)
                            } else {
                                0.0
                            },
                        ),
                        vel: if k % 7 == 6 {
                            Vec3::new(
                                rng.random_range(-1.0..1.0),
                                rng.random_range(-1.0..1.0),
                                0.0,
                            )
                        } else {
                            Vec3::ZERO
                        },
                        radius: rng.random_range(0.3..0.9),
                    })
                    .collect();
                t.clear();
                for th in threats.iter().filter(|th| th.vel == Vec3::ZERO) {
                    t.push_point(th.rel, th.radius);
                }
                for th in threats.iter().filter(|th| th.vel != Vec3::ZERO) {
                    t.push_moving(*th);
                }
                let h = rng.random_range(0.0..std::f64::consts::TAU);
                let cmd = Vec3::new(h.cos(), h.sin(), 0.0) * 2.0;
                let v = Vec3::new(
                    rng.random_range(-2.0..2.0),
                    rng.random_range(-2.0..2.0),
                    0.0,
                );
                let want = brute_force(&limits, &table, v, cmd, &threats, hit_speed);
                let mut garbage: Vec<u32> =
                    (0..table.len()).map(|_| rng.random_range(0..30)).collect();
                for memo in [&mut vec![u32::MAX; table.len()], &mut garbage, &mut carried] {
                    let d = decide(&limits, &table, v, cmd, &t, memo);
                    assert_eq!(d.velocity, want, "case {case}");
                    assert_eq!(d.intervened, want != cmd);
                }
                searched += usize::from(want != cmd);
            }
        }
        assert!(searched > 300, "{searched}: most checks must search");
    }
}
