//! Occupancy mapping and map fusion (`mapping` section): the grid traversal against a dense
//! sampler, the fusion rule's algebra, the link (range, losses, latency) replayed from the seed,
//! and the episode metrics recomputed from the recorded scans.

mod common;

use std::collections::BTreeSet;

use proptest::prelude::*;
use rand::{RngExt, SeedableRng};
use rand_chacha::ChaCha8Rng;
use uav_sim::config::GridShape;
use uav_sim::geometry::Vec3;
use uav_sim::mapping::{Delivery, fuse, grid::MapGrid};
use uav_sim::{ArenaBatch, AutoresetMode, BatchOptions, DoneMode, ScenarioConfig, StepBuffers};
use uav_sim::{MappingMetrics, scenario};

// ---------------------------------------------------------------- traversal

/// The length of the segment `o + t·d`, `t ∈ [0, len]`, inside cell `c` of `g` (slabs).
fn length_in_cell(g: &MapGrid, c: usize, o: Vec3, d: Vec3, len: f64) -> f64 {
    let lo = g.center(c) - Vec3::splat(g.cell / 2.0);
    let (mut a, mut b) = (0.0_f64, len);
    for k in 0..3 {
        if d[k].abs() < 1e-12 {
            if o[k] < lo[k] || o[k] >= lo[k] + g.cell {
                return 0.0;
            }
        } else {
            let (t0, t1) = ((lo[k] - o[k]) / d[k], (lo[k] + g.cell - o[k]) / d[k]);
            a = a.max(t0.min(t1));
            b = b.min(t0.max(t1));
        }
    }
    (b - a).max(0.0)
}

fn traced(g: &MapGrid, o: Vec3, d: Vec3, len: f64) -> Vec<usize> {
    let mut cells = Vec::new();
    g.trace(o, d, len, |c| cells.push(c));
    cells
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(400))]

    /// Every cell a dense sampler finds along the ray is traced, once, in order along the ray;
    /// a traced cell the sampler missed holds less than two sample steps of the ray.
    #[test]
    fn traversal_matches_a_dense_sampler(
        cell in 0.1_f64..1.0,
        n in (1_usize..30, 1_usize..30, 1_usize..5),
        o in (-2.0_f64..12.0, -2.0_f64..12.0, -1.0_f64..4.0),
        az in 0.0_f64..std::f64::consts::TAU,
        el in prop_oneof![Just(0.0_f64), -1.2_f64..1.2],
        len in 0.0_f64..15.0,
    ) {
        let g = MapGrid::new(GridShape { cell, n: [n.0 as u64, n.1 as u64, n.2 as u64], z0: 0.3 });
        let origin = Vec3::new(o.0, o.1, o.2);
        let d = Vec3::new(el.cos() * az.cos(), el.cos() * az.sin(), el.sin());
        let cells = traced(&g, origin, d, len);
        let unique: BTreeSet<_> = cells.iter().copied().collect();
        prop_assert_eq!(unique.len(), cells.len(), "a cell traced twice");
        let step = cell / 400.0;
        let samples = (len / step).ceil() as usize;
        let mut sampled = Vec::new();
        for k in 0..=samples {
            let t = (k as f64 * step).min(len);
            if let Some(c) = g.cell_of(origin + d * t)
                && sampled.last() != Some(&c)
            {
                sampled.push(c);
            }
        }
        for c in &sampled {
            prop_assert!(unique.contains(c), "sampled cell {c} not traced");
        }
        for c in unique.iter().filter(|c| !sampled.contains(c)) {
            let inside = length_in_cell(&g, *c, origin, d, len);
            prop_assert!(inside < 2.0 * step, "cell {c}: {inside} m of ray, never sampled");
        }
        // In order: the distance along the ray at which each cell is entered never decreases.
        let entry = |c: usize| {
            let lo = g.center(c) - Vec3::splat(g.cell / 2.0);
            (0..3).filter(|k| d[*k].abs() >= 1e-12).map(|k| {
                let (t0, t1) = ((lo[k] - origin[k]) / d[k], (lo[k] + g.cell - origin[k]) / d[k]);
                t0.min(t1)
            }).fold(f64::NEG_INFINITY, f64::max)
        };
        for w in cells.windows(2) {
            prop_assert!(entry(w[0]) <= entry(w[1]) + 1e-9, "out of order: {:?}", w);
        }
    }

    /// Fusion is commutative, associative and idempotent: a map received twice, or in another
    /// order, or through a relay, fuses to the same map.
    #[test]
    fn fusion_is_a_join(
        a in proptest::collection::vec(any::<u16>(), 64),
        b in proptest::collection::vec(any::<u16>(), 64),
        c in proptest::collection::vec(any::<u16>(), 64),
    ) {
        let join = |x: &[u16], y: &[u16]| { let mut z = x.to_vec(); fuse(&mut z, y); z };
        prop_assert_eq!(join(&a, &b), join(&b, &a));
        prop_assert_eq!(join(&a, &a), a.clone());
        prop_assert_eq!(join(&join(&a, &b), &b), join(&a, &b));
        prop_assert_eq!(join(&join(&a, &b), &c), join(&a, &join(&b, &c)));
        // Nothing is lost: every count is at least both inputs'.
        let ab = join(&a, &b);
        prop_assert!(ab.iter().zip(&a).zip(&b).all(|((z, x), y)| z >= x && z >= y));
    }
}

// ---------------------------------------------------------------- a recorded run

/// paper-crossing with mapping on, no episode ending before `steps` (no arrival, collisions
/// fly on), a noisy LiDAR, one arena with autoreset disabled.
fn mapping_cfg(steps: u32, rays: u32) -> ScenarioConfig {
    let mut cfg = scenario::preset("paper-crossing").expect("preset");
    cfg.max_steps = steps;
    cfg.goal_radius = 1e-3;
    cfg.collision.ends_episode = false;
    cfg.lidar.pattern = uav_sim::config::LidarPattern::Planar { rays };
    cfg.lidar.noise_std = 0.05;
    cfg.lidar.dropout = 0.05;
    cfg.mapping.enabled = true;
    cfg
}

/// What one step left: each UAV's position, its scan, the deliveries, and the step's outputs.
struct Record {
    positions: Vec<Vec3>,
    scans: Vec<Vec<f64>>,
    deliveries: Vec<Delivery>,
    rewards: Vec<f32>,
    terminated: Vec<bool>,
    truncated: Vec<bool>,
    arena_done: bool,
}

/// Steps one arena of `cfg` (seed `seed`) with seeded random actions; returns the record of
/// the reset (index 0) and of every step, and the metrics of the episodes that ended.
fn record(cfg: ScenarioConfig, seed: u64) -> (Vec<Record>, Vec<(usize, MappingMetrics)>) {
    let steps = cfg.max_steps as usize;
    let (mut batch, mut out) =
        common::reset_batch(cfg, 1, seed, (DoneMode::Wait, AutoresetMode::Disabled));
    let t = batch.template().clone();
    let snap = |b: &ArenaBatch, out: &StepBuffers| {
        let a = b.arena(0).expect("arena");
        Record {
            positions: a.positions().to_vec(),
            scans: (0..t.uavs()).map(|i| a.ranges(i).to_vec()).collect(),
            deliveries: a.mapping().expect("on").deliveries().to_vec(),
            rewards: out.reward.clone(),
            terminated: out.terminated.clone(),
            truncated: out.truncated.clone(),
            arena_done: out.arena_done[0],
        }
    };
    let mut records = vec![snap(&batch, &out)];
    let mut rng = ChaCha8Rng::seed_from_u64(seed ^ 0x55);
    let mut actions = vec![0.0_f32; t.uavs() * t.act_dim()];
    let mut ended = Vec::new();
    for _ in 0..steps {
        actions
            .iter_mut()
            .for_each(|a| *a = rng.random_range(-1.0..1.0));
        batch.step(&actions, out.outputs()).expect("step");
        records.push(snap(&batch, &out));
        for f in batch.arena(0).expect("arena").finished() {
            ended.push((f.uav, f.metrics.mapping.expect("mapping metrics")));
        }
        if out.arena_done[0] {
            break;
        }
    }
    (records, ended)
}

/// The (from, to) pairs of the UAVs within `range` of each other at `positions`.
fn pairs_in_range(positions: &[Vec3], range: f64) -> BTreeSet<(usize, usize)> {
    let mut out = BTreeSet::new();
    for (a, pa) in positions.iter().enumerate() {
        for (b, pb) in positions.iter().enumerate() {
            if a != b && (*pa - *pb).length() <= range {
                out.insert((a, b));
            }
        }
    }
    out
}

/// Every message between UAVs in range arrives unless the mapping stream's draw for it (in
/// sender, receiver order) falls below `drop_prob`; no message crosses more than `comm_range`.
#[test]
fn comm_range_and_losses_follow_the_seed_exactly() {
    let mut cfg = mapping_cfg(150, 64);
    cfg.mapping.comm_range = 9.0;
    cfg.mapping.drop_prob = 0.3;
    let seed = 21;
    let (records, _) = record(cfg.clone(), seed);
    let mut stream = ChaCha8Rng::seed_from_u64(seed);
    stream.set_stream(3);
    let (mut lost, mut delivered, mut out_of_range) = (0, 0, 0);
    for (step, r) in records.iter().enumerate().skip(1) {
        let near = pairs_in_range(&r.positions, cfg.mapping.comm_range);
        out_of_range += 12 - near.len();
        let mut expected = BTreeSet::new();
        for &(from, to) in &near {
            if stream.random::<f64>() < cfg.mapping.drop_prob {
                lost += 1;
            } else {
                expected.insert((from, to));
            }
        }
        let got: BTreeSet<_> = r.deliveries.iter().map(|d| (d.from, d.to)).collect();
        assert_eq!(
            got.len(),
            r.deliveries.len(),
            "step {step}: a message fused twice"
        );
        assert!(r.deliveries.iter().all(|d| d.sent as usize == step));
        assert_eq!(got, expected, "step {step}");
        delivered += got.len();
    }
    assert!(
        lost > 0 && delivered > 0 && out_of_range > 0,
        "{lost} {delivered} {out_of_range}"
    );
}

/// A message sent on step t (a multiple of `share_every`) is fused on step t + latency,
/// exactly: with no losses, step s fuses the pairs in range on step s − latency.
#[test]
fn latency_delays_delivery_by_exactly_the_configured_steps() {
    for (latency, share_every) in [(0, 1), (3, 1), (3, 2), (5, 4)] {
        let mut cfg = mapping_cfg(60, 32);
        cfg.mapping.latency = latency;
        cfg.mapping.share_every = share_every;
        let (records, _) = record(cfg.clone(), 5);
        let mut total = 0;
        for (step, r) in records.iter().enumerate().skip(1) {
            let sent = step as i64 - i64::from(latency);
            let expected = if sent >= 1 && sent % i64::from(share_every) == 0 {
                pairs_in_range(&records[sent as usize].positions, cfg.mapping.comm_range)
            } else {
                BTreeSet::new()
            };
            let got: BTreeSet<_> = r.deliveries.iter().map(|d| (d.from, d.to)).collect();
            assert_eq!(
                got, expected,
                "latency {latency}, every {share_every}, step {step}"
            );
            assert!(r.deliveries.iter().all(|d| i64::from(d.sent) == sent));
            total += got.len();
        }
        assert!(total > 0, "latency {latency}: nothing delivered");
    }
}

/// The cells one scan observes, by sampling each axis-aligned ray densely (every cell a ray
/// crosses holds at least one sample): (free cells, hit cells). Indexing as `MapGrid`'s docs.
fn scan_cells(cfg: &ScenarioConfig, origin: Vec3, scan: &[f64]) -> (Vec<usize>, Vec<usize>) {
    let c = cfg.mapping.cell_size;
    let n = [
        (cfg.world.size[0] / c).ceil() as i64,
        (cfg.world.size[1] / c).ceil() as i64,
    ];
    let cell = |p: Vec3| {
        let (ix, iy) = ((p.x / c).floor() as i64, (p.y / c).floor() as i64);
        (0..n[0])
            .contains(&ix)
            .then_some(())
            .and((0..n[1]).contains(&iy).then_some(()))?;
        Some((iy * n[0] + ix) as usize)
    };
    let (mut free, mut hits) = (Vec::new(), Vec::new());
    for (k, &r) in scan.iter().enumerate() {
        let a = std::f64::consts::TAU * k as f64 / scan.len() as f64;
        let d = Vec3::new(a.cos(), a.sin(), 0.0);
        let max = cfg.lidar.max_range;
        let end = if r < max { cell(origin + d * r) } else { None };
        let len = r.min(max);
        let samples = (len / (c / 8.0)).ceil() as usize;
        for s in 0..=samples {
            let t = len * s as f64 / samples.max(1) as f64;
            if let Some(x) = cell(origin + d * t)
                && Some(x) != end
            {
                free.push(x);
            }
        }
        hits.extend(end);
    }
    (free, hits)
}

/// `team_exploration_rate`, `overlap` and each UAV's `exploration_rate` (its own scans and the
/// snapshots it was delivered) recomputed from the recorded scans, positions and deliveries.
#[test]
fn exploration_and_overlap_match_a_recomputation_from_the_recorded_scans() {
    // Four axis-aligned rays: the dense sampler sees every cell each crosses.
    let mut cfg = mapping_cfg(80, 4);
    cfg.mapping.drop_prob = 0.4;
    cfg.mapping.comm_range = 8.0;
    cfg.obstacles.random.static_count = 0;
    let (records, ended) = record(cfg.clone(), 9);
    assert_eq!(ended.len(), 4, "every UAV truncates on the last step");
    let cells = (80 * 80) as usize; // 20 m / 0.25 m per side; no obstacle, every cell free
    let u = 4;
    let mut own = vec![vec![false; cells]; u];
    let mut known = vec![vec![false; cells]; u];
    for r in &records {
        for i in 0..u {
            let (free, hits) = scan_cells(&cfg, r.positions[i], &r.scans[i]);
            for c in free.into_iter().chain(hits) {
                own[i][c] = true;
                known[i][c] = true;
            }
        }
        // Deliveries fuse snapshots taken after this step's scans (latency 0).
        let before = known.clone();
        for d in &r.deliveries {
            for c in 0..cells {
                known[d.to][c] |= before[d.from][c];
            }
        }
    }
    let seen = (0..cells).filter(|c| own.iter().any(|o| o[*c])).count();
    let shared = (0..cells)
        .filter(|c| own.iter().filter(|o| o[*c]).count() >= 2)
        .count();
    for (i, m) in &ended {
        let mine = known[*i].iter().filter(|k| **k).count();
        assert_eq!(m.exploration_rate, mine as f64 / cells as f64, "UAV {i}");
        assert_eq!(
            m.team_exploration_rate,
            seen as f64 / cells as f64,
            "UAV {i}"
        );
        assert_eq!(m.overlap, shared as f64 / seen as f64, "UAV {i}");
        assert!(m.exploration_rate <= m.team_exploration_rate);
    }
    assert!(seen > 0 && shared > 0 && shared < seen);
}

/// With an exact LiDAR, a UAV alone in an empty box maps every known cell free, rightly (its
/// wall hits are not in the map). Among obstacles and other UAVs the map is mostly right (a hit
/// cell whose centre is outside the obstacle, a UAV's body, are wrong).
#[test]
fn map_accuracy_is_one_in_an_empty_box_and_high_among_obstacles() {
    let mut cfg = mapping_cfg(60, 64);
    cfg.lidar.noise_std = 0.0;
    cfg.lidar.dropout = 0.0;
    let mut empty = cfg.clone();
    empty.obstacles.random.static_count = 0;
    empty.uav.count = 1;
    let (_, ended) = record(empty, 3);
    for (i, m) in &ended {
        assert_eq!(m.map_accuracy, 1.0, "UAV {i}");
        assert!(m.exploration_rate > 0.1, "UAV {i}: {}", m.exploration_rate);
    }
    cfg.obstacles.random.static_count = 12;
    let (_, ended) = record(cfg, 3);
    for (i, m) in &ended {
        assert!(
            m.map_accuracy > 0.9 && m.map_accuracy < 1.0,
            "UAV {i}: {}",
            m.map_accuracy
        );
    }
}

// ---------------------------------------------------------------- on, off, every preset

/// `{"mapping": {"enabled": true}}` is valid on every preset, changes no observation, reward or
/// flag (mapping only reads the scans), and is deterministic to the byte.
#[test]
fn mapping_on_every_preset_changes_no_output_and_is_deterministic() {
    // A preset that maps already (`explore-4`, the coverage task) has no mapping-off twin.
    let unmapped = scenario::PRESETS.iter().filter(|p| {
        let cfg = scenario::preset(p.name).expect("preset");
        !cfg.mapping.enabled
    });
    for p in unmapped {
        let text = format!(
            r#"{{"preset": "{}", "mapping": {{"enabled": true, "drop_prob": 0.2, "latency": 2}}}}"#,
            p.name
        );
        let on = scenario::from_json(&text).expect("valid on every preset");
        let off = scenario::preset(p.name).expect("preset");
        let run = |cfg: ScenarioConfig| {
            let (mut batch, mut out) =
                common::reset_batch(cfg, 2, 4, (DoneMode::Respawn, AutoresetMode::SameStep));
            let t = batch.template().clone();
            let mut rng = ChaCha8Rng::seed_from_u64(1);
            let mut actions = vec![0.0_f32; 2 * t.uavs() * t.act_dim()];
            let (mut bytes, mut maps) = (Vec::new(), Vec::new());
            for _ in 0..40 {
                actions
                    .iter_mut()
                    .for_each(|a| *a = rng.random_range(-1.0..1.0));
                batch.step(&actions, out.outputs()).expect("step");
                bytes.extend(out.obs.iter().flat_map(|x| x.to_le_bytes()));
                bytes.extend(out.reward.iter().flat_map(|x| x.to_le_bytes()));
                bytes.extend(
                    out.terminated
                        .iter()
                        .chain(&out.truncated)
                        .map(|b| u8::from(*b)),
                );
                for a in batch.arenas() {
                    if let Some(m) = a.mapping() {
                        for i in 0..t.uavs() {
                            maps.extend_from_slice(m.map(i).hits);
                            maps.extend_from_slice(m.map(i).misses);
                        }
                    }
                }
            }
            (bytes, maps)
        };
        let (a, maps) = run(on.clone());
        let (b, none) = run(off);
        assert_eq!(a, b, "{}: mapping changed an output", p.name);
        assert!(none.is_empty() && maps.iter().any(|c| *c > 0), "{}", p.name);
        assert_eq!(run(on), (a, maps), "{}: not deterministic", p.name);
    }
}

/// Bad values of the section are refused with the field's path, before anything is built.
#[test]
fn bad_mapping_values_name_their_field() {
    let cases = [
        (
            r#"{"mapping": {"enabled": true, "cell_size": 0.001}}"#,
            "mapping.cell_size",
        ),
        (r#"{"mapping": {"cell_size": -1}}"#, "mapping.cell_size"),
        (
            r#"{"preset": "city-3d", "mapping": {"enabled": true, "cell_size": 0.02}}"#,
            "mapping.cell_size",
        ),
        (r#"{"mapping": {"drop_prob": 1.5}}"#, "mapping.drop_prob"),
        (r#"{"mapping": {"share_every": 0}}"#, "mapping.share_every"),
        (r#"{"mapping": {"comm_range": -3}}"#, "mapping.comm_range"),
        (r#"{"mapping": {"latency": 1000000}}"#, "mapping.latency"),
        (
            r#"{"mapping": {"enabled": true, "latency": 90000}}"#,
            "mapping.latency",
        ),
        (
            r#"{"mapping": {"enabled": true, "observe_crop": 8}}"#,
            "mapping.observe_crop",
        ),
        (
            r#"{"mapping": {"enabled": true, "observe_crop": 65}}"#,
            "mapping.observe_crop",
        ),
        (
            r#"{"mapping": {"observe_crop": 9}}"#,
            "mapping.observe_crop",
        ),
        (r#"{"mapping": {"enable": true}}"#, "mapping"),
        (
            r#"{"mapping": {"enabled": true, "observe_overview": 4}}"#,
            "mapping.observe_overview",
        ),
        (
            r#"{"mapping": {"enabled": true, "observe_overview": 33}}"#,
            "mapping.observe_overview",
        ),
        (
            r#"{"mapping": {"observe_overview": 5}}"#,
            "mapping.observe_overview",
        ),
        (
            r#"{"mapping": {"enabled": true, "observe_overview": 5, "overview_block": 0}}"#,
            "mapping.overview_block",
        ),
        (
            r#"{"mapping": {"enabled": true, "coverage_goal": 1.5}}"#,
            "mapping.coverage_goal",
        ),
        (
            r#"{"mapping": {"enabled": true, "coverage_goal": -0.1}}"#,
            "mapping.coverage_goal",
        ),
        (
            r#"{"mapping": {"coverage_goal": 0.5}}"#,
            "mapping.coverage_goal",
        ),
        (
            r#"{"reward": {"discovery_reward": 1.0}}"#,
            "reward.discovery_reward",
        ),
        (
            r#"{"reward": {"overlap_penalty": 1.0}}"#,
            "reward.overlap_penalty",
        ),
        (
            r#"{"preset": "explore-4", "mapping": {"enabled": false}}"#,
            "mapping.observe_crop",
        ),
        (
            r#"{"preset": "explore-4", "reward": {"discovery_reward": 1e9}}"#,
            "reward.discovery_reward",
        ),
    ];
    for (text, path) in cases {
        let e = scenario::from_json(text).expect_err(text);
        assert!(
            e.path.starts_with(path),
            "{text}: {} ({})",
            e.path,
            e.message
        );
    }
}

/// The `map_crop` segment is named in the layout and holds the UAV's own map around it: with
/// no link (comm range 0) the map after the step is the map the observation was written from.
#[test]
fn the_map_crop_is_the_fused_map_around_the_uav() {
    let mut cfg = mapping_cfg(30, 64);
    cfg.mapping.comm_range = 0.0;
    cfg.mapping.observe_crop = 21;
    cfg.observation.history = 2;
    let mut batch = ArenaBatch::new(
        cfg.clone(),
        BatchOptions {
            num_arenas: 1,
            seed: 2,
            done_mode: DoneMode::Wait,
            autoreset: AutoresetMode::Disabled,
        },
    )
    .expect("valid");
    let t = batch.template().clone();
    let seg = t
        .layout
        .segment("map_crop")
        .expect("named in the layout")
        .clone();
    assert_eq!((seg.len, seg.low, seg.high), (21 * 21, -1.0, 1.0));
    assert!(t.layout.segment("t-1/map_crop").is_some());
    let mut out = StepBuffers::new(&batch);
    batch
        .reset(None, &[], &mut out.obs, &mut out.active)
        .expect("reset");
    let mut rng = ChaCha8Rng::seed_from_u64(8);
    let mut actions = vec![0.0_f32; t.uavs() * t.act_dim()];
    let (mut occupied, mut free, mut outside) = (0, 0, 0);
    for step in 0..30 {
        actions
            .iter_mut()
            .for_each(|a| *a = rng.random_range(-1.0..1.0));
        batch.step(&actions, out.outputs()).expect("step");
        let a = batch.arena(0).expect("arena");
        let m = a.mapping().expect("on");
        for i in 0..t.uavs() {
            let p = a.positions()[i];
            let (cx, cy) = ((p.x / 0.25).floor() as i64, (p.y / 0.25).floor() as i64);
            let crop = &out.obs[i * t.obs_dim() + seg.offset..][..21 * 21];
            for (k, v) in crop.iter().enumerate() {
                let (ix, iy) = (cx - 10 + (k % 21) as i64, cy - 10 + (k / 21) as i64);
                let expected = if (0..80).contains(&ix) && (0..80).contains(&iy) {
                    let c = (iy * 80 + ix) as usize;
                    let (h, mi) = (f32::from(m.map(i).hits[c]), f32::from(m.map(i).misses[c]));
                    if h + mi > 0.0 {
                        (h - mi) / (h + mi)
                    } else {
                        0.0
                    }
                } else {
                    1.0
                };
                assert_eq!(*v, expected, "step {step}, UAV {i}, cell {k}");
                occupied += usize::from(*v > 0.0 && expected < 1.0);
                free += usize::from(*v < 0.0);
                outside += usize::from(*v == 1.0);
            }
        }
    }
    assert!(
        free > 0 && occupied + outside > 0,
        "{free} {occupied} {outside}"
    );
}

// ---------------------------------------------------------------- the coverage task

/// Every reward weight 0 but these: the reward is the coverage terms and the mission bonus.
fn coverage_only(cfg: &mut ScenarioConfig, discovery: f64, overlap: f64, reach: f64) {
    cfg.reward = uav_sim::RewardConfig {
        preset: "custom".into(),
        approach_reward: 0.0,
        retreat_penalty: 0.0,
        smoothness_weight: 0.0,
        proximity_penalty: 0.0,
        reach_reward: reach,
        discovery_reward: discovery,
        overlap_penalty: overlap,
        ..uav_sim::RewardConfig::paper()
    };
}

/// The team's coverage after every record (reset first) and each UAV's (discovered,
/// overlapped) cells on every step, recomputed from the recorded scans alone: a cell is
/// discovered when no UAV had observed it before the step, an overlap when another had and
/// this UAV never had. No obstacle: every cell is free.
fn recompute_gains(cfg: &ScenarioConfig, records: &[Record]) -> (Vec<f64>, Vec<Vec<(u32, u32)>>) {
    let u = cfg.uav.count as usize;
    let cells = (80 * 80) as usize;
    let mut own = vec![vec![false; cells]; u];
    let (mut coverage, mut gains) = (Vec::new(), Vec::new());
    for (step, r) in records.iter().enumerate() {
        let team: Vec<bool> = (0..cells).map(|c| own.iter().any(|o| o[c])).collect();
        let mut step_gains = vec![(0, 0); u];
        for i in 0..u {
            let (free, hits) = scan_cells(cfg, r.positions[i], &r.scans[i]);
            for c in free.into_iter().chain(hits) {
                if !own[i][c] {
                    own[i][c] = true;
                    if team[c] {
                        step_gains[i].1 += 1;
                    } else {
                        step_gains[i].0 += 1;
                    }
                }
            }
        }
        if step > 0 {
            gains.push(step_gains);
        }
        let seen = (0..cells).filter(|c| own.iter().any(|o| o[*c])).count();
        coverage.push(seen as f64 / cells as f64);
    }
    (coverage, gains)
}

/// `reward.discovery_reward` and `reward.overlap_penalty` pay exactly the cells the step's
/// scans added to the team's record, recomputed from the recorded scans (two UAVs first seeing
/// a cell on the same step both discover it).
#[test]
fn coverage_rewards_pay_the_cells_a_scan_adds_to_the_teams_record() {
    let mut cfg = mapping_cfg(120, 4);
    cfg.obstacles.random.static_count = 0;
    cfg.mapping.comm_range = 6.0;
    coverage_only(&mut cfg, 1.0, 0.5, 0.0);
    let (records, ended) = record(cfg.clone(), 13);
    let (_, gains) = recompute_gains(&cfg, &records);
    let (mut discovered, mut overlapped) = (0, 0);
    for (step, (r, g)) in records[1..].iter().zip(&gains).enumerate() {
        for (i, &(d, o)) in g.iter().enumerate() {
            let expected = d as f32 - 0.5 * o as f32;
            assert_eq!(
                r.rewards[i],
                expected,
                "step {}, UAV {i}: {d} new, {o} overlap",
                step + 1
            );
            discovered += d;
            overlapped += o;
        }
    }
    assert!(
        discovered > 100 && overlapped > 10,
        "{discovered} {overlapped}"
    );
    assert_eq!(ended.len(), 4, "every UAV truncates on the last step");
    // Off, the rewards are all 0: the terms are exactly what the weights pay.
    let mut off = cfg.clone();
    coverage_only(&mut off, 0.0, 0.0, 0.0);
    let (records, _) = record(off, 13);
    assert!(records.iter().all(|r| r.rewards.iter().all(|x| *x == 0.0)));
}

/// A coverage mission ends, for every UAV, on the first step the team's coverage (recomputed
/// from the recorded scans) reaches `mapping.coverage_goal`: all terminated and reached, the
/// bonus paid, the arena done; with a goal out of reach, all truncate at `max_steps`.
#[test]
fn a_coverage_mission_ends_on_the_step_the_team_reaches_its_goal() {
    let mut cfg = mapping_cfg(150, 4);
    cfg.obstacles.random.static_count = 0;
    coverage_only(&mut cfg, 0.0, 0.0, 7.0);
    cfg.mapping.coverage_goal = 1.0;
    let (records, ended) = record(cfg.clone(), 17);
    let (coverage, _) = recompute_gains(&cfg, &records);
    assert!(coverage[150] < 1.0, "the goal is out of reach");
    assert_eq!(records.len(), 151);
    let last = &records[150];
    assert!(last.arena_done && last.truncated.iter().all(|t| *t));
    assert!(!last.terminated.iter().any(|t| *t));
    assert!(
        records[..150]
            .iter()
            .all(|r| !r.arena_done && !r.truncated.iter().any(|t| *t))
    );
    assert!(
        ended
            .iter()
            .all(|(_, m)| m.team_exploration_rate == coverage[150])
    );

    // A goal the team reaches on step `s`: the coverage there, just above step s − 1's.
    let s = (40..150)
        .find(|&s| coverage[s] > coverage[s - 1])
        .expect("coverage grows");
    cfg.mapping.coverage_goal = coverage[s];
    let (records, ended) = record(cfg.clone(), 17);
    assert_eq!(records.len(), s + 1, "the mission ends on step {s}");
    let end = &records[s];
    assert!(end.arena_done && end.terminated.iter().all(|t| *t));
    assert!(!end.truncated.iter().any(|t| *t));
    assert_eq!(end.rewards, vec![7.0; 4], "the bonus, paid to every UAV");
    assert!(
        records[1..s]
            .iter()
            .all(|r| r.rewards.iter().all(|x| *x == 0.0))
    );
    assert_eq!(ended.len(), 4);
    for (i, m) in &ended {
        assert_eq!(m.team_exploration_rate, coverage[s], "UAV {i}");
    }
}

/// In RESPAWN mode a mission's end restarts the arena (not each UAV): every slot starts a new
/// episode on that step (SAME_STEP) or the next one (NEXT_STEP), and the team's record starts
/// empty again.
#[test]
fn a_missions_end_restarts_the_arena_in_respawn_mode() {
    let mut cfg = scenario::preset("explore-4").expect("preset");
    cfg.mapping.coverage_goal = 0.3;
    for autoreset in [AutoresetMode::SameStep, AutoresetMode::NextStep] {
        let (mut batch, mut out) =
            common::reset_batch(cfg.clone(), 1, 6, (DoneMode::Respawn, autoreset));
        let t = batch.template().clone();
        let mut rng = ChaCha8Rng::seed_from_u64(3);
        let mut actions = vec![0.0_f32; t.uavs() * t.act_dim()];
        let mut missions = 0;
        for step in 0..400 {
            actions
                .iter_mut()
                .for_each(|a| *a = rng.random_range(-1.0..1.0));
            batch.step(&actions, out.outputs()).expect("step");
            let a = batch.arena(0).expect("arena");
            let coverage = a.mapping().expect("on").coverage();
            if !out.arena_done[0] {
                continue;
            }
            missions += 1;
            let ended = out
                .terminated
                .iter()
                .zip(&out.truncated)
                .filter(|(a, b)| **a || **b);
            assert_eq!(
                ended.count(),
                4,
                "{autoreset:?} step {step}: every UAV's episode ends"
            );
            assert!(a.finished_arena_episode().is_some());
            match autoreset {
                AutoresetMode::SameStep => {
                    assert!(out.episode_start.iter().all(|s| *s));
                    assert!(
                        coverage < 0.3,
                        "a fresh record, seen from the new starts only"
                    );
                }
                _ => {
                    batch.step(&actions, out.outputs()).expect("the reset step");
                    assert!(out.episode_start.iter().all(|s| *s) && !out.active.iter().any(|a| *a));
                }
            }
        }
        assert!(
            missions >= 1,
            "{autoreset:?}: no mission ended in 400 steps"
        );
    }
}

/// The `map_overview` segment: each block's known fraction, recomputed by scattering every cell
/// of the UAV's map into the block it falls in (blocks outside the grid read 1).
#[test]
fn the_map_overview_is_the_known_fraction_of_each_block_around_the_uav() {
    let mut cfg = mapping_cfg(40, 64);
    cfg.mapping.comm_range = 0.0;
    cfg.mapping.observe_overview = 7;
    cfg.mapping.overview_block = 9;
    let (mut batch, mut out) =
        common::reset_batch(cfg, 1, 4, (DoneMode::Wait, AutoresetMode::Disabled));
    let t = batch.template().clone();
    let seg = t.layout.segment("map_overview").expect("named").clone();
    assert_eq!((seg.len, seg.low, seg.high), (49, 0.0, 1.0));
    let mut rng = ChaCha8Rng::seed_from_u64(2);
    let mut actions = vec![0.0_f32; t.uavs() * t.act_dim()];
    let (mut partial, mut outside) = (0, 0);
    for step in 0..40 {
        actions
            .iter_mut()
            .for_each(|a| *a = rng.random_range(-1.0..1.0));
        batch.step(&actions, out.outputs()).expect("step");
        let a = batch.arena(0).expect("arena");
        let m = a.mapping().expect("on");
        for i in 0..t.uavs() {
            let p = a.positions()[i];
            let (cx, cy) = ((p.x / 0.25).floor() as i64, (p.y / 0.25).floor() as i64);
            let (mut known, mut inside) = ([0_u32; 49], [0_u32; 49]);
            for c in 0..80 * 80 {
                let (ix, iy) = ((c % 80) as i64, (c / 80) as i64);
                let (bx, by) = (
                    (ix - cx + 4).div_euclid(9) + 3,
                    (iy - cy + 4).div_euclid(9) + 3,
                );
                if (0..7).contains(&bx) && (0..7).contains(&by) {
                    let k = (by * 7 + bx) as usize;
                    inside[k] += 1;
                    known[k] += u32::from(m.map(i).known(c as usize));
                }
            }
            let got = &out.obs[i * t.obs_dim() + seg.offset..][..49];
            for k in 0..49 {
                let expected = if inside[k] == 0 {
                    1.0
                } else {
                    known[k] as f32 / inside[k] as f32
                };
                assert_eq!(got[k], expected, "step {step}, UAV {i}, block {k}");
                partial += usize::from(0.0 < expected && expected < 1.0);
                outside += usize::from(inside[k] == 0);
            }
        }
    }
    assert!(partial > 0 && outside > 0, "{partial} {outside}");
}
