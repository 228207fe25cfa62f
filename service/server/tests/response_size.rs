//! Every response size admitted at CreateSession (Step, Reset, GetArenaState with LiDAR hit
//! points, trails and maps): the bounds of `response_size` hold for the largest message of each
//! kind, a session whose largest response cannot fit `max_message_bytes` is refused at creation
//! with RESOURCE_EXHAUSTED naming the fields that drive it, and an admitted session's largest
//! GetArenaState really fits, its encoding within the estimate.

mod common;

use prost::Message;
use tonic::Code;
use uav_env_proto::v1 as pb;
use uav_env_server::ServerConfig;
use uav_env_server::response_size::{self, Dims, TRAIL_POINTS};

const WIDE: f64 = -1.234_567_890_123e300;

fn vec3() -> Option<pb::Vec3> {
    Some(pb::Vec3::new(WIDE, WIDE, WIDE))
}

/// A tensor of `dims` dimensions, each at the widest varint, and `bytes` of data.
fn tensor(dims: usize, bytes: u64) -> Option<pb::Tensor> {
    Some(pb::Tensor {
        dtype: -1,
        shape: vec![u64::MAX; dims],
        data: vec![0xab; bytes as usize],
    })
}

fn metrics() -> pb::EpisodeMetrics {
    pb::EpisodeMetrics {
        episode_return: WIDE,
        length: u32::MAX,
        reached: true,
        collided: true,
        collision_kind: -1,
        collisions: u32::MAX,
        min_separation_m: WIDE,
        min_clearance_m: WIDE,
        path_length_m: WIDE,
        straight_line_m: WIDE,
        path_efficiency: WIDE,
        energy: WIDE,
        time_to_goal_s: Some(WIDE),
        interventions: u32::MAX,
        intervention_steps: u32::MAX,
        min_time_to_collision_s: WIDE,
        mapping: Some(pb::MappingMetrics {
            exploration_rate: WIDE,
            team_exploration_rate: WIDE,
            overlap: WIDE,
            map_accuracy: WIDE,
        }),
    }
}

const D: Dims = Dims {
    arenas: 3,
    uavs: 5,
    obs_dim: 7,
    rays: 11,
    obstacles: 4,
    map_cells: 13,
    safety: true,
    state_dim: 17,
};

/// The largest Step response of `D`: every field present at its widest, every UAV's episode
/// ending, every UAV overridden.
#[test]
fn the_largest_step_and_reset_responses_are_within_their_bounds() {
    let slots = D.arenas * D.uavs;
    let flags = || tensor(2, slots);
    let step = pb::StepResponse {
        observations: tensor(3, slots * D.obs_dim * 4),
        rewards: tensor(2, slots * 4),
        terminated: flags(),
        truncated: flags(),
        active: flags(),
        arena_done: tensor(1, D.arenas),
        episode_ends: (0..slots)
            .map(|_| pb::EpisodeEnd {
                arena: u32::MAX,
                uav: u32::MAX,
                terminated: true,
                truncated: true,
                final_observation: tensor(2, D.obs_dim * 4),
                metrics: Some(metrics()),
            })
            .collect(),
        step_index: u64::MAX,
        episode_start: flags(),
        shared_memory: true,
        safety_overrides: vec![u32::MAX; slots as usize],
        states: tensor(2, D.arenas * D.state_dim * 4),
    };
    let bound = response_size::step_bytes(&D);
    assert_eq!(
        step.encoded_len() as u64,
        bound,
        "the bound is the widest encoding"
    );
    // Without the safety layer and the global state, neither field is sent.
    let no_safety = Dims {
        safety: false,
        state_dim: 0,
        ..D
    };
    let step = pb::StepResponse {
        safety_overrides: Vec::new(),
        states: None,
        ..step
    };
    assert_eq!(
        step.encoded_len() as u64,
        response_size::step_bytes(&no_safety)
    );

    let reset = pb::ResetResponse {
        observations: tensor(3, slots * D.obs_dim * 4),
        active: flags(),
        step_index: u64::MAX,
        states: tensor(2, D.arenas * D.state_dim * 4),
    };
    assert_eq!(reset.encoded_len() as u64, response_size::reset_bytes(&D));
    let reset = pb::ResetResponse {
        states: None,
        ..reset
    };
    assert_eq!(
        reset.encoded_len() as u64,
        response_size::reset_bytes(&no_safety)
    );
}

/// The largest GetArenaState of `D`: every UAV, obstacle (boxes), ray, trail point and map cell.
#[test]
fn the_largest_arena_state_is_within_its_bound() {
    let u = D.uavs as usize;
    let rays = D.rays as usize;
    let state = pb::GetArenaStateResponse {
        arena: u32::MAX,
        world_size_m: vec3(),
        uavs: vec![
            pb::UavState {
                position: vec3(),
                velocity: vec3(),
                target: vec3(),
                active: true,
                radius_m: WIDE,
                safety_override: true,
            };
            u
        ],
        obstacles: vec![
            pb::Obstacle {
                shape: Some(pb::obstacle::Shape::Box(pb::BoxShape {
                    half_extents_m: vec3(),
                })),
                position: vec3(),
                velocity: vec3(),
                moving: true,
            };
            D.obstacles as usize
        ],
        lidar: vec![
            pb::LidarScan {
                hits: vec![pb::Vec3::new(WIDE, WIDE, WIDE); rays],
                ranges: vec![1.5; rays],
                hit: vec![true; rays],
            };
            u
        ],
        trails: vec![
            pb::Trail {
                points: vec![pb::Vec3::new(WIDE, WIDE, WIDE); TRAIL_POINTS as usize],
            };
            u
        ],
        episode_step: u64::MAX,
        step_index: u64::MAX,
        arena_done: true,
        maps: Some(pb::ArenaMaps {
            cell_size_m: WIDE,
            origin_m: vec3(),
            cells: tensor(4, D.uavs * D.map_cells),
            truth: tensor(3, D.map_cells),
        }),
    };
    let bound = response_size::arena_state_bytes(&D);
    assert_eq!(state.encoded_len() as u64, bound.total());
    // Without mapping the maps field is absent.
    let unmapped = pb::GetArenaStateResponse {
        maps: None,
        ..state
    };
    let d = Dims { map_cells: 0, ..D };
    assert_eq!(
        unmapped.encoded_len() as u64,
        response_size::arena_state_bytes(&d).total()
    );
}

/// The outside client's example: the `open` preset with 256 UAVs, 4096 rays and 1 m maps of a
/// 400 m box was admitted, and every GetArenaState then failed (76.8 MB, tonic's OUT_OF_RANGE).
fn issue_example() -> String {
    let base = uav_sim::scenario::load(Some("open"), None).expect("open preset");
    serde_json::json!({
        "world": {"size": [400.0, 400.0, base.world.size[2]]},
        "layout": {"type": "circle", "radius": 190.0, "jitter": 0.0},
        "uav": {"count": 256},
        "lidar": {"pattern": {"type": "planar", "rays": 4096}},
        "mapping": {"enabled": true, "cell_size": 1.0},
    })
    .to_string()
}

#[tokio::test]
async fn the_issue_example_is_refused_at_creation_naming_its_fields() {
    for limit in [64 << 20, 4_000_000] {
        let server = common::start(ServerConfig {
            max_message_bytes: limit,
            max_step_work: 0,
            memory_budget: 0,
            ..ServerConfig::default()
        })
        .await;
        let mut c = common::client(&server).await;
        let refused = c
            .create_session(common::create("open", &issue_example(), 1))
            .await
            .expect_err("its GetArenaState cannot fit");
        assert_eq!(refused.code(), Code::ResourceExhausted, "{refused:?}");
        let msg = refused.message();
        for part in [
            "GetArenaState",
            "max_message_bytes",
            "mapping.cell_size",
            "lidar.pattern 4096 rays",
            "uav.count 256",
            "trails",
        ] {
            assert!(msg.contains(part), "{part:?} missing in: {msg}");
        }
        assert!(msg.len() < 1024, "{msg}");
        println!("max_message_bytes = {limit}: {msg}");
        // Without the maps the LiDAR hit points still drive it at 4 MB; at 64 MiB it fits.
        let unmapped = issue_example().replace("\"enabled\":true", "\"enabled\":false");
        let r = c.create_session(common::create("open", &unmapped, 1)).await;
        if limit == 4_000_000 {
            let refused = r.expect_err("35.7 MB of hit points");
            assert_eq!(refused.code(), Code::ResourceExhausted);
            let msg = refused.message();
            assert!(msg.contains("lidar.pattern: a GetArenaState"), "{msg}");
            assert!(!msg.contains("mapping.cell_size"), "{msg}");
        } else {
            r.expect("35.7 MB of hit points fit 64 MiB");
        }
    }
}

/// The largest config validation admits for `preset`: the most UAVs its box holds (halving
/// from 256) with 4096 rays and, with `mapped`, the finest map cells (doubling from 1 cm).
fn largest(preset: &str, mapped: bool) -> (uav_sim::ScenarioConfig, String) {
    let json = |count: u32, cell: f64| {
        let mut j = serde_json::json!({
            "uav": {"count": count},
            "lidar": {"pattern": {"type": "planar", "rays": 4096}},
        });
        if mapped {
            j["mapping"] = serde_json::json!({"enabled": true, "cell_size": cell});
        }
        j.to_string()
    };
    let load = |j: &str| {
        uav_sim::scenario::load(Some(preset), Some(serde_json::from_str(j).expect("json")))
    };
    let mut count = 256;
    while load(&json(count, 1.0)).is_err() {
        assert!(count > 1, "{preset}: no UAV count validates");
        count /= 2;
    }
    let mut cell = 0.01;
    loop {
        let j = json(count, cell);
        if let Ok(cfg) = load(&j) {
            return (cfg, j);
        }
        assert!(cell < 100.0, "{preset}: no cell size validates");
        cell *= 2.0;
    }
}

/// Every preset at the largest config validation admits, with and without its finest maps,
/// over a socket: the server admits exactly the sessions whose estimates fit (refusing the
/// others with RESOURCE_EXHAUSTED), and each admitted one answers Reset, Step and GetArenaState
/// with every trail point, each encoding within its estimate.
#[tokio::test]
async fn every_preset_at_its_largest_is_admitted_only_if_its_responses_fit() {
    let limit = 16 << 20;
    let config = ServerConfig {
        max_message_bytes: limit,
        max_step_work: 0,
        memory_budget: 0,
        ..ServerConfig::default()
    };
    let server = common::start(config.clone()).await;
    let mut c = common::client(&server).await;
    let (mut admitted, mut refused) = (0, 0);
    for preset in uav_sim::scenario::PRESETS.iter().map(|p| p.name) {
        for mapped in [false, true] {
            let (cfg, json) = largest(preset, mapped);
            let d = Dims::of(&cfg, 1);
            let state_bound = response_size::arena_state_bytes(&d).total();
            let fits = state_bound <= limit as u64
                && response_size::step_bytes(&d) <= limit as u64
                && response_size::reset_bytes(&d) <= limit as u64;
            let created = c.create_session(common::create(preset, &json, 1)).await;
            if !fits {
                let e = created.expect_err("over the limit: refused");
                assert_eq!(e.code(), Code::ResourceExhausted, "{preset}: {e:?}");
                assert!(e.message().contains("max_message_bytes"), "{e:?}");
                refused += 1;
                continue;
            }
            let created = created
                .unwrap_or_else(|e| panic!("{preset} ({json}) fits and is admitted: {e:?}"))
                .into_inner();
            admitted += 1;
            let id = created.session_id;
            let spec = created.spec.expect("spec");
            let reset = c
                .reset(pb::ResetRequest {
                    session_id: id.clone(),
                    ..Default::default()
                })
                .await
                .expect("reset")
                .into_inner();
            assert!(reset.encoded_len() as u64 <= response_size::reset_bytes(&d));
            for _ in 0..3 {
                let step = c
                    .step(pb::StepRequest {
                        session_id: id.clone(),
                        actions: Some(common::actions(&spec, 0.5)),
                        shared_memory: false,
                        expected_step_index: None,
                    })
                    .await
                    .expect("step")
                    .into_inner();
                assert!(step.encoded_len() as u64 <= response_size::step_bytes(&d));
            }
            let state = c
                .get_arena_state(pb::GetArenaStateRequest {
                    session_id: id.clone(),
                    arena: 0,
                    include_trails: true,
                    max_trail_points: 0,
                })
                .await
                .unwrap_or_else(|e| panic!("{preset}: GetArenaState fits: {e:?}"))
                .into_inner();
            let len = state.encoded_len() as u64;
            assert!(len <= state_bound, "{preset}: {len} > {state_bound}");
            c.close_session(pb::CloseSessionRequest { session_id: id })
                .await
                .expect("close");
        }
    }
    println!("{admitted} admitted, {refused} refused at max_message_bytes = {limit}");
    assert!(
        admitted > 0 && refused > 0,
        "{admitted} admitted, {refused} refused"
    );
}
