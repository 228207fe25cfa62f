//! Collision distances and flags against brute force: dense sampling of every obstacle's surface.

use rand::{RngExt, SeedableRng};
use rand_chacha::ChaCha8Rng;
use uav_sim::geometry::{Shape, Vec3};
use uav_sim::obstacle::{Motion, Obstacle};
use uav_sim::{
    ArenaBatch, AutoresetMode, BatchOptions, CollisionKind, DoneMode, StepBuffers, scenario,
};

/// Points on the surface of a solid, about `h` metres apart.
fn surface(shape: &Shape, c: Vec3, h: f64) -> Vec<Vec3> {
    let mut pts = Vec::new();
    let steps = |len: f64| ((len / h).ceil() as usize).max(1);
    match *shape {
        Shape::Box { half } => {
            for axis in 0..3 {
                let (u, v) = ((axis + 1) % 3, (axis + 2) % 3);
                let (nu, nv) = (steps(2.0 * half[u]), steps(2.0 * half[v]));
                for side in [-1.0, 1.0] {
                    for i in 0..=nu {
                        for j in 0..=nv {
                            let mut p = Vec3::ZERO;
                            p[axis] = side * half[axis];
                            p[u] = -half[u] + 2.0 * half[u] * i as f64 / nu as f64;
                            p[v] = -half[v] + 2.0 * half[v] * j as f64 / nv as f64;
                            pts.push(c + p);
                        }
                    }
                }
            }
        }
        Shape::Cylinder {
            radius,
            half_height,
        } => {
            let na = steps(std::f64::consts::TAU * radius);
            let nz = steps(2.0 * half_height);
            let nr = steps(radius);
            for i in 0..na {
                let a = std::f64::consts::TAU * i as f64 / na as f64;
                for j in 0..=nz {
                    let z = -half_height + 2.0 * half_height * j as f64 / nz as f64;
                    pts.push(c + Vec3::new(radius * a.cos(), radius * a.sin(), z));
                }
                for k in 0..=nr {
                    let r = radius * k as f64 / nr as f64;
                    for z in [-half_height, half_height] {
                        pts.push(c + Vec3::new(r * a.cos(), r * a.sin(), z));
                    }
                }
            }
        }
        Shape::Sphere { radius } => {
            let n = steps(std::f64::consts::PI * radius);
            for i in 0..=n {
                let polar = std::f64::consts::PI * i as f64 / n as f64;
                let m = steps(std::f64::consts::TAU * radius * polar.sin()).max(1);
                for j in 0..m {
                    let az = std::f64::consts::TAU * j as f64 / m as f64;
                    pts.push(
                        c + Vec3::new(polar.sin() * az.cos(), polar.sin() * az.sin(), polar.cos())
                            * radius,
                    );
                }
            }
        }
    }
    pts
}

/// Whether `p` is inside the solid, by the definition of each shape.
fn inside(shape: &Shape, c: Vec3, p: Vec3) -> bool {
    let d = p - c;
    match *shape {
        Shape::Box { half } => d.x.abs() <= half.x && d.y.abs() <= half.y && d.z.abs() <= half.z,
        Shape::Cylinder {
            radius,
            half_height,
        } => d.x * d.x + d.y * d.y <= radius * radius && d.z.abs() <= half_height,
        Shape::Sphere { radius } => d.length() <= radius,
    }
}

fn brute_distance(shape: &Shape, c: Vec3, p: Vec3) -> f64 {
    if inside(shape, c, p) {
        return 0.0;
    }
    surface(shape, c, 0.01)
        .iter()
        .map(|s| (*s - p).length())
        .fold(f64::INFINITY, f64::min)
}

#[test]
fn collision_flags_match_brute_force_distances() {
    let mut rng = ChaCha8Rng::seed_from_u64(5);
    let mut cfg = scenario::preset("open").expect("preset");
    cfg.uav.count = 3;
    cfg.collision.ends_episode = true;
    let d_limit = cfg.collision.d_limit;
    let radius = cfg.uav.radius;
    let mut b = ArenaBatch::new(
        cfg,
        BatchOptions {
            num_arenas: 1,
            seed: 0,
            done_mode: DoneMode::Wait,
            autoreset: AutoresetMode::NextStep,
        },
    )
    .expect("batch");
    let mut out = StepBuffers::new(&b);
    let (mut checked, mut hits) = (0, 0);
    for _ in 0..300 {
        b.reset(None, &[], &mut out.obs, &mut out.active)
            .expect("reset");
        let shape = match rng.random_range(0..3) {
            0 => Shape::Box {
                half: Vec3::new(
                    rng.random_range(0.3..1.5),
                    rng.random_range(0.3..1.5),
                    rng.random_range(0.3..3.0),
                ),
            },
            1 => Shape::Cylinder {
                radius: rng.random_range(0.3..1.5),
                half_height: rng.random_range(0.3..3.0),
            },
            _ => Shape::Sphere {
                radius: rng.random_range(0.3..1.5),
            },
        };
        let center = Vec3::new(10.0, 10.0, rng.random_range(1.0..4.0));
        let arena = b.arena_mut(0).expect("arena");
        arena.set_obstacles(vec![Obstacle {
            shape,
            center,
            motion: Motion::Static,
        }]);
        // UAV 0 near the obstacle, UAV 1 near UAV 2, all far from walls.
        let p0 = center
            + Vec3::new(
                rng.random_range(-2.5..2.5),
                rng.random_range(-2.5..2.5),
                2.5 - center.z,
            );
        let p1 = Vec3::new(4.0, 4.0, 2.5);
        let p2 = p1 + Vec3::new(rng.random_range(0.2..1.2), 0.0, 0.0);
        let far = Vec3::new(16.0, 16.0, 2.5);
        for (i, p) in [p0, p1, p2].into_iter().enumerate() {
            arena.set_uav(i, p, far);
        }
        b.step(&[0.0; 6], out.outputs()).expect("step");
        let arena = b.arena(0).expect("arena");

        let brute = brute_distance(&shape, center, p0);
        let (_, obstacle, _) = arena.clearances(0);
        assert!(
            (obstacle - brute).abs() < 0.01,
            "{shape:?} at {p0}: {obstacle} vs brute {brute}"
        );
        if (brute - d_limit).abs() > 0.01 {
            let expected = brute < d_limit;
            assert_eq!(
                out.terminated[0], expected,
                "{shape:?}: distance {brute}, d_limit {d_limit}"
            );
            if expected {
                let f = arena.finished().find(|f| f.uav == 0).expect("ended");
                assert_eq!(f.metrics.first_collision, Some(CollisionKind::Obstacle));
                hits += 1;
            }
            checked += 1;
        }
        // UAV–UAV: centres closer than radius + d_limit.
        let gap = (p2 - p1).length();
        if (gap - (radius + d_limit)).abs() > 1e-9 {
            assert_eq!(out.terminated[1], gap < radius + d_limit, "gap {gap}");
            assert_eq!(out.terminated[2], gap < radius + d_limit, "gap {gap}");
        }
    }
    assert!(
        checked > 250 && hits > 30 && hits < checked - 30,
        "{hits} collisions of {checked}"
    );
}
