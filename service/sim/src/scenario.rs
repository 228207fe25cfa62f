//! Named scenario presets, and loading a scenario from a preset plus JSON or TOML overrides.
//!
//! Overrides are merged onto the preset's full JSON form: objects merge key by key (but an
//! object naming another `type` of a tagged enum replaces it), anything else replaces. Setting
//! `reward.preset` first swaps in that preset's weights, then the other `reward` keys of the
//! override apply. Unknown keys are errors, with their path.

use serde_json::Value;

use crate::config::{
    ActionMode, CollisionConfig, DistanceTo, LayoutConfig, LidarConfig, LidarPattern,
    MappingConfig, MotionSpec, ObstacleSpec, ObstaclesConfig, RandomObstacles, ScenarioConfig,
    ShapeKind, ShapeSpec, UavConfig, WorldConfig,
};
use crate::error::ConfigError;
use crate::reward::RewardConfig;

/// A named preset and what it is for.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Preset {
    /// Its name.
    pub name: &'static str,
    /// One-line description.
    pub description: &'static str,
}

/// Every preset, in the order servers list them.
pub const PRESETS: &[Preset] = &[
    Preset {
        name: "paper-crossing",
        description: "The paper's setup: 4 UAVs at one altitude in a 20 × 20 × 10 m box, starts on a \
                      circle and targets opposite so every straight path crosses, 4 static obstacles, \
                      64-ray planar LiDAR, paper rewards, 300 steps.",
    },
    Preset {
        name: "dense-static",
        description: "4 UAVs with random starts and targets among 16 static boxes and cylinders.",
    },
    Preset {
        name: "dynamic",
        description: "paper-crossing with 3 static and 4 moving obstacles (patrolling and bouncing).",
    },
    Preset {
        name: "swarm-16",
        description: "16 UAVs on a circle of radius 9 m, all crossing at the centre, 4 static obstacles.",
    },
    Preset {
        name: "city-3d",
        description: "3-D actions among 14 buildings of varied heights in a 30 × 30 × 12 m box, \
                      8 × 32 volumetric LiDAR over ±45°, random starts and targets at 1.5–9 m.",
    },
    Preset {
        name: "open",
        description: "paper-crossing without obstacles: the crossing problem alone.",
    },
    Preset {
        name: "explore-4",
        description: "The coverage task: 4 UAVs map a 30 × 30 m box among 12 static obstacles \
                      with a 4 m LiDAR, fusing maps within 10 m; the mission ends when the team \
                      has seen 90 % of the free area (or at 300 steps). Coverage rewards, a \
                      21 × 21 map crop and a 7 × 7 overview (4.5 m blocks) in the observation.",
    },
    Preset {
        name: "paper-literal",
        description: "The paper read literally: paper-crossing's UAVs at fixed starts and targets, \
                      4 fixed cylinders, distances centre to centre, a constant −0.1 per step.",
    },
];

/// The scenario config of a preset.
pub fn preset(name: &str) -> Option<ScenarioConfig> {
    let base = ScenarioConfig::default();
    Some(match name {
        "paper-crossing" => base,
        "open" => open(base),
        "dense-static" => dense_static(base),
        "dynamic" => dynamic(base),
        "swarm-16" => swarm_16(base),
        "city-3d" => city_3d(base),
        "paper-literal" => paper_literal(base),
        "explore-4" => explore_4(base),
        _ => return None,
    })
}

/// The `open` preset (described in [`PRESETS`]), from the default config `base`.
fn open(base: ScenarioConfig) -> ScenarioConfig {
    ScenarioConfig {
        name: "open".into(),
        obstacles: ObstaclesConfig {
            fixed: Vec::new(),
            random: RandomObstacles {
                static_count: 0,
                ..RandomObstacles::default()
            },
        },
        ..base
    }
}

/// The `dense-static` preset (described in [`PRESETS`]), from the default config `base`.
fn dense_static(base: ScenarioConfig) -> ScenarioConfig {
    ScenarioConfig {
        name: "dense-static".into(),
        layout: LayoutConfig::Random {
            margin: 1.0,
            min_spacing: 2.0,
            min_travel: 10.0,
        },
        obstacles: ObstaclesConfig {
            fixed: Vec::new(),
            random: RandomObstacles {
                static_count: 16,
                size: [0.3, 0.8],
                ..RandomObstacles::default()
            },
        },
        ..base
    }
}

/// The `dynamic` preset (described in [`PRESETS`]), from the default config `base`.
fn dynamic(base: ScenarioConfig) -> ScenarioConfig {
    ScenarioConfig {
        name: "dynamic".into(),
        obstacles: ObstaclesConfig {
            fixed: Vec::new(),
            random: RandomObstacles {
                static_count: 3,
                moving_count: 4,
                kinds: vec![ShapeKind::Cylinder, ShapeKind::Sphere, ShapeKind::Box],
                speed: [0.5, 1.5],
                ..RandomObstacles::default()
            },
        },
        ..base
    }
}

/// The `swarm-16` preset (described in [`PRESETS`]), from the default config `base`.
fn swarm_16(base: ScenarioConfig) -> ScenarioConfig {
    ScenarioConfig {
        name: "swarm-16".into(),
        uav: UavConfig {
            count: 16,
            ..base.uav.clone()
        },
        layout: LayoutConfig::Circle {
            radius: 9.0,
            jitter: 0.05,
            random_rotation: true,
        },
        ..base
    }
}

/// The `city-3d` preset (described in [`PRESETS`]), from the default config `base`.
fn city_3d(base: ScenarioConfig) -> ScenarioConfig {
    ScenarioConfig {
        name: "city-3d".into(),
        world: WorldConfig {
            size: [30.0, 30.0, 12.0],
        },
        action: ActionMode::Spatial,
        uav: UavConfig {
            speed: 2.5,
            altitude: [1.5, 9.0],
            ..base.uav.clone()
        },
        layout: LayoutConfig::Random {
            margin: 1.5,
            min_spacing: 2.0,
            min_travel: 12.0,
        },
        obstacles: ObstaclesConfig {
            fixed: Vec::new(),
            random: RandomObstacles {
                static_count: 14,
                kinds: vec![ShapeKind::Box],
                size: [1.0, 2.5],
                height: [3.0, 11.0],
                ..RandomObstacles::default()
            },
        },
        lidar: LidarConfig {
            pattern: LidarPattern::Volumetric {
                rows: 8,
                cols: 32,
                vfov_deg: [-45.0, 45.0],
            },
            max_range: 12.0,
            ..base.lidar.clone()
        },
        max_steps: 400,
        ..base
    }
}

/// The `paper-literal` preset (described in [`PRESETS`]), from the default config `base`. The
/// paper gives no coordinates: the starts are `paper-crossing`'s circle unrotated (east, north,
/// west, south of the centre, 8 m out), each target opposite, and each cylinder stands 1 m
/// beside one of the four straight paths, 3.6 m before the crossing.
fn paper_literal(base: ScenarioConfig) -> ScenarioConfig {
    let z = base.uav.altitude[0];
    let [cx, cy] = [base.world.size[0] / 2.0, base.world.size[1] / 2.0];
    let compass = [[8.0, 0.0], [0.0, 8.0], [-8.0, 0.0], [0.0, -8.0]];
    let cylinder = |x: f64, y: f64| ObstacleSpec {
        shape: ShapeSpec::Cylinder {
            radius: 0.6,
            half_height: 3.0,
        },
        center: [x, y, 3.0],
        motion: MotionSpec::Static,
    };
    ScenarioConfig {
        name: "paper-literal".into(),
        layout: LayoutConfig::Fixed {
            starts: compass.map(|[dx, dy]| [cx + dx, cy + dy, z]).to_vec(),
            targets: compass.map(|[dx, dy]| [cx - dx, cy - dy, z]).to_vec(),
        },
        obstacles: ObstaclesConfig {
            fixed: vec![
                cylinder(cx + 4.5, cy - 1.0),
                cylinder(cx + 1.0, cy + 4.5),
                cylinder(cx - 4.5, cy + 1.0),
                cylinder(cx - 1.0, cy - 4.5),
            ],
            random: RandomObstacles {
                static_count: 0,
                ..RandomObstacles::default()
            },
        },
        collision: CollisionConfig {
            distance_to: DistanceTo::Centre,
            ..base.collision.clone()
        },
        reward: RewardConfig::paper_literal(),
        ..base
    }
}

/// The `explore-4` preset (described in [`PRESETS`]), from the default config `base`: the
/// coverage task of [`crate::mapping`]. Starts are random; the targets the layout draws end
/// nothing and earn nothing (the `coverage` reward weights are 0 on every target term).
fn explore_4(base: ScenarioConfig) -> ScenarioConfig {
    ScenarioConfig {
        name: "explore-4".into(),
        world: WorldConfig {
            size: [30.0, 30.0, 10.0],
        },
        layout: LayoutConfig::Random {
            margin: 1.0,
            min_spacing: 2.0,
            min_travel: 2.0,
        },
        obstacles: ObstaclesConfig {
            fixed: Vec::new(),
            random: RandomObstacles {
                static_count: 12,
                ..RandomObstacles::default()
            },
        },
        lidar: LidarConfig {
            max_range: 4.0,
            ..base.lidar.clone()
        },
        reward: RewardConfig::coverage(),
        mapping: MappingConfig {
            enabled: true,
            cell_size: 0.5,
            observe_crop: 21,
            observe_overview: 7,
            overview_block: 9,
            coverage_goal: 0.9,
            ..MappingConfig::default()
        },
        ..base
    }
}

/// The config used by the benchmarks: `paper-crossing` with 8 static and 2 moving obstacles.
pub fn benchmark_scenario() -> ScenarioConfig {
    let mut cfg = ScenarioConfig {
        name: "benchmark".into(),
        ..ScenarioConfig::default()
    };
    cfg.obstacles.random.static_count = 8;
    cfg.obstacles.random.moving_count = 2;
    cfg
}

fn merge(base: &mut Value, patch: Value) {
    match (base, patch) {
        // A tagged enum (`layout`, `lidar.pattern`, shapes, motions) switching to another
        // variant: the other variant's fields do not apply, so the patch replaces it.
        (slot @ Value::Object(_), Value::Object(p))
            if p.get("type").is_some_and(|t| slot.get("type") != Some(t)) =>
        {
            *slot = Value::Object(p);
        }
        (Value::Object(b), Value::Object(p)) => {
            for (k, v) in p {
                match b.get_mut(&k) {
                    Some(slot) => merge(slot, v),
                    None => {
                        b.insert(k, v);
                    }
                }
            }
        }
        (slot, v) => *slot = v,
    }
}

fn json_error(e: serde_path_to_error::Error<serde_json::Error>) -> ConfigError {
    let path = e.path().to_string();
    let inner = e.into_inner();
    ConfigError::new(
        if path == "." { String::new() } else { path },
        inner.to_string(),
    )
}

/// Loads a scenario: the named preset (or the default, `paper-crossing`) with `overrides`
/// merged on top, then validated.
pub fn load(
    preset_name: Option<&str>,
    overrides: Option<Value>,
) -> Result<ScenarioConfig, ConfigError> {
    let name = preset_name
        .filter(|n| !n.is_empty())
        .unwrap_or("paper-crossing");
    let base_cfg = preset(name).ok_or_else(|| {
        let names: Vec<_> = PRESETS.iter().map(|p| p.name).collect();
        ConfigError::new(
            "preset",
            format!("unknown preset `{name}`; known: {}", names.join(", ")),
        )
    })?;
    let mut cfg = match overrides {
        None => base_cfg,
        Some(mut patch) => {
            if !patch.is_object() {
                return Err(ConfigError::new(
                    "",
                    "the scenario config must be a JSON object",
                ));
            }
            let mut base = serde_json::to_value(&base_cfg)
                .map_err(|e| ConfigError::new("", format!("internal: {e}")))?;
            if let Some(p) = patch.pointer("/reward/preset").and_then(Value::as_str) {
                let weights = RewardConfig::preset(p).ok_or_else(|| {
                    ConfigError::new(
                        "reward.preset",
                        format!(
                            "unknown reward preset `{p}`; known: {}",
                            RewardConfig::PRESETS.join(", ")
                        ),
                    )
                })?;
                base["reward"] = serde_json::to_value(weights)
                    .map_err(|e| ConfigError::new("", format!("internal: {e}")))?;
                if let Some(r) = patch.get_mut("reward").and_then(Value::as_object_mut) {
                    r.remove("preset");
                }
            }
            merge(&mut base, patch);
            serde_path_to_error::deserialize(base).map_err(json_error)?
        }
    };
    if cfg.name.is_empty() {
        cfg.name = name.to_string();
    }
    cfg.validate()?;
    Ok(cfg)
}

/// Loads a scenario from JSON text (`{"preset": "...", ...overrides}` is accepted: a top-level
/// `preset` key names the base).
pub fn from_json(text: &str) -> Result<ScenarioConfig, ConfigError> {
    let mut v: Value = serde_json::from_str(text)
        .map_err(|e| ConfigError::new("", format!("not valid JSON: {e}")))?;
    let preset = v
        .as_object_mut()
        .and_then(|o| o.remove("preset"))
        .and_then(|p| p.as_str().map(str::to_string));
    load(preset.as_deref(), Some(v))
}

/// Loads a scenario from TOML text, with the same rules as [`from_json`].
pub fn from_toml(text: &str) -> Result<ScenarioConfig, ConfigError> {
    let v: toml::Value =
        toml::from_str(text).map_err(|e| ConfigError::new("", format!("not valid TOML: {e}")))?;
    let json = serde_json::to_string(&v).map_err(|e| ConfigError::new("", e.to_string()))?;
    from_json(&json)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn every_preset_is_valid() {
        for p in PRESETS {
            let cfg = preset(p.name).expect("listed preset exists");
            cfg.validate().unwrap_or_else(|e| panic!("{}: {e}", p.name));
            assert_eq!(cfg.name, p.name);
        }
        benchmark_scenario().validate().expect("benchmark scenario");
    }

    #[test]
    fn overrides_merge_and_name_bad_fields() {
        let cfg = from_json(r#"{"preset": "dynamic", "uav": {"speed": 3.0}, "lidar": {"pattern": {"type": "planar", "rays": 32}}}"#)
            .expect("valid override");
        assert_eq!(cfg.uav.speed, 3.0);
        assert_eq!(cfg.uav.count, 4, "untouched fields keep the preset's value");
        assert_eq!(cfg.obstacles.random.moving_count, 4);
        assert_eq!(cfg.lidar.pattern.num_rays(), 32);

        let e = from_json(r#"{"uav": {"radius": -1}}"#).expect_err("negative radius");
        assert_eq!(e.path, "uav.radius");
        let e = from_json(r#"{"uav": {"radius": "big"}}"#).expect_err("wrong type");
        assert_eq!(e.path, "uav.radius");
        let e = from_json(r#"{"uav": {"wingspan": 1}}"#).expect_err("unknown field");
        assert!(e.message.contains("wingspan"), "{e}");
        let e = from_json(r#"{"preset": "moon"}"#).expect_err("unknown preset");
        assert_eq!(e.path, "preset");
        assert!(e.message.contains("paper-crossing"));
        let e = from_json(r#"{"lidar": {"pattern": {"type": "planar", "rays": 0}}}"#)
            .expect_err("zero rays");
        assert_eq!(e.path, "lidar.pattern.rays");
    }

    #[test]
    fn reward_preset_swaps_weights_then_applies_overrides() {
        let cfg =
            from_json(r#"{"reward": {"preset": "shaped", "reach_reward": 50}}"#).expect("valid");
        assert_eq!(
            cfg.reward.progress_weight,
            RewardConfig::shaped().progress_weight
        );
        assert_eq!(cfg.reward.reach_reward, 50.0);
        assert_eq!(cfg.reward.preset, "shaped");
    }

    #[test]
    fn toml_works_too() {
        let cfg = from_toml("preset = \"swarm-16\"\nmax_steps = 100\n[uav]\nspeed = 1.5\n")
            .expect("valid toml");
        assert_eq!(cfg.uav.count, 16);
        assert_eq!(cfg.max_steps, 100);
        assert_eq!(cfg.uav.speed, 1.5);
    }

    #[test]
    fn resolved_config_round_trips_through_json() {
        for p in PRESETS {
            let cfg = preset(p.name).expect("preset");
            let text = serde_json::to_string(&cfg).expect("serialize");
            let back: ScenarioConfig = serde_json::from_str(&text).expect("deserialize");
            assert_eq!(back, cfg);
        }
    }
}
