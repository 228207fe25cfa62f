//! The safety layer end to end: its choices checked against the true world by brute force,
//! `monitor` changing nothing, head-on pairs and wall runs that `shield` keeps apart, every
//! preset accepting `{"safety": {"mode": "shield"}}`, and bad sections named.

mod common;
use common::toward_targets;

use proptest::prelude::*;
use rand::{RngExt, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde_json::json;
use uav_sim::config::SafetyMode;
use uav_sim::config::{LayoutConfig, MotionSpec, ObstacleSpec, ScenarioConfig, ShapeSpec};
use uav_sim::geometry::{Vec3, wall_distance};
use uav_sim::{ArenaBatch, AutoresetMode, DoneMode, StepBuffers, scenario};

fn batch(cfg: ScenarioConfig, seed: u64, arenas: usize) -> (ArenaBatch, StepBuffers) {
    common::reset_batch(cfg, arenas, seed, (DoneMode::Wait, AutoresetMode::Disabled))
}

/// Flies one arena episode with `policy`; returns (collision steps, UAVs that reached).
fn fly(
    cfg: ScenarioConfig,
    seed: u64,
    policy: impl Fn(&ArenaBatch, &StepBuffers) -> Vec<f32>,
) -> (u32, u32) {
    let (mut b, mut out) = batch(cfg, seed, 1);
    let (mut collisions, mut reached) = (0, 0);
    for _ in 0..400 {
        let a = policy(&b, &out);
        b.step(&a, out.outputs()).expect("step");
        for f in b.arenas()[0].finished() {
            collisions += f.metrics.collisions;
            reached += u32::from(f.metrics.reached);
        }
        if out.arena_done[0] {
            break;
        }
    }
    (collisions, reached)
}

fn with_safety(mut cfg: ScenarioConfig, mode: SafetyMode) -> ScenarioConfig {
    cfg.safety.mode = mode;
    cfg
}

fn head_on(seed_jitter: f64, speed: f64) -> ScenarioConfig {
    let mut cfg = scenario::preset("open").expect("preset");
    cfg.uav.count = 2;
    cfg.uav.speed = speed;
    cfg.layout = LayoutConfig::Circle {
        radius: 8.0,
        jitter: seed_jitter,
        random_rotation: true,
    };
    cfg
}

#[test]
fn an_exact_head_on_pair_collides_without_the_shield() {
    for seed in 0..8 {
        let (collisions, _) = fly(head_on(0.0, 2.0), seed, toward_targets);
        assert!(collisions > 0, "seed {seed}");
    }
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(64))]

    #[test]
    fn a_head_on_pair_never_collides_with_the_shield(
        seed in any::<u64>(),
        jitter in 0.0..0.1f64,
        speed in 1.0..3.0f64,
        cooperative in any::<bool>(),
    ) {
        let mut cfg = with_safety(head_on(jitter, speed), SafetyMode::Shield);
        if cooperative {
            cfg.observation.neighbors = 1;
            cfg.safety.cooperative = true;
        }
        let (collisions, reached) = fly(cfg, seed, toward_targets);
        prop_assert_eq!(collisions, 0);
        prop_assert_eq!(reached, 2, "the shield steers around, it does not park them");
    }

    #[test]
    fn a_uav_flying_at_a_wall_stops_short_with_the_shield(
        seed in any::<u64>(),
        heading in 0.0..std::f64::consts::TAU,
        accel in prop::option::of(4.0..40.0f64),
    ) {
        let mut cfg = scenario::preset("open").expect("preset");
        cfg.uav.count = 1;
        cfg.uav.max_accel = accel;
        cfg.goal_radius = 1e-3;
        cfg.layout = LayoutConfig::Random { margin: 1.0, min_spacing: 1.0, min_travel: 1.0 };
        let at_wall = move |_: &ArenaBatch, _: &StepBuffers| {
            vec![heading.cos() as f32, heading.sin() as f32]
        };
        let (off, off_reached) = fly(cfg.clone(), seed, at_wall);
        prop_assert!(off > 0 || off_reached > 0, "without the shield it hits the wall");
        let (on, _) = fly(with_safety(cfg, SafetyMode::Shield), seed, at_wall);
        prop_assert_eq!(on, 0);
    }
}

/// Scenario with one UAV among fixed tall cylinders and boxes around the box centre.
fn cluttered(rng: &mut ChaCha8Rng) -> ScenarioConfig {
    let mut cfg = scenario::preset("open").expect("preset");
    cfg.uav.count = 1;
    cfg.layout = LayoutConfig::Random {
        margin: 1.0,
        min_spacing: 1.0,
        min_travel: 1.0,
    };
    cfg.obstacles.random.clearance = 0.5;
    for _ in 0..10 {
        let center = [
            rng.random_range(3.0..17.0),
            rng.random_range(3.0..17.0),
            5.0,
        ];
        let shape = if rng.random_bool(0.5) {
            ShapeSpec::Cylinder {
                radius: rng.random_range(0.2..1.2),
                half_height: 5.0,
            }
        } else {
            ShapeSpec::Box {
                half_extents: [rng.random_range(0.2..1.2), rng.random_range(0.2..1.2), 5.0],
            }
        };
        cfg.obstacles.fixed.push(ObstacleSpec {
            shape,
            center,
            motion: MotionSpec::Static,
        });
    }
    cfg.safety.mode = SafetyMode::Shield;
    cfg
}

/// The smallest true clearance (to obstacle solids and walls) along `p + v t`, t ∈ [0, T].
fn true_clearance(b: &ArenaBatch, p: Vec3, v: Vec3, horizon: f64) -> f64 {
    let arena = &b.arenas()[0];
    let size = b.template().size;
    let mut worst = f64::INFINITY;
    for k in 0..=100 {
        let q = p + v * (horizon * k as f64 / 100.0);
        let mut c = wall_distance(size, q);
        for ob in arena.obstacles() {
            c = c.min(ob.shape.distance(ob.center, q));
        }
        worst = worst.min(c);
    }
    worst
}

#[test]
fn shield_choices_agree_with_a_brute_force_search_of_the_true_world() {
    let mut rng = ChaCha8Rng::seed_from_u64(17);
    let (mut checked, mut intervened) = (0, 0);
    for case in 0..200 {
        let cfg = cluttered(&mut rng);
        let (d_limit, margin, speed) = (cfg.collision.d_limit, cfg.safety.margin, cfg.uav.speed);
        let horizon = cfg.safety.horizon;
        let (mut b, mut out) = batch(cfg.clone(), case, 1);
        let p = b.arenas()[0].positions()[0];
        let a = rng.random_range(0.0..std::f64::consts::TAU);
        let cmd = Vec3::new(a.cos(), a.sin(), 0.0) * speed;
        b.step(&[a.cos() as f32, a.sin() as f32], out.outputs())
            .expect("step");
        let flown = b.arenas()[0].velocities()[0];
        let flagged = b.arenas()[0].safety_flags()[0];
        checked += 1;
        intervened += usize::from(flagged);
        // The LiDAR samples surfaces every 2π/64: points between two rays may come closer
        // than either hit point, by at most this much within the reachable distance.
        let gap =
            (cfg.lidar.max_range.min(speed * horizon + 1.0)) * std::f64::consts::TAU / 64.0 / 2.0;
        // Brute force: 360 headings at full and half speed, and hovering.
        let mut best_clear_dev = f64::INFINITY;
        let mut candidates = vec![Vec3::ZERO];
        for k in 0..360 {
            let h = std::f64::consts::TAU * k as f64 / 360.0;
            for s in [1.0, 0.5] {
                candidates.push(Vec3::new(h.cos(), h.sin(), 0.0) * (s * speed));
            }
        }
        let well_clear = d_limit + margin + speed * cfg.dt + gap;
        for u in candidates {
            if true_clearance(&b, p, u, horizon) >= well_clear {
                best_clear_dev = best_clear_dev.min((u - cmd).length());
            }
        }
        let flown_clearance = true_clearance(&b, p, flown, horizon);
        if true_clearance(&b, p, cmd, horizon) >= well_clear {
            assert!(
                !flagged,
                "case {case}: a command well clear of everything was overridden"
            );
        }
        if best_clear_dev.is_finite() {
            assert!(
                flown_clearance >= d_limit + margin,
                "case {case}: flew {flown:?} with true clearance {flown_clearance} < {}",
                d_limit + margin
            );
            // Its deviation is within one heading step (15° at cruise speed) of the best.
            let step = 2.0 * speed * (7.5f64.to_radians()).sin() + 1e-9;
            assert!(
                (flown - cmd).length() <= best_clear_dev + step,
                "case {case}: deviated {} where {best_clear_dev} suffices",
                (flown - cmd).length()
            );
        }
    }
    assert!(checked > 150, "{checked} cases checked");
    assert!(
        intervened > 20,
        "only {intervened} interventions: the cases test too little"
    );
}

/// Every output of `steps` random steps of `cfg`, as bytes.
fn trajectory_bytes(cfg: ScenarioConfig, seed: u64) -> Vec<u8> {
    let (mut b, mut out) = batch(cfg, seed, 3);
    let t = b.template().clone();
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let mut bytes: Vec<u8> = out.obs.iter().flat_map(|x| x.to_le_bytes()).collect();
    let mut actions = vec![0.0f32; 3 * t.uavs() * t.act_dim()];
    for _ in 0..120 {
        let toward = toward_targets(&b, &out);
        for (a, g) in actions.iter_mut().zip(toward) {
            *a = g + rng.random_range(-0.5..0.5);
        }
        if b.step(&actions, out.outputs()).is_err() {
            break;
        }
        bytes.extend(out.obs.iter().flat_map(|x| x.to_le_bytes()));
        bytes.extend(out.reward.iter().flat_map(|x| x.to_le_bytes()));
        bytes.extend(out.terminated.iter().map(|x| u8::from(*x)));
        for arena in b.arenas() {
            for f in arena.finished() {
                bytes.extend(f.metrics.episode_return.to_le_bytes());
                bytes.extend(f.metrics.collisions.to_le_bytes());
            }
        }
    }
    bytes
}

#[test]
fn monitor_changes_no_byte_of_any_trajectory() {
    for p in scenario::PRESETS {
        let mut cfg = scenario::preset(p.name).expect("preset");
        cfg.lidar.noise_std = 0.1;
        cfg.lidar.dropout = 0.05;
        let off = trajectory_bytes(cfg.clone(), 5);
        let monitor = trajectory_bytes(with_safety(cfg, SafetyMode::Monitor), 5);
        assert!(off == monitor, "{}: monitor changed the trajectory", p.name);
    }
}

#[test]
fn monitor_reports_what_the_shield_does() {
    let cfg = head_on(0.0, 2.0);
    let mut flags = [Vec::new(), Vec::new()];
    for (k, mode) in [SafetyMode::Monitor, SafetyMode::Shield]
        .into_iter()
        .enumerate()
    {
        let (mut b, mut out) = batch(with_safety(cfg.clone(), mode), 1, 1);
        for _ in 0..60 {
            let a = toward_targets(&b, &out);
            if b.step(&a, out.outputs()).is_err() {
                break; // the monitored pair collided and the arena awaits a reset
            }
            flags[k].push(b.arenas()[0].safety_flags().to_vec());
        }
    }
    // Both flag the first conflict on the same step; the shield then resolves it.
    let first = |f: &Vec<Vec<bool>>| f.iter().position(|s| s.iter().any(|x| *x));
    assert!(first(&flags[0]).is_some());
    assert_eq!(first(&flags[0]), first(&flags[1]));
}

#[test]
fn shield_alone_works_on_every_preset_and_reports_metrics() {
    for p in scenario::PRESETS {
        let cfg = scenario::load(Some(p.name), Some(json!({"safety": {"mode": "shield"}})))
            .unwrap_or_else(|e| panic!("{}: {e}", p.name));
        let (mut b, mut out) = batch(cfg, 2, 2);
        let mut steps_flagged = 0u32;
        let mut from_metrics = 0u32;
        for _ in 0..150 {
            let a = toward_targets(&b, &out);
            if b.step(&a, out.outputs()).is_err() {
                break;
            }
            assert!(out.obs.iter().all(|x| x.is_finite()), "{}", p.name);
            for arena in b.arenas() {
                steps_flagged += arena.safety_flags().iter().filter(|x| **x).count() as u32;
                for f in arena.finished() {
                    from_metrics += f.metrics.intervention_steps;
                    assert!(f.metrics.interventions <= f.metrics.intervention_steps);
                    if f.metrics.intervention_steps > 0 {
                        assert!(f.metrics.min_time_to_collision.is_finite());
                    }
                }
            }
        }
        assert!(from_metrics <= steps_flagged, "{}", p.name);
    }
}

#[test]
fn the_observation_carries_the_daa_segments_when_asked() {
    let mut cfg = with_safety(head_on(0.0, 2.0), SafetyMode::Shield);
    cfg.safety.observe = uav_sim::config::SafetyObservation::Correction;
    let (mut b, mut out) = batch(cfg, 1, 1);
    let t = b.template().clone();
    let active = t.layout.segment("daa_active").expect("daa_active").offset;
    let corr = t.layout.segment("daa_correction").expect("daa_correction");
    assert_eq!(corr.len, 2);
    assert!(out.obs.chunks(t.obs_dim()).all(|o| o[active] == 0.0));
    let mut seen = false;
    for _ in 0..80 {
        let a = toward_targets(&b, &out);
        b.step(&a, out.outputs()).expect("step");
        let flags = b.arenas()[0].safety_flags().to_vec();
        for (i, o) in out.obs.chunks(t.obs_dim()).enumerate() {
            assert_eq!(o[active] == 1.0, flags[i]);
            let c = &o[corr.offset..corr.offset + 2];
            assert_eq!(c.iter().any(|x| *x != 0.0), flags[i], "{c:?}");
            seen |= flags[i];
        }
    }
    assert!(seen);
}

#[test]
fn the_hit_speed_reads_and_writes_auto_or_a_speed() {
    use uav_sim::config::HitSpeed;
    for (text, want) in [
        (json!("auto"), HitSpeed::Auto),
        (json!(0.75), HitSpeed::Fixed(0.75)),
        (json!(2), HitSpeed::Fixed(2.0)),
    ] {
        let patch = json!({"safety": {"mode": "shield", "hit_speed": text}});
        let cfg = scenario::load(Some("dynamic"), Some(patch)).expect("valid");
        assert_eq!(cfg.safety.hit_speed, want);
        let again = scenario::from_json(&serde_json::to_string(&cfg).expect("written"));
        assert_eq!(again.expect("read back").safety.hit_speed, want);
    }
    // Auto: half the top speed of the moving obstacles, none without them.
    assert_eq!(HitSpeed::Auto.resolve(1.5), 0.75);
    assert_eq!(HitSpeed::Auto.resolve(0.0), 0.0);
}

#[test]
fn bad_safety_sections_are_named() {
    let cases = [
        (
            json!({"safety": {"mode": "shield", "horizon": -1.0}}),
            "safety.horizon",
        ),
        (json!({"safety": {"horizon": 0.0}}), "safety.horizon"),
        (json!({"safety": {"margin": -0.5}}), "safety.margin"),
        (json!({"safety": {"hit_speed": -1.0}}), "safety.hit_speed"),
        (json!({"safety": {"hit_speed": 1e9}}), "safety.hit_speed"),
        (json!({"safety": {"hit_speed": "fast"}}), "safety.hit_speed"),
        (
            json!({"safety": {"max_deviation_deg": 270.0}}),
            "safety.max_deviation_deg",
        ),
        (
            json!({"safety": {"cooperative": true}}),
            "safety.cooperative",
        ),
        (json!({"safety": {"mode": "sometimes"}}), "safety.mode"),
        (json!({"safety": {"horizn": 1.0}}), "safety.horizn"),
        (
            json!({"reward": {"intervention_penalty": f64::MAX}}),
            "reward.intervention_penalty",
        ),
    ];
    for (patch, path) in cases {
        let e = scenario::load(None, Some(patch.clone())).expect_err("rejected");
        assert_eq!(e.path, path, "{patch}: {e}");
    }
    // NaN cannot be written in JSON; the validation names it all the same.
    let mut cfg = ScenarioConfig::default();
    cfg.safety.margin = f64::NAN;
    assert_eq!(cfg.validate().expect_err("NaN").path, "safety.margin");
}

#[test]
fn the_intervention_penalty_is_charged_on_flagged_steps() {
    let mut cfg = with_safety(head_on(0.0, 2.0), SafetyMode::Monitor);
    let plain = {
        let (mut b, mut out) = batch(cfg.clone(), 4, 1);
        let mut r = Vec::new();
        for _ in 0..60 {
            let a = toward_targets(&b, &out);
            if b.step(&a, out.outputs()).is_err() {
                break; // the monitored pair collided and the arena awaits a reset
            }
            r.push((out.reward.clone(), b.arenas()[0].safety_flags().to_vec()));
        }
        r
    };
    cfg.reward.intervention_penalty = 3.0;
    let (mut b, mut out) = batch(cfg, 4, 1);
    let mut charged = 0;
    for (want, flags) in plain {
        let a = toward_targets(&b, &out);
        b.step(&a, out.outputs()).expect("step");
        for i in 0..2 {
            let expect = want[i] - if flags[i] { 3.0 } else { 0.0 };
            assert_eq!(out.reward[i], expect);
            charged += usize::from(flags[i]);
        }
    }
    assert!(charged > 0);
}

/// The override of an episode's last step is reported for that step, also when the UAV (or
/// its whole arena) starts a new episode at the end of it; a fresh episode's first
/// observation shows no intervention, and an explicit reset reports none.
#[test]
fn the_last_steps_override_is_reported_when_a_new_episode_starts_on_it() {
    // Two UAVs 4 m apart flying head on, truncated after 6 steps: the shield acts throughout.
    let mut cfg = with_safety(head_on(0.0, 2.0), SafetyMode::Shield);
    cfg.layout = LayoutConfig::Circle {
        radius: 2.0,
        jitter: 0.0,
        random_rotation: false,
    };
    cfg.max_steps = 6;
    cfg.safety.observe = uav_sim::config::SafetyObservation::Active;
    let flags_per_step = |done_mode, autoreset| {
        let (mut b, mut out) = common::reset_batch(cfg.clone(), 1, 3, (done_mode, autoreset));
        let active = b
            .template()
            .layout
            .segment("daa_active")
            .expect("seg")
            .offset;
        let mut flags = Vec::new();
        for _ in 0..6 {
            let a = toward_targets(&b, &out);
            b.step(&a, out.outputs()).expect("step");
            flags.push(b.arenas()[0].safety_flags().to_vec());
            if out.episode_start.iter().any(|s| *s) {
                let o = b.template().obs_dim();
                for (u, start) in out.episode_start.iter().enumerate() {
                    if *start {
                        assert_eq!(out.obs[u * o + active], 0.0, "a fresh episode shows none");
                    }
                }
            }
        }
        (b, out, flags)
    };
    let (_, _, reference) = flags_per_step(DoneMode::Wait, AutoresetMode::Disabled);
    assert!(
        reference[5].iter().any(|f| *f),
        "the shield acts on the last step: {reference:?}"
    );
    for (done_mode, autoreset) in [
        (DoneMode::Respawn, AutoresetMode::SameStep),
        (DoneMode::Wait, AutoresetMode::SameStep),
    ] {
        let (mut b, mut out, flags) = flags_per_step(done_mode, autoreset);
        assert_eq!(flags, reference, "{done_mode:?} {autoreset:?}");
        b.reset(None, &[], &mut out.obs, &mut out.active)
            .expect("reset");
        assert!(
            b.arenas()[0].safety_flags().iter().all(|f| !f),
            "after Reset"
        );
    }
}

/// A LiDAR that blacks out (reading max range) or freezes on every scan after an episode's
/// first: the shield flies on the first scan's hits, dead-reckoned by the UAV's own motion, so
/// a UAV flying at the wall it saw never hits it; without the shield it does.
#[test]
fn a_blacked_out_or_frozen_lidar_does_not_hide_the_wall_from_the_shield() {
    use uav_sim::config::{Blackout, EpisodicFault, LidarFaults};
    let forever = 1_000_000;
    let faults = [
        LidarFaults {
            blackout: Some(Blackout {
                probability: 1.0,
                steps: forever,
                ..Blackout::default()
            }),
            ..LidarFaults::default()
        },
        LidarFaults {
            frozen: Some(EpisodicFault {
                probability: 1.0,
                steps: forever,
            }),
            ..LidarFaults::default()
        },
    ];
    for fault in faults {
        for k in -4..=4 {
            let heading = std::f64::consts::PI + f64::from(k) * 0.25;
            let mut cfg = scenario::preset("open").expect("preset");
            cfg.uav.count = 1;
            cfg.goal_radius = 1e-3;
            cfg.layout = LayoutConfig::Fixed {
                starts: vec![[3.0, 10.0, 2.5]],
                targets: vec![[17.0, 10.0, 2.5]],
            };
            cfg.lidar.faults = fault.clone();
            let at_wall = move |_: &ArenaBatch, _: &StepBuffers| {
                vec![heading.cos() as f32, heading.sin() as f32]
            };
            let (off, _) = fly(cfg.clone(), 0, at_wall);
            assert!(
                off > 0,
                "{fault:?} heading {heading}: without the shield it hits"
            );
            let (on, _) = fly(with_safety(cfg, SafetyMode::Shield), 0, at_wall);
            assert_eq!(on, 0, "{fault:?} heading {heading}");
        }
    }
}

/// One UAV hovering at the box centre (its target far off) and a cylinder patrolling at
/// `speed` straight through it from 7 m away, from the direction `angle`.
fn rammed(angle: f64, speed: f64) -> ScenarioConfig {
    let mut cfg = scenario::preset("open").expect("preset");
    cfg.uav.count = 1;
    cfg.layout = LayoutConfig::Fixed {
        starts: vec![[10.0, 10.0, 5.0]],
        targets: vec![[2.0, 2.0, 5.0]],
    };
    cfg.obstacles.random.static_count = 0;
    cfg.obstacles.random.moving_count = 0;
    let (dx, dy) = (angle.cos(), angle.sin());
    cfg.obstacles.fixed.push(ObstacleSpec {
        shape: ShapeSpec::Cylinder {
            radius: 0.5,
            half_height: 5.0,
        },
        center: [10.0 + 7.0 * dx, 10.0 + 7.0 * dy, 5.0],
        motion: MotionSpec::Patrol {
            waypoints: vec![[10.0 - 7.0 * dx, 10.0 - 7.0 * dy, 5.0]],
            speed,
        },
    });
    cfg.safety.mode = SafetyMode::Shield;
    cfg
}

fn hover(b: &ArenaBatch, _: &StepBuffers) -> Vec<f32> {
    vec![0.0; b.template().uavs() * b.template().act_dim()]
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(24))]

    /// Scan hits carry no velocity: held at rest (`hit_speed` 0), a hit closing in on a
    /// hovering UAV never looks like a conflict, and the obstacle runs it down; grown at the
    /// default (half the obstacle's speed), the shield gets the UAV out of its way.
    #[test]
    fn a_moving_obstacle_is_dodged_at_the_default_hit_speed(
        angle in 0.0..std::f64::consts::TAU,
        speed in 0.5f64..1.5,
    ) {
        let (hit, _) = fly(rammed(angle, speed), 1, hover);
        prop_assert_eq!(hit, 0, "auto hit speed: rammed");
        let mut at_rest = rammed(angle, speed);
        at_rest.safety.hit_speed = uav_sim::config::HitSpeed::Fixed(0.0);
        let (hit, _) = fly(at_rest, 1, hover);
        prop_assert!(hit > 0, "hit speed 0: dodged anyway");
    }
}
