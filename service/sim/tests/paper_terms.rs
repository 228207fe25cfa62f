//! The paper, term by term: one test per row of the README table "The paper, term by term".
//!
//! Each test builds a hand-made scene through the public API (a preset, `set_uav`,
//! `set_obstacles`), steps it, and compares what the sim outputs with a value computed here by
//! hand geometry from the paper's words and our documented reading of them. If a reading
//! changes, the test of its row and the README row change together.

mod common;
use common::open;

use std::f64::consts::{FRAC_PI_2, PI, TAU};

use uav_sim::config::ScenarioConfig;
use uav_sim::geometry::{Shape, Vec3};
use uav_sim::obstacle::{Motion, Obstacle};
use uav_sim::{
    ArenaBatch, AutoresetMode, BatchOptions, CollisionKind, DoneMode, EpisodeEnd, StepBuffers,
    scenario,
};

/// Rewards are f32 on the wire.
const EPS: f64 = 1e-5;
/// Cruise speed × dt of the presets: how far an action of norm 1 flies in one step.
const STRIDE: f64 = 2.0 * 0.1;
/// The altitude every preset UAV flies at.
const Z: f64 = 2.5;

/// One arena of `cfg`, reset, with its episodes never restarted behind the test's back.
fn arena(cfg: ScenarioConfig) -> (ArenaBatch, StepBuffers) {
    common::reset_batch(cfg, 1, 7, (DoneMode::Wait, AutoresetMode::Disabled))
}

fn place(b: &mut ArenaBatch, uav: usize, position: Vec3, target: Vec3) {
    b.arena_mut(0)
        .expect("arena")
        .set_uav(uav, position, target);
}

fn cylinder(x: f64, y: f64, radius: f64) -> Obstacle {
    Obstacle {
        shape: Shape::Cylinder {
            radius,
            half_height: 3.0,
        },
        center: Vec3::new(x, y, 3.0),
        motion: Motion::Static,
    }
}

/// Steps the arena once with `actions` and returns each UAV's reward.
fn step(b: &mut ArenaBatch, out: &mut StepBuffers, actions: &[f32]) -> Vec<f64> {
    b.step(actions, out.outputs()).expect("step");
    out.reward.iter().map(|r| f64::from(*r)).collect()
}

fn assert_close(got: f64, expected: f64, what: &str) {
    assert!(
        (got - expected).abs() < EPS,
        "{what}: got {got}, expected {expected}"
    );
}

/// §IV-B "Approaching Target: +10 per step if moving toward the target" and "Moving Away
/// Penalty: -5 per step": a fixed +10 or −5 whatever the length of the step.
#[test]
fn approach_pays_10_and_retreat_costs_5_per_step() {
    let (mut b, mut out) = arena(open(1));
    place(&mut b, 0, Vec3::new(5.0, 10.0, Z), Vec3::new(15.0, 10.0, Z));
    // Toward at full speed, then at a tenth of it (same direction: no smoothness charge).
    assert_close(
        step(&mut b, &mut out, &[1.0, 0.0])[0],
        10.0 - 0.1,
        "first step toward",
    );
    assert_close(
        step(&mut b, &mut out, &[1.0, 0.0])[0],
        10.0,
        "full step toward",
    );
    let slow = step(&mut b, &mut out, &[0.1, 0.0])[0];
    assert_close(slow, 10.0 - 0.1 * 0.9, "a tenth of a step toward");
    // Away: −5, and the reversal's action change (0.1 → −1) is charged once.
    assert_close(
        step(&mut b, &mut out, &[-1.0, 0.0])[0],
        -5.0 - 0.1 * 1.1,
        "reversal",
    );
    assert_close(
        step(&mut b, &mut out, &[-1.0, 0.0])[0],
        -5.0,
        "full step away",
    );
}

/// Our reading: a step that leaves the target distance unchanged (hovering) earns neither.
#[test]
fn hovering_earns_neither_approach_nor_retreat() {
    let (mut b, mut out) = arena(open(1));
    place(&mut b, 0, Vec3::new(5.0, 10.0, Z), Vec3::new(15.0, 10.0, Z));
    for k in 0..5 {
        assert_eq!(
            step(&mut b, &mut out, &[0.0, 0.0])[0],
            0.0,
            "hover step {k}"
        );
    }
    let p = b.arena(0).expect("arena").positions()[0];
    assert_eq!(p, Vec3::new(5.0, 10.0, Z), "a zero action does not move");
}

/// §IV-B "Smooth Trajectory Penalty: -0.1 per step to encourage stable motion", read as
/// −0.1 × ‖aₜ − aₜ₋₁‖ (the action before an episode's first step is 0).
#[test]
fn smoothness_is_a_tenth_of_the_action_change() {
    let (mut b, mut out) = arena(open(1));
    // Target up and to the right: +x and +y both approach it.
    place(&mut b, 0, Vec3::new(5.0, 5.0, Z), Vec3::new(15.0, 15.0, Z));
    let plan: [([f32; 2], f64); 5] = [
        ([1.0, 0.0], 1.0),                      // from rest
        ([1.0, 0.0], 0.0),                      // steady: no charge at all
        ([0.0, 1.0], 2.0_f64.sqrt()),           // a right-angle turn
        ([0.0, 0.5], 0.5),                      // slowing down
        ([0.6, 0.8], (0.36_f64 + 0.09).sqrt()), // (0, 0.5) → (0.6, 0.8)
    ];
    for (k, (a, change)) in plan.iter().enumerate() {
        let r = step(&mut b, &mut out, a)[0];
        assert_close(
            r,
            10.0 - 0.1 * change,
            &format!("step {k}, ‖Δa‖ = {change}"),
        );
    }
    // Clipped actions: (3, 4) flies as (0.6, 0.8), so after (0.6, 0.8) it changes nothing.
    assert_close(
        step(&mut b, &mut out, &[3.0, 4.0])[0],
        10.0,
        "clipped, same direction",
    );
}

/// §IV-B "Collision Penalty: -5 per step if within 2.0 units of another UAV or obstacle",
/// measured from the UAV's centre to the other body's surface (not centre to centre).
#[test]
fn proximity_is_measured_to_surfaces() {
    let mut cfg = open(3);
    cfg.collision.ends_episode = false;
    let radius = cfg.uav.radius;
    let (mut b, mut out) = arena(cfg);
    let far = Vec3::new(18.0, 18.0, Z);
    // UAV 0: 2.8 m from the axis of a cylinder of radius 1, so 1.8 m from its surface.
    b.arena_mut(0)
        .expect("arena")
        .set_obstacles(vec![cylinder(5.0, 5.0, 1.0)]);
    place(&mut b, 0, Vec3::new(5.0 + 2.8, 5.0, Z), far);
    // UAVs 1 and 2: centres 2.2 m apart, so 2.2 − radius = 1.9 m from each other's body.
    place(&mut b, 1, Vec3::new(5.0, 15.0, Z), far);
    place(&mut b, 2, Vec3::new(5.0 + 2.2, 15.0, Z), far);
    assert_eq!(radius, 0.3);
    assert_eq!(step(&mut b, &mut out, &[0.0; 6]), vec![-5.0, -5.0, -5.0]);

    // 2.1 m from each surface (3.1 m from the axis, 2.4 m between centres): no penalty.
    place(&mut b, 0, Vec3::new(5.0 + 3.1, 5.0, Z), far);
    place(&mut b, 2, Vec3::new(5.0 + 2.4, 15.0, Z), far);
    assert_eq!(step(&mut b, &mut out, &[0.0; 6]), vec![0.0, 0.0, 0.0]);
}

/// §III "A collision occurs whenever the Euclidean distance is smaller than a predefined
/// threshold distance between the UAV pose and the obstacle pose" (d < d_limit), read as the
/// distance from the centre to the other body's surface: two UAVs of radius 0.3 with d_limit
/// 0.3 collide below 0.6 m between centres.
#[test]
fn collisions_are_measured_to_surfaces() {
    let cfg = open(4);
    let (radius, d_limit) = (cfg.uav.radius, cfg.collision.d_limit);
    assert_eq!((radius, d_limit), (0.3, 0.3));
    let (mut b, mut out) = arena(cfg);
    let far = Vec3::new(18.0, 18.0, Z);
    b.arena_mut(0)
        .expect("arena")
        .set_obstacles(vec![cylinder(15.0, 5.0, 1.0)]);
    // 0.56 m apart: more than d_limit between centres, less than radius + d_limit.
    place(&mut b, 0, Vec3::new(5.0, 5.0, Z), far);
    place(&mut b, 1, Vec3::new(5.56, 5.0, Z), far);
    // 1.25 m from the cylinder's axis: 0.25 m from its surface.
    place(&mut b, 2, Vec3::new(15.0 - 1.25, 5.0, Z), far);
    // Far from everything.
    place(&mut b, 3, Vec3::new(5.0, 15.0, Z), far);
    b.step(&[0.0; 8], out.outputs()).expect("step");
    assert_eq!(out.terminated, vec![true, true, true, false]);
    let a = b.arena(0).expect("arena");
    let kinds: Vec<_> = a
        .finished()
        .map(|f| (f.uav, f.end, f.metrics.first_collision))
        .collect();
    assert_eq!(
        kinds,
        vec![
            (0, EpisodeEnd::Collided, Some(CollisionKind::Uav)),
            (1, EpisodeEnd::Collided, Some(CollisionKind::Uav)),
            (2, EpisodeEnd::Collided, Some(CollisionKind::Obstacle)),
        ]
    );

    // 0.64 m apart: 0.64 − radius = 0.34 m from the other's body, above d_limit.
    let (mut b, mut out) = arena(open(2));
    place(&mut b, 0, Vec3::new(5.0, 5.0, Z), far);
    place(&mut b, 1, Vec3::new(5.64, 5.0, Z), far);
    b.step(&[0.0; 4], out.outputs()).expect("step");
    assert_eq!(out.terminated, vec![false, false]);
}

/// Our reading: walls do not count for the proximity penalty (the paper names "another UAV or
/// obstacle"); `reward.proximity_includes_walls` makes them count.
#[test]
fn walls_do_not_count_for_proximity() {
    let position = Vec3::new(1.0, 10.0, Z); // 1 m from the wall x = 0, beyond d_limit
    let target = Vec3::new(15.0, 10.0, Z);
    let (mut b, mut out) = arena(open(1));
    place(&mut b, 0, position, target);
    assert_eq!(step(&mut b, &mut out, &[0.0, 0.0])[0], 0.0);

    let mut cfg = open(1);
    cfg.reward.proximity_includes_walls = true;
    let (mut b, mut out) = arena(cfg);
    place(&mut b, 0, position, target);
    assert_eq!(step(&mut b, &mut out, &[0.0, 0.0])[0], -5.0);
    assert!(!out.terminated[0], "1 m from a wall is no collision");
}

/// §IV-B "Target Reached Reward: +10 when successfully reaching the goal", paid on top of the
/// step's approach +10; reaching means ending a step within `goal_radius` (0.5 m) of it.
#[test]
fn arrival_pays_10_on_top_of_the_approach() {
    let (mut b, mut out) = arena(open(1));
    // 0.8 m short: the first step ends 0.6 m away (not there), the second 0.4 m away.
    place(
        &mut b,
        0,
        Vec3::new(10.0, 10.0, Z),
        Vec3::new(10.8, 10.0, Z),
    );
    assert_close(
        step(&mut b, &mut out, &[1.0, 0.0])[0],
        10.0 - 0.1,
        "0.6 m away",
    );
    assert!(!out.terminated[0]);
    assert_close(
        step(&mut b, &mut out, &[1.0, 0.0])[0],
        10.0 + 10.0,
        "0.4 m away",
    );
    assert!(out.terminated[0]);
    let f = b.arena(0).expect("arena").finished().next().expect("ended");
    assert_eq!(f.end, EpisodeEnd::Reached);
}

/// Our reading: the paper preset has no terminal collision penalty; a collision step costs what
/// the proximity term charges (−5, the bodies being within 2 m) and ends the episode.
#[test]
fn the_paper_preset_has_no_terminal_collision_penalty() {
    let (mut b, mut out) = arena(open(2));
    let far = Vec3::new(18.0, 18.0, Z);
    place(&mut b, 0, Vec3::new(5.0, 5.0, Z), far);
    place(&mut b, 1, Vec3::new(5.5, 5.0, Z), far);
    assert_eq!(step(&mut b, &mut out, &[0.0; 4]), vec![-5.0, -5.0]);
    assert_eq!(out.terminated, vec![true, true]);
}

/// §III "a constant speed for the UAVs", read as: an action of norm ≥ 1 flies at the cruise
/// speed in its direction, a shorter one at |a| × cruise speed (velocity follows at once).
#[test]
fn an_action_flies_at_its_norm_times_the_cruise_speed() {
    let (mut b, mut out) = arena(open(3));
    let far = Vec3::new(18.0, 18.0, Z);
    let starts = [
        Vec3::new(3.0, 3.0, Z),
        Vec3::new(3.0, 10.0, Z),
        Vec3::new(3.0, 16.0, Z),
    ];
    for (i, p) in starts.iter().enumerate() {
        place(&mut b, i, *p, far);
    }
    // Half an action, a unit one, and one of norm 5 (clipped to the unit (0.6, 0.8)).
    b.step(&[0.5, 0.0, 0.0, 1.0, 3.0, 4.0], out.outputs())
        .expect("step");
    let a = b.arena(0).expect("arena");
    let moved: Vec<Vec3> = a
        .positions()
        .iter()
        .zip(&starts)
        .map(|(p, s)| *p - *s)
        .collect();
    let expected = [
        Vec3::new(0.5 * STRIDE, 0.0, 0.0),
        Vec3::new(0.0, STRIDE, 0.0),
        Vec3::new(0.6 * STRIDE, 0.8 * STRIDE, 0.0),
    ];
    for (i, (m, e)) in moved.iter().zip(&expected).enumerate() {
        assert!(
            (*m - *e).length() < 1e-12,
            "UAV {i}: moved {m}, expected {e}"
        );
    }
    let speeds: Vec<f64> = a.velocities().iter().map(|v| v.length()).collect();
    for (got, want) in speeds.iter().zip([1.0, 2.0, 2.0]) {
        assert!(
            (got - want).abs() < 1e-12,
            "speed {got}, expected {want} m/s"
        );
    }
}

/// §IV-B "The UAVs start at a fixed initial position with spacing constraints"; `paper-crossing`
/// instead puts the starts on a circle of radius 8 m around the box centre, targets opposite,
/// rotates the circle at random at each reset, jitters each slot by up to ±0.15 rad, and
/// redraws the obstacles.
#[test]
fn paper_crossing_rotates_and_jitters_its_circle_at_each_reset() {
    let cfg = scenario::preset("paper-crossing").expect("preset");
    let centre = Vec3::new(10.0, 10.0, Z);
    let mut b = ArenaBatch::new(
        cfg,
        BatchOptions {
            num_arenas: 1,
            seed: 1,
            done_mode: DoneMode::Wait,
            autoreset: AutoresetMode::Disabled,
        },
    )
    .expect("batch");
    let mut out = StepBuffers::new(&b);
    let (mut first_angles, mut largest_jitter) = (Vec::new(), 0.0_f64);
    let mut obstacle_sets = Vec::new();
    for _ in 0..20 {
        b.reset(None, &[], &mut out.obs, &mut out.active)
            .expect("reset");
        let a = b.arena(0).expect("arena");
        let angles: Vec<f64> = a
            .positions()
            .iter()
            .zip(a.targets())
            .map(|(p, t)| {
                assert!(
                    ((*p - centre).length() - 8.0).abs() < 1e-9,
                    "start {p} on the circle"
                );
                assert!(
                    (*p + *t - centre * 2.0).length() < 1e-9,
                    "target {t} opposite {p}"
                );
                (p.y - centre.y).atan2(p.x - centre.x)
            })
            .collect();
        for k in 0..4 {
            let gap = (angles[(k + 1) % 4] - angles[k]).rem_euclid(TAU);
            assert!((gap - FRAC_PI_2).abs() <= 0.3 + 1e-9, "slot gap {gap}");
            largest_jitter = largest_jitter.max((gap - FRAC_PI_2).abs());
        }
        first_angles.push(angles[0].rem_euclid(TAU));
        let centres: Vec<Vec3> = a.obstacles().iter().map(|o| o.center).collect();
        assert_eq!(centres.len(), 4, "4 static obstacles");
        obstacle_sets.push(centres);
    }
    assert!(largest_jitter > 0.01, "the slots are jittered");
    let spread = first_angles.iter().copied().fold(f64::MIN, f64::max)
        - first_angles.iter().copied().fold(f64::MAX, f64::min);
    assert!(
        spread > PI,
        "the circle is rotated at random: UAV 0 spans {spread} rad"
    );
    assert!(
        obstacle_sets.windows(2).all(|w| w[0] != w[1]),
        "every reset redraws the obstacles"
    );
}

/// Our metric `path_efficiency` = straight-line distance ÷ distance flown, capped at 1: arrival
/// counts within 0.5 m of the target, so a straight flight is shorter than the straight line.
#[test]
fn path_efficiency_is_capped_at_1() {
    let (mut b, mut out) = arena(open(1));
    // One UAV on a fixed circle of radius 8: start (18, 10), target (2, 10), 16 m apart.
    let a = b.arena(0).expect("arena");
    assert_eq!(a.positions()[0], Vec3::new(18.0, 10.0, Z));
    assert_eq!(a.targets()[0], Vec3::new(2.0, 10.0, Z));
    // Straight at it: 16 − 0.2 k m away after k steps, within 0.5 m first at k = 78 (0.4 m).
    let mut steps = 0;
    while !out.terminated[0] {
        step(&mut b, &mut out, &[-1.0, 0.0]);
        steps += 1;
        assert!(steps <= 78, "not reached after 78 steps");
    }
    assert_eq!(steps, 78);
    let f = b.arena(0).expect("arena").finished().next().expect("ended");
    assert_eq!(f.end, EpisodeEnd::Reached);
    let flown = 78.0 * STRIDE;
    assert!((f.metrics.path_length - flown).abs() < 1e-9);
    assert_eq!(f.metrics.straight_line, 16.0);
    assert!(16.0 / flown > 1.02, "the raw ratio exceeds 1");
    assert_eq!(f.metrics.path_efficiency(), 1.0);
}

/// §V-A "LiDAR sensors for perception": 64 horizontal rays (ray k at azimuth 2πk/64 from +x)
/// of 10 m range from the UAV's centre, hitting the walls, obstacles and other UAVs.
#[test]
fn the_lidar_is_64_planar_rays_of_10_metres() {
    let (mut b, mut out) = arena(open(2));
    let far = Vec3::new(10.0, 10.0, Z);
    place(&mut b, 0, Vec3::new(4.0, 10.0, Z), far);
    place(&mut b, 1, Vec3::new(4.0, 13.0, Z), far); // 3 m along +y: its sphere 2.7 m away
    step(&mut b, &mut out, &[0.0; 4]);
    let ranges = b.arena(0).expect("arena").ranges(0);
    assert_eq!(ranges.len(), 64);
    let expected = [
        (0, 10.0),                  // +x: the far wall is 16 m away, beyond the range
        (16, 3.0 - 0.3),            // +y: UAV 1's body
        (24, 4.0 * 2.0_f64.sqrt()), // 135°: the wall x = 0 after 4 / cos 45° m
        (32, 4.0),                  // −x: the wall x = 0
        (48, 10.0),                 // −y: the wall y = 0, exactly at the range
    ];
    for (k, want) in expected {
        assert!(
            (ranges[k] - want).abs() < 1e-9,
            "ray {k}: {} vs {want}",
            ranges[k]
        );
    }
}

/// Our reading: the walls are solid from both sides. A UAV outside the box (possible only when
/// collisions do not end the episode) sees the box's surface from outside: a ray back into the
/// box reads the near wall, a ray that misses the box reads the range.
#[test]
fn outside_the_box_the_walls_are_seen_from_outside() {
    let mut cfg = open(1);
    cfg.collision.ends_episode = false;
    let max_range = cfg.lidar.max_range;
    let (mut b, mut out) = arena(cfg);
    // 1 m outside the wall x = 0, at mid-height of the box's y extent.
    place(
        &mut b,
        0,
        Vec3::new(-1.0, 10.0, Z),
        Vec3::new(10.0, 10.0, Z),
    );
    step(&mut b, &mut out, &[0.0, 0.0]);
    assert!(!out.terminated[0] && out.active[0], "still flying");
    let ranges = b.arena(0).expect("arena").ranges(0);
    assert_eq!(ranges.len(), 64);
    // Ray 0 points along +x, into the box: the wall x = 0 is 1 m away.
    assert!((ranges[0] - 1.0).abs() < 1e-12, "+x: {}", ranges[0]);
    // Ray 8 at 45°: it enters the box through x = 0 after 1 / cos 45° m.
    assert!(
        (ranges[8] - 2.0_f64.sqrt()).abs() < 1e-9,
        "45°: {}",
        ranges[8]
    );
    // Rays along ±y run beside the box and the ray along −x leads away: nothing to see.
    for k in [16, 32, 48] {
        assert_eq!(ranges[k], max_range, "ray {k}");
    }
}

/// §V-A "a 20-meter by 20-meter delimited area": the box of `paper-crossing` is 20 × 20 m (and
/// 10 m tall); a UAV closer than d_limit to its wall x = 20 collides with the wall.
#[test]
fn the_area_is_20_by_20_metres() {
    let far = Vec3::new(10.0, 10.0, Z);
    for (x, collides) in [(19.75, true), (19.65, false)] {
        let (mut b, mut out) = arena(open(1));
        place(&mut b, 0, Vec3::new(x, 10.0, Z), far);
        b.step(&[0.0, 0.0], out.outputs()).expect("step");
        assert_eq!(
            out.terminated[0],
            collides,
            "x = {x}: {} m from the wall",
            20.0 - x
        );
        if collides {
            let a = b.arena(0).expect("arena");
            let f = a.finished().next().expect("ended");
            assert_eq!(f.metrics.first_collision, Some(CollisionKind::Wall));
        }
    }
}

/// §IV-B "a maximum length of 300 steps per UAV": a hovering UAV is truncated on step 300.
#[test]
fn episodes_are_truncated_at_300_steps() {
    let (mut b, mut out) = arena(scenario::preset("paper-crossing").expect("preset"));
    let u = b.template().uavs();
    let hover = vec![0.0_f32; u * 2];
    for k in 1..=300 {
        b.step(&hover, out.outputs()).expect("step");
        assert!(out.terminated.iter().all(|t| !t), "step {k}");
        assert_eq!(out.truncated.iter().all(|t| *t), k == 300, "step {k}");
    }
}

/// §V-A "a control scheme based on velocities in the XY plane, eliminating movements in the Z
/// coordinate": actions are {dx, dy} and the altitude never changes.
#[test]
fn actions_are_planar_at_one_altitude() {
    let (mut b, mut out) = arena(open(2));
    assert_eq!(b.template().act_dim(), 2);
    let starts: Vec<Vec3> = b.arena(0).expect("arena").positions().to_vec();
    for _ in 0..10 {
        b.step(&[0.3, 1.0, -0.5, -0.5], out.outputs())
            .expect("step");
    }
    assert!(out.active.iter().all(|a| *a), "still flying");
    for (p, s) in b.arena(0).expect("arena").positions().iter().zip(&starts) {
        assert_eq!(p.z, Z, "altitude kept");
        assert!((*p - *s).length() > 0.9, "moved in the plane: {s} -> {p}");
    }
}
