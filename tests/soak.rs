//! Soak: a hostile client (truncating its shared file, holding idle and garbage sockets,
//! oversized and absurd requests, a heavy session) runs beside well-behaved clients for
//! `SOAK_SECONDS` (default 60). The well-behaved ones must see no error at all, and their
//! outputs must be the bytes of a replay on a fresh server.

use std::sync::Arc;
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::time::{Duration, Instant};

use uav_env_client::{AgentDoneMode, AutoresetMode, Client, SessionOptions};
use uav_env_contract_tests::*;
use uav_env_proto::v1 as pb;

/// How a well-behaved client steps.
#[derive(Debug, Clone, Copy, PartialEq)]
enum Path {
    Unary,
    Stream,
    Doorbell,
}

fn options(preset: &str, arenas: u32, seed: u64) -> SessionOptions {
    SessionOptions {
        preset: preset.into(),
        config_json: Some(r#"{"max_steps": 60, "lidar": {"noise_std": 0.05}}"#.into()),
        num_arenas: arenas,
        seed,
        autoreset: AutoresetMode::SameStep,
        done_mode: AgentDoneMode::Respawn,
        agent_barrier: None,
    }
}

/// Steps a fresh session along `path` until `stop` is set (or for `steps` steps when given);
/// returns the steps taken and every output's bytes. Any error fails the test.
async fn well_behaved(
    addr: &str,
    options: SessionOptions,
    path: Path,
    steps: Option<usize>,
    stop: Arc<AtomicBool>,
) -> (usize, Vec<u8>) {
    let client = Client::connect(addr).await.expect("connect");
    let session = client.create_session(options).await.expect("create");
    session.reset(None, &[]).await.expect("reset");
    let mut stream = match path {
        Path::Unary => None,
        Path::Stream => Some(session.stream()),
        Path::Doorbell => Some(session.stream_shared().await.expect("map")),
    };
    if path == Path::Doorbell {
        assert!(stream.as_ref().is_some_and(|s| s.uses_doorbell()));
    }
    let n = session.shape().action_len();
    let mut all = Vec::new();
    let mut k = 0;
    while steps.map_or(!stop.load(Ordering::Relaxed), |s| k < s) {
        let actions: Vec<f32> = (0..n)
            .map(|i| (((i * 7 + k * 3) % 11) as f32 / 5.0) - 1.0)
            .collect();
        let out = match &mut stream {
            Some(s) => s.step(&actions).await,
            None => session.step(&actions).await,
        };
        let out = out.unwrap_or_else(|e| panic!("{path:?} step {k}: {e}"));
        all.extend(output_bytes(&out));
        k += 1;
    }
    if let Some(s) = stream {
        s.close().await.expect("close stream");
    }
    session.close().await.expect("close");
    (k, all)
}

/// One round of hostility; returns how many of its calls failed (as they should).
async fn hostile_round(
    addr: &str,
    raw: &mut uav_env_proto::v1::uav_env_client::UavEnvClient<tonic::transport::Channel>,
    idle: &mut Vec<std::net::TcpStream>,
) -> usize {
    use std::io::Write;
    let mut refused = 0;
    // Idle sockets that never speak, and some that speak garbage: up to 200 held at a time.
    if idle.len() >= 160 {
        idle.drain(..40);
    }
    for k in 0..40 {
        if let Ok(mut s) = std::net::TcpStream::connect(addr) {
            if k % 4 == 0 {
                let _ = s.write_all(b"GET / HTTP/1.1\r\n\r\n\x00\xff garbage");
            }
            idle.push(s);
        }
    }
    // Oversized and absurd requests.
    let mut huge = create("paper-crossing", 1, 0);
    huge.config_json = format!("{{\"{}\": 1}}", "k".repeat(1 << 20));
    refused += usize::from(raw.create_session(huge).await.is_err());
    refused += usize::from(
        raw.create_session(create("city-3d", u32::MAX, 0))
            .await
            .is_err(),
    );
    let mut absurd = create("paper-crossing", 4, 0);
    absurd.config_json = r#"{"uav": {"count": 100000}, "lidar": {"pattern": {"type": "planar", "rays": 100000000}}}"#.into();
    refused += usize::from(raw.create_session(absurd).await.is_err());
    let long_id = pb::StepRequest {
        session_id: "x".repeat(64 << 10),
        actions: None,
        shared_memory: false,
        expected_step_index: None,
    };
    refused += usize::from(raw.step(long_id).await.is_err());
    // A session that truncates and scribbles on its shared file, then steps through it.
    let (id, spec) = session(raw, create("paper-crossing", 2, 9)).await;
    raw.reset(reset_all(&id)).await.expect("hostile reset");
    let m = raw
        .map_shared_memory(pb::MapSharedMemoryRequest {
            session_id: id.clone(),
            doorbell: true,
        })
        .await
        .expect("hostile map")
        .into_inner();
    if let Ok(file) = std::fs::OpenOptions::new()
        .read(true)
        .write(true)
        .open(&m.path)
    {
        refused += usize::from(file.set_len(0).is_err());
        let _ = (&file).write_all(&vec![0xff; m.size_bytes as usize]);
    }
    let shared = pb::StepRequest {
        session_id: id.clone(),
        actions: None,
        shared_memory: true,
        expected_step_index: None,
    };
    refused += usize::from(raw.step(shared).await.is_err());
    // A heavy step beside the others.
    let (heavy, heavy_spec) = session(raw, create("city-3d", 16, 3)).await;
    raw.reset(reset_all(&heavy)).await.expect("heavy reset");
    let n = (heavy_spec.num_arenas * heavy_spec.uavs_per_arena * heavy_spec.act_dim) as usize;
    let _ = raw.step(step_req(&heavy, &heavy_spec, &vec![0.5; n])).await;
    let _ = spec;
    for s in [id, heavy] {
        let _ = raw
            .close_session(pb::CloseSessionRequest { session_id: s })
            .await;
    }
    refused
}

#[tokio::test]
async fn well_behaved_clients_see_no_error_and_their_bytes_beside_a_hostile_one() {
    let seconds: f64 = std::env::var("SOAK_SECONDS")
        .ok()
        .and_then(|s| s.parse().ok())
        .unwrap_or(60.0);
    let h = start(&[]).await;
    let addr = h.server.addr().to_owned();
    let stop = Arc::new(AtomicBool::new(false));
    let rounds = Arc::new(AtomicU64::new(0));
    let refused = Arc::new(AtomicU64::new(0));
    // The hostile client on a thread and runtime of its own, as another process would be.
    let hostile = {
        let (addr, stop, rounds, refused) = (
            addr.clone(),
            Arc::clone(&stop),
            Arc::clone(&rounds),
            Arc::clone(&refused),
        );
        std::thread::spawn(move || {
            let runtime = tokio::runtime::Builder::new_current_thread()
                .enable_all()
                .build()
                .expect("runtime");
            runtime.block_on(async move {
                let mut raw = connect(&addr).await;
                let mut idle = Vec::new();
                while !stop.load(Ordering::Relaxed) {
                    let r = hostile_round(&addr, &mut raw, &mut idle).await;
                    refused.fetch_add(r as u64, Ordering::Relaxed);
                    rounds.fetch_add(1, Ordering::Relaxed);
                }
            });
        })
    };
    let clients = [
        (options("paper-crossing", 4, 21), Path::Unary),
        (options("dynamic", 3, 22), Path::Doorbell),
        (options("swarm-16", 1, 23), Path::Stream),
    ];
    let mut tasks = Vec::new();
    for (o, path) in clients.clone() {
        let (addr, stop) = (addr.clone(), Arc::clone(&stop));
        tasks.push(tokio::spawn(async move {
            well_behaved(&addr, o, path, None, stop).await
        }));
    }
    let end = Instant::now() + Duration::from_secs_f64(seconds);
    while Instant::now() < end {
        tokio::time::sleep(Duration::from_millis(100)).await;
    }
    stop.store(true, Ordering::Relaxed);
    let mut served = Vec::new();
    for t in tasks {
        served.push(t.await.expect("a well-behaved client failed"));
    }
    hostile.join().expect("hostile thread");
    let (rounds, refused) = (
        rounds.load(Ordering::Relaxed),
        refused.load(Ordering::Relaxed),
    );
    assert!(rounds >= 3, "only {rounds} hostile rounds ran");
    assert!(
        refused >= 5 * rounds,
        "{refused} refusals in {rounds} hostile rounds"
    );
    // The same sessions and actions on a fresh server give the same bytes.
    let fresh = start(&[]).await;
    for ((o, path), (steps, got)) in clients.into_iter().zip(served) {
        assert!(steps > 10, "{path:?}: only {steps} steps");
        let (_, want) = well_behaved(
            fresh.server.addr(),
            o,
            path,
            Some(steps),
            Arc::new(AtomicBool::new(false)),
        )
        .await;
        assert!(
            got == want,
            "{path:?}: {steps} steps differ from a fresh server's replay"
        );
        eprintln!("{path:?}: {steps} steps, byte-identical to the replay");
    }
    eprintln!("hostile: {rounds} rounds, {refused} refused calls");
}
