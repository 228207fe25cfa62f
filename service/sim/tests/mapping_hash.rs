//! Every output of a mapping arena, byte for byte, against hashes recorded from the mapping code
//! before its speed work (main at 211037f): observations (`map_crop` and `map_overview`
//! included), rewards, episode flags, the ended episodes' metrics ([`uav_sim::MappingMetrics`]
//! included), and what the arena's [`uav_sim::mapping::MapState`] shows a reader (every UAV's
//! counts, the deliveries, the team's record, coverage and gains), over configurations that
//! cover the link (range 0, small and large; losses; latency; sharing period), planar and 3-D
//! grids, LiDAR faults and respawns.
//!
//! Any changed byte fails the test: [`LONG`] steps of each configuration, on every `cargo test`
//! (about 20 s in the dev profile, which optimizes the sim), with a checkpoint after [`SHORT`]
//! steps that tells an early divergence from a late one. `MAPPING_HASH_PRINT=1` prints the table
//! of hashes (to re-record it, only after a deliberate change of the mapping's semantics).

mod common;

use rand::{RngExt, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde_json::json;
use uav_sim::{ArenaBatch, AutoresetMode, DoneMode, ScenarioConfig, StepBuffers, scenario};

/// Steps to the first checkpoint.
const SHORT: usize = 250;
/// Steps of a run.
const LONG: usize = 2_000;

/// A 64-bit hash fed word by word (FNV-1a's constants on words: stable across Rust versions,
/// unlike `DefaultHasher`).
struct Hash(u64);

impl Hash {
    fn word(&mut self, w: u64) {
        self.0 = (self.0 ^ w)
            .wrapping_mul(0x0000_0100_0000_01b3)
            .rotate_left(29);
    }

    fn f32s(&mut self, xs: &[f32]) {
        self.word(xs.len() as u64);
        xs.iter().for_each(|x| self.word(u64::from(x.to_bits())));
    }

    fn bools(&mut self, xs: &[bool]) {
        self.word(xs.len() as u64);
        xs.iter().for_each(|x| self.word(u64::from(*x)));
    }

    fn u16s(&mut self, xs: &[u16]) {
        self.word(xs.len() as u64);
        for c in xs.chunks(4) {
            let w = c
                .iter()
                .enumerate()
                .fold(0_u64, |w, (k, x)| w | u64::from(*x) << (16 * k));
            self.word(w);
        }
    }

    fn f64(&mut self, x: f64) {
        self.word(x.to_bits());
    }

    fn text(&mut self, s: &str) {
        self.word(s.len() as u64);
        s.bytes().for_each(|b| self.word(u64::from(b)));
    }
}

/// One configuration: its name, its config, arenas, done and autoreset modes.
struct Case {
    name: &'static str,
    cfg: ScenarioConfig,
    arenas: usize,
    modes: (DoneMode, AutoresetMode),
}

fn preset(name: &str, patch: serde_json::Value) -> ScenarioConfig {
    let mut cfg = scenario::preset(name).expect("preset");
    let mut value = serde_json::to_value(&cfg).expect("serialize");
    merge(&mut value, patch);
    cfg = serde_json::from_value(value).expect("patched config");
    cfg.validate().expect("valid config");
    cfg
}

fn merge(a: &mut serde_json::Value, b: serde_json::Value) {
    match (a, b) {
        (serde_json::Value::Object(a), serde_json::Value::Object(b)) => {
            for (k, v) in b {
                merge(a.entry(k).or_insert(serde_json::Value::Null), v);
            }
        }
        (a, b) => *a = b,
    }
}

/// Every LiDAR fault, often.
fn faults() -> serde_json::Value {
    json!({
        "frozen": {"probability": 0.03, "steps": 4},
        "blackout": {"probability": 0.02, "steps": 3, "reads": "max_range"},
        "blind_sector": {"start_deg": 30.0, "width_deg": 40.0, "reads": "zero"},
        "stuck": {"probability": 0.1},
    })
}

fn cases() -> Vec<Case> {
    let respawn = (DoneMode::Respawn, AutoresetMode::SameStep);
    let wait = (DoneMode::Wait, AutoresetMode::SameStep);
    let next = (DoneMode::Wait, AutoresetMode::NextStep);
    let noisy = json!({"noise_std": 0.05, "dropout": 0.05});
    let mapping = |m: serde_json::Value| {
        let mut base = json!({"enabled": true, "observe_crop": 9, "observe_overview": 5,
            "overview_block": 4});
        merge(&mut base, m);
        base
    };
    vec![
        Case {
            name: "crossing-default",
            cfg: preset(
                "paper-crossing",
                json!({"mapping": mapping(json!({})), "lidar": noisy}),
            ),
            arenas: 1,
            modes: wait,
        },
        Case {
            name: "crossing-range0",
            cfg: preset(
                "paper-crossing",
                json!({"mapping": mapping(json!({"comm_range": 0.0})), "lidar": noisy}),
            ),
            arenas: 1,
            modes: respawn,
        },
        Case {
            name: "crossing-small-drop-latency",
            cfg: preset(
                "paper-crossing",
                json!({"mapping": mapping(json!({"comm_range": 5.0, "drop_prob": 0.3,
                    "latency": 3})), "lidar": noisy}),
            ),
            arenas: 2,
            modes: respawn,
        },
        Case {
            name: "crossing-large-drop-share5",
            cfg: preset(
                "paper-crossing",
                json!({"mapping": mapping(json!({"comm_range": 40.0, "drop_prob": 0.3,
                    "share_every": 5})), "lidar": noisy}),
            ),
            arenas: 1,
            modes: next,
        },
        Case {
            name: "crossing-latency7-share2-half-metre",
            cfg: preset(
                "paper-crossing",
                json!({"mapping": mapping(json!({"comm_range": 12.0, "latency": 7,
                    "share_every": 2, "cell_size": 0.5})), "lidar": noisy}),
            ),
            arenas: 1,
            modes: respawn,
        },
        Case {
            name: "crossing-faults-latency3-share5",
            cfg: preset(
                "paper-crossing",
                json!({"mapping": mapping(json!({"comm_range": 40.0, "latency": 3,
                    "share_every": 5, "drop_prob": 0.3})),
                    "lidar": {"noise_std": 0.05, "dropout": 0.05, "faults": faults()}}),
            ),
            arenas: 1,
            modes: respawn,
        },
        Case {
            name: "swarm16-share1",
            cfg: preset(
                "swarm-16",
                json!({"mapping": mapping(json!({"comm_range": 6.0, "cell_size": 0.4})),
                    "lidar": noisy}),
            ),
            arenas: 1,
            modes: respawn,
        },
        Case {
            name: "explore4",
            cfg: preset("explore-4", json!({})),
            arenas: 1,
            modes: wait,
        },
        Case {
            name: "explore4-drop-latency-faults-respawn",
            cfg: preset(
                "explore-4",
                json!({"mapping": {"drop_prob": 0.3, "latency": 3, "comm_range": 6.0},
                    "lidar": {"faults": faults(), "dropout": 0.05}}),
            ),
            arenas: 1,
            modes: respawn,
        },
        Case {
            name: "city3d",
            cfg: preset(
                "city-3d",
                json!({"mapping": mapping(json!({"cell_size": 0.5, "comm_range": 15.0})),
                    "lidar": noisy}),
            ),
            arenas: 1,
            modes: wait,
        },
        Case {
            name: "city3d-drop-latency-share5-faults",
            cfg: preset(
                "city-3d",
                json!({"mapping": mapping(json!({"cell_size": 0.6, "comm_range": 8.0,
                    "drop_prob": 0.3, "latency": 3, "share_every": 5})),
                    "lidar": {"noise_std": 0.05, "faults": faults()}}),
            ),
            arenas: 1,
            modes: respawn,
        },
    ]
}

/// What a run went through, so that a configuration is known to exercise what it names.
#[derive(Debug, Default)]
struct Seen {
    /// UAV episodes that ended.
    episodes: usize,
    /// Arena episodes that ended.
    arena_episodes: usize,
    /// Messages fused.
    deliveries: usize,
}

/// Hashes of `case` after [`SHORT`] and after `steps` steps of seeded random actions, and
/// what the run went through.
fn run(case: &Case, steps: usize) -> (u64, u64, Seen) {
    let (mut batch, mut out) = common::reset_batch(case.cfg.clone(), case.arenas, 5, case.modes);
    let t = batch.template().clone();
    let mut h = Hash(0xcbf2_9ce4_8422_2325);
    hash_state(&mut h, &batch, &out, 0);
    let mut rng = ChaCha8Rng::seed_from_u64(99);
    let mut actions = vec![0.0_f32; case.arenas * t.uavs() * t.act_dim()];
    let mut short = 0;
    let mut seen = Seen::default();
    for step in 1..=steps {
        actions
            .iter_mut()
            .for_each(|a| *a = rng.random_range(-1.0..1.0));
        batch.step(&actions, out.outputs()).expect("step");
        hash_state(&mut h, &batch, &out, step);
        if step == SHORT {
            short = h.0;
        }
        for a in 0..case.arenas {
            let arena = batch.arena(a).expect("arena");
            seen.episodes += arena.finished().count();
            seen.arena_episodes += usize::from(arena.finished_arena_episode().is_some());
            seen.deliveries += arena.mapping().expect("on").deliveries().len();
        }
    }
    (short, h.0, seen)
}

/// Feeds everything one step shows into `h`.
fn hash_state(h: &mut Hash, batch: &ArenaBatch, out: &StepBuffers, step: usize) {
    h.f32s(&out.obs);
    h.f32s(&out.reward);
    h.bools(&out.terminated);
    h.bools(&out.truncated);
    h.bools(&out.active);
    h.bools(&out.episode_start);
    h.bools(&out.arena_done);
    for a in 0..batch.num_arenas() {
        let arena = batch.arena(a).expect("arena");
        for f in arena.finished() {
            h.word(f.uav as u64);
            h.text(&format!("{:?} {:?}", f.end, f.metrics));
            h.f32s(f.final_observation);
            let m = f.metrics.mapping.expect("mapping metrics");
            for x in [
                m.exploration_rate,
                m.team_exploration_rate,
                m.overlap,
                m.map_accuracy,
            ] {
                h.f64(x);
            }
        }
        if let Some(m) = arena.finished_arena_episode() {
            h.text(&format!("{m:?}"));
        }
        let maps = arena.mapping().expect("mapping on");
        for i in 0..batch.template().uavs() {
            let map = maps.map(i);
            h.u16s(map.hits);
            h.u16s(map.misses);
            let g = maps.gain(i);
            h.word(u64::from(g.discovered) << 32 | u64::from(g.overlapped));
            h.text(&format!("{:?}", maps.metrics(i)));
        }
        for d in maps.deliveries() {
            h.word((d.from as u64) << 48 | (d.to as u64) << 32 | u64::from(d.sent));
        }
        h.f64(maps.coverage());
        h.bools(maps.truth());
        // The team's record cell by cell is the dearest read: every 25 steps.
        if step.is_multiple_of(25) {
            let cells = maps.grid().cells();
            (0..cells).for_each(|c| h.word(maps.observed_by(c) as u64));
        }
    }
}

/// `(name, hash after SHORT steps, hash after LONG steps)`, recorded at 211037f.
const RECORDED: &[(&str, u64, u64)] = &[
    ("crossing-default", 0x7c0662ac22606110, 0x6e0e59da78f8ace9),
    ("crossing-range0", 0x24d1f93624a1abc9, 0xaa227cafbe4e7c51),
    (
        "crossing-small-drop-latency",
        0x50b4cd680e62fc38,
        0xf1b6c821afa0372e,
    ),
    (
        "crossing-large-drop-share5",
        0x0b2135526484f650,
        0xa24979ca1eb94d14,
    ),
    (
        "crossing-latency7-share2-half-metre",
        0xc585517a8c376598,
        0x072325da83d48f26,
    ),
    (
        "crossing-faults-latency3-share5",
        0xe738fe5f6d2add5a,
        0xdebf02e4769de380,
    ),
    ("swarm16-share1", 0xc9728870c5e2a2de, 0x853bd9d4fd5286fe),
    ("explore4", 0x4c8354991bafce63, 0xf1dff2d466afeb28),
    (
        "explore4-drop-latency-faults-respawn",
        0x61e931e457d3d20b,
        0x60f8962d2b292a38,
    ),
    ("city3d", 0x832a40daa2474a07, 0x93cfeb9c361248c1),
    (
        "city3d-drop-latency-share5-faults",
        0x09c723fec223ca96,
        0xf79dbee920027d28,
    ),
];

/// Runs every case for [`LONG`] steps; fails naming each case whose hashes changed.
#[test]
fn mapping_outputs_are_unchanged() {
    let print = std::env::var_os("MAPPING_HASH_PRINT").is_some();
    let mut wrong = Vec::new();
    for case in cases() {
        let (short, long, seen) = run(&case, LONG);
        if print {
            println!("    (\"{}\", 0x{short:016x}, 0x{long:016x}),", case.name);
            println!("    // {seen:?}");
        }
        let linked = case.cfg.mapping.comm_range > 0.0;
        assert!(seen.episodes > 0, "{}: no episode ended", case.name);
        assert_eq!(seen.deliveries > 0, linked, "{}: {seen:?}", case.name);
        let recorded = RECORDED.iter().find(|r| r.0 == case.name);
        let Some(&(_, want_short, want_long)) = recorded else {
            wrong.push(format!("{}: no recorded hash", case.name));
            continue;
        };
        if (short, long) != (want_short, want_long) {
            wrong.push(format!(
                "{}: 0x{short:016x} after {SHORT} steps (recorded 0x{want_short:016x}), \
                 0x{long:016x} after {LONG} (recorded 0x{want_long:016x})",
                case.name
            ));
        }
    }
    assert!(wrong.is_empty(), "outputs changed:\n{}", wrong.join("\n"));
}
