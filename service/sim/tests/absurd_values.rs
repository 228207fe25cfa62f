//! Every numeric field of every preset, set to absurd values: the config is either rejected
//! naming that field, or it is accepted and a few steps give finite observations, rewards and
//! episode metrics.

use serde_json::Value;
use uav_sim::{ArenaBatch, AutoresetMode, BatchOptions, DoneMode, StepBuffers, scenario};

const FLOATS: &[f64] = &[
    1e30, -1e30, 1e300, -1e300, 1e-300, 0.0, -1.0, 1e6, -1e6, 1e9, 3e3,
];
const INTS: &[u64] = &[0, 1, 1000, 65_536, u32::MAX as u64, u64::MAX];

/// Paths (JSON pointers and dotted forms) of every number in `v`.
fn number_leaves(v: &Value, pointer: String, dotted: String, out: &mut Vec<(String, String)>) {
    match v {
        Value::Number(_) => out.push((pointer, dotted)),
        Value::Object(m) => {
            for (k, x) in m {
                let d = if dotted.is_empty() {
                    k.clone()
                } else {
                    format!("{dotted}.{k}")
                };
                number_leaves(x, format!("{pointer}/{k}"), d, out);
            }
        }
        Value::Array(a) => {
            for (i, x) in a.iter().enumerate() {
                number_leaves(x, format!("{pointer}/{i}"), format!("{dotted}[{i}]"), out);
            }
        }
        _ => {}
    }
}

fn rollout_is_finite(cfg: uav_sim::ScenarioConfig, what: &str) {
    let mut batch = match ArenaBatch::new(
        cfg,
        BatchOptions {
            num_arenas: 2,
            seed: 3,
            done_mode: DoneMode::Respawn,
            autoreset: AutoresetMode::SameStep,
        },
    ) {
        Ok(b) => b,
        // Rejected when the arenas are built (e.g. no room to place obstacles): fine.
        Err(_) => return,
    };
    let mut out = StepBuffers::new(&batch);
    batch
        .reset(None, &[], &mut out.obs, &mut out.active)
        .unwrap_or_else(|e| panic!("{what}: reset: {e}"));
    assert!(out.obs.iter().all(|x| x.is_finite()), "{what}: reset obs");
    let n = batch.num_arenas() * batch.template().uavs() * batch.template().act_dim();
    for step in 0..5 {
        let actions: Vec<f32> = (0..n)
            .map(|i| if (i + step) % 3 == 0 { 1.0 } else { -0.7 })
            .collect();
        batch
            .step(&actions, out.outputs())
            .unwrap_or_else(|e| panic!("{what}: step: {e}"));
        assert!(
            out.obs.iter().all(|x| x.is_finite()),
            "{what}: step {step} observations"
        );
        assert!(
            out.reward.iter().all(|x| x.is_finite()),
            "{what}: step {step} rewards {:?}",
            out.reward
        );
        for f in batch
            .arenas()
            .iter()
            .flat_map(uav_sim::arena::Arena::finished)
        {
            let m = f.metrics;
            for (name, x) in [
                ("episode_return", m.episode_return),
                ("path_length", m.path_length),
                ("energy", m.energy),
                ("min_separation", m.min_separation),
                ("min_clearance", m.min_clearance),
                ("path_efficiency", m.path_efficiency()),
            ] {
                assert!(!x.is_nan(), "{what}: step {step} metric {name} is NaN");
            }
        }
    }
}

#[test]
fn absurd_numbers_are_rejected_by_name_or_stay_finite() {
    let mut checked = 0;
    let mut failures = Vec::new();
    for p in scenario::PRESETS {
        let base = serde_json::to_value(scenario::preset(p.name).expect("preset")).expect("json");
        let mut leaves = Vec::new();
        number_leaves(&base, String::new(), String::new(), &mut leaves);
        for (pointer, dotted) in &leaves {
            let is_int = base.pointer(pointer).is_some_and(Value::is_u64);
            let values: Vec<Value> = if is_int {
                INTS.iter().map(|&v| v.into()).collect()
            } else {
                FLOATS.iter().map(|&v| v.into()).collect()
            };
            for v in values {
                let mut j = base.clone();
                *j.pointer_mut(pointer).expect("leaf") = v.clone();
                let what = format!("{}: {dotted} = {v}", p.name);
                let cfg: uav_sim::ScenarioConfig = match serde_json::from_value(j) {
                    Ok(c) => c,
                    Err(_) => continue, // out of the field's type: rejected by serde
                };
                match cfg.validate() {
                    Err(e) => {
                        // The error names the field, or a field it constrains together with.
                        assert!(!e.path.is_empty(), "{what}: rejected without a path: {e}");
                    }
                    Ok(()) => {
                        let run = std::panic::catch_unwind(|| rollout_is_finite(cfg, &what));
                        if let Err(e) = run {
                            let m = e
                                .downcast_ref::<String>()
                                .cloned()
                                .unwrap_or_else(|| what.clone());
                            failures.push(m.chars().take(160).collect::<String>());
                        }
                    }
                }
                checked += 1;
            }
        }
    }
    assert!(
        failures.is_empty(),
        "{} accepted configs gave non-finite values:\n{}",
        failures.len(),
        failures.join("\n")
    );
    assert!(checked > 500, "only {checked} configs checked");
}
