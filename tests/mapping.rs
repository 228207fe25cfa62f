//! Map fusion over the wire: the capability, the mapping metrics of ended episodes and the
//! fused maps of GetArenaState, each checked against the simulator run in-process on the same
//! seed and actions; and, with mapping off, nothing of it on the wire and every other byte the
//! same.

use prost::Message;
use uav_env_contract_tests::*;
use uav_env_proto::v1 as pb;
use uav_sim::{ArenaBatch, AutoresetMode, BatchOptions, DoneMode, StepBuffers, scenario};

const MAPPING_ON: &str = r#"{"mapping": {"enabled": true, "drop_prob": 0.3, "latency": 2}}"#;
const SEED: u64 = 21;
const ARENAS: u32 = 2;

fn request(config_json: &str) -> pb::CreateSessionRequest {
    pb::CreateSessionRequest {
        config_json: config_json.into(),
        ..create("paper-crossing", ARENAS, SEED)
    }
}

/// The session of `request(config_json)` built in this process, as the server builds it
/// (`create` asks for AGENT_DONE_MODE_WAIT and AUTORESET_MODE_SAME_STEP), and reset.
fn in_process(config_json: &str) -> (ArenaBatch, StepBuffers) {
    let overrides = serde_json::from_str(config_json).expect("json");
    let cfg = scenario::load(Some("paper-crossing"), Some(overrides)).expect("scenario");
    let mut b = ArenaBatch::new(
        cfg,
        BatchOptions {
            num_arenas: ARENAS as usize,
            seed: SEED,
            done_mode: DoneMode::Wait,
            autoreset: AutoresetMode::SameStep,
        },
    )
    .expect("batch");
    let mut out = StepBuffers::new(&b);
    b.reset(None, &[], &mut out.obs, &mut out.active)
        .expect("reset");
    (b, out)
}

/// What `ArenaMaps.cells` should hold for one arena of the in-process batch: one byte per
/// cell and UAV, 0 unknown, 1 free, 2 occupied.
fn expected_cells(b: &ArenaBatch, arena: usize) -> (Vec<u8>, Vec<u8>) {
    let m = b
        .arena(arena)
        .and_then(|a| a.mapping())
        .expect("mapping on");
    let cells = m.grid().cells();
    let mut bytes = Vec::new();
    for i in 0..b.template().uavs() {
        let map = m.map(i);
        bytes.extend((0..cells).map(|c| {
            if !map.known(c) {
                0
            } else if map.occupied(c) {
                2
            } else {
                1
            }
        }));
    }
    (bytes, m.truth().iter().map(|t| u8::from(*t)).collect())
}

async fn arena_state(h: &mut Harness, id: &str, arena: u32) -> pb::GetArenaStateResponse {
    h.client
        .get_arena_state(pb::GetArenaStateRequest {
            session_id: id.into(),
            arena,
            include_trails: false,
            max_trail_points: 0,
        })
        .await
        .expect("arena state")
        .into_inner()
}

#[tokio::test]
async fn server_info_advertises_mapping_at_minor_4() {
    let mut h = start(&[]).await;
    let info = h
        .client
        .get_server_info(pb::GetServerInfoRequest {})
        .await
        .expect("info")
        .into_inner();
    assert!(info.protocol_minor >= 4, "{}", info.protocol_minor);
    assert!(info.capabilities.iter().any(|c| c == "mapping"));
}

/// Every ended episode's mapping metrics equal the simulator's for the same seed and actions,
/// and GetArenaState's maps are the simulator's grids, of the documented shape, from which the
/// metrics of a UAV that just ended can be recomputed.
#[tokio::test]
async fn metrics_and_maps_equal_the_simulators() {
    let mut h = start(&[]).await;
    let (id, spec) = session(&mut h.client, request(MAPPING_ON)).await;
    let (mut b, mut out) = in_process(MAPPING_ON);
    let reset = h
        .client
        .reset(reset_all(&id))
        .await
        .expect("reset")
        .into_inner();
    let mut obs = reset.observations.expect("obs").to_f32_vec().expect("f32");
    assert_eq!(
        obs, out.obs,
        "the in-process batch starts where the server does"
    );

    let (mut ends, mut recomputed, mut maps_checked) = (0, 0, 0);
    for step in 1..=320 {
        let actions = toward_targets(&spec, &obs);
        let r = h
            .client
            .step(step_req(&id, &spec, &actions))
            .await
            .expect("step")
            .into_inner();
        b.step(&actions, out.outputs()).expect("in-process step");
        obs = r
            .observations
            .as_ref()
            .expect("obs")
            .to_f32_vec()
            .expect("f32");
        assert_eq!(obs, out.obs, "step {step}: same trajectory");

        let mut want = Vec::new();
        for (a, arena) in b.arenas().iter().enumerate() {
            for f in arena.finished() {
                let m = f.metrics.mapping.expect("mapping metrics with mapping on");
                want.push((a as u32, f.uav as u32, m));
            }
        }
        assert_eq!(r.episode_ends.len(), want.len(), "step {step}");
        for (e, (a, u, m)) in r.episode_ends.iter().zip(&want) {
            assert_eq!((e.arena, e.uav), (*a, *u), "step {step}");
            let got = e.metrics.as_ref().and_then(|m| m.mapping).expect("mapping");
            let want = pb::MappingMetrics {
                exploration_rate: m.exploration_rate,
                team_exploration_rate: m.team_exploration_rate,
                overlap: m.overlap,
                map_accuracy: m.map_accuracy,
            };
            assert_eq!(got, want, "step {step}, arena {a}, uav {u}");
            ends += 1;
        }

        // The maps after every 25th step and after every step with an ended episode.
        let ended: Vec<u32> = r.episode_ends.iter().map(|e| e.arena).collect();
        for arena in 0..ARENAS {
            if step % 25 != 0 && !ended.contains(&arena) {
                continue;
            }
            let s = arena_state(&mut h, &id, arena).await;
            let maps = s.maps.expect("maps with mapping on");
            assert_eq!(maps.cell_size_m, 0.25);
            // paper-crossing: a 20 x 20 m box, one flight altitude: 80 x 80 cells, one layer.
            let cells = maps.cells.expect("cells");
            assert_eq!(cells.dtype, pb::DType::DtypeUint8 as i32);
            assert_eq!(cells.shape, vec![4, 1, 80, 80]);
            let truth = maps.truth.expect("truth");
            assert_eq!(truth.shape, vec![1, 80, 80]);
            let grid = *b
                .arena(arena as usize)
                .and_then(|a| a.mapping())
                .expect("on")
                .grid();
            let origin = maps.origin_m.expect("origin");
            assert_eq!((origin.x, origin.y, origin.z), (0.0, 0.0, grid.z0));
            let (want_cells, want_truth) = expected_cells(&b, arena as usize);
            assert_eq!(cells.data, want_cells, "step {step}, arena {arena}");
            assert_eq!(truth.data, want_truth, "step {step}, arena {arena}");
            assert!(cells.data.iter().all(|c| *c <= 2));
            maps_checked += 1;

            // A UAV whose episode just ended keeps its map while the arena runs on: its
            // exploration rate and accuracy follow from the wire's bytes alone.
            if s.episode_step == 0 {
                continue;
            }
            for e in r.episode_ends.iter().filter(|e| e.arena == arena) {
                let m = e.metrics.as_ref().and_then(|m| m.mapping).expect("mapping");
                let n = truth.data.len();
                let map = &cells.data[e.uav as usize * n..(e.uav as usize + 1) * n];
                let free = truth.data.iter().filter(|t| **t == 0).count();
                let known_free = map
                    .iter()
                    .zip(&truth.data)
                    .filter(|(c, t)| **c > 0 && **t == 0);
                let known = map.iter().filter(|c| **c > 0).count();
                let right = map
                    .iter()
                    .zip(&truth.data)
                    .filter(|(c, t)| **c > 0 && (**c == 2) == (**t == 1))
                    .count();
                assert_eq!(m.exploration_rate, known_free.count() as f64 / free as f64);
                assert_eq!(m.map_accuracy, right as f64 / known as f64);
                recomputed += 1;
            }
        }
    }
    assert!(
        ends >= 8,
        "every UAV of both arenas ended at least once: {ends}"
    );
    assert!(recomputed > 0, "some UAV ended while its arena ran on");
    assert!(maps_checked >= 24);
}

/// Mapping adds its own fields and nothing else: with it on, every step, episode end and arena
/// state is byte for byte the one of the same session with it off, once the mapping fields are
/// taken out; with it off they are absent.
#[tokio::test]
async fn mapping_off_sends_nothing_of_it_and_on_changes_no_other_byte() {
    let mut h = start(&[]).await;
    let (off, spec) = session(&mut h.client, request("")).await;
    let (on, spec_on) = session(&mut h.client, request(MAPPING_ON)).await;
    assert_eq!(
        spec.obs_layout, spec_on.obs_layout,
        "no crop asked for: same layout"
    );
    let mut obs = Vec::new();
    for id in [&off, &on] {
        let r = h
            .client
            .reset(reset_all(id))
            .await
            .expect("reset")
            .into_inner();
        obs = r.observations.expect("obs").to_f32_vec().expect("f32");
    }
    let mut ends = 0;
    for step in 1..=320 {
        let actions = toward_targets(&spec, &obs);
        let a = h
            .client
            .step(step_req(&off, &spec, &actions))
            .await
            .expect("step")
            .into_inner();
        let mut b = h
            .client
            .step(step_req(&on, &spec, &actions))
            .await
            .expect("step")
            .into_inner();
        for e in &a.episode_ends {
            assert_eq!(e.metrics.as_ref().map(|m| m.mapping), Some(None));
        }
        for e in &mut b.episode_ends {
            let m = e.metrics.as_mut().expect("metrics");
            assert!(
                m.mapping.take().is_some(),
                "step {step}: metrics with mapping on"
            );
            ends += 1;
        }
        b.step_index = a.step_index;
        assert_eq!(a.encode_to_vec(), b.encode_to_vec(), "step {step}");
        if step % 40 == 0 {
            for arena in 0..ARENAS {
                let sa = arena_state(&mut h, &off, arena).await;
                let mut sb = arena_state(&mut h, &on, arena).await;
                assert!(sa.maps.is_none(), "no maps with mapping off");
                assert!(sb.maps.take().is_some(), "maps with mapping on");
                sb.step_index = sa.step_index;
                assert_eq!(sa.encode_to_vec(), sb.encode_to_vec(), "step {step}");
            }
        }
        obs = a.observations.expect("obs").to_f32_vec().expect("f32");
    }
    assert!(ends >= 8, "{ends}");
}

/// The crop segment is in the spec's layout, described, and its bounds are [-1, 1].
#[tokio::test]
async fn the_map_crop_segment_is_named_and_described() {
    let mut h = start(&[]).await;
    let json = r#"{"mapping": {"enabled": true, "observe_crop": 5}}"#;
    let (_, spec) = session(&mut h.client, request(json)).await;
    let crop = spec
        .obs_layout
        .iter()
        .find(|s| s.name == "map_crop")
        .expect("map_crop segment");
    assert_eq!(crop.length, 25);
    assert!(!crop.description.is_empty());
    assert!(crop.low.iter().all(|l| *l == -1.0) && crop.high.iter().all(|h| *h == 1.0));
}

/// The Rust client's episode ends, on the unary path and over shared memory with the doorbell,
/// carry the same mapping metrics as the raw wire, and its `state` the maps.
#[tokio::test]
async fn the_rust_client_sees_the_metrics_on_every_path_and_the_maps() {
    let mut h = start(&[]).await;
    let (raw_id, raw_spec) = session(&mut h.client, request(MAPPING_ON)).await;
    let r = h
        .client
        .reset(reset_all(&raw_id))
        .await
        .expect("reset")
        .into_inner();
    let mut obs = r.observations.expect("obs").to_f32_vec().expect("f32");
    let mut raw = Vec::new();
    for _ in 0..320 {
        let actions = toward_targets(&raw_spec, &obs);
        let r = h
            .client
            .step(step_req(&raw_id, &raw_spec, &actions))
            .await
            .expect("step")
            .into_inner();
        raw.extend(
            r.episode_ends
                .iter()
                .map(|e| e.metrics.and_then(|m| m.mapping)),
        );
        obs = r.observations.expect("obs").to_f32_vec().expect("f32");
    }
    assert!(
        raw.iter().all(Option::is_some) && raw.len() >= 8,
        "{}",
        raw.len()
    );

    let client = uav_env_client::Client::connect(h.server.addr())
        .await
        .expect("connect");
    for shared in [false, true] {
        let s = client
            .create_session(uav_env_client::SessionOptions {
                config_json: Some(MAPPING_ON.into()),
                seed: SEED,
                ..uav_env_client::SessionOptions::new("paper-crossing", ARENAS)
            })
            .await
            .expect("create");
        let spec = s.spec().clone();
        let mut obs = s.reset(None, &[]).await.expect("reset").observations;
        let mut stream = if shared {
            Some(s.stream_shared().await.expect("map"))
        } else {
            None
        };
        let mut got = Vec::new();
        for _ in 0..320 {
            let actions = toward_targets(&spec, &obs);
            let out = match &mut stream {
                None => s.step(&actions).await,
                Some(st) => st.step(&actions).await,
            }
            .expect("step");
            got.extend(
                out.episode_ends
                    .iter()
                    .map(|e| e.metrics.and_then(|m| m.mapping)),
            );
            obs = out.observations;
        }
        assert_eq!(got, raw, "shared memory: {shared}");
        if let Some(st) = stream {
            st.close().await.expect("close stream");
        }
        let maps: uav_env_client::ArenaMaps =
            s.state(0, false).await.expect("state").maps.expect("maps");
        assert_eq!(maps.cells.expect("cells").shape, vec![4, 1, 80, 80]);
        s.close().await.expect("close");
    }
}
