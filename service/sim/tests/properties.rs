//! Property tests: random scenarios and random actions never produce NaN, observations stay
//! inside the advertised bounds, and a UAV outside the box is always flagged.

mod common;

use proptest::prelude::*;
use uav_sim::geometry::wall_distance;
use uav_sim::{ArenaBatch, AutoresetMode, BatchOptions, DoneMode, StepBuffers, scenario};

fn arb_preset() -> impl Strategy<Value = &'static str> {
    prop::sample::select(vec![
        "paper-crossing",
        "dense-static",
        "dynamic",
        "swarm-16",
        "city-3d",
        "open",
    ])
}

proptest! {
    #![proptest_config(ProptestConfig { cases: 24, ..ProptestConfig::default() })]

    #[test]
    fn random_rollouts_stay_finite_and_in_bounds(
        preset in arb_preset(),
        seed in any::<u64>(),
        respawn in any::<bool>(),
        noise in 0.0f64..0.5,
        dropout in 0.0f64..0.3,
        neighbors in 0u32..3,
        history in 1u32..4,
        accel in prop::option::of(1.0f64..20.0),
        actions in prop::collection::vec(-3.0f32..3.0, 64),
    ) {
        let mut cfg = scenario::preset(preset).expect("preset");
        cfg.lidar.noise_std = noise;
        cfg.lidar.dropout = dropout;
        cfg.lidar.bias = 0.05;
        cfg.observation.neighbors = neighbors;
        cfg.observation.history = history;
        cfg.observation.range_rate = seed % 2 == 0;
        cfg.uav.max_accel = accel;
        cfg.collision.ends_episode = seed % 3 != 0;
        let done_mode = if respawn { DoneMode::Respawn } else { DoneMode::Wait };
        let mut b = ArenaBatch::new(cfg, BatchOptions { num_arenas: 2, seed, done_mode, autoreset: AutoresetMode::SameStep })
            .expect("valid");
        let t = b.template().clone();
        let (low, high) = t.layout.bounds();
        let mut out = StepBuffers::new(&b);
        b.reset(None, &[], &mut out.obs, &mut out.active).expect("reset");
        let n = out.reward.len() * t.act_dim();
        for step in 0..60 {
            let a: Vec<f32> = (0..n).map(|k| actions[(k + step * 7) % actions.len()]).collect();
            b.step(&a, out.outputs()).expect("step");
            for (k, v) in out.obs.iter().enumerate() {
                let d = k % t.obs_dim();
                prop_assert!(v.is_finite(), "obs[{k}] = {v}");
                prop_assert!(*v >= low[d] && *v <= high[d], "obs[{k}] = {v} outside [{}, {}]", low[d], high[d]);
            }
            prop_assert!(out.reward.iter().all(|r| r.is_finite()));
            for (arena_idx, arena) in b.arenas().iter().enumerate() {
                for f in arena.finished() {
                    prop_assert!(f.metrics.episode_return.is_finite());
                    prop_assert!(f.metrics.path_efficiency() >= 0.0 && f.metrics.path_efficiency() <= 1.0);
                    prop_assert!(f.final_observation.iter().all(|x| x.is_finite()));
                }
                // Any UAV still in the world is inside the box by more than the collision
                // distance, or it was flagged as collided on this step.
                for (i, p) in arena.positions().iter().enumerate() {
                    let slot = arena_idx * t.uavs() + i;
                    if out.active[slot] && wall_distance(t.size, *p) < t.cfg.collision.d_limit {
                        let flagged = out.terminated[slot]
                            || !t.cfg.collision.ends_episode
                            || arena.finished().any(|f| f.uav == i);
                        prop_assert!(flagged, "UAV {i} at {p} is outside the box and not flagged");
                    }
                }
            }
        }
    }
}

#[test]
fn a_uav_pushed_outside_the_box_is_flagged_as_a_wall_collision() {
    let mut cfg = scenario::preset("open").expect("preset");
    cfg.collision.ends_episode = false;
    let (mut b, mut out) =
        common::reset_batch(cfg, 1, 1, (DoneMode::Wait, AutoresetMode::SameStep));
    let t = b.template().clone();
    for p in [[-1.0, 5.0], [25.0, 5.0], [5.0, -0.2], [5.0, 20.01]] {
        let arena = b.arena_mut(0).expect("arena");
        let target = arena.targets()[0];
        arena.set_uav(0, uav_sim::geometry::Vec3::new(p[0], p[1], 2.5), target);
        b.step(&vec![0.0; 4 * t.act_dim()], out.outputs())
            .expect("step");
        let (wall, _, _) = b.arena(0).expect("arena").clearances(0);
        assert!(wall < 0.0, "{p:?} is outside");
    }
    // With collisions not ending episodes, the counter shows every flagged step.
    for _ in 0..300 {
        b.step(&vec![0.0; 4 * t.act_dim()], out.outputs())
            .expect("step");
        if let Some(f) = b.arena(0).expect("arena").finished().find(|f| f.uav == 0) {
            assert_eq!(
                f.metrics.first_collision,
                Some(uav_sim::CollisionKind::Wall)
            );
            assert!(f.metrics.collisions >= 4);
            return;
        }
    }
    panic!("episode never ended");
}
