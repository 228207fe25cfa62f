//! Fair stepping: a light session's latency stays close to its idle value while a heavy
//! session keeps the step pool busy, stepping or resetting. Its own test binary, whose tests
//! take turns ([`SERIAL`]), so no other test shares the machine while one measures; idle and
//! loaded windows alternate, so drift hits both alike.
//!
//! The heavy stepping client rings its session's doorbell and reads nothing of the outputs:
//! what is measured is the sharing of the step pool. Encoding or copying its large outputs would
//! take the machine's other core from the light client for milliseconds at a time on a 2-core
//! VM (the OS scheduler's time slice), which no server can share out. Resets have no doorbell,
//! so the resetting neighbour ([`resetting_city`]) is heavy in time and light in bytes.

use std::sync::Arc;
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::time::{Duration, Instant};

use uav_env_contract_tests::*;
use uav_env_proto::v1 as pb;

/// One measurement at a time (the tests of this binary would otherwise load each other).
static SERIAL: tokio::sync::Mutex<()> = tokio::sync::Mutex::const_new(());

/// What the heavy neighbour does back to back.
#[derive(Debug, Clone, Copy)]
enum Load {
    /// Steps, on its session's doorbell.
    Steps,
    /// Full Resets, unary calls.
    Resets,
}

/// The heavy neighbour: steps or resets a large session back to back, on a thread and runtime
/// of its own (as another process would), while `run` is set; `idle` is set while it is paused.
/// `steps` counts its calls, `nanos` their time.
struct Heavy {
    run: Arc<AtomicBool>,
    idle: Arc<AtomicBool>,
    quit: Arc<AtomicBool>,
    steps: Arc<AtomicU64>,
    nanos: Arc<AtomicU64>,
    thread: std::thread::JoinHandle<()>,
}

impl Heavy {
    fn start(addr: String, req: pb::CreateSessionRequest, load: Load) -> Self {
        let run = Arc::new(AtomicBool::new(false));
        let idle = Arc::new(AtomicBool::new(true));
        let quit = Arc::new(AtomicBool::new(false));
        let steps = Arc::new(AtomicU64::new(0));
        let nanos = Arc::new(AtomicU64::new(0));
        let (r, i, q, s, n) = (
            Arc::clone(&run),
            Arc::clone(&idle),
            Arc::clone(&quit),
            Arc::clone(&steps),
            Arc::clone(&nanos),
        );
        let thread = std::thread::spawn(move || {
            let runtime = tokio::runtime::Builder::new_current_thread()
                .enable_all()
                .build()
                .expect("runtime");
            let (mut client, id, doorbell) = runtime.block_on(async move {
                let mut client = connect(&addr).await;
                let (id, _) = session(&mut client, req).await;
                client.reset(reset_all(&id)).await.expect("reset");
                if matches!(load, Load::Resets) {
                    return (client, id, String::new());
                }
                let m = client
                    .map_shared_memory(pb::MapSharedMemoryRequest {
                        session_id: id.clone(),
                        doorbell: true,
                    })
                    .await
                    .expect("map")
                    .into_inner();
                (client, id, m.doorbell_path)
            });
            // The zeroed actions region is a valid hover; the client never touches the file.
            let mut socket = match load {
                Load::Steps => Some(connect_doorbell(&doorbell).expect("connect the doorbell")),
                Load::Resets => None,
            };
            while !q.load(Ordering::Relaxed) {
                if !r.load(Ordering::Relaxed) {
                    i.store(true, Ordering::Relaxed);
                    std::thread::sleep(Duration::from_millis(1));
                    continue;
                }
                i.store(false, Ordering::Relaxed);
                let t = Instant::now();
                match socket.as_mut() {
                    Some(socket) => match ring(socket) {
                        pb::doorbell_reply::Reply::Response(_) => {}
                        pb::doorbell_reply::Reply::Error(e) => panic!("heavy step: {e:?}"),
                    },
                    None => {
                        runtime
                            .block_on(client.reset(reset_all(&id)))
                            .expect("heavy reset");
                    }
                }
                n.fetch_add(t.elapsed().as_nanos() as u64, Ordering::Relaxed);
                s.fetch_add(1, Ordering::Relaxed);
            }
        });
        Self {
            run,
            idle,
            quit,
            steps,
            nanos,
            thread,
        }
    }

    async fn set_running(&self, on: bool) {
        self.run.store(on, Ordering::Relaxed);
        if on {
            let s = self.steps.load(Ordering::Relaxed);
            while self.steps.load(Ordering::Relaxed) == s {
                tokio::time::sleep(Duration::from_millis(1)).await;
            }
        } else {
            while !self.idle.load(Ordering::Relaxed) {
                tokio::time::sleep(Duration::from_millis(1)).await;
            }
        }
    }
}

/// The median and the 99th percentile of `took`.
fn p50_p99(mut took: Vec<Duration>) -> (Duration, Duration) {
    took.sort_unstable();
    let q = |p: usize| took[(took.len() - 1) * p / 1000];
    eprintln!(
        "p50 {:?} p90 {:?} p99 {:?} p99.9 {:?}",
        q(500),
        q(900),
        q(990),
        q(999)
    );
    (q(500), q(990))
}

/// Light round trips alone and beside the running `heavy` session, over 4 alternating
/// 0.75 s windows.
async fn measure(
    h: &mut Harness,
    heavy: &Heavy,
    id: &str,
    spec: &pb::EnvSpec,
) -> (Vec<Duration>, Vec<Duration>) {
    let actions = vec![0.0; (spec.uavs_per_arena * spec.act_dim) as usize];
    let (mut idle, mut loaded) = (Vec::new(), Vec::new());
    for _cycle in 0..4 {
        for on in [false, true] {
            heavy.set_running(on).await;
            let samples = if on { &mut loaded } else { &mut idle };
            let end = Instant::now() + Duration::from_millis(750);
            while Instant::now() < end {
                let t = Instant::now();
                h.client
                    .step(step_req(id, spec, &actions))
                    .await
                    .expect("light step");
                samples.push(t.elapsed());
            }
        }
    }
    heavy.set_running(false).await;
    (idle, loaded)
}

/// A `city-3d` session whose Reset is long and whose observations are small: 250 boxes to place
/// and scan per arena, 8 LiDAR rays per UAV. 512 arenas reset in ~150 ms with a 150 kB
/// response in a debug server (the plain preset's 256 arenas: ~85 ms and 1.1 MB, whose encoding
/// and decoding alone take the light client's core for milliseconds).
fn resetting_city(num_arenas: u32, seed: u64) -> pb::CreateSessionRequest {
    pb::CreateSessionRequest {
        config_json: r#"{"lidar": {"pattern": {"type": "volumetric", "rows": 1, "cols": 8}},
                         "obstacles": {"random": {"static_count": 250}}}"#
            .into(),
        ..create("city-3d", num_arenas, seed)
    }
}

/// Light p99 round trips beside the heavy neighbour `req` doing `load`, over alone (up to five
/// measurements, stopping at the first within 2x); one step thread, so the neighbour alone
/// would keep it busy all the time; `extra` server flags.
async fn light_p99_ratios(req: pb::CreateSessionRequest, load: Load, extra: &[&str]) -> Vec<f64> {
    let _turn = SERIAL.lock().await;
    // The neighbours are heavy on any machine, so no step-work cap.
    let mut args = vec!["--threads", "1", "--max-step-work", "0"];
    args.extend_from_slice(extra);
    let mut h = start(&args).await;
    let heavy = Heavy::start(h.server.addr().to_owned(), req, load);
    let (id, spec) = session(&mut h.client, create("paper-crossing", 1, 2)).await;
    h.client.reset(reset_all(&id)).await.expect("reset");
    // Up to five measurements: on a shared 2-core machine another process can take the
    // light client's core for milliseconds; without fair stepping every one is 50x off. (With
    // it this VM measures 1.8-2.1x, so three tries could all land just above 2: 2.01, 2.00
    // and 2.03 in one CI run of 2026-12-22.)
    let mut ratios = Vec::new();
    let mut idle_p50 = Duration::MAX;
    for _attempt in 0..5 {
        let (idle, loaded) = measure(&mut h, &heavy, &id, &spec).await;
        let (idle_n, loaded_n) = (idle.len(), loaded.len());
        let ((median, idle), (_, loaded)) = (p50_p99(idle), p50_p99(loaded));
        eprintln!(
            "light p99: {idle:?} alone ({idle_n} steps), {loaded:?} beside the heavy session \
             ({loaded_n} steps)"
        );
        idle_p50 = idle_p50.min(median);
        ratios.push(loaded.as_secs_f64() / idle.as_secs_f64());
        if loaded <= idle * 2 {
            break;
        }
    }
    heavy.quit.store(true, Ordering::Relaxed);
    let (steps, nanos) = (
        heavy.steps.load(Ordering::Relaxed),
        heavy.nanos.load(Ordering::Relaxed),
    );
    heavy.thread.join().expect("heavy thread");
    let heavy_call = Duration::from_nanos(nanos / steps.max(1));
    eprintln!("{steps} heavy {load:?} of {heavy_call:?}; p99 ratios {ratios:.2?}");
    // The neighbour really held the pool: one of its calls lasts many light steps (the
    // median: a loaded machine puts milliseconds into the light p99 alone).
    assert!(
        heavy_call > idle_p50 * 20,
        "heavy call {heavy_call:?} vs light p50 {idle_p50:?}: not a heavy neighbour"
    );
    ratios
}

#[tokio::test]
async fn a_light_session_keeps_its_latency_beside_a_heavy_one() {
    let ratios = light_p99_ratios(heavy_city(64, 1), Load::Steps, &[]).await;
    assert!(
        ratios.iter().any(|&r| r <= 2.0),
        "light p99 beside a heavy session over alone: {ratios:.2?}, never within 2x"
    );
}

#[tokio::test]
async fn a_light_session_keeps_its_latency_beside_a_reset_loop() {
    let ratios = light_p99_ratios(resetting_city(512, 1), Load::Resets, &[]).await;
    assert!(
        ratios.iter().any(|&r| r <= 2.0),
        "light p99 beside a session resetting over alone: {ratios:.2?}, never within 2x"
    );
}
