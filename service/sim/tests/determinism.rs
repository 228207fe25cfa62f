//! Same scenario and seed → bit-identical outputs, whatever rayon's thread count.

mod common;

use rand::{RngExt, SeedableRng};
use rand_chacha::ChaCha8Rng;
use uav_sim::{ArenaBatch, AutoresetMode, BatchOptions, DoneMode, StepBuffers, scenario};

/// Runs `steps` random steps and returns every output as bytes.
fn run(preset: &str, threads: usize, seed: u64, steps: usize, done_mode: DoneMode) -> Vec<u8> {
    run_in_rounds(preset, threads, seed, steps, done_mode, &[])
}

/// As `run`, with every step in rounds of `rounds` arenas in turn (none: one `step` call).
fn run_in_rounds(
    preset: &str,
    threads: usize,
    seed: u64,
    steps: usize,
    done_mode: DoneMode,
    rounds: &[usize],
) -> Vec<u8> {
    let pool = rayon::ThreadPoolBuilder::new()
        .num_threads(threads)
        .build()
        .expect("pool");
    pool.install(|| {
        let mut cfg = scenario::preset(preset).expect("preset");
        cfg.lidar.noise_std = 0.05;
        cfg.lidar.dropout = 0.02;
        let (mut batch, mut out) =
            common::reset_batch(cfg, 12, seed, (done_mode, AutoresetMode::SameStep));
        let t = batch.template().clone();
        let mut bytes: Vec<u8> = out.obs.iter().flat_map(|x| x.to_le_bytes()).collect();
        let mut rng = ChaCha8Rng::seed_from_u64(1);
        let mut actions = vec![0.0f32; 12 * t.uavs() * t.act_dim()];
        for _ in 0..steps {
            actions
                .iter_mut()
                .for_each(|a| *a = rng.random_range(-1.5..1.5));
            if rounds.is_empty() {
                batch.step(&actions, out.outputs()).expect("step");
            } else {
                let mut next = rounds.iter().cycle();
                batch
                    .step_in_rounds(&actions, out.outputs(), |_| {
                        next.next().copied().unwrap_or(1)
                    })
                    .expect("step in rounds");
            }
            bytes.extend(out.obs.iter().flat_map(|x| x.to_le_bytes()));
            bytes.extend(out.reward.iter().flat_map(|x| x.to_le_bytes()));
            for flags in [
                &out.terminated,
                &out.truncated,
                &out.active,
                &out.episode_start,
            ] {
                bytes.extend(flags.iter().map(|b| u8::from(*b)));
            }
            bytes.extend(out.arena_done.iter().map(|b| u8::from(*b)));
            for arena in batch.arenas() {
                for f in arena.finished() {
                    bytes.extend(f.metrics.episode_return.to_le_bytes());
                    bytes.extend(f.final_observation.iter().flat_map(|x| x.to_le_bytes()));
                }
            }
        }
        bytes
    })
}

#[test]
fn one_and_many_threads_give_identical_bytes() {
    for preset in ["paper-crossing", "dynamic", "city-3d"] {
        for mode in [DoneMode::Wait, DoneMode::Respawn] {
            let one = run(preset, 1, 7, 80, mode);
            let two = run(preset, 2, 7, 80, mode);
            let four = run(preset, 4, 7, 80, mode);
            assert!(
                one == two && two == four,
                "{preset} {mode:?}: outputs differ across thread counts"
            );
        }
    }
}

#[test]
fn stepping_in_rounds_gives_the_bytes_of_one_step() {
    for preset in ["paper-crossing", "dynamic", "city-3d"] {
        let whole = run(preset, 2, 5, 60, DoneMode::Wait);
        // Rounds of one arena, of uneven sizes, a zero (taken as one), and over the end.
        for rounds in [&[1][..], &[5, 0, 2], &[3, 100]] {
            let split = run_in_rounds(preset, 2, 5, 60, DoneMode::Wait, rounds);
            assert!(
                split == whole,
                "{preset}: rounds {rounds:?} change the outputs"
            );
        }
    }
}

#[test]
fn resetting_in_rounds_gives_the_bytes_of_one_reset() {
    let cfg = scenario::preset("city-3d").expect("preset");
    let opts = BatchOptions {
        num_arenas: 7,
        seed: 9,
        done_mode: DoneMode::Wait,
        autoreset: AutoresetMode::SameStep,
    };
    // A full Reset, then one of some arenas with new seeds for some: every output as bytes.
    let resets = |rounds: &[usize]| {
        let mut batch = ArenaBatch::new(cfg.clone(), opts).expect("batch");
        let mut out = StepBuffers::new(&batch);
        let mut bytes = Vec::new();
        let mask = [true, false, true, true, false, false, true];
        for (mask, seeds) in [(None, &[][..]), (Some(&mask[..]), &[(2, 40), (6, 41)][..])] {
            let mut next = rounds.iter().cycle();
            batch
                .reset_in_rounds(mask, seeds, &mut out.obs, &mut out.active, |_| {
                    next.next().copied().unwrap_or(usize::MAX)
                })
                .expect("reset");
            bytes.extend(out.obs.iter().flat_map(|x| x.to_le_bytes()));
            bytes.extend(out.active.iter().map(|b| u8::from(*b)));
        }
        bytes
    };
    let whole = resets(&[]);
    for rounds in [&[1][..], &[3, 0, 2], &[2, 100]] {
        assert!(
            resets(rounds) == whole,
            "rounds {rounds:?} change the outputs"
        );
    }
}

#[test]
fn different_seeds_differ_and_same_seed_repeats() {
    let a = run("dense-static", 2, 1, 30, DoneMode::Wait);
    let b = run("dense-static", 2, 1, 30, DoneMode::Wait);
    let c = run("dense-static", 2, 2, 30, DoneMode::Wait);
    assert_eq!(a, b);
    assert_ne!(a, c);
}

#[test]
fn arena_i_of_seed_s_equals_arena_0_of_seed_s_plus_i() {
    // What lets a client split arenas over servers: seeds are seed + arena index.
    let cfg = scenario::preset("paper-crossing").expect("preset");
    let opts = |n, seed| BatchOptions {
        num_arenas: n,
        seed,
        done_mode: DoneMode::Wait,
        autoreset: AutoresetMode::SameStep,
    };
    let mut big = ArenaBatch::new(cfg.clone(), opts(4, 100)).expect("batch");
    let mut small = ArenaBatch::new(cfg, opts(2, 102)).expect("batch");
    let mut ob = StepBuffers::new(&big);
    let mut os = StepBuffers::new(&small);
    big.reset(None, &[], &mut ob.obs, &mut ob.active)
        .expect("reset");
    small
        .reset(None, &[], &mut os.obs, &mut os.active)
        .expect("reset");
    let per_arena = os.obs.len() / 2;
    assert_eq!(&ob.obs[2 * per_arena..], &os.obs[..]);
}
