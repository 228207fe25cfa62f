//! The `lidar_rate` segment (`observation.range_rate`): each ray's range rate, checked against
//! analytic geometry (a UAV flying straight at a wall), against the UAV's own consecutive scans
//! with sensor noise, and 0 at every episode start, a respawn included.

mod common;

use common::{open, reset_batch, toward_targets};
use uav_sim::{AutoresetMode, DoneMode, scenario};

/// Offsets `(lidar, lidar_rate)` and the rays of a template.
fn segments(t: &uav_sim::arena::Template) -> (usize, usize, usize) {
    let lidar = t.layout.segment("lidar").expect("lidar");
    let rate = t.layout.segment("lidar_rate").expect("lidar_rate");
    (lidar.offset, rate.offset, lidar.len)
}

#[test]
fn a_wall_behind_recedes_at_the_uav_speed() {
    // One UAV at (18, 10) in a 20 × 20 m box flies at its target (2, 10) along −x. Ray 0 looks
    // along +x at the wall x = 20: its range is 20 − x, so its rate is −ẋ. Rays that reach
    // nothing within 10 m on both scans read the max range twice: rate 0.
    let mut cfg = open(1);
    cfg.observation.range_rate = true;
    let (mut b, mut out) = reset_batch(cfg, 1, 3, (DoneMode::Wait, AutoresetMode::SameStep));
    let t = b.template().clone();
    let (_, rate, rays) = segments(&t);
    assert!(out.obs[rate..rate + rays].iter().all(|&r| r == 0.0));
    let speed = t.cfg.uav.speed;
    let mut x = b.arenas()[0].positions()[0].x;
    let mut last = b.arenas()[0].ranges(0).to_vec();
    let mut checked = 0;
    for _ in 0..20 {
        let a = toward_targets(&b, &out);
        b.step(&a, out.outputs()).expect("step");
        let arena = &b.arenas()[0];
        let nx = arena.positions()[0].x;
        let expected = (-(nx - x) / t.cfg.dt / (2.0 * speed)).clamp(-1.0, 1.0);
        let behind = 20.0 - nx;
        if behind < t.cfg.lidar.max_range - 0.5 && behind - (20.0 - x) > 0.0 {
            assert!(
                (f64::from(out.obs[rate]) - expected).abs() < 1e-5,
                "ray 0: {} vs {expected}",
                out.obs[rate]
            );
            assert!(
                expected > 0.4,
                "the UAV flies at its cruise speed: {expected}"
            );
            checked += 1;
        }
        for (k, (r, l)) in arena.ranges(0).iter().zip(&last).enumerate() {
            if r.min(*l) >= t.cfg.lidar.max_range {
                assert_eq!(out.obs[rate + k], 0.0, "ray {k} sees nothing");
            }
        }
        x = nx;
        last = arena.ranges(0).to_vec();
    }
    assert!(checked >= 5, "only {checked} steps with the wall in range");
}

#[test]
fn noise_passes_through_and_each_episode_starts_at_zero() {
    // Noisy, dropping rays on the dynamic preset, UAVs respawning as their episodes end: each
    // rate is the change of the UAV's own two last scans (the `lidar` segments) over dt, and a
    // UAV's first observation of an episode reads 0.
    let mut cfg = scenario::preset("dynamic").expect("preset");
    cfg.lidar.noise_std = 0.05;
    cfg.lidar.dropout = 0.05;
    cfg.observation.range_rate = true;
    cfg.max_steps = 40;
    let (mut b, mut out) = reset_batch(cfg, 2, 11, (DoneMode::Respawn, AutoresetMode::SameStep));
    let t = b.template().clone();
    let (lidar, rate, rays) = segments(&t);
    let (o, max) = (t.obs_dim(), t.cfg.lidar.max_range);
    let norm = 2.0 * t.cfg.uav.speed * t.cfg.dt;
    let (mut starts, mut moving, mut clipped) = (0, 0, 0);
    for _ in 0..100 {
        let last = out.obs.clone();
        let a = toward_targets(&b, &out);
        b.step(&a, out.outputs()).expect("step");
        for slot in 0..out.active.len() {
            let obs = &out.obs[slot * o..(slot + 1) * o];
            if out.episode_start[slot] {
                starts += 1;
                assert!(
                    obs[rate..rate + rays].iter().all(|&r| r == 0.0),
                    "slot {slot}"
                );
                continue;
            }
            if !out.active[slot] {
                continue;
            }
            let before = &last[slot * o..(slot + 1) * o];
            for k in 0..rays {
                let change = f64::from(obs[lidar + k]) - f64::from(before[lidar + k]);
                let expected = (change * max / norm).clamp(-1.0, 1.0);
                let got = f64::from(obs[rate + k]);
                assert!(
                    (got - expected).abs() < 1e-4,
                    "slot {slot} ray {k}: {got} vs {expected}"
                );
                moving += usize::from(got != 0.0);
                clipped += usize::from(got.abs() == 1.0);
            }
        }
    }
    assert!(starts > 0, "no respawn in 100 steps");
    assert!(
        moving > 1000 && clipped > 0,
        "moving {moving}, clipped {clipped}"
    );
}
