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
//!
//! The threats are held by columns ([`Threats`]): the points at rest, which are nearly all of
//! them, go through one branch-free pass in blocks of [`LANES`] that the compiler runs in vector
//! lanes, with the same arithmetic as [`time_to_collision`], so the verdicts are those of the
//! plain formula.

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

/// How many of the threats that rejected the latest candidates [`decide`] tries first.
const BLOCKERS: usize = 3;

/// Width of the point pass: [`Threats::nearest`] keeps one running minimum per lane over
/// blocks of this many points, so the compiler can run the block in vector lanes.
const LANES: usize = 4;

/// The threats of one check, by columns: the points at rest (scan hits, held points), whose
/// time to collision one branch-free pass computes for many at once, then the moving ones
/// (neighbours). Sized once ([`Threats::new`]); filling and clearing it allocates nothing.
///
/// The columns are as long as the room rounded up to [`LANES`], and every slot past the
/// points set holds a point that never conflicts (at the centre: `b = 0`), so the pass runs
/// over whole blocks.
#[derive(Debug, Clone, Default)]
pub struct Threats {
    /// Point positions relative to the UAV centre, metres, world frame.
    x: Vec<f64>,
    y: Vec<f64>,
    z: Vec<f64>,
    /// Per point: `|rel|² − radius²`, m² (negative: the UAV is inside the radius); 1 in a
    /// free slot.
    c: Vec<f64>,
    /// Points set.
    points: usize,
    moving: Vec<Threat>,
    /// Moving threats set.
    movers: usize,
}

impl Threats {
    /// Room for `points` points and `moving` moving threats.
    pub fn new(points: usize, moving: usize) -> Self {
        let pad = Threat {
            rel: Vec3::ZERO,
            vel: Vec3::ZERO,
            radius: 0.0,
        };
        let cols = points.div_ceil(LANES) * LANES;
        Self {
            x: vec![0.0; cols],
            y: vec![0.0; cols],
            z: vec![0.0; cols],
            c: vec![1.0; cols],
            points: 0,
            moving: vec![pad; moving],
            movers: 0,
        }
    }

    /// Heap bytes of [`Threats::new`], each buffer with the allocator's `overhead`.
    pub fn heap_bytes(points: usize, moving: usize, overhead: u64) -> u64 {
        let cols = points.div_ceil(LANES) * LANES;
        let column = cols as u64 * std::mem::size_of::<f64>() as u64 + overhead;
        4 * column + moving as u64 * std::mem::size_of::<Threat>() as u64 + overhead
    }

    /// Empties it (the slots used become free ones again).
    pub fn clear(&mut self) {
        let n = self.points;
        self.x[..n].fill(0.0);
        self.y[..n].fill(0.0);
        self.z[..n].fill(0.0);
        self.c[..n].fill(1.0);
        self.points = 0;
        self.movers = 0;
    }

    /// How many threats it holds.
    pub fn len(&self) -> usize {
        self.points + self.movers
    }

    /// Whether it holds none.
    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }

    /// Adds a point at rest at `rel` inflated by `radius` (beyond the room given to
    /// [`Threats::new`], dropped).
    #[inline]
    pub fn push_point(&mut self, rel: Vec3, radius: f64) {
        let k = self.points;
        if k >= self.x.len() {
            return;
        }
        self.x[k] = rel.x;
        self.y[k] = rel.y;
        self.z[k] = rel.z;
        self.c[k] = rel.length_squared() - radius * radius;
        self.points += 1;
    }

    /// Adds a threat moving at `th.vel` (beyond the room given, dropped).
    pub fn push_moving(&mut self, th: Threat) {
        if let Some(slot) = self.moving.get_mut(self.movers) {
            *slot = th;
            self.movers += 1;
        }
    }

    /// TTC of velocity `u` against threat `k` (the points in the order pushed, then the moving
    /// ones); infinite past the end.
    #[inline]
    fn ttc(&self, k: usize, u: Vec3) -> f64 {
        if k < self.points {
            point_ttc(
                self.x[k],
                self.y[k],
                self.z[k],
                self.c[k],
                u,
                u.length_squared(),
            )
        } else {
            self.moving[..self.movers]
                .get(k - self.points)
                .map_or(f64::INFINITY, |th| {
                    time_to_collision(th.rel, u - th.vel, th.radius)
                })
        }
    }

    /// The smallest TTC of velocity `u` against every threat, and the index of a threat that
    /// has it (`usize::MAX` when none conflicts).
    pub fn nearest(&self, u: Vec3) -> (f64, usize) {
        let ww = u.length_squared();
        let cols = self.points.div_ceil(LANES) * LANES;
        let (mut best, mut at) = ([f64::INFINITY; LANES], [usize::MAX; LANES]);
        let columns = self.x[..cols]
            .chunks_exact(LANES)
            .zip(self.y[..cols].chunks_exact(LANES))
            .zip(self.z[..cols].chunks_exact(LANES))
            .zip(self.c[..cols].chunks_exact(LANES));
        for (j, (((x, y), z), c)) in columns.enumerate() {
            for l in 0..LANES {
                let t = point_ttc(x[l], y[l], z[l], c[l], u, ww);
                let better = t < best[l];
                best[l] = if better { t } else { best[l] };
                at[l] = if better { j * LANES + l } else { at[l] };
            }
        }
        let (mut t, mut k) = (f64::INFINITY, usize::MAX);
        for l in 0..LANES {
            if best[l] < t {
                (t, k) = (best[l], at[l]);
            }
        }
        for (m, th) in self.moving[..self.movers].iter().enumerate() {
            let tm = time_to_collision(th.rel, u - th.vel, th.radius);
            if tm < t {
                (t, k) = (tm, self.points + m);
            }
        }
        (t, k)
    }

    /// The smallest TTC of velocity `u` against every threat.
    pub fn min_ttc(&self, u: Vec3) -> f64 {
        self.nearest(u).0
    }
}

/// [`time_to_collision`] of a point at rest at `(x, y, z)` with `c = |rel|² − radius²`, for
/// velocity `u` with `ww = |u|²`, the same arithmetic without branches: every lane computes
/// the root, and the cases choose.
#[inline(always)]
fn point_ttc(x: f64, y: f64, z: f64, c: f64, u: Vec3, ww: f64) -> f64 {
    let b = x * u.x + y * u.y + z * u.z;
    let disc = b * b - ww * c;
    let root = c / (b + disc.sqrt());
    let t = if c <= 0.0 { 0.0 } else { root };
    if b <= 0.0 || disc < 0.0 {
        f64::INFINITY
    } else {
        t
    }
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
/// furthest away (the command when none is further than its own). Hovering comes last because
/// two UAVs facing each other would otherwise both stop for good. Deterministic: a fixed
/// order, and the first of equals wins; the verdict does not depend on the threats' order.
pub fn decide(
    limits: &DaaLimits,
    candidates: &[Candidate],
    v: Vec3,
    cmd: Vec3,
    threats: &Threats,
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
    // A candidate is rejected by one threat it conflicts with; the ones that rejected the
    // last candidates (the command's nearest at first) are tried first: neighbouring
    // candidates tend to fail on the same threats, the sides alternating. Only a candidate
    // they let through gets the full pass.
    let mut blockers = [usize::MAX; BLOCKERS];
    blockers[0] = nearest;
    let mut next = 1;
    for c in candidates {
        let u = velocity(c);
        let w = reached(limits, v, u);
        if blockers.iter().any(|&k| threats.ttc(k, w) < limits.horizon) {
            continue;
        }
        let (t, k) = threats.nearest(w);
        if t >= limits.horizon {
            return verdict(u);
        }
        blockers[next] = k;
        next = (next + 1) % BLOCKERS;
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

    /// `threats` by columns: at rest as points, the others as moving, in their order.
    fn columns(threats: &[Threat]) -> Threats {
        let mut t = Threats::new(threats.len(), threats.len());
        for th in threats {
            if th.vel == Vec3::ZERO {
                t.push_point(th.rel, th.radius);
            } else {
                t.push_moving(*th);
            }
        }
        t
    }

    /// The smallest [`time_to_collision`] of `u` over `threats`, one at a time, and the first
    /// index that has it.
    fn scalar_min(u: Vec3, threats: &[Threat]) -> (f64, usize) {
        let mut best = (f64::INFINITY, usize::MAX);
        for (k, th) in threats.iter().enumerate() {
            let t = time_to_collision(th.rel, u - th.vel, th.radius);
            if t < best.0 {
                best = (t, k);
            }
        }
        best
    }

    #[test]
    fn the_column_pass_gives_the_plain_formula_bit_for_bit() {
        use rand::{RngExt, SeedableRng};
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(17);
        let mut any_finite = 0;
        // One set of columns refilled, the counts out of order: slots a longer fill used
        // must not count in a shorter one.
        let mut cols = Threats::new(40, 3);
        for n in (0..40).map(|k| k * 17 % 40) {
            // Points first, then movers: the order `columns` keeps, so indices compare.
            let mut threats: Vec<Threat> = (0..n)
                .map(|_| Threat {
                    rel: Vec3::new(
                        rng.random_range(-4.0..4.0),
                        rng.random_range(-4.0..4.0),
                        rng.random_range(-0.5..0.5),
                    ),
                    vel: Vec3::ZERO,
                    radius: rng.random_range(0.1..1.5),
                })
                .collect();
            for _ in 0..n % 3 {
                threats.push(Threat {
                    rel: Vec3::new(
                        rng.random_range(-4.0..4.0),
                        rng.random_range(-4.0..4.0),
                        0.0,
                    ),
                    vel: Vec3::new(
                        rng.random_range(-2.0..2.0),
                        rng.random_range(-2.0..2.0),
                        0.0,
                    ),
                    radius: 0.8,
                });
            }
            cols.clear();
            for th in &threats {
                if th.vel == Vec3::ZERO {
                    cols.push_point(th.rel, th.radius);
                } else {
                    cols.push_moving(*th);
                }
            }
            assert_eq!(cols.len(), threats.len());
            for _ in 0..50 {
                let u = Vec3::new(
                    rng.random_range(-2.0..2.0),
                    rng.random_range(-2.0..2.0),
                    rng.random_range(-0.3..0.3),
                );
                let (want, _) = scalar_min(u, &threats);
                let (got, k) = cols.nearest(u);
                assert_eq!(got.to_bits(), want.to_bits(), "{n} threats, u {u:?}");
                if want.is_finite() {
                    any_finite += 1;
                    let th = threats[k];
                    let tk = time_to_collision(th.rel, u - th.vel, th.radius);
                    assert_eq!(tk.to_bits(), want.to_bits(), "index {k} has the minimum");
                } else {
                    assert_eq!(k, usize::MAX);
                }
            }
        }
        assert!(
            any_finite > 200,
            "{any_finite}: the cases must conflict often"
        );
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
        );
        assert!(d.intervened);
        assert!((d.command_ttc - 0.45).abs() < 1e-12, "{}", d.command_ttc);
        assert!(scalar_min(d.velocity, &threats).0 >= 1.0);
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
        );
        let u = d.velocity;
        assert!(
            u == Vec3::ZERO || u.normalize().dot(Vec3::X) >= 30f64.to_radians().cos() - 1e-9,
            "{u:?}"
        );
    }
}
