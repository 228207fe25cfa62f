//! Solid shapes, point distances and horizontal cross-sections, all in f64.
//!
//! The distances here define collisions and proximity; the cross-sections feed the planar
//! LiDAR fast path. Tests check both against parry3d's independent point queries and against
//! brute-force sampling.

use parry3d_f64::math::{Pose, Vector};
use parry3d_f64::shape::{Ball, Cuboid, Cylinder};

use crate::config::ShapeSpec;

/// A 3-D vector in metres (glam's `DVec3`, as parry3d-f64 uses it).
pub type Vec3 = Vector;

/// An obstacle's solid, centred on its position. Boxes are axis-aligned, cylinders vertical.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Shape {
    /// Axis-aligned box with these half extents.
    Box {
        /// Half sizes along x, y, z.
        half: Vec3,
    },
    /// Vertical cylinder.
    Cylinder {
        /// Radius.
        radius: f64,
        /// Half height.
        half_height: f64,
    },
    /// Sphere.
    Sphere {
        /// Radius.
        radius: f64,
    },
}

/// A horizontal cross-section of a solid at some altitude.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Section {
    /// A disc.
    Circle {
        /// Centre (x, y).
        center: [f64; 2],
        /// Radius.
        radius: f64,
    },
    /// An axis-aligned rectangle.
    Rect {
        /// Lower corner (x, y).
        min: [f64; 2],
        /// Upper corner (x, y).
        max: [f64; 2],
    },
}

impl From<ShapeSpec> for Shape {
    fn from(s: ShapeSpec) -> Self {
        match s {
            ShapeSpec::Box { half_extents } => Shape::Box {
                half: Vec3::from_array(half_extents),
            },
            ShapeSpec::Cylinder {
                radius,
                half_height,
            } => Shape::Cylinder {
                radius,
                half_height,
            },
            ShapeSpec::Sphere { radius } => Shape::Sphere { radius },
        }
    }
}

impl From<Shape> for ShapeSpec {
    fn from(s: Shape) -> Self {
        match s {
            Shape::Box { half } => ShapeSpec::Box {
                half_extents: half.to_array(),
            },
            Shape::Cylinder {
                radius,
                half_height,
            } => ShapeSpec::Cylinder {
                radius,
                half_height,
            },
            Shape::Sphere { radius } => ShapeSpec::Sphere { radius },
        }
    }
}

impl Shape {
    /// Euclidean distance from `p` to the solid centred at `center` (0 inside).
    pub fn distance(&self, center: Vec3, p: Vec3) -> f64 {
        let d = p - center;
        match *self {
            Shape::Box { half } => (d.abs() - half).max(Vec3::ZERO).length(),
            Shape::Cylinder {
                radius,
                half_height,
            } => {
                let radial = (d.x.hypot(d.y) - radius).max(0.0);
                let vertical = (d.z.abs() - half_height).max(0.0);
                radial.hypot(vertical)
            }
            Shape::Sphere { radius } => (d.length() - radius).max(0.0),
        }
    }

    /// Half extents of the axis-aligned bounding box.
    pub fn half_extents(&self) -> Vec3 {
        match *self {
            Shape::Box { half } => half,
            Shape::Cylinder {
                radius,
                half_height,
            } => Vec3::new(radius, radius, half_height),
            Shape::Sphere { radius } => Vec3::splat(radius),
        }
    }

    /// The cross-section with the horizontal plane at altitude `z`, if the plane cuts the solid.
    pub fn section(&self, center: Vec3, z: f64) -> Option<Section> {
        let dz = z - center.z;
        match *self {
            Shape::Box { half } => (dz.abs() <= half.z).then_some(Section::Rect {
                min: [center.x - half.x, center.y - half.y],
                max: [center.x + half.x, center.y + half.y],
            }),
            Shape::Cylinder {
                radius,
                half_height,
            } => (dz.abs() <= half_height).then_some(Section::Circle {
                center: [center.x, center.y],
                radius,
            }),
            Shape::Sphere { radius } => {
                let r2 = radius * radius - dz * dz;
                (r2 >= 0.0).then(|| Section::Circle {
                    center: [center.x, center.y],
                    radius: r2.sqrt(),
                })
            }
        }
    }

    /// Casts a ray with parry3d against the solid centred at `center`: the distance along the
    /// unit direction `dir` to the first point of the solid (0 when `origin` is inside).
    pub fn cast_ray(&self, center: Vec3, origin: Vec3, dir: Vec3, max: f64) -> Option<f64> {
        use parry3d_f64::query::{Ray, RayCast};
        match *self {
            Shape::Box { half } => {
                let ray = Ray::new(origin - center, dir);
                Cuboid::new(half).cast_local_ray(&ray, max, true)
            }
            Shape::Cylinder {
                radius,
                half_height,
            } => {
                // parry's cylinders stand on the y axis; swapping y and z maps ours onto it
                // (a reflection, which a solid of revolution does not notice).
                let o = origin - center;
                let ray = Ray::new(Vec3::new(o.x, o.z, o.y), Vec3::new(dir.x, dir.z, dir.y));
                Cylinder::new(half_height, radius).cast_local_ray(&ray, max, true)
            }
            Shape::Sphere { radius } => {
                let ray = Ray::new(origin - center, dir);
                Ball::new(radius).cast_local_ray(&ray, max, true)
            }
        }
    }

    /// The parry pose that places this shape at `center`.
    pub fn pose(center: Vec3) -> Pose {
        Pose::from_translation(center)
    }
}

/// Signed distance from `p` to the nearest wall of the box `[0, size]`: negative outside.
pub fn wall_distance(size: Vec3, p: Vec3) -> f64 {
    let lo = p.min_element();
    let hi = (size - p).min_element();
    lo.min(hi)
}

/// Planar ray against a disc: the entry distance along the unit direction `d` (0 when the
/// origin is inside), or `None`. Uses the cancellation-free root form, so grazing rays stay
/// accurate in f64.
#[inline]
pub fn ray_circle(o: [f64; 2], d: [f64; 2], center: [f64; 2], radius: f64) -> Option<f64> {
    let rel = [center[0] - o[0], center[1] - o[1]];
    let c = rel[0] * rel[0] + rel[1] * rel[1] - radius * radius;
    if c <= 0.0 {
        return Some(0.0);
    }
    circle_entry(rel, c, d)
}

/// The root of [`ray_circle`] for an origin outside the disc: `rel` = centre − origin and
/// `c` = |rel|² − r² > 0, both independent of the ray, so a scan computes them once per disc.
#[inline]
pub fn circle_entry(rel: [f64; 2], c: f64, d: [f64; 2]) -> Option<f64> {
    let b = rel[0] * d[0] + rel[1] * d[1];
    if b <= 0.0 {
        return None;
    }
    let disc = b * b - c;
    if disc < 0.0 {
        return None;
    }
    Some(c / (b + disc.sqrt()))
}

/// Planar ray against an axis-aligned rectangle (slab test): entry distance or `None`.
#[inline]
pub fn ray_rect(o: [f64; 2], d: [f64; 2], min: [f64; 2], max: [f64; 2]) -> Option<f64> {
    ray_rect_inv(o, d, [1.0 / d[0], 1.0 / d[1]], min, max)
}

/// [`ray_rect`] with the reciprocals `inv = [1 / d.x, 1 / d.y]` precomputed (a ray pattern
/// computes them once); the result is bit-identical.
#[inline]
pub fn ray_rect_inv(
    o: [f64; 2],
    d: [f64; 2],
    inv: [f64; 2],
    min: [f64; 2],
    max: [f64; 2],
) -> Option<f64> {
    let mut t_near = 0.0_f64;
    let mut t_far = f64::INFINITY;
    for k in 0..2 {
        if d[k] == 0.0 {
            if o[k] < min[k] || o[k] > max[k] {
                return None;
            }
        } else {
            let (mut t0, mut t1) = ((min[k] - o[k]) * inv[k], (max[k] - o[k]) * inv[k]);
            if t0 > t1 {
                std::mem::swap(&mut t0, &mut t1);
            }
            t_near = t_near.max(t0);
            t_far = t_far.min(t1);
        }
    }
    (t_near <= t_far).then_some(t_near)
}

/// Distance along the unit direction `d` from `o` to the walls of the box `[0, size]`, which
/// are solid from both sides. From inside (or on) the box: to the wall the ray leaves through,
/// 0 when `o` is on a wall it is heading out of. From outside: to where the ray enters the box,
/// infinite when it misses it (nothing out there to see).
#[inline]
pub fn ray_walls(size: Vec3, o: Vec3, d: Vec3) -> f64 {
    if !in_box(size, o) {
        return ray_box_entry(size, o, d).unwrap_or(f64::INFINITY);
    }
    let mut t = f64::INFINITY;
    for k in 0..3 {
        if d[k] > 0.0 {
            t = t.min((size[k] - o[k]) / d[k]);
        } else if d[k] < 0.0 {
            t = t.min(-o[k] / d[k]);
        }
    }
    t.max(0.0)
}

/// Whether `p` is inside or on the box `[0, size]`.
#[inline]
pub fn in_box(size: Vec3, p: Vec3) -> bool {
    (0..3).all(|k| p[k] >= 0.0 && p[k] <= size[k])
}

/// Where the ray from `o` outside the box `[0, size]` along `d` enters it (slab method), if it
/// does.
fn ray_box_entry(size: Vec3, o: Vec3, d: Vec3) -> Option<f64> {
    let mut t_near = 0.0_f64;
    let mut t_far = f64::INFINITY;
    for k in 0..3 {
        if d[k] == 0.0 {
            if o[k] < 0.0 || o[k] > size[k] {
                return None;
            }
        } else {
            let (mut t0, mut t1) = (-o[k] / d[k], (size[k] - o[k]) / d[k]);
            if t0 > t1 {
                std::mem::swap(&mut t0, &mut t1);
            }
            t_near = t_near.max(t0);
            t_far = t_far.min(t1);
        }
    }
    (t_near <= t_far).then_some(t_near)
}

#[cfg(test)]
mod tests {
    use super::*;
    use parry3d_f64::query::PointQuery;
    use rand::{RngExt, SeedableRng};
    use rand_chacha::ChaCha8Rng;

    fn random_shape(rng: &mut ChaCha8Rng) -> Shape {
        match rng.random_range(0..3) {
            0 => Shape::Box {
                half: Vec3::new(
                    rng.random_range(0.1..2.0),
                    rng.random_range(0.1..2.0),
                    rng.random_range(0.1..2.0),
                ),
            },
            1 => Shape::Cylinder {
                radius: rng.random_range(0.1..2.0),
                half_height: rng.random_range(0.1..2.0),
            },
            _ => Shape::Sphere {
                radius: rng.random_range(0.1..2.0),
            },
        }
    }

    /// parry3d's point projection is an independent implementation of the same distance.
    fn parry_distance(shape: &Shape, center: Vec3, p: Vec3) -> f64 {
        let o = p - center;
        match *shape {
            Shape::Box { half } => Cuboid::new(half).distance_to_local_point(o, true),
            Shape::Cylinder {
                radius,
                half_height,
            } => Cylinder::new(half_height, radius)
                .distance_to_local_point(Vec3::new(o.x, o.z, o.y), true),
            Shape::Sphere { radius } => Ball::new(radius).distance_to_local_point(o, true),
        }
    }

    #[test]
    fn distances_match_parry_point_queries() {
        let mut rng = ChaCha8Rng::seed_from_u64(7);
        for _ in 0..20_000 {
            let shape = random_shape(&mut rng);
            let c = Vec3::new(
                rng.random_range(-3.0..3.0),
                rng.random_range(-3.0..3.0),
                rng.random_range(-3.0..3.0),
            );
            let p = Vec3::new(
                rng.random_range(-6.0..6.0),
                rng.random_range(-6.0..6.0),
                rng.random_range(-6.0..6.0),
            );
            let ours = shape.distance(c, p);
            let theirs = parry_distance(&shape, c, p);
            assert!(
                (ours - theirs).abs() < 1e-9,
                "{shape:?} {c} {p}: {ours} vs {theirs}"
            );
        }
    }

    #[test]
    fn distance_matches_surface_sampling() {
        // Brute force: the minimum over a dense sampling of the surface bounds the exact
        // distance from above, within the sampling resolution.
        let shape = Shape::Cylinder {
            radius: 1.0,
            half_height: 2.0,
        };
        let c = Vec3::new(0.0, 0.0, 0.0);
        let mut surface = Vec::new();
        for i in 0..720 {
            let a = i as f64 / 720.0 * std::f64::consts::TAU;
            for j in 0..=200 {
                let z = -2.0 + 4.0 * j as f64 / 200.0;
                surface.push(Vec3::new(a.cos(), a.sin(), z));
            }
            for j in 0..=50 {
                let r = j as f64 / 50.0;
                surface.push(Vec3::new(r * a.cos(), r * a.sin(), 2.0));
            }
        }
        for p in [
            Vec3::new(3.0, 0.5, 0.0),
            Vec3::new(2.0, 2.0, 3.0),
            Vec3::new(0.2, 0.1, 4.0),
        ] {
            let brute = surface
                .iter()
                .map(|s| (*s - p).length())
                .fold(f64::INFINITY, f64::min);
            let ours = shape.distance(c, p);
            assert!(
                ours <= brute + 1e-12 && brute - ours < 0.02,
                "{p}: {ours} vs {brute}"
            );
        }
    }

    #[test]
    fn wall_distance_is_negative_outside() {
        let size = Vec3::new(20.0, 20.0, 10.0);
        assert_eq!(wall_distance(size, Vec3::new(1.0, 5.0, 5.0)), 1.0);
        assert_eq!(wall_distance(size, Vec3::new(10.0, 10.0, 9.5)), 0.5);
        assert!(wall_distance(size, Vec3::new(-0.1, 5.0, 5.0)) < 0.0);
        assert!(wall_distance(size, Vec3::new(5.0, 20.5, 5.0)) < 0.0);
    }

    #[test]
    fn planar_primitives_match_parry_for_horizontal_rays() {
        let mut rng = ChaCha8Rng::seed_from_u64(11);
        for _ in 0..20_000 {
            let shape = random_shape(&mut rng);
            let c = Vec3::new(
                rng.random_range(-3.0..3.0),
                rng.random_range(-3.0..3.0),
                rng.random_range(-1.0..1.0),
            );
            let o = Vec3::new(
                rng.random_range(-6.0..6.0),
                rng.random_range(-6.0..6.0),
                rng.random_range(-1.5..1.5),
            );
            let a: f64 = rng.random_range(0.0..std::f64::consts::TAU);
            let d = Vec3::new(a.cos(), a.sin(), 0.0);
            let parry = shape.cast_ray(c, o, d, 100.0);
            let planar = shape.section(c, o.z).and_then(|s| match s {
                Section::Circle { center, radius } => {
                    ray_circle([o.x, o.y], [d.x, d.y], center, radius)
                }
                Section::Rect { min, max } => ray_rect([o.x, o.y], [d.x, d.y], min, max),
            });
            match (parry, planar) {
                (Some(a), Some(b)) => assert!((a - b).abs() < 1e-7, "{shape:?}: {a} vs {b}"),
                (None, None) => {}
                (a, b) => {
                    // Only a grazing ray may disagree; then both sides are within 1e-6 of it.
                    let dist = shape.distance(c, o + d * a.or(b).unwrap_or(0.0));
                    assert!(dist < 1e-6, "{shape:?} {c} {o} {d}: {a:?} vs {b:?}");
                }
            }
        }
    }

    #[test]
    fn ray_walls_hits_the_right_face() {
        let size = Vec3::new(20.0, 20.0, 10.0);
        let o = Vec3::new(5.0, 5.0, 2.0);
        assert!((ray_walls(size, o, Vec3::X) - 15.0).abs() < 1e-12);
        assert!((ray_walls(size, o, -Vec3::Y) - 5.0).abs() < 1e-12);
        assert!((ray_walls(size, o, -Vec3::Z) - 2.0).abs() < 1e-12);
        let diag = Vec3::new(1.0, 1.0, 0.0).normalize();
        assert!((ray_walls(size, o, diag) - 15.0 * 2f64.sqrt()).abs() < 1e-9);
    }

    /// Against marching along the ray in 1 mm steps: the first point on the other side of the
    /// box surface (leaving it from inside, entering it from outside), or none within 60 m.
    #[test]
    fn ray_walls_matches_marching_from_inside_and_outside() {
        let size = Vec3::new(20.0, 15.0, 10.0);
        let inside = |p: Vec3| (0..3).all(|k| p[k] >= 0.0 && p[k] <= size[k]);
        let mut rng = ChaCha8Rng::seed_from_u64(7);
        let (step, horizon) = (1e-3, 60.0);
        for case in 0..200 {
            let o = Vec3::new(
                rng.random_range(-5.0..25.0),
                rng.random_range(-5.0..20.0),
                rng.random_range(-3.0..13.0),
            );
            let d = Vec3::new(
                rng.random_range(-1.0..1.0),
                rng.random_range(-1.0..1.0),
                if case % 2 == 0 {
                    0.0
                } else {
                    rng.random_range(-1.0..1.0)
                },
            )
            .normalize();
            let start = inside(o);
            let marched = (1..)
                .map(|i| i as f64 * step)
                .take_while(|t| *t <= horizon)
                .find(|t| inside(o + d * *t) != start);
            let got = ray_walls(size, o, d);
            match marched {
                Some(t) => assert!(
                    (got - t).abs() <= step,
                    "{o:?} {d:?}: {got} vs marched {t} (from inside: {start})"
                ),
                None => assert!(got > horizon - step, "{o:?} {d:?}: {got}, marched nothing"),
            }
        }
    }
}
