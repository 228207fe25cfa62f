//! Set-up shared by the sim's integration tests: a reset batch, the `open` arena, steering.
// Each test file compiles this module on its own and uses part of it.
#![allow(dead_code)]

use uav_sim::config::{LayoutConfig, ScenarioConfig};
use uav_sim::{ArenaBatch, AutoresetMode, BatchOptions, DoneMode, StepBuffers, scenario};

/// `num_arenas` arenas of `cfg` with `seed` and the (done, autoreset) `modes`, reset, with the
/// step buffers that fit them.
pub fn reset_batch(
    cfg: ScenarioConfig,
    num_arenas: usize,
    seed: u64,
    modes: (DoneMode, AutoresetMode),
) -> (ArenaBatch, StepBuffers) {
    let mut b = ArenaBatch::new(
        cfg,
        BatchOptions {
            num_arenas,
            seed,
            done_mode: modes.0,
            autoreset: modes.1,
        },
    )
    .expect("valid batch");
    let mut out = StepBuffers::new(&b);
    b.reset(None, &[], &mut out.obs, &mut out.active)
        .expect("reset");
    (b, out)
}

/// The `open` preset (paper-crossing without obstacles) with `uavs` UAVs on a fixed circle of
/// radius 8 m: no jitter, no rotation.
pub fn open(uavs: u32) -> ScenarioConfig {
    let mut cfg = scenario::preset("open").expect("preset");
    cfg.uav.count = uavs;
    cfg.layout = LayoutConfig::Circle {
        radius: 8.0,
        jitter: 0.0,
        random_rotation: false,
    };
    cfg
}

/// Actions steering every UAV at its target (the `target_direction` segment).
pub fn toward_targets(b: &ArenaBatch, out: &StepBuffers) -> Vec<f32> {
    let t = b.template();
    let off = t
        .layout
        .segment("target_direction")
        .expect("segment")
        .offset;
    out.obs
        .chunks(t.obs_dim())
        .flat_map(|o| o[off..off + t.act_dim()].to_vec())
        .collect()
}
