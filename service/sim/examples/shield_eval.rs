//! Straight-to-goal on `paper-crossing`, 100 arena episodes, with and without the safety
//! shield, clean and under sensor noise and each LiDAR fault at its documented default:
//! collisions per arena episode (UAV collision steps summed over its 4 UAVs) and the share of
//! UAVs that reach their target.
//!
//! `cargo run --release -p uav-sim --example shield_eval`. Figures go to BENCHMARKS.md.

use serde_json::{Value, json};
use uav_sim::{ArenaBatch, AutoresetMode, BatchOptions, DoneMode, StepBuffers, scenario};

/// (collisions per arena episode, reached share, intervention steps per UAV episode).
fn evaluate(overrides: Value, episodes: usize) -> (f64, f64, f64) {
    let cfg = scenario::load(Some("paper-crossing"), Some(overrides)).expect("valid config");
    let mut b = ArenaBatch::new(
        cfg,
        BatchOptions {
            num_arenas: episodes,
            seed: 1000,
            done_mode: DoneMode::Wait,
            autoreset: AutoresetMode::SameStep,
        },
    )
    .expect("batch");
    let t = b.template().clone();
    let mut out = StepBuffers::new(&b);
    b.reset(None, &[], &mut out.obs, &mut out.active)
        .expect("reset");
    let target = t.layout.segment("target_direction").expect("seg").offset;
    let (od, ad) = (t.obs_dim(), t.act_dim());
    let (mut collisions, mut reached, mut uav_episodes, mut flagged) = (0u64, 0u64, 0u64, 0u64);
    let mut done = vec![false; episodes];
    let mut actions = vec![0.0f32; episodes * t.uavs() * ad];
    for _ in 0..=t.cfg.max_steps {
        for (k, a) in actions.chunks_mut(ad).enumerate() {
            a.copy_from_slice(&out.obs[k * od + target..k * od + target + ad]);
        }
        // An arena that ended restarts by itself (SAME_STEP); only its first episode counts.
        b.step(&actions, out.outputs()).expect("step");
        for (i, arena) in b.arenas().iter().enumerate() {
            if done[i] {
                continue;
            }
            for f in arena.finished() {
                collisions += u64::from(f.metrics.collisions);
                reached += u64::from(f.metrics.reached);
                flagged += u64::from(f.metrics.intervention_steps);
                uav_episodes += 1;
            }
            if out.arena_done[i] {
                done[i] = true;
            }
        }
    }
    (
        collisions as f64 / episodes as f64,
        reached as f64 / uav_episodes.max(1) as f64,
        flagged as f64 / uav_episodes.max(1) as f64,
    )
}

fn main() {
    let shield = json!({"mode": "shield"});
    let noisy = json!({"noise_std": 0.2, "dropout": 0.2});
    let cases = [
        ("straight", json!({})),
        ("straight + shield", json!({"safety": shield})),
        (
            "straight + shield, σ 0.2 m, dropout 0.2",
            json!({"safety": shield, "lidar": noisy}),
        ),
        (
            "straight + shield, frozen",
            json!({"safety": shield, "lidar": {"faults": {"frozen": {}}}}),
        ),
        (
            "straight + shield, blackout",
            json!({"safety": shield, "lidar": {"faults": {"blackout": {}}}}),
        ),
        (
            "straight + shield, blind sector",
            json!({"safety": shield, "lidar": {"faults": {"blind_sector": {}}}}),
        ),
        (
            "straight + shield, stuck rays",
            json!({"safety": shield, "lidar": {"faults": {"stuck": {}}}}),
        ),
        (
            "straight + cooperative shield (2 neighbours)",
            json!({"safety": {"mode": "shield", "cooperative": true},
                   "observation": {"neighbors": 2}}),
        ),
    ];
    println!("| policy | collisions / episode | reached | flagged steps / UAV episode |");
    println!("|---|---|---|---|");
    for (name, overrides) in cases {
        let (c, r, f) = evaluate(overrides, 100);
        println!("| {name} | {c:.2} | {:.1} % | {f:.1} |", 100.0 * r);
    }
}
