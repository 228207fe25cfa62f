//! Episode semantics, step by step: done modes, autoreset modes, truncation, metrics, errors.

mod common;
use common::{open, toward_targets};

use uav_sim::config::ScenarioConfig;
use uav_sim::geometry::Vec3;
use uav_sim::{
    ArenaBatch, AutoresetMode, BatchOptions, DoneMode, EpisodeEnd, StepBuffers, StepError, scenario,
};

fn batch(
    cfg: ScenarioConfig,
    done_mode: DoneMode,
    autoreset: AutoresetMode,
) -> (ArenaBatch, StepBuffers) {
    common::reset_batch(cfg, 1, 3, (done_mode, autoreset))
}

fn target_distance(b: &ArenaBatch, out: &StepBuffers, uav: usize) -> f32 {
    let t = b.template();
    let off = t.layout.segment("target_distance").expect("segment").offset;
    out.obs[uav * t.obs_dim() + off]
}

#[test]
fn wait_same_step_reports_final_observation_and_starts_the_next_episode() {
    let (mut b, mut out) = batch(open(1), DoneMode::Wait, AutoresetMode::SameStep);
    let start_distance = target_distance(&b, &out, 0);
    for step in 1..200 {
        let a = toward_targets(&b, &out);
        b.step(&a, out.outputs()).expect("step");
        assert!(
            out.active[0],
            "the UAV acts on every step, the last one included"
        );
        if out.terminated[0] {
            assert!(out.arena_done[0] && out.episode_start[0]);
            let f: Vec<_> = b.arena(0).expect("arena").finished().collect();
            assert_eq!(f.len(), 1);
            assert_eq!(f[0].end, EpisodeEnd::Reached);
            let m = f[0].metrics;
            assert!(m.reached && !m.collided());
            assert_eq!(m.length, step);
            assert!(
                m.path_efficiency() > 0.99,
                "straight flight: {}",
                m.path_efficiency()
            );
            assert!((m.time_to_goal(0.1).expect("reached") - step as f64 * 0.1).abs() < 1e-9);
            assert!((m.straight_line - 16.0).abs() < 1e-9);
            // The final observation is at the target; the returned one is the new start.
            let off = b
                .template()
                .layout
                .segment("target_distance")
                .expect("seg")
                .offset;
            assert!(f[0].final_observation[off] * b.template().size.length() as f32 <= 0.5);
            assert!((target_distance(&b, &out, 0) - start_distance).abs() < 1e-5);
            assert!(
                out.reward[0] >= 20.0 - 0.2,
                "approach + reach: {}",
                out.reward[0]
            );
            return;
        }
        assert!(!out.arena_done[0] && !out.episode_start[0]);
    }
    panic!("never reached the target");
}

#[test]
fn wait_next_step_returns_final_observation_then_resets_on_the_next_step() {
    let (mut b, mut out) = batch(open(1), DoneMode::Wait, AutoresetMode::NextStep);
    loop {
        let a = toward_targets(&b, &out);
        b.step(&a, out.outputs()).expect("step");
        if out.terminated[0] {
            break;
        }
    }
    assert!(!out.episode_start[0]);
    assert!(
        target_distance(&b, &out, 0) * b.template().size.length() as f32 <= 0.5,
        "final obs returned"
    );
    b.step(&[0.7, 0.7], out.outputs()).expect("reset step");
    assert!(
        out.episode_start[0] && !out.active[0],
        "the reset step ignores actions"
    );
    assert_eq!(out.reward[0], 0.0);
    assert!(!out.terminated[0] && !out.truncated[0]);
    assert!(target_distance(&b, &out, 0) * b.template().size.length() as f32 > 15.0);
    assert_eq!(b.arena(0).expect("arena").episode_step(), 0);
}

#[test]
fn wait_disabled_refuses_steps_until_reset() {
    let (mut b, mut out) = batch(open(1), DoneMode::Wait, AutoresetMode::Disabled);
    loop {
        let a = toward_targets(&b, &out);
        b.step(&a, out.outputs()).expect("step");
        if out.arena_done[0] {
            break;
        }
    }
    assert_eq!(
        b.step(&[0.0, 0.0], out.outputs()),
        Err(StepError::EpisodeEnded { arena: 0 })
    );
    b.reset(Some(&[true]), &[], &mut out.obs, &mut out.active)
        .expect("reset");
    b.step(&[0.0, 0.0], out.outputs())
        .expect("steps again after reset");
}

#[test]
fn wait_mode_removes_done_uavs_until_the_arena_ends() {
    // Three UAVs on a circle; UAVs 1 and 2 hover off UAV 0's path, so it finishes first.
    let mut cfg = open(3);
    cfg.max_steps = 150;
    let (mut b, mut out) = batch(cfg, DoneMode::Wait, AutoresetMode::SameStep);
    let mut done_at = None;
    for step in 0..150 {
        let mut a = toward_targets(&b, &out);
        a[2..].fill(0.0);
        b.step(&a, out.outputs()).expect("step");
        if done_at.is_none() && out.terminated[0] {
            done_at = Some(step);
            assert!(out.active[0] && !out.arena_done[0]);
            assert!(
                !b.arena(0).expect("arena").present()[0],
                "a done UAV leaves the world"
            );
        } else if done_at.is_some() && !out.arena_done[0] {
            assert!(!out.active[0] && out.active[1] && out.active[2]);
            assert_eq!(out.reward[0], 0.0, "inactive UAVs earn nothing");
            assert!(!out.terminated[0]);
        }
        if out.arena_done[0] {
            assert!(done_at.is_some());
            assert!(
                out.truncated[1] && out.truncated[2],
                "hovering UAVs are truncated at max_steps"
            );
            assert_eq!(step, 149);
            assert!(out.episode_start.iter().all(|s| *s));
            return;
        }
    }
    panic!("arena never ended");
}

#[test]
fn hovering_is_truncated_at_max_steps() {
    let mut cfg = open(3);
    cfg.max_steps = 5;
    let (mut b, mut out) = batch(cfg, DoneMode::Wait, AutoresetMode::SameStep);
    for step in 1..=5 {
        b.step(&[0.0; 6], out.outputs()).expect("step");
        assert_eq!(out.truncated.iter().all(|t| *t), step == 5);
        assert!(out.terminated.iter().all(|t| !*t));
    }
    let a = b.arena(0).expect("arena");
    assert_eq!(a.finished_arena_episode().map(|m| m.length), Some(5));
    for f in a.finished() {
        assert_eq!(f.end, EpisodeEnd::Truncated);
        assert_eq!(f.metrics.length, 5);
        assert_eq!(f.metrics.path_length, 0.0);
        assert_eq!(f.metrics.path_efficiency(), 0.0);
    }
}

#[test]
fn respawn_same_step_restarts_only_the_finished_uav() {
    let (mut b, mut out) = batch(open(3), DoneMode::Respawn, AutoresetMode::SameStep);
    let mut respawns = 0;
    for _ in 0..400 {
        let mut a = toward_targets(&b, &out);
        a[2..].fill(0.0);
        b.step(&a, out.outputs()).expect("step");
        assert!(!out.arena_done[0], "a RESPAWN arena never ends as a whole");
        assert!(out.active.iter().all(|x| *x));
        if out.terminated[0] {
            assert!(out.episode_start[0] && !out.episode_start[1]);
            let d = target_distance(&b, &out, 0) * b.template().size.length() as f32;
            assert!(
                d > 10.0,
                "new start is across the circle, {d} m from the new target"
            );
            respawns += 1;
        }
        if out.truncated[1] {
            assert!(out.episode_start[1], "truncation respawns too");
        }
    }
    assert!(respawns >= 3, "{respawns}");
}

#[test]
fn respawn_next_step_sits_out_one_step() {
    let (mut b, mut out) = batch(open(1), DoneMode::Respawn, AutoresetMode::NextStep);
    loop {
        let a = toward_targets(&b, &out);
        b.step(&a, out.outputs()).expect("step");
        if out.terminated[0] {
            break;
        }
    }
    b.step(&[1.0, 0.0], out.outputs()).expect("step");
    assert!(out.episode_start[0] && !out.active[0] && out.reward[0] == 0.0);
    b.step(&[1.0, 0.0], out.outputs()).expect("step");
    assert!(!out.episode_start[0] && out.active[0]);
}

#[test]
fn respawn_with_disabled_autoreset_is_rejected() {
    let e = ArenaBatch::new(
        open(2),
        BatchOptions {
            num_arenas: 1,
            seed: 0,
            done_mode: DoneMode::Respawn,
            autoreset: AutoresetMode::Disabled,
        },
    )
    .expect_err("rejected");
    assert_eq!(e.path, "agent_done_mode");
}

#[test]
fn flying_into_a_wall_is_a_wall_collision() {
    for ends in [true, false] {
        let mut cfg = open(1);
        cfg.collision.ends_episode = ends;
        cfg.max_steps = 100;
        // NEXT_STEP keeps the ended episode in place, so the position can be read after it.
        let (mut b, mut out) = batch(cfg, DoneMode::Wait, AutoresetMode::NextStep);
        let arena = b.arena_mut(0).expect("arena");
        arena.set_uav(0, Vec3::new(1.0, 10.0, 2.5), Vec3::new(18.0, 10.0, 2.5));
        let mut hits = 0;
        for _ in 0..10 {
            b.step(&[-1.0, 0.0], out.outputs()).expect("step");
            let x = b.arena(0).expect("arena").positions()[0].x;
            let collided_now = x < 0.3;
            if ends {
                assert_eq!(out.terminated[0], collided_now, "x = {x}");
                if collided_now {
                    let f = b.arena(0).expect("arena").finished().next().expect("ended");
                    assert_eq!(f.end, EpisodeEnd::Collided);
                    assert_eq!(
                        f.metrics.first_collision,
                        Some(uav_sim::CollisionKind::Wall)
                    );
                    return;
                }
            } else {
                assert!(!out.terminated[0]);
                hits += usize::from(collided_now);
            }
        }
        assert!(
            !ends && hits >= 5,
            "collisions keep counting when they do not end episodes"
        );
    }
}

#[test]
fn bad_steps_are_refused_without_changing_anything() {
    let cfg = scenario::preset("paper-crossing").expect("preset");
    let opts = BatchOptions {
        num_arenas: 2,
        seed: 9,
        done_mode: DoneMode::Wait,
        autoreset: AutoresetMode::SameStep,
    };
    let mut fresh = ArenaBatch::new(cfg.clone(), opts).expect("batch");
    let mut out = StepBuffers::new(&fresh);
    assert_eq!(
        fresh.step(&[0.0; 16], out.outputs()),
        Err(StepError::NotReset { arena: 0 })
    );

    let mut a = ArenaBatch::new(cfg.clone(), opts).expect("batch");
    let mut b = ArenaBatch::new(cfg, opts).expect("batch");
    let mut oa = StepBuffers::new(&a);
    let mut ob = StepBuffers::new(&b);
    a.reset(None, &[], &mut oa.obs, &mut oa.active)
        .expect("reset");
    b.reset(None, &[], &mut ob.obs, &mut ob.active)
        .expect("reset");
    let mut bad = vec![0.5f32; 16];
    bad[13] = f32::NAN;
    let e = b.step(&bad, ob.outputs()).expect_err("NaN");
    assert!(
        matches!(e, StepError::NonFiniteAction { arena: 1, uav: 2, component: 1, value } if value.is_nan()),
        "{e:?}"
    );
    let short = b.step(&[0.0; 15], ob.outputs()).expect_err("short");
    assert!(
        short.to_string().contains("expected 16") && short.to_string().contains("act_dim=2"),
        "{short}"
    );
    let good = vec![0.5f32; 16];
    a.step(&good, oa.outputs()).expect("step");
    b.step(&good, ob.outputs()).expect("step");
    assert_eq!(oa.obs, ob.obs, "refused steps left the batch untouched");
    assert_eq!(oa.reward, ob.reward);
}
