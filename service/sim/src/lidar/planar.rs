//! The planar fast path: every solid is cut by the ray plane into discs and rectangles, each
//! solid only tests the rays inside its angular shadow, and every root is computed in the
//! cancellation-free form (grazing rays stay exact in f64). The culling is conservative and
//! the per-ray arithmetic is the original's, so the ranges are bit-identical to a plain
//! `atan2`/`asin` scan (unit-tested against one).

use crate::geometry::{Section, Vec3, circle_entry, in_box, ray_rect_inv, ray_walls};

/// Planar scan from `o` against the walls and the horizontal `sections` of every other solid.
/// `dirs` must be a planar pattern (horizontal, azimuth `2πk/N`). Writes true ranges, clipped
/// to `max_range`, into `out`.
///
/// This is the entry point for hand-made scenes; arenas call [`scan_planar_table`] with their
/// pattern's [`PlanarTable`] and cached [`PlanarSolid`]s, which gives bit-identical ranges.
pub fn scan_planar(
    dirs: &[Vec3],
    size: Vec3,
    o: Vec3,
    sections: &[Section],
    max_range: f64,
    out: &mut [f64],
) {
    for (r, d) in out.iter_mut().zip(dirs) {
        *r = ray_walls(size, o, *d).min(max_range);
    }
    let n = dirs.len().min(out.len());
    for s in sections {
        add_solid(dirs, n, o, &PlanarSolid::new(*s), max_range, out);
    }
}

/// [`scan_planar`] for a pattern's precomputed `table` and prepared `solids`: the arenas' path.
pub fn scan_planar_table(
    table: &PlanarTable,
    size: Vec3,
    o: Vec3,
    solids: &[PlanarSolid],
    max_range: f64,
    out: &mut [f64],
) {
    table.walls(size, o, max_range, out);
    let n = table.len().min(out.len());
    for s in solids {
        add_solid(table, n, o, s, max_range, out);
    }
}

/// A cross-section prepared for the planar scan: the section and a disc that bounds it, for
/// the angular culling.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PlanarSolid {
    /// The cross-section.
    pub section: Section,
    /// Centre of the bounding disc (x, y).
    pub center: [f64; 2],
    /// Radius of the bounding disc.
    pub bound: f64,
}

impl PlanarSolid {
    /// Prepares `section`.
    #[inline]
    pub fn new(section: Section) -> Self {
        match section {
            Section::Circle { center, radius } => Self {
                section,
                center,
                bound: radius,
            },
            Section::Rect { min, max } => {
                let c = [(min[0] + max[0]) * 0.5, (min[1] + max[1]) * 0.5];
                let h = [max[0] - c[0], max[1] - c[1]];
                Self {
                    section,
                    center: c,
                    // A hair larger than the half diagonal: the bound must not round inward.
                    bound: (h[0] * h[0] + h[1] * h[1]).sqrt() * (1.0 + 1e-12),
                }
            }
        }
    }
}

/// Per-ray constants of a planar pattern, computed once per scenario: directions, their
/// reciprocals (slab tests and walls without a division per ray) and the azimuth step.
#[derive(Debug, Clone, Default)]
pub struct PlanarTable {
    dir: Vec<[f64; 2]>,
    /// `1 / d` per axis (slab tests).
    inv: Vec<[f64; 2]>,
    /// `1 / d` per axis, NaN where `d = 0` (walls).
    wall_inv: Vec<[f64; 2]>,
}

impl PlanarTable {
    /// The table of horizontal `dirs` (azimuth `2πk/N`).
    pub fn new(dirs: &[Vec3]) -> Self {
        Self {
            dir: dirs.iter().map(|d| [d.x, d.y]).collect(),
            inv: dirs.iter().map(|d| [1.0 / d.x, 1.0 / d.y]).collect(),
            wall_inv: dirs
                .iter()
                .map(|d| [d.x, d.y].map(|c| if c == 0.0 { f64::NAN } else { 1.0 / c }))
                .collect(),
        }
    }

    /// Number of rays.
    pub fn len(&self) -> usize {
        self.dir.len()
    }

    /// Whether the table has no rays.
    pub fn is_empty(&self) -> bool {
        self.dir.is_empty()
    }
}

/// Relative slack that makes a comparison of a product `num · (1/d)` against a range decide
/// the same as the correctly rounded quotient `num / d` would (the two differ by < 4 ulp).
const QUOTIENT_SLACK: f64 = 1e-14;

/// Relative slack of the distance tests of the culling: it only ever tests more rays.
const CULL_SLACK: f64 = 1e-9;

/// Upper bound of the error of [`fast_atan2`], radians (the unit test measures it).
const ATAN_ERROR: f64 = 1e-6;

/// What the planar scan needs from a ray pattern.
trait PlanarRays {
    fn dir(&self, k: usize) -> [f64; 2];
    fn inv(&self, k: usize) -> [f64; 2];
    /// `out[k] = ray_walls(size, o, dir k).min(max_range)`, bit for bit.
    fn walls(&self, size: Vec3, o: Vec3, max_range: f64, out: &mut [f64]);
}

impl PlanarRays for [Vec3] {
    #[inline]
    fn dir(&self, k: usize) -> [f64; 2] {
        [self[k].x, self[k].y]
    }
    #[inline]
    fn inv(&self, k: usize) -> [f64; 2] {
        [1.0 / self[k].x, 1.0 / self[k].y]
    }
    fn walls(&self, size: Vec3, o: Vec3, max_range: f64, out: &mut [f64]) {
        for (r, d) in out.iter_mut().zip(self) {
            *r = ray_walls(size, o, *d).min(max_range);
        }
    }
}

impl PlanarRays for PlanarTable {
    #[inline]
    fn dir(&self, k: usize) -> [f64; 2] {
        self.dir[k]
    }
    #[inline]
    fn inv(&self, k: usize) -> [f64; 2] {
        self.inv[k]
    }
    /// [`ray_walls`] for horizontal rays, dividing only where the wall may be nearer than
    /// `max_range`: `num · inv > max_range · (1 + slack)` proves the quotient is beyond it, and
    /// every quotient that may matter is computed exactly as `ray_walls` does. An axis the ray
    /// is parallel to has a NaN reciprocal, which fails the test, as `ray_walls` skips it.
    fn walls(&self, size: Vec3, o: Vec3, max_range: f64, out: &mut [f64]) {
        if !in_box(size, o) {
            // Seen from outside (rare: only when collisions do not end episodes).
            for (r, d) in out.iter_mut().zip(&self.dir) {
                *r = ray_walls(size, o, Vec3::new(d[0], d[1], 0.0)).min(max_range);
            }
            return;
        }
        let far = max_range * (1.0 + QUOTIENT_SLACK);
        let (ahead_x, behind_x) = (size.x - o.x, -o.x);
        let (ahead_y, behind_y) = (size.y - o.y, -o.y);
        for ((r, d), inv) in out.iter_mut().zip(&self.dir).zip(&self.wall_inv) {
            let nx = if d[0] > 0.0 { ahead_x } else { behind_x };
            let ny = if d[1] > 0.0 { ahead_y } else { behind_y };
            let mut t = f64::INFINITY;
            if nx * inv[0] <= far {
                t = t.min(nx / d[0]);
            }
            if ny * inv[1] <= far {
                t = t.min(ny / d[1]);
            }
            *r = t.max(0.0).min(max_range);
        }
    }
}

/// `atan2(y, x)` within [`ATAN_ERROR`], for `(x, y) ≠ 0`: octant reduction and an odd
/// polynomial for atan on [0, 1].
#[inline]
fn fast_atan2(y: f64, x: f64) -> f64 {
    let (ax, ay) = (x.abs(), y.abs());
    let (num, den) = if ay > ax { (ax, ay) } else { (ay, ax) };
    let t = num / den;
    let t2 = t * t;
    // Abramowitz & Stegun 4.4.49 (|error| ≤ 2e-8 on [0, 1]).
    let mut a = t
        * (0.999_999_332_9
            + t2 * (-0.333_298_560_5
                + t2 * (0.199_465_359_9
                    + t2 * (-0.139_085_335_1
                        + t2 * (0.096_420_044_1
                            + t2 * (-0.055_909_886_1
                                + t2 * (0.021_861_228_8 + t2 * -0.004_054_058_0)))))));
    if ay > ax {
        a = std::f64::consts::FRAC_PI_2 - a;
    }
    if x < 0.0 {
        a = std::f64::consts::PI - a;
    }
    if y < 0.0 { -a } else { a }
}

/// `x.floor()` as an integer, for |x| well inside i64 (no libm call on baseline x86-64).
#[inline]
fn floor_i(x: f64) -> i64 {
    let f = x as i64;
    if (f as f64) > x { f - 1 } else { f }
}

/// Lowers `out[k]` to the entry distance into `s` of every ray `k < n` that can reach it.
///
/// Only rays within the angular shadow `[φ − α, φ + α]` of the bounding disc can hit; the
/// interval is widened by the atan error and one ray on each side (the exact per-ray test
/// decides), and `α` is over-estimated by `tan α`. The distance tests are relaxed by
/// [`CULL_SLACK`], so the culling never skips a ray the exact test would accept.
#[inline]
fn add_solid<R: PlanarRays + ?Sized>(
    rays: &R,
    n: usize,
    o: Vec3,
    s: &PlanarSolid,
    max_range: f64,
    out: &mut [f64],
) {
    if n == 0 {
        return;
    }
    let o2 = [o.x, o.y];
    let rel = [s.center[0] - o2[0], s.center[1] - o2[1]];
    let d2 = rel[0] * rel[0] + rel[1] * rel[1];
    let b2 = s.bound * s.bound;
    let reach = max_range + s.bound;
    if d2 > reach * reach * (1.0 + CULL_SLACK) {
        return;
    }
    let (first, count) = if d2 <= b2 * (1.0 + CULL_SLACK) {
        (0, n)
    } else {
        let per_radian = n as f64 / std::f64::consts::TAU;
        let phi = fast_atan2(rel[1], rel[0]);
        let alpha = (s.bound / (d2 - b2).sqrt()).min(std::f64::consts::FRAC_PI_2) + ATAN_ERROR;
        let lo = floor_i((phi - alpha) * per_radian) - 1;
        let hi = floor_i((phi + alpha) * per_radian) + 2;
        let count = (hi - lo + 1).min(n as i64) as usize;
        (lo.rem_euclid(n as i64) as usize, count)
    };
    let mut k = first;
    match s.section {
        Section::Circle { center, radius } => {
            let rel = [center[0] - o2[0], center[1] - o2[1]];
            let c = rel[0] * rel[0] + rel[1] * rel[1] - radius * radius;
            for _ in 0..count {
                let t = if c <= 0.0 {
                    Some(0.0)
                } else {
                    circle_entry(rel, c, rays.dir(k))
                };
                if let Some(t) = t
                    && t < out[k]
                {
                    out[k] = t;
                }
                k += 1;
                if k == n {
                    k = 0;
                }
            }
        }
        Section::Rect { min, max } => {
            for _ in 0..count {
                if let Some(t) = ray_rect_inv(o2, rays.dir(k), rays.inv(k), min, max)
                    && t < out[k]
                {
                    out[k] = t;
                }
                k += 1;
                if k == n {
                    k = 0;
                }
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::config::LidarPattern;
    use crate::lidar::RayPattern;
    use rand::{RngExt, SeedableRng};
    use rand_chacha::ChaCha8Rng;

    /// The scan as first written (hypot, atan2 and asin culling, a division per wall and slab):
    /// the fast path must reproduce it bit for bit.
    fn scan_planar_original(
        dirs: &[Vec3],
        size: Vec3,
        o: Vec3,
        sections: &[Section],
        max_range: f64,
        out: &mut [f64],
    ) {
        use crate::geometry::{ray_circle, ray_rect};
        let n = dirs.len();
        for (r, d) in out.iter_mut().zip(dirs) {
            *r = ray_walls(size, o, *d).min(max_range);
        }
        let step = std::f64::consts::TAU / n as f64;
        let o2 = [o.x, o.y];
        for s in sections {
            let (center, bound) = match *s {
                Section::Circle { center, radius } => (center, radius),
                Section::Rect { min, max } => {
                    let c = [(min[0] + max[0]) * 0.5, (min[1] + max[1]) * 0.5];
                    (c, (max[0] - c[0]).hypot(max[1] - c[1]))
                }
            };
            let rel = [center[0] - o2[0], center[1] - o2[1]];
            let dist = rel[0].hypot(rel[1]);
            if dist - bound >= max_range {
                continue;
            }
            let hit = |k: usize, out: &mut [f64]| {
                let d = [dirs[k].x, dirs[k].y];
                let t = match *s {
                    Section::Circle { center, radius } => ray_circle(o2, d, center, radius),
                    Section::Rect { min, max } => ray_rect(o2, d, min, max),
                };
                if let Some(t) = t
                    && t < out[k]
                {
                    out[k] = t;
                }
            };
            if dist <= bound {
                (0..n).for_each(|k| hit(k, out));
                continue;
            }
            let phi = rel[1].atan2(rel[0]);
            let alpha = (bound / dist).asin();
            let lo = ((phi - alpha) / step).floor() as i64 - 1;
            let hi = ((phi + alpha) / step).ceil() as i64 + 1;
            if hi - lo + 1 >= n as i64 {
                (0..n).for_each(|k| hit(k, out));
            } else {
                for kk in lo..=hi {
                    hit(kk.rem_euclid(n as i64) as usize, out);
                }
            }
        }
    }

    #[test]
    fn fast_path_is_bit_identical_to_the_original_scan() {
        let mut rng = ChaCha8Rng::seed_from_u64(5);
        let size = Vec3::new(20.0, 20.0, 10.0);
        let mut checked = 0usize;
        for case in 0..3000 {
            let rays = [1, 2, 3, 7, 16, 64, 90, 360, 1024][case % 9];
            let pattern = RayPattern::new(&LidarPattern::Planar { rays });
            let sections: Vec<Section> = (0..rng.random_range(0..20))
                .map(|_| {
                    let c = [rng.random_range(-1.0..21.0), rng.random_range(-1.0..21.0)];
                    if rng.random_bool(0.5) {
                        Section::Circle {
                            center: c,
                            radius: rng.random_range(0.0..2.5),
                        }
                    } else {
                        let h = [rng.random_range(0.0..2.5), rng.random_range(0.0..2.5)];
                        Section::Rect {
                            min: [c[0] - h[0], c[1] - h[1]],
                            max: [c[0] + h[0], c[1] + h[1]],
                        }
                    }
                })
                .collect();
            let o = Vec3::new(
                rng.random_range(-0.5..20.5),
                rng.random_range(-0.5..20.5),
                2.5,
            );
            let max_range = rng.random_range(0.5..30.0);
            let solids: Vec<PlanarSolid> = sections.iter().map(|s| PlanarSolid::new(*s)).collect();
            let mut want = vec![0.0; rays as usize];
            let mut got = vec![0.0; rays as usize];
            let mut table_got = vec![0.0; rays as usize];
            scan_planar_original(&pattern.dirs, size, o, &sections, max_range, &mut want);
            scan_planar(&pattern.dirs, size, o, &sections, max_range, &mut got);
            scan_planar_table(pattern.table(), size, o, &solids, max_range, &mut table_got);
            for k in 0..rays as usize {
                assert_eq!(want[k].to_bits(), got[k].to_bits(), "case {case} ray {k}");
                assert_eq!(
                    want[k].to_bits(),
                    table_got[k].to_bits(),
                    "case {case} ray {k}"
                );
            }
            checked += rays as usize;
        }
        assert!(checked > 100_000);
    }

    #[test]
    fn fast_atan2_is_within_its_error_bound() {
        let mut worst = 0.0f64;
        for i in 0..200_000 {
            let a = std::f64::consts::TAU * i as f64 / 200_000.0 - std::f64::consts::PI;
            for r in [1e-3, 1.0, 37.0] {
                let (y, x) = (r * a.sin(), r * a.cos());
                let err = (fast_atan2(y, x) - y.atan2(x)).abs();
                // ±π is one angle.
                worst = worst.max(err.min((err - std::f64::consts::TAU).abs()));
            }
        }
        assert!(worst * 10.0 < ATAN_ERROR, "worst error {worst:e}");
    }
}
