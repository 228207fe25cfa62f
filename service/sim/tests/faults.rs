//! LiDAR faults behave as documented in `uav_sim::lidar::faults`: exact rays, exact steps, the
//! documented draw order, and nothing at all when they are off.

mod common;

use rand::{RngExt, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde_json::json;
use uav_sim::config::{
    Blackout, BlindSector, EpisodicFault, FaultReading, LidarFaults, LidarPattern, StuckRays,
};
use uav_sim::lidar::RayPattern;
use uav_sim::lidar::faults::FaultState;
use uav_sim::{AutoresetMode, DoneMode, scenario};

const MAX: f64 = 10.0;

fn dirs(rays: u32) -> Vec<uav_sim::geometry::Vec3> {
    RayPattern::new(&LidarPattern::Planar { rays }).dirs
}

/// A scan that differs at every ray and every step.
fn scan(step: usize, rays: usize) -> Vec<f64> {
    (0..rays)
        .map(|k| 1.0 + ((step * 7 + k * 3) % 80) as f64 * 0.1)
        .collect()
}

/// Runs the fault state over `steps` scans of one UAV; returns what it reported.
fn reported(cfg: &LidarFaults, rays: u32, steps: usize, seed: u64) -> Vec<Vec<f64>> {
    let d = dirs(rays);
    let mut st = FaultState::new(cfg, &d, 1);
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let mut last = vec![0.0; rays as usize];
    let mut out = Vec::new();
    for s in 0..steps {
        let mut r = scan(s, rays as usize);
        st.apply(0, s == 0, &mut rng, MAX, &last, &mut r);
        last.copy_from_slice(&r);
        out.push(r);
    }
    out
}

#[test]
fn a_blind_sector_blanks_exactly_its_rays() {
    let cfg = LidarFaults {
        blind_sector: Some(BlindSector {
            start_deg: 90.0,
            width_deg: 45.0,
            reads: FaultReading::MaxRange,
        }),
        ..LidarFaults::default()
    };
    // 64 rays, 5.625° apart: azimuths 90° (ray 16) to 129.375° (ray 23) are in [90, 135).
    for (s, r) in reported(&cfg, 64, 5, 1).iter().enumerate() {
        let truth = scan(s, 64);
        for k in 0..64 {
            let want = if (16..=23).contains(&k) {
                MAX
            } else {
                truth[k]
            };
            assert_eq!(r[k], want, "step {s} ray {k}");
        }
    }
    // An arc through 0°: [350, 360) ∪ [0, 20) with 36 rays 10° apart is rays 35, 0 and 1.
    let wrap = LidarFaults {
        blind_sector: Some(BlindSector {
            start_deg: 350.0,
            width_deg: 30.0,
            reads: FaultReading::Zero,
        }),
        ..LidarFaults::default()
    };
    let st = FaultState::new(&wrap, &dirs(36), 1);
    let blind: Vec<usize> = (0..36).filter(|k| st.is_blind(*k)).collect();
    assert_eq!(blind, vec![0, 1, 35]);
    let r = &reported(&wrap, 36, 1, 1)[0];
    assert_eq!((r[0], r[1], r[35], r[2]), (0.0, 0.0, 0.0, scan(0, 36)[2]));
}

/// The steps (0-based scan index) on which an episodic fault of probability `p` and duration
/// `k` is active, predicted from the documented draw order: one uniform per scan after the
/// first, drawn only while the fault is not active.
fn predicted_active(p: f64, k: u32, steps: usize, seed: u64) -> Vec<bool> {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let mut left = 0;
    let mut active = vec![false; steps];
    for a in active.iter_mut().skip(1) {
        if left == 0 && rng.random::<f64>() < p {
            left = k;
        }
        if left > 0 {
            left -= 1;
            *a = true;
        }
    }
    active
}

#[test]
fn a_frozen_sensor_repeats_its_last_scan_on_the_documented_steps() {
    let cfg = LidarFaults {
        frozen: Some(EpisodicFault {
            probability: 0.2,
            steps: 3,
        }),
        ..LidarFaults::default()
    };
    let got = reported(&cfg, 16, 200, 9);
    let frozen = predicted_active(0.2, 3, 200, 9);
    assert!(frozen.iter().filter(|f| **f).count() > 20);
    for s in 0..200 {
        if frozen[s] {
            assert_eq!(got[s], got[s - 1], "step {s} should repeat step {}", s - 1);
        } else {
            assert_eq!(got[s], scan(s, 16), "step {s} should be fresh");
        }
    }
}

#[test]
fn a_blackout_reads_its_value_on_every_ray_for_its_steps() {
    let cfg = LidarFaults {
        blackout: Some(Blackout {
            probability: 0.1,
            steps: 4,
            reads: FaultReading::Zero,
        }),
        ..LidarFaults::default()
    };
    let got = reported(&cfg, 16, 300, 4);
    let dark = predicted_active(0.1, 4, 300, 4);
    assert!(dark.iter().filter(|f| **f).count() > 20);
    for s in 0..300 {
        let want = if dark[s] { vec![0.0; 16] } else { scan(s, 16) };
        assert_eq!(got[s], want, "step {s}");
    }
}

#[test]
fn blackout_draws_before_freeze_and_takes_precedence() {
    let cfg = LidarFaults {
        blackout: Some(Blackout {
            probability: 0.1,
            steps: 2,
            reads: FaultReading::MaxRange,
        }),
        frozen: Some(EpisodicFault {
            probability: 0.3,
            steps: 2,
        }),
        ..LidarFaults::default()
    };
    let got = reported(&cfg, 8, 400, 21);
    // Independent replay of the documented order: blackout's draw, then the freeze's.
    let mut rng = ChaCha8Rng::seed_from_u64(21);
    let (mut dark, mut frozen) = (0u32, 0u32);
    let mut last = scan(0, 8);
    assert_eq!(got[0], last);
    for (s, got) in got.iter().enumerate().skip(1) {
        if dark == 0 && rng.random::<f64>() < 0.1 {
            dark = 2;
        }
        if frozen == 0 && rng.random::<f64>() < 0.3 {
            frozen = 2;
        }
        let want = if dark > 0 {
            vec![MAX; 8]
        } else if frozen > 0 {
            last.clone()
        } else {
            scan(s, 8)
        };
        dark = dark.saturating_sub(1);
        frozen = frozen.saturating_sub(1);
        assert_eq!(*got, want, "step {s}");
        last = want;
    }
}

#[test]
fn stuck_rays_hold_their_first_value_for_the_episode() {
    let cfg = LidarFaults {
        stuck: Some(StuckRays { probability: 0.25 }),
        ..LidarFaults::default()
    };
    let got = reported(&cfg, 64, 30, 2);
    let mut rng = ChaCha8Rng::seed_from_u64(2);
    let stuck: Vec<bool> = (0..64).map(|_| rng.random::<f64>() < 0.25).collect();
    assert!(stuck.iter().filter(|s| **s).count() > 5);
    let first = scan(0, 64);
    for (s, r) in got.iter().enumerate() {
        let truth = scan(s, 64);
        for k in 0..64 {
            let want = if stuck[k] { first[k] } else { truth[k] };
            assert_eq!(r[k], want, "step {s} ray {k}");
        }
    }
}

#[test]
fn faults_in_an_arena_are_seeded_and_reach_the_observation() {
    let run = |seed: u64| {
        let cfg = scenario::load(
            Some("paper-crossing"),
            Some(json!({"lidar": {"faults": {
                "frozen": {}, "blackout": {}, "stuck": {},
                "blind_sector": {"start_deg": 0.0, "width_deg": 90.0}
            }}})),
        )
        .expect("config");
        let (mut b, mut out) =
            common::reset_batch(cfg, 2, seed, (DoneMode::Respawn, AutoresetMode::SameStep));
        let lidar = b.template().layout.segment("lidar").expect("lidar").offset;
        let od = b.template().obs_dim();
        let mut obs = Vec::new();
        let actions = vec![0.5f32; 2 * 4 * 2];
        for _ in 0..50 {
            b.step(&actions, out.outputs()).expect("step");
            // Rays 0..=15 cover azimuths [0°, 90°): they read max range, 1 after scaling.
            for row in out.obs.chunks(od) {
                assert!(row[lidar..lidar + 16].iter().all(|x| *x == 1.0));
            }
            obs.extend_from_slice(&out.obs);
        }
        obs
    };
    assert_eq!(run(3), run(3));
    assert_ne!(run(3), run(4));
}

#[test]
fn bad_fault_sections_are_named() {
    let cases = [
        (
            json!({"frozen": {"probability": 1.5}}),
            "lidar.faults.frozen.probability",
        ),
        (json!({"frozen": {"steps": 0}}), "lidar.faults.frozen.steps"),
        (
            json!({"blackout": {"probability": -0.1}}),
            "lidar.faults.blackout.probability",
        ),
        (
            json!({"blind_sector": {"width_deg": 0.0}}),
            "lidar.faults.blind_sector.width_deg",
        ),
        (
            json!({"blind_sector": {"start_deg": 360.0}}),
            "lidar.faults.blind_sector.start_deg",
        ),
        (
            json!({"stuck": {"probability": 2.0}}),
            "lidar.faults.stuck.probability",
        ),
        (
            json!({"blackout": {"reads": "half"}}),
            "lidar.faults.blackout.reads",
        ),
    ];
    for (faults, path) in cases {
        let e =
            scenario::load(None, Some(json!({"lidar": {"faults": faults}}))).expect_err("rejected");
        assert_eq!(e.path, path, "{faults}: {e}");
    }
}
