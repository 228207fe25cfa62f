//! LiDAR: ray patterns, the planar fast path, the general 3-D path, and sensor imperfections.
//!
//! Ray order (the observation's `lidar` segment follows it):
//! - planar: ray `k` has azimuth `2πk/N`, counter-clockwise from +x, horizontal;
//! - volumetric: ray `row * cols + col` has azimuth `2π col / cols` and elevation
//!   `vfov[0] + (vfov[1] − vfov[0]) · row / (rows − 1)` (the mean for one row).
//!
//! Rays are world-frame (the UAVs carry no attitude). They start at the UAV centre and hit the
//! walls (floor and ceiling included), every obstacle, and every other UAV still in the world,
//! never the UAV itself. A ray that starts inside a solid reads 0.
//!
//! Two implementations agree to 1e-7 m on horizontal rays (tested), and both agree with an
//! independent sphere-tracing reference in `tests/lidar_reference.rs`:
//! - [`scan_planar`] (and [`scan_planar_table`], the arenas' entry point, bit-identical), for
//!   planar patterns: every solid is cut by the ray plane into discs and rectangles, each solid
//!   only tests the rays inside its angular shadow, and every root is computed in the
//!   cancellation-free form (grazing rays stay exact in f64). The culling is conservative and
//!   the per-ray arithmetic is the original's, so the ranges are bit-identical to a plain
//!   `atan2`/`asin` scan (unit-tested against one);
//! - [`Scene::cast`], for any ray: parry3d ray casts, with a parry BVH over the static
//!   obstacles.

use parry3d_f64::bounding_volume::Aabb;
use parry3d_f64::partitioning::Bvh;
use parry3d_f64::query::{Ray, RayCast};
use rand::RngExt;
use rand_chacha::ChaCha8Rng;
use rand_distr::StandardNormal;

use crate::config::{LidarConfig, LidarPattern};
use crate::geometry::{Section, Shape, Vec3, circle_entry, ray_rect_inv, ray_walls};
use crate::obstacle::Obstacle;

/// The unit directions of a pattern, precomputed once per arena.
#[derive(Debug, Clone)]
pub struct RayPattern {
    /// Unit directions, in ray order.
    pub dirs: Vec<Vec3>,
    /// Whether every ray is horizontal and evenly spread over 360° (the fast path applies).
    pub planar: bool,
    /// The fast path's per-ray constants (empty unless `planar`).
    table: PlanarTable,
}

impl RayPattern {
    /// The directions of a configured pattern.
    pub fn new(pattern: &LidarPattern) -> Self {
        match *pattern {
            LidarPattern::Planar { rays } => {
                let dirs: Vec<Vec3> = (0..rays)
                    .map(|k| {
                        let a = std::f64::consts::TAU * k as f64 / rays as f64;
                        Vec3::new(a.cos(), a.sin(), 0.0)
                    })
                    .collect();
                Self {
                    table: PlanarTable::new(&dirs),
                    dirs,
                    planar: true,
                }
            }
            LidarPattern::Volumetric {
                rows,
                cols,
                vfov_deg,
            } => {
                let mut dirs = Vec::with_capacity(rows as usize * cols as usize);
                for row in 0..rows {
                    let t = if rows > 1 {
                        row as f64 / (rows - 1) as f64
                    } else {
                        0.5
                    };
                    let el = (vfov_deg[0] + (vfov_deg[1] - vfov_deg[0]) * t).to_radians();
                    for col in 0..cols {
                        let az = std::f64::consts::TAU * col as f64 / cols as f64;
                        dirs.push(Vec3::new(
                            el.cos() * az.cos(),
                            el.cos() * az.sin(),
                            el.sin(),
                        ));
                    }
                }
                Self {
                    dirs,
                    planar: false,
                    table: PlanarTable::default(),
                }
            }
        }
    }

    /// Number of rays.
    pub fn len(&self) -> usize {
        self.dirs.len()
    }

    /// The planar fast path's table (empty unless `planar`).
    pub fn table(&self) -> &PlanarTable {
        &self.table
    }

    /// Whether the pattern has no rays (never, for a validated config).
    pub fn is_empty(&self) -> bool {
        self.dirs.is_empty()
    }
}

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

/// What a ray can hit, borrowed from an arena for one scan.
pub struct Scene<'a> {
    /// Box size.
    pub size: Vec3,
    /// All obstacles.
    pub obstacles: &'a [Obstacle],
    /// BVH over the static obstacles; leaf data indexes `static_ids`.
    pub static_bvh: &'a Bvh,
    /// Obstacle index of each BVH leaf.
    pub static_ids: &'a [u32],
    /// Indices of the moving obstacles.
    pub moving_ids: &'a [u32],
    /// UAV centres.
    pub uavs: &'a [Vec3],
    /// Which UAVs are in the world.
    pub present: &'a [bool],
    /// UAV body radius.
    pub uav_radius: f64,
}

impl Scene<'_> {
    /// Distance along the unit direction `d` from `o` to the first solid, ignoring UAV `skip`,
    /// clipped to `max`. General path: parry3d ray casts and the static BVH.
    pub fn cast(&self, o: Vec3, d: Vec3, max: f64, skip: usize) -> f64 {
        let mut best = ray_walls(self.size, o, d).min(max);
        let ray = Ray::new(o, d);
        if !self.static_bvh.is_empty() {
            let hit = self.static_bvh.cast_ray(&ray, best, |leaf, best_so_far| {
                let ob = &self.obstacles[self.static_ids[leaf as usize] as usize];
                ob.shape.cast_ray(ob.center, o, d, best_so_far)
            });
            if let Some((_, t)) = hit {
                best = best.min(t);
            }
        }
        for &i in self.moving_ids {
            let ob = &self.obstacles[i as usize];
            // The bounding-box test first, as the BVH does for the static ones: parry casts
            // against cylinders iteratively (GJK), which costs far more than a slab test.
            let h = ob.shape.half_extents();
            if !Aabb::new(ob.center - h, ob.center + h).intersects_local_ray(&ray, best) {
                continue;
            }
            if let Some(t) = ob.shape.cast_ray(ob.center, o, d, best) {
                best = best.min(t);
            }
        }
        let ball = Shape::Sphere {
            radius: self.uav_radius,
        };
        for (j, (c, p)) in self.uavs.iter().zip(self.present).enumerate() {
            if j != skip
                && *p
                && let Some(t) = ball.cast_ray(*c, o, d, best)
            {
                best = best.min(t);
            }
        }
        best
    }

    /// Horizontal cross-sections at altitude `z` of every solid but UAV `skip`, into `out`
    /// (cleared first; no allocation once `out` has the capacity).
    pub fn sections(&self, z: f64, skip: usize, out: &mut Vec<Section>) {
        out.clear();
        for ob in self.obstacles {
            if let Some(s) = ob.shape.section(ob.center, z) {
                out.push(s);
            }
        }
        let ball = Shape::Sphere {
            radius: self.uav_radius,
        };
        for (j, (c, p)) in self.uavs.iter().zip(self.present).enumerate() {
            if j != skip
                && *p
                && let Some(s) = ball.section(*c, z)
            {
                out.push(s);
            }
        }
    }
}

/// Applies dropout, Gaussian noise and bias to true `ranges` in place, then clips to
/// `[0, max_range]`. Draws from `rng` in ray order: one uniform per ray when dropout is on, one
/// normal per ray when noise is on; with neither, it draws nothing.
pub fn apply_imperfections(cfg: &LidarConfig, rng: &mut ChaCha8Rng, ranges: &mut [f64]) {
    let max = cfg.max_range;
    let noisy = cfg.noise_std > 0.0;
    let drops = cfg.dropout > 0.0;
    if !noisy && !drops && cfg.bias == 0.0 {
        return;
    }
    for r in ranges.iter_mut() {
        if drops && rng.random::<f64>() < cfg.dropout {
            *r = max;
            continue;
        }
        let mut v = *r + cfg.bias;
        if noisy {
            let z: f64 = rng.sample(StandardNormal);
            v += cfg.noise_std * z;
        }
        *r = v.clamp(0.0, max);
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::obstacle::Motion;
    use rand::SeedableRng;

    fn scene_parts() -> (Vec<Obstacle>, Vec<Vec3>) {
        let obstacles = vec![
            Obstacle {
                shape: Shape::Cylinder {
                    radius: 1.0,
                    half_height: 5.0,
                },
                center: Vec3::new(15.0, 10.0, 5.0),
                motion: Motion::Static,
            },
            Obstacle {
                shape: Shape::Box {
                    half: Vec3::new(1.0, 2.0, 3.0),
                },
                center: Vec3::new(5.0, 5.0, 3.0),
                motion: Motion::Static,
            },
            Obstacle {
                shape: Shape::Sphere { radius: 1.5 },
                center: Vec3::new(10.0, 16.0, 3.0),
                motion: Motion::Bounce {
                    velocity: Vec3::new(1.0, 0.0, 0.0),
                },
            },
        ];
        let uavs = vec![Vec3::new(10.0, 10.0, 2.5), Vec3::new(12.0, 12.0, 2.5)];
        (obstacles, uavs)
    }

    #[test]
    fn planar_and_general_paths_agree() {
        let (obstacles, uavs) = scene_parts();
        let bvh = Bvh::from_leaves(
            parry3d_f64::partitioning::BvhBuildStrategy::Binned,
            &[
                parry3d_f64::bounding_volume::Aabb::new(
                    Vec3::new(14.0, 9.0, 0.0),
                    Vec3::new(16.0, 11.0, 10.0),
                ),
                parry3d_f64::bounding_volume::Aabb::new(
                    Vec3::new(4.0, 3.0, 0.0),
                    Vec3::new(6.0, 7.0, 6.0),
                ),
            ],
        );
        let present = [true, true];
        let scene = Scene {
            size: Vec3::new(20.0, 20.0, 10.0),
            obstacles: &obstacles,
            static_bvh: &bvh,
            static_ids: &[0, 1],
            moving_ids: &[2],
            uavs: &uavs,
            present: &present,
            uav_radius: 0.3,
        };
        let pattern = RayPattern::new(&LidarPattern::Planar { rays: 360 });
        let mut sections = Vec::new();
        scene.sections(uavs[0].z, 0, &mut sections);
        let mut fast = vec![0.0; 360];
        scan_planar(
            &pattern.dirs,
            scene.size,
            uavs[0],
            &sections,
            12.0,
            &mut fast,
        );
        for (k, d) in pattern.dirs.iter().enumerate() {
            let general = scene.cast(uavs[0], *d, 12.0, 0);
            assert!(
                (general - fast[k]).abs() < 1e-7,
                "ray {k}: {general} vs {}",
                fast[k]
            );
        }
        // The other UAV at 45° blocks ray 45 at 2√2 − 0.3 m.
        assert!((fast[45] - (8f64.sqrt() - 0.3)).abs() < 1e-9);
        // Ray 0 (+x) hits the cylinder at x = 14.
        assert!((fast[0] - 4.0).abs() < 1e-9);
    }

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

    #[test]
    fn volumetric_pattern_order() {
        let p = RayPattern::new(&LidarPattern::Volumetric {
            rows: 3,
            cols: 4,
            vfov_deg: [-30.0, 30.0],
        });
        assert_eq!(p.len(), 12);
        assert!((p.dirs[0].z - (-30f64).to_radians().sin()).abs() < 1e-12);
        assert!(p.dirs[4].z.abs() < 1e-12 && (p.dirs[4].x - 1.0).abs() < 1e-12);
        assert!((p.dirs[5].y - 1.0).abs() < 1e-12, "col 1 is +y");
        assert!((p.dirs[11].z - 30f64.to_radians().sin()).abs() < 1e-12);
    }

    #[test]
    fn imperfections_are_seeded_and_bounded() {
        let cfg = LidarConfig {
            noise_std: 0.5,
            dropout: 0.2,
            bias: 0.1,
            ..LidarConfig::default()
        };
        let truth: Vec<f64> = (0..1000).map(|k| (k % 100) as f64 * 0.1).collect();
        let run = |seed| {
            let mut rng = ChaCha8Rng::seed_from_u64(seed);
            let mut r = truth.clone();
            apply_imperfections(&cfg, &mut rng, &mut r);
            r
        };
        let (a, b, c) = (run(1), run(1), run(2));
        assert_eq!(a, b);
        assert_ne!(a, c);
        assert!(a.iter().all(|r| (0.0..=cfg.max_range).contains(r)));
        let dropped = a.iter().filter(|r| **r == cfg.max_range).count();
        assert!(
            (120..300).contains(&dropped),
            "{dropped} of 1000 at 20% dropout"
        );
        // Mean error of the kept rays ≈ bias (clipping at 0 skews a little upward).
        let kept: Vec<f64> = a
            .iter()
            .zip(&truth)
            .filter(|(m, t)| **m != cfg.max_range && **t > 2.0 && **t < 8.0)
            .map(|(m, t)| m - t)
            .collect();
        let mean = kept.iter().sum::<f64>() / kept.len() as f64;
        assert!((mean - 0.1).abs() < 0.1, "mean error {mean}");
    }
}
