//! The `paper-literal` preset against an independent recomputation of the paper's terms read
//! literally (§III, §IV-B), from the states the sim recorded: positions, targets and obstacle
//! centres before and after every step. Nothing here calls the sim's reward or collision code.

mod common;

use rand::{RngExt, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde_json::json;
use uav_sim::config::{DistanceTo, LayoutConfig};
use uav_sim::geometry::Vec3;
use uav_sim::{ArenaBatch, AutoresetMode, BatchOptions, DoneMode, StepBuffers, scenario};

/// The paper's words, as numbers: §IV-B's five terms and §III's collision threshold.
const APPROACH: f64 = 10.0;
const RETREAT: f64 = -5.0;
const EVERY_STEP: f64 = -0.1;
const CLOSE: f64 = -5.0;
const CLOSE_WITHIN: f64 = 2.0;
const REACHED: f64 = 10.0;

fn batch(seed: u64) -> (ArenaBatch, StepBuffers) {
    let cfg = scenario::preset("paper-literal").expect("preset");
    let mut b = ArenaBatch::new(
        cfg,
        BatchOptions {
            num_arenas: 1,
            seed,
            done_mode: DoneMode::Wait,
            // The arena restarts on the step after it ends: the last step's states stay readable.
            autoreset: AutoresetMode::NextStep,
        },
    )
    .expect("valid");
    let mut out = StepBuffers::new(&b);
    b.reset(None, &[], &mut out.obs, &mut out.active)
        .expect("reset");
    (b, out)
}

/// Distance from `p` to the nearest wall plane of the box `size` (negative outside).
fn wall(size: [f64; 3], p: Vec3) -> f64 {
    (0..3)
        .map(|k| p[k].min(size[k] - p[k]))
        .fold(f64::INFINITY, f64::min)
}

#[test]
fn rewards_and_collisions_are_the_plain_reading_on_recorded_states() {
    let cfg = scenario::preset("paper-literal").expect("preset");
    let size = cfg.world.size;
    let (d_limit, goal) = (cfg.collision.d_limit, cfg.goal_radius);
    let mut checked = [0usize; 4]; // approach, retreat, close, collided
    for seed in 0..6 {
        let (mut b, mut out) = batch(seed);
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        for _ in 0..cfg.max_steps {
            let a = b.arena(0).expect("arena");
            let before = a.positions().to_vec();
            let targets = a.targets().to_vec();
            let was_active = out.active.clone();
            // Who is in the world while the step is judged (a UAV that ends on this step too).
            let present = a.present().to_vec();
            // Mostly toward the target, with random detours, so every term happens.
            let mut actions = Vec::new();
            for (p, t) in before.iter().zip(&targets) {
                let to = (*t - *p).normalize_or_zero();
                let jitter = Vec3::new(
                    rng.random_range(-1.0..1.0),
                    rng.random_range(-1.0..1.0),
                    0.0,
                );
                let dir = to + jitter * rng.random_range(0.0..1.5);
                actions.extend([dir.x as f32, dir.y as f32]);
            }
            b.step(&actions, out.outputs()).expect("step");
            let a = b.arena(0).expect("arena");
            let after = a.positions();
            let centres: Vec<Vec3> = a.obstacles().iter().map(|o| o.center).collect();
            for i in 0..4 {
                if !was_active[i] || !out.active[i] {
                    continue;
                }
                let p = after[i];
                let others = (0..4).filter(|&j| j != i && present[j]).map(|j| after[j]);
                let nearest = others
                    .chain(centres.iter().copied())
                    .map(|q| (q - p).length())
                    .fold(f64::INFINITY, f64::min);
                let collided = nearest < d_limit || wall(size, p) < d_limit;
                let (d0, d1) = ((targets[i] - before[i]).length(), (targets[i] - p).length());
                let reached = !collided && d1 < goal;
                let mut expected = EVERY_STEP;
                if d1 < d0 {
                    expected += APPROACH;
                    checked[0] += 1;
                } else if d1 > d0 {
                    expected += RETREAT;
                    checked[1] += 1;
                }
                if nearest < CLOSE_WITHIN {
                    expected += CLOSE;
                    checked[2] += 1;
                }
                if reached {
                    expected += REACHED;
                }
                checked[3] += usize::from(collided);
                let got = f64::from(out.reward[i]);
                assert!(
                    (got - expected).abs() < 1e-4,
                    "seed {seed} uav {i}: reward {got}, plain reading {expected}"
                );
                assert_eq!(
                    out.terminated[i],
                    collided || reached,
                    "seed {seed} uav {i}"
                );
            }
            if out.arena_done[0] {
                break;
            }
        }
    }
    assert!(
        checked.iter().all(|&n| n > 0),
        "every term was exercised: {checked:?}"
    );
}

#[test]
fn the_layout_and_the_obstacles_are_the_same_at_every_reset() {
    let (mut b, mut out) = batch(1);
    let a = b.arena(0).expect("arena");
    let first = (a.positions().to_vec(), a.targets().to_vec());
    let obstacles: Vec<Vec3> = a.obstacles().iter().map(|o| o.center).collect();
    for seed in [2, 3] {
        b.reset(None, &[(0, seed)], &mut out.obs, &mut out.active)
            .expect("reset");
        let a = b.arena(0).expect("arena");
        assert_eq!((a.positions().to_vec(), a.targets().to_vec()), first);
        let again: Vec<Vec3> = a.obstacles().iter().map(|o| o.center).collect();
        assert_eq!(again, obstacles);
    }
    // Starts east, north, west and south of the centre, each target opposite.
    let c = Vec3::new(10.0, 10.0, 2.5);
    for (s, t) in first.0.iter().zip(&first.1) {
        assert!(((*s - c).length() - 8.0).abs() < 1e-12);
        assert!((*s - c + (*t - c)).length() < 1e-12, "{s:?} opposite {t:?}");
    }
}

#[test]
fn a_uav_inside_an_obstacle_s_body_collides_only_near_its_centre() {
    // Centre to centre: 0.5 m from a cylinder's axis (inside its 0.6 m body) is no collision;
    // the same place under surface distances is one.
    for (distance_to, collides) in [(DistanceTo::Centre, false), (DistanceTo::Surface, true)] {
        let mut cfg = scenario::preset("paper-literal").expect("preset");
        cfg.collision.distance_to = distance_to;
        let centre = match &cfg.layout {
            LayoutConfig::Fixed { .. } => cfg.obstacles.fixed[0].center,
            _ => unreachable!("paper-literal has a fixed layout"),
        };
        let (mut b, mut out) =
            common::reset_batch(cfg, 1, 0, (DoneMode::Wait, AutoresetMode::SameStep));
        let arena = b.arena_mut(0).expect("arena");
        let target = arena.targets()[0];
        arena.set_uav(0, Vec3::new(centre[0] + 0.5, centre[1], 2.5), target);
        b.step(&[0.0; 8], out.outputs()).expect("step");
        assert_eq!(out.terminated[0], collides, "{distance_to:?}");
    }
}

#[test]
fn bad_fixed_layouts_name_the_field() {
    let cases = [
        (
            json!({"starts": [[18.0, 10.0, 2.5]], "targets": [[2.0, 10.0, 2.5]]}),
            "layout.starts",
        ),
        (
            json!({"starts": [[18, 10, 2.5], [10, 18, 2.5], [2, 10, 2.5], [30, 2, 2.5]],
                   "targets": [[2, 10, 2.5], [10, 2, 2.5], [18, 10, 2.5], [10, 18, 2.5]]}),
            "layout.starts[3][0]",
        ),
        (
            json!({"starts": [[18, 10, 2.5], [18.2, 10, 2.5], [2, 10, 2.5], [10, 2, 2.5]],
                   "targets": [[2, 10, 2.5], [10, 2, 2.5], [18, 10, 2.5], [10, 18, 2.5]]}),
            "layout.starts[1]",
        ),
        (
            json!({"starts": [[18, 10, 2.5], [10, 18, 2.5], [2, 10, 2.5], [10, 2, 2.5]],
                   "targets": [[2, 10, 2.5], [10, 18.2, 2.5], [18, 10, 2.5], [10, 18, 2.5]]}),
            "layout.targets[3]",
        ),
        (
            json!({"starts": [[18, 10, 2.5], [10, 18, 2.5], [2, 10, 2.5], [10, 2, 2.5]],
                   "targets": [[2, 10, 2.5], [10, 18.2, 2.5], [18, 10, 2.5], [10, 5, 2.5]]}),
            "layout.targets[1]",
        ),
    ];
    for (layout, field) in cases {
        let mut patch = layout;
        patch["type"] = json!("fixed");
        let e = scenario::load(Some("paper-literal"), Some(json!({ "layout": patch })))
            .expect_err("invalid");
        assert_eq!(e.path, field, "{e}");
    }
}
