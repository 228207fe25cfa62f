//! The same arena, scanned by three geometry engines, for the measured choice recorded in
//! ARCHITECTURE.md ("Geometry engine: measured choice"):
//!
//! 1. uav-sim's planar fast path ([`uav_sim::lidar::scan_planar`]): analytic cross-sections
//!    with angular-shadow culling;
//! 2. parry3d shapes and a parry BVH over the static obstacles ([`uav_sim::lidar::Scene::cast`],
//!    the sim's general path);
//! 3. rapier3d's `QueryPipeline` over a `ColliderSet` holding every obstacle and UAV
//!    ([`RapierScene`]).
//!
//! All three treat the walls analytically (`ray_walls`) and agree to 1e-7 m (tested below; parry's cylinder casts are the least exact, ~1e-9 m), so
//! the bench `geometry` compares like with like.

use rapier3d_f64::prelude::{
    BroadPhaseBvh, ColliderBuilder, ColliderHandle, ColliderSet, IntegrationParameters,
    NarrowPhase, QueryFilter, Ray, RigidBodySet,
};
use uav_sim::Arena;
use uav_sim::geometry::{Shape, Vec3, ray_walls};

/// A snapshot of an arena's obstacles and UAVs as rapier colliders, with rapier's broad-phase
/// BVH built over all of them.
pub struct RapierScene {
    bodies: RigidBodySet,
    colliders: ColliderSet,
    broad_phase: BroadPhaseBvh,
    narrow_phase: NarrowPhase,
    params: IntegrationParameters,
    uavs: Vec<Option<ColliderHandle>>,
    size: Vec3,
}

fn collider(shape: Shape) -> ColliderBuilder {
    match shape {
        Shape::Box { half } => ColliderBuilder::cuboid(half.x, half.y, half.z),
        // rapier's cylinders stand on y; a quarter turn about x stands them on z.
        Shape::Cylinder {
            radius,
            half_height,
        } => ColliderBuilder::cylinder(half_height, radius)
            .rotation(Vec3::X * std::f64::consts::FRAC_PI_2),
        Shape::Sphere { radius } => ColliderBuilder::ball(radius),
    }
}

impl RapierScene {
    /// The scene of `arena` as it is now.
    pub fn new(arena: &Arena) -> Self {
        let mut colliders = ColliderSet::new();
        for ob in arena.obstacles() {
            colliders.insert(collider(ob.shape).translation(ob.center));
        }
        let radius = arena.template().cfg.uav.radius;
        let uavs = arena
            .positions()
            .iter()
            .zip(arena.present())
            .map(|(p, here)| {
                here.then(|| colliders.insert(ColliderBuilder::ball(radius).translation(*p)))
            })
            .collect();
        let mut scene = Self {
            bodies: RigidBodySet::new(),
            colliders,
            broad_phase: BroadPhaseBvh::new(),
            narrow_phase: NarrowPhase::new(),
            params: IntegrationParameters::default(),
            uavs,
            size: arena.template().size,
        };
        let handles: Vec<ColliderHandle> = scene.colliders.iter().map(|(h, _)| h).collect();
        for h in handles {
            scene.refresh(h);
        }
        scene
    }

    fn refresh(&mut self, h: ColliderHandle) {
        if let Some(c) = self.colliders.get(h) {
            let aabb = c.compute_aabb();
            self.broad_phase.set_aabb(&self.params, h, aabb);
        }
    }

    /// Distance along the unit direction `d` from `o` to the first solid, ignoring UAV `skip`,
    /// clipped to `max`: rapier's query pipeline for the solids, `ray_walls` for the box.
    pub fn cast(&self, o: Vec3, d: Vec3, max: f64, skip: usize) -> f64 {
        let best = ray_walls(self.size, o, d).min(max);
        let filter = match self.uavs.get(skip).copied().flatten() {
            Some(h) => QueryFilter::new().exclude_collider(h),
            None => QueryFilter::new(),
        };
        let pipeline = self.broad_phase.as_query_pipeline(
            self.narrow_phase.query_dispatcher(),
            &self.bodies,
            &self.colliders,
            filter,
        );
        match pipeline.cast_ray(&Ray::new(o, d), best, true) {
            Some((_, t)) => best.min(t),
            None => best,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use uav_sim::lidar::scan_planar;
    use uav_sim::{ArenaBatch, AutoresetMode, BatchOptions, DoneMode, StepBuffers, scenario};

    #[test]
    fn the_three_engines_agree() {
        let mut rays = 0;
        for seed in 0..20 {
            let mut b = ArenaBatch::new(
                scenario::benchmark_scenario(),
                BatchOptions {
                    num_arenas: 1,
                    seed,
                    done_mode: DoneMode::Wait,
                    autoreset: AutoresetMode::SameStep,
                },
            )
            .expect("valid");
            let mut out = StepBuffers::new(&b);
            b.reset(None, &[], &mut out.obs, &mut out.active)
                .expect("reset");
            let arena = b.arena(0).expect("one arena");
            let t = arena.template();
            let max = t.cfg.lidar.max_range;
            let rapier = RapierScene::new(arena);
            let scene = arena.scene();
            let mut sections = Vec::new();
            let mut fast = vec![0.0; t.rays.len()];
            for (i, o) in arena.positions().iter().enumerate() {
                scene.sections(o.z, i, &mut sections);
                scan_planar(&t.rays.dirs, t.size, *o, &sections, max, &mut fast);
                for (k, d) in t.rays.dirs.iter().enumerate() {
                    let parry = scene.cast(*o, *d, max, i);
                    let rap = rapier.cast(*o, *d, max, i);
                    assert!(
                        (fast[k] - parry).abs() < 1e-7,
                        "seed {seed} uav {i} ray {k}: {} vs parry {parry}",
                        fast[k]
                    );
                    assert!(
                        (fast[k] - rap).abs() < 1e-7,
                        "seed {seed} uav {i} ray {k}: {} vs rapier {rap}",
                        fast[k]
                    );
                    rays += 1;
                }
            }
        }
        assert_eq!(rays, 20 * 4 * 64);
    }
}
