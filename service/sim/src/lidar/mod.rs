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
//!   planar patterns, in [`planar`];
//! - [`Scene::cast`], for any ray: parry3d ray casts, with a parry BVH over the static
//!   obstacles.
//!
//! What the sensor reports is the true scan spoiled by [`apply_imperfections`] (dropout, noise,
//! bias) and then by the [`faults`] (frozen scans, blind sectors, stuck rays, blackouts).

pub mod faults;
pub mod planar;

pub use faults::FaultState;
pub use planar::{PlanarSolid, PlanarTable, scan_planar, scan_planar_table};

use parry3d_f64::bounding_volume::Aabb;
use parry3d_f64::partitioning::Bvh;
use parry3d_f64::query::{Ray, RayCast};
use rand::RngExt;
use rand_chacha::ChaCha8Rng;
use rand_distr::StandardNormal;

use crate::config::{LidarConfig, LidarPattern};
use crate::geometry::{Section, Shape, Vec3, ray_walls};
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
