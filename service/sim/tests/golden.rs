//! Regression: every preset's outputs hash to the values recorded before the safety layer and
//! the LiDAR faults existed (commit 7e8de5b), so with both off nothing changed by a byte.
//!
//! The hashes were produced by running this file against that commit's `uav-sim`
//! (`cargo test -p uav-sim --release --test golden -- --nocapture` prints them). A deliberate
//! change of the simulation's outputs must update them, and say so in its commit.

mod common;

use rand::{RngExt, SeedableRng};
use rand_chacha::ChaCha8Rng;
use uav_sim::{AutoresetMode, DoneMode, scenario};

/// FNV-1a, 64 bits: a fixed, dependency-free hash of a byte stream.
struct Fnv(u64);

impl Fnv {
    fn eat(&mut self, bytes: &[u8]) {
        for b in bytes {
            self.0 ^= u64::from(*b);
            self.0 = self.0.wrapping_mul(0x100_0000_01b3);
        }
    }
}

/// Hash of 80 random-action steps of 4 arenas of `preset` with a noisy LiDAR: observations,
/// rewards, flags and the metrics of every ended episode.
fn trajectory_hash(preset: &str, done_mode: DoneMode, autoreset: AutoresetMode) -> u64 {
    let mut cfg = scenario::preset(preset).expect("preset");
    cfg.lidar.noise_std = 0.05;
    cfg.lidar.dropout = 0.02;
    let (mut batch, mut out) = common::reset_batch(cfg, 4, 11, (done_mode, autoreset));
    let t = batch.template().clone();
    let mut h = Fnv(0xcbf2_9ce4_8422_2325);
    out.obs.iter().for_each(|x| h.eat(&x.to_le_bytes()));
    let mut rng = ChaCha8Rng::seed_from_u64(3);
    let mut actions = vec![0.0f32; 4 * t.uavs() * t.act_dim()];
    for _ in 0..80 {
        actions
            .iter_mut()
            .for_each(|a| *a = rng.random_range(-1.2..1.2));
        batch.step(&actions, out.outputs()).expect("step");
        out.obs.iter().for_each(|x| h.eat(&x.to_le_bytes()));
        out.reward.iter().for_each(|x| h.eat(&x.to_le_bytes()));
        for flags in [
            &out.terminated,
            &out.truncated,
            &out.active,
            &out.episode_start,
            &out.arena_done,
        ] {
            flags.iter().for_each(|b| h.eat(&[u8::from(*b)]));
        }
        for arena in batch.arenas() {
            for f in arena.finished() {
                let m = f.metrics;
                h.eat(&(f.uav as u64).to_le_bytes());
                for v in [
                    m.episode_return,
                    m.min_separation,
                    m.min_clearance,
                    m.path_length,
                    m.energy,
                ] {
                    h.eat(&v.to_le_bytes());
                }
                h.eat(&m.length.to_le_bytes());
                h.eat(&m.collisions.to_le_bytes());
                f.final_observation
                    .iter()
                    .for_each(|x| h.eat(&x.to_le_bytes()));
            }
        }
    }
    h.0
}

const PRESETS: [&str; 6] = [
    "paper-crossing",
    "dense-static",
    "dynamic",
    "swarm-16",
    "city-3d",
    "open",
];

/// (preset, WAIT + SAME_STEP, RESPAWN + NEXT_STEP), recorded at commit 7e8de5b.
const RECORDED: [(&str, u64, u64); 6] = [
    ("paper-crossing", 0x61eae42440e5fc12, 0x12f9a7f78835025d),
    ("dense-static", 0x74eaa0d9e6ec550c, 0x65ad9fbe74d84403),
    ("dynamic", 0xb0f7cd914207bbd4, 0x61d7abda721bbf25),
    ("swarm-16", 0x4fc7fb3b877ddcb5, 0x2ffaf7e9eb2166e1),
    ("city-3d", 0x0e3abf6dd1ceff64, 0x514eec7cb5d42d00),
    ("open", 0xc08adc92f39ab0c5, 0xc08adc92f39ab0c5),
];

#[test]
fn every_preset_hashes_as_before_the_safety_layer() {
    let mut got = Vec::new();
    for p in PRESETS {
        let wait = trajectory_hash(p, DoneMode::Wait, AutoresetMode::SameStep);
        let respawn = trajectory_hash(p, DoneMode::Respawn, AutoresetMode::NextStep);
        println!("    (\"{p}\", {wait:#018x}, {respawn:#018x}),");
        got.push((p, wait, respawn));
    }
    assert_eq!(got, RECORDED);
}
