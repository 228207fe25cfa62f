//! LiDAR against an independent reference: sphere tracing over exact signed distance functions,
//! written here from scratch (no code shared with the crate's ray casts), on random scenes.

use parry3d_f64::bounding_volume::Aabb;
use parry3d_f64::partitioning::{Bvh, BvhBuildStrategy};
use rand::{RngExt, SeedableRng};
use rand_chacha::ChaCha8Rng;
use uav_sim::config::LidarPattern;
use uav_sim::geometry::{Shape, Vec3};
use uav_sim::lidar::{RayPattern, Scene, scan_planar};
use uav_sim::obstacle::{Motion, Obstacle};

const SIZE: Vec3 = Vec3::new(20.0, 20.0, 10.0);
const MAX_RANGE: f64 = 12.0;

/// Exact signed distance to a solid (negative inside), in the textbook forms.
fn sdf(shape: &Shape, c: Vec3, p: Vec3) -> f64 {
    let d = p - c;
    match *shape {
        Shape::Box { half } => {
            let q = Vec3::new(d.x.abs() - half.x, d.y.abs() - half.y, d.z.abs() - half.z);
            let outside = Vec3::new(q.x.max(0.0), q.y.max(0.0), q.z.max(0.0)).length();
            outside + q.x.max(q.y).max(q.z).min(0.0)
        }
        Shape::Cylinder {
            radius,
            half_height,
        } => {
            let a = (d.x * d.x + d.y * d.y).sqrt() - radius;
            let b = d.z.abs() - half_height;
            let outside = (a.max(0.0).powi(2) + b.max(0.0).powi(2)).sqrt();
            outside + a.max(b).min(0.0)
        }
        Shape::Sphere { radius } => d.length() - radius,
    }
}

struct World {
    obstacles: Vec<Obstacle>,
    uavs: Vec<Vec3>,
    radius: f64,
}

impl World {
    fn random(rng: &mut ChaCha8Rng) -> Self {
        let mut obstacles = Vec::new();
        for i in 0..rng.random_range(8..24) {
            let shape = match rng.random_range(0..3) {
                0 => Shape::Box {
                    half: Vec3::new(
                        rng.random_range(0.2..2.0),
                        rng.random_range(0.2..2.0),
                        rng.random_range(0.5..5.0),
                    ),
                },
                1 => Shape::Cylinder {
                    radius: rng.random_range(0.2..1.5),
                    half_height: rng.random_range(0.5..5.0),
                },
                _ => Shape::Sphere {
                    radius: rng.random_range(0.2..2.0),
                },
            };
            let center = Vec3::new(
                rng.random_range(1.0..19.0),
                rng.random_range(1.0..19.0),
                rng.random_range(0.5..9.5),
            );
            let motion = if i % 4 == 3 {
                Motion::Bounce {
                    velocity: Vec3::new(1.0, 0.0, 0.0),
                }
            } else {
                Motion::Static
            };
            obstacles.push(Obstacle {
                shape,
                center,
                motion,
            });
        }
        let uavs = (0..rng.random_range(2..12))
            .map(|_| {
                Vec3::new(
                    rng.random_range(1.0..19.0),
                    rng.random_range(1.0..19.0),
                    rng.random_range(1.0..9.0),
                )
            })
            .collect();
        Self {
            obstacles,
            uavs,
            radius: 0.3,
        }
    }

    /// Signed distance to everything a ray from UAV `skip` can hit.
    fn field(&self, p: Vec3, skip: usize) -> f64 {
        let walls =
            p.x.min(p.y)
                .min(p.z)
                .min(SIZE.x - p.x)
                .min(SIZE.y - p.y)
                .min(SIZE.z - p.z);
        let mut d = walls;
        for ob in &self.obstacles {
            d = d.min(sdf(&ob.shape, ob.center, p));
        }
        for (j, u) in self.uavs.iter().enumerate() {
            if j != skip {
                d = d.min((p - *u).length() - self.radius);
            }
        }
        d
    }

    /// Sphere tracing: exact up to the stopping tolerance (1e-10 m).
    fn reference(&self, o: Vec3, dir: Vec3, skip: usize) -> f64 {
        if self.field(o, skip) <= 0.0 {
            return 0.0;
        }
        let mut t = 0.0;
        for _ in 0..10_000_000 {
            let d = self.field(o + dir * t, skip);
            if d < 1e-10 {
                return t.min(MAX_RANGE);
            }
            t += d;
            if t >= MAX_RANGE {
                return MAX_RANGE;
            }
        }
        t.min(MAX_RANGE)
    }

    fn origin_clear(&self, i: usize) -> bool {
        self.field(self.uavs[i], i) > 0.05
    }
}

fn with_scene<R>(w: &World, f: impl FnOnce(&Scene<'_>) -> R) -> R {
    let (mut leaves, mut static_ids, mut moving_ids) = (Vec::new(), Vec::new(), Vec::new());
    for (i, ob) in w.obstacles.iter().enumerate() {
        if ob.is_moving() {
            moving_ids.push(i as u32);
        } else {
            static_ids.push(i as u32);
            let h = ob.shape.half_extents();
            leaves.push(Aabb::new(ob.center - h, ob.center + h));
        }
    }
    let bvh = Bvh::from_leaves(BvhBuildStrategy::Binned, &leaves);
    let present = vec![true; w.uavs.len()];
    let scene = Scene {
        size: SIZE,
        obstacles: &w.obstacles,
        static_bvh: &bvh,
        static_ids: &static_ids,
        moving_ids: &moving_ids,
        uavs: &w.uavs,
        present: &present,
        uav_radius: w.radius,
    };
    f(&scene)
}

#[test]
fn planar_fast_path_matches_sphere_tracing_on_random_scenes() {
    let mut rng = ChaCha8Rng::seed_from_u64(2024);
    let pattern = RayPattern::new(&LidarPattern::Planar { rays: 64 });
    let (mut rays, mut worst, mut hits) = (0usize, 0.0f64, 0usize);
    let mut sections = Vec::new();
    let mut out = vec![0.0; 64];
    while rays < 12_000 {
        let w = World::random(&mut rng);
        for i in 0..w.uavs.len() {
            if !w.origin_clear(i) {
                continue;
            }
            with_scene(&w, |scene| {
                scene.sections(w.uavs[i].z, i, &mut sections);
                scan_planar(
                    &pattern.dirs,
                    SIZE,
                    w.uavs[i],
                    &sections,
                    MAX_RANGE,
                    &mut out,
                );
            });
            for (k, d) in pattern.dirs.iter().enumerate() {
                let r = w.reference(w.uavs[i], *d, i);
                let err = (r - out[k]).abs();
                worst = worst.max(err);
                assert!(
                    err <= 1e-4,
                    "ray {k} from {}: fast {} vs reference {r}",
                    w.uavs[i],
                    out[k]
                );
                rays += 1;
                hits += usize::from(
                    r + 1e-6 < uav_sim::geometry::ray_walls(SIZE, w.uavs[i], *d).min(MAX_RANGE),
                );
            }
        }
    }
    eprintln!("planar: {rays} rays ({hits} on obstacles or UAVs), worst error {worst:e} m");
    assert!(
        hits * 5 > rays,
        "the scenes must exercise obstacle hits, not only walls"
    );
}

#[test]
fn general_path_matches_sphere_tracing_on_random_rays() {
    let mut rng = ChaCha8Rng::seed_from_u64(99);
    let (mut rays, mut worst) = (0usize, 0.0f64);
    while rays < 12_000 {
        let w = World::random(&mut rng);
        for i in 0..w.uavs.len() {
            if !w.origin_clear(i) {
                continue;
            }
            for _ in 0..50 {
                let d = Vec3::new(
                    rng.random_range(-1.0..1.0),
                    rng.random_range(-1.0..1.0),
                    rng.random_range(-1.0..1.0),
                );
                if d.length() < 1e-3 {
                    continue;
                }
                let d = d.normalize();
                let ours = with_scene(&w, |scene| scene.cast(w.uavs[i], d, MAX_RANGE, i));
                let r = w.reference(w.uavs[i], d, i);
                let err = (r - ours).abs();
                worst = worst.max(err);
                assert!(
                    err <= 1e-4,
                    "from {} along {d}: general {ours} vs reference {r}",
                    w.uavs[i]
                );
                rays += 1;
            }
        }
    }
    eprintln!("general: {rays} rays, worst error {worst:e} m");
}

#[test]
fn rays_never_hit_their_own_uav_and_start_inside_solids_at_zero() {
    let w = World {
        obstacles: vec![Obstacle {
            shape: Shape::Sphere { radius: 1.0 },
            center: Vec3::new(5.0, 5.0, 5.0),
            motion: Motion::Static,
        }],
        uavs: vec![Vec3::new(10.0, 10.0, 5.0), Vec3::new(5.2, 5.0, 5.0)],
        radius: 0.3,
    };
    let pattern = RayPattern::new(&LidarPattern::Planar { rays: 16 });
    let mut sections = Vec::new();
    let mut out = vec![0.0; 16];
    with_scene(&w, |scene| {
        scene.sections(5.0, 0, &mut sections);
        scan_planar(
            &pattern.dirs,
            SIZE,
            w.uavs[0],
            &sections,
            MAX_RANGE,
            &mut out,
        );
        // Ray 0 points +x: nothing until the wall at x = 20.
        assert!((out[0] - 10.0).abs() < 1e-12);
        scene.sections(5.0, 1, &mut sections);
        scan_planar(
            &pattern.dirs,
            SIZE,
            w.uavs[1],
            &sections,
            MAX_RANGE,
            &mut out,
        );
        assert!(
            out.iter().all(|r| *r == 0.0),
            "inside the sphere every ray reads 0"
        );
        assert_eq!(scene.cast(w.uavs[1], Vec3::X, MAX_RANGE, 1), 0.0);
    });
}
