//! What a UAV sensed, as the detect-and-avoid sees it: *threats*, and the time to collision
//! (TTC) of a velocity against them.
//!
//! Every sensed body is a point (a LiDAR hit, or a neighbour's centre) at a relative position,
//! moving at a known velocity (zero for hit points: a scan measures no velocity), inflated by a
//! radius. Flying at velocity `u`, the UAV is in conflict with a threat when the relative
//! motion `r − (u − v)·t` enters the radius; the TTC is the first such `t ≥ 0`. A UAV already
//! inside a radius is in conflict only while it approaches the point (`r · (u − v) > 0`), so
//! escaping is always allowed.
//!
//! A hit point's radius may also grow with time, `R + s·t`, for a body of unknown velocity
//! that can close in at up to `s` m/s (`safety.hit_speed`): then the conflict is
//! `|r − u t| < R + s t`, the quadratic `(|u|² − s²) t² − 2 (r·u + R s) t + |r|² − R² = 0`,
//! the same formula with `|u|² − s²` for `|u|²` and `r·u + R s` for `r·u`. A velocity slower
//! than `s` cannot outrun it: such a point conflicts at some time whatever the direction, and
//! from inside its radius at once.
//!
//! The threats of one check are held by columns ([`Threats`]): the points at rest, which are
//! nearly all of them, go through one branch-free pass in blocks of [`LANES`] that the compiler
//! runs in vector lanes, with the same arithmetic as [`time_to_collision`], so the verdicts are
//! those of the plain formula.

use crate::geometry::Vec3;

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

/// Width of the point pass: [`Threats::nearest`] keeps one running minimum per lane over
/// blocks of this many points, so the compiler can run the block in vector lanes.
pub(crate) const LANES: usize = 4;

/// The threats of one check, by columns: the points at rest (scan hits, held points), whose
/// time to collision one branch-free pass computes for many at once, then the moving ones
/// (neighbours). Sized once ([`Threats::new`]); filling and clearing it allocates nothing.
///
/// The columns are as long as the room rounded up to [`LANES`], and every slot past the
/// points set is a point that never conflicts, so the pass runs over whole blocks: `c = +∞`
/// alone makes it so whatever the slot's other columns hold (see [`point_ttc`]), so clearing
/// resets only `c`.
#[derive(Debug, Clone, Default)]
pub struct Threats {
    /// Point positions relative to the UAV centre, metres, world frame.
    x: Vec<f64>,
    y: Vec<f64>,
    z: Vec<f64>,
    /// Per point: `|rel|² − radius²`, m² (negative: the UAV is inside the radius); +∞ in a
    /// free slot.
    c: Vec<f64>,
    /// Per point: `radius · hit_speed`, m²/s.
    g: Vec<f64>,
    /// How fast a point's radius grows, m/s.
    hit_speed: f64,
    /// Points set.
    points: usize,
    moving: Vec<Threat>,
    /// Moving threats set.
    movers: usize,
}

impl Threats {
    /// Room for `points` points and `moving` moving threats; each point's radius grows at
    /// `hit_speed` m/s (0: points at rest).
    pub fn new(points: usize, moving: usize, hit_speed: f64) -> Self {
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
            c: vec![f64::INFINITY; cols],
            g: vec![0.0; cols],
            hit_speed,
            points: 0,
            moving: vec![pad; moving],
            movers: 0,
        }
    }

    /// Heap bytes of [`Threats::new`], each buffer with the allocator's `overhead`.
    pub fn heap_bytes(points: usize, moving: usize, overhead: u64) -> u64 {
        let cols = points.div_ceil(LANES) * LANES;
        let column = cols as u64 * std::mem::size_of::<f64>() as u64 + overhead;
        5 * column + moving as u64 * std::mem::size_of::<Threat>() as u64 + overhead
    }

    /// Empties it (the slots used become free ones again: `c = +∞`).
    pub fn clear(&mut self) {
        self.c[..self.points].fill(f64::INFINITY);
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
        self.g[k] = radius * self.hit_speed;
        self.points += 1;
    }

    /// Adds a threat moving at `th.vel` (beyond the room given, dropped).
    pub fn push_moving(&mut self, th: Threat) {
        if let Some(slot) = self.moving.get_mut(self.movers) {
            *slot = th;
            self.movers += 1;
        }
    }

    /// Which velocities of block `w` conflict with threat `k` (an index as
    /// [`Threats::nearest`] gives; none past the end) before `horizon`: bit `l` for lane `l`,
    /// by [`Threats::nearest`]'s arithmetic, in one branch-free pass over the lanes.
    pub(crate) fn conflicts(&self, k: usize, w: &Velocities, horizon: f64) -> u32 {
        let mut mask = 0;
        if k < self.points {
            let (x, y, z, c, g) = (self.x[k], self.y[k], self.z[k], self.c[k], self.g[k]);
            for l in 0..LANES {
                mask |= u32::from(self.point_ttc_of(x, y, z, c, g, w.get(l)) < horizon) << l;
            }
        } else if let Some(th) = self.moving[..self.movers].get(k - self.points) {
            for l in 0..LANES {
                let t = time_to_collision(th.rel, w.get(l) - th.vel, th.radius);
                mask |= u32::from(t < horizon) << l;
            }
        }
        mask
    }

    /// [`Threats::conflicts`] with a threat per lane: lane `l` against threat `ks[l]`.
    pub(crate) fn conflicts_each(&self, ks: &[usize; LANES], w: &Velocities, horizon: f64) -> u32 {
        // Gathered by columns; a lane not on a point gets a free slot (`c = +∞`, never).
        let [mut x, mut y, mut z, mut g] = [[0.0; LANES]; 4];
        let mut c = [f64::INFINITY; LANES];
        for (l, &k) in ks.iter().enumerate() {
            if k < self.points {
                (x[l], y[l], z[l], c[l], g[l]) =
                    (self.x[k], self.y[k], self.z[k], self.c[k], self.g[k]);
            }
        }
        let mut mask = 0;
        for l in 0..LANES {
            let t = self.point_ttc_of(x[l], y[l], z[l], c[l], g[l], w.get(l));
            mask |= u32::from(t < horizon) << l;
        }
        for (l, &k) in ks.iter().enumerate() {
            if k >= self.points && k < self.len() {
                mask |= self.conflicts(k, w, horizon) & (1 << l);
            }
        }
        mask
    }

    /// [`point_ttc`] for velocity `u` at this hit speed (the growth terms left out at 0).
    #[inline(always)]
    fn point_ttc_of(&self, x: f64, y: f64, z: f64, c: f64, g: f64, u: Vec3) -> f64 {
        if self.hit_speed > 0.0 {
            let a = u.length_squared() - self.hit_speed * self.hit_speed;
            point_ttc::<true>(x, y, z, c, g, u, a)
        } else {
            point_ttc::<false>(x, y, z, c, g, u, u.length_squared())
        }
    }

    /// The smallest TTC of velocity `u` against every threat, and the index of a threat that
    /// has it (`usize::MAX` when none conflicts).
    pub fn nearest(&self, u: Vec3) -> (f64, usize) {
        if self.hit_speed > 0.0 {
            self.nearest_of::<true>(u)
        } else {
            self.nearest_of::<false>(u)
        }
    }

    /// [`Threats::nearest`] with growing radii (`GROW`) or points at rest (then the growth
    /// terms, which are zero, are not computed).
    fn nearest_of<const GROW: bool>(&self, u: Vec3) -> (f64, usize) {
        let a = u.length_squared() - self.hit_speed * self.hit_speed;
        let cols = self.points.div_ceil(LANES) * LANES;
        let (mut best, mut at) = ([f64::INFINITY; LANES], [usize::MAX; LANES]);
        let columns = self.x[..cols]
            .chunks_exact(LANES)
            .zip(self.y[..cols].chunks_exact(LANES))
            .zip(self.z[..cols].chunks_exact(LANES))
            .zip(self.c[..cols].chunks_exact(LANES))
            .zip(self.g[..cols].chunks_exact(LANES));
        for (j, ((((x, y), z), c), g)) in columns.enumerate() {
            for l in 0..LANES {
                let t = point_ttc::<GROW>(x[l], y[l], z[l], c[l], g[l], u, a);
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

/// A block of [`LANES`] velocities by columns, m/s ([`Threats::conflicts`]).
#[derive(Debug, Clone, Copy, Default)]
pub(crate) struct Velocities {
    x: [f64; LANES],
    y: [f64; LANES],
    z: [f64; LANES],
}

impl Velocities {
    /// Lane `l`'s velocity.
    #[inline]
    pub(crate) fn get(&self, l: usize) -> Vec3 {
        Vec3::new(self.x[l], self.y[l], self.z[l])
    }

    /// Sets lane `l` to `u`.
    #[inline]
    pub(crate) fn set(&mut self, l: usize, u: Vec3) {
        (self.x[l], self.y[l], self.z[l]) = (u.x, u.y, u.z);
    }
}

/// The TTC of a point at `(x, y, z)` with `c = |rel|² − radius²` (+∞: a free slot, never)
/// and `g = radius · s` whose radius grows at `s` m/s, for velocity `u` with `a = |u|² − s²`:
/// with `s = 0` [`time_to_collision`]'s arithmetic exactly (`b + 0` is `b`, and `a ≥ 0`),
/// without branches: every lane computes the root, and the cases choose.
///
/// With `a < 0` the UAV cannot outrun the growing radius: from inside it at once (`t = 0`),
/// from outside at the one positive root, which the same cancellation-free form gives
/// (`disc > b²`, so `b + √disc > 0`).
///
/// Without `GROW` (for `s = 0` only) the growth terms are left out, and with them the cases
/// that need `a < 0`: the same numbers. A free slot (`c = +∞`, any position) never conflicts
/// either way: with `GROW` by its own test; without, `disc = b² − |u|²·∞ = −∞` for a moving
/// UAV and `b = 0` for a hovering one.
#[inline(always)]
fn point_ttc<const GROW: bool>(x: f64, y: f64, z: f64, c: f64, g: f64, u: Vec3, a: f64) -> f64 {
    let b = x * u.x + y * u.y + z * u.z;
    let b = if GROW { b + g } else { b };
    let disc = b * b - a * c;
    let root = c / (b + disc.sqrt());
    let t = if c <= 0.0 { 0.0 } else { root };
    let never = if GROW {
        ((b <= 0.0) & (a >= 0.0)) | ((disc < 0.0) & (c > 0.0)) | (c == f64::INFINITY)
    } else {
        b <= 0.0 || disc < 0.0
    };
    if never { f64::INFINITY } else { t }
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

    #[test]
    fn a_growing_radius_matches_time_marching() {
        use rand::{RngExt, SeedableRng};
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(23);
        let (mut finite, mut slow, mut inside) = (0, 0, 0);
        for _ in 0..400 {
            let s = rng.random_range(0.2..2.0);
            let mut t = Threats::new(1, 0, s);
            let rel = Vec3::new(
                rng.random_range(-4.0..4.0),
                rng.random_range(-4.0..4.0),
                0.0,
            );
            let radius = rng.random_range(0.3..1.5);
            t.push_point(rel, radius);
            // Speeds on both sides of `s`: slower ones cannot outrun the growth.
            let speed = rng.random_range(0.0..3.0);
            let h = rng.random_range(0.0..std::f64::consts::TAU);
            let u = Vec3::new(h.cos(), h.sin(), 0.0) * speed;
            // The squared gap, negative inside the grown radius.
            let gap = |tt: f64| (rel - u * tt).length_squared() - (radius + s * tt).powi(2);
            let want = if gap(0.0) <= 0.0 {
                // Inside: in conflict at once when slower than the growth, or when the gap
                // shrinks at first; else escaping (and a faster UAV never comes back).
                if speed < s || gap(1e-7) < gap(0.0) {
                    0.0
                } else {
                    f64::INFINITY
                }
            } else {
                (0..40_000)
                    .map(|k| k as f64 * 1e-4)
                    .find(|&tt| gap(tt) < 0.0)
                    .unwrap_or(f64::INFINITY)
            };
            let got = t.min_ttc(u);
            // The block test judges by the same growing radius.
            let mut w = Velocities::default();
            w.set(1, u);
            for horizon in [0.5, 1.0, 2.0] {
                let mask = t.conflicts_each(&[usize::MAX, 0, 1, 0], &w, horizon);
                assert_eq!(t.conflicts(0, &w, horizon) & 0b1010, mask, "one threat");
                let hover = t.min_ttc(Vec3::ZERO) < horizon;
                let want = u32::from(hover) << 3 | u32::from(got < horizon) << 1;
                assert_eq!(mask, want, "{rel:?} r {radius} s {s} u {u:?} h {horizon}");
            }
            if want.is_infinite() {
                // Marching stops at 4 s: a later conflict is beyond every horizon used here.
                assert!(got > 3.99, "{rel:?} r {radius} s {s} u {u:?}: {got}");
                continue;
            }
            assert!(
                (got - want).abs() < 2e-4,
                "{rel:?} r {radius} s {s} u {u:?}: {got} vs {want}"
            );
            finite += 1;
            slow += usize::from(speed < s);
            inside += usize::from(rel.length() < radius);
        }
        assert!(
            finite > 150 && slow > 40 && inside > 10,
            "{finite} {slow} {inside}"
        );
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
        let mut cols = Threats::new(40, 3, 0.0);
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
                // A block of velocities, each lane against its own threat (some past the
                // end, some free slots): the plain formula's verdicts.
                let ks: [usize; LANES] = std::array::from_fn(|_| rng.random_range(0..n + 3));
                let mut w = Velocities::default();
                for l in 0..LANES {
                    w.set(l, u * (0.5 + l as f64 * 0.25));
                }
                let horizon = rng.random_range(0.1..3.0);
                let mask = cols.conflicts_each(&ks, &w, horizon);
                for (l, &k) in ks.iter().enumerate() {
                    let want = threats.get(k).is_some_and(|th| {
                        time_to_collision(th.rel, w.get(l) - th.vel, th.radius) < horizon
                    });
                    assert_eq!(mask >> l & 1 == 1, want, "lane {l}, threat {k} of {n}");
                }
            }
        }
        assert!(
            any_finite > 200,
            "{any_finite}: the cases must conflict often"
        );
    }
}
