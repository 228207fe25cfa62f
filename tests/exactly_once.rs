//! Exactly-once Steps (`StepRequest.expected_step_index`): a retry of an applied Step is
//! answered with the same bytes and steps nothing, a Step from the session's index steps, any
//! other index is FAILED_PRECONDITION naming both, on Step, StepStream and shared memory.

use prost::Message;
use tonic::Code;
use uav_env_contract_tests::*;
use uav_env_proto::v1 as pb;

/// `values` as the actions of `id`, from step index `expected`.
fn from(id: &str, spec: &pb::EnvSpec, values: &[f32], expected: u64) -> pb::StepRequest {
    pb::StepRequest {
        expected_step_index: Some(expected),
        ..step_req(id, spec, values)
    }
}

/// The tests with heavy sessions take turns: those that time their steps would otherwise time
/// steps slowed down by another test's server.
static HEAVY: tokio::sync::Mutex<()> = tokio::sync::Mutex::const_new(());

fn slots(spec: &pb::EnvSpec) -> usize {
    (spec.num_arenas * spec.uavs_per_arena * spec.act_dim) as usize
}

/// Distinct actions per step, so that a doubled or skipped step shows in the outputs.
fn actions(spec: &pb::EnvSpec, step: u64) -> Vec<f32> {
    (0..slots(spec))
        .map(|i| (i as f32 * 0.37 + step as f32 * 0.61).sin())
        .collect()
}

async fn step_index(h: &mut Harness, id: &str) -> u64 {
    h.client
        .get_arena_state(pb::GetArenaStateRequest {
            session_id: id.into(),
            ..Default::default()
        })
        .await
        .expect("arena state")
        .into_inner()
        .step_index
}

/// The encoded responses of `steps` plain Steps (no expected index) of a fresh session of
/// `req`: what a session that was stepped once per step answers.
async fn replay(h: &mut Harness, req: pb::CreateSessionRequest, steps: u64) -> Vec<Vec<u8>> {
    let (id, spec) = session(&mut h.client, req).await;
    h.client.reset(reset_all(&id)).await.expect("reset");
    let mut out = Vec::new();
    for k in 0..steps {
        let r = h
            .client
            .step(step_req(&id, &spec, &actions(&spec, k)))
            .await
            .expect("replay step")
            .into_inner();
        out.push(r.encode_to_vec());
    }
    out
}

fn refused(status: tonic::Status) -> String {
    assert_eq!(status.code(), Code::FailedPrecondition, "{status:?}");
    status.message().to_owned()
}

#[tokio::test]
async fn a_retry_is_answered_with_the_same_bytes_and_steps_nothing() {
    let mut h = start(&[]).await;
    let req = create("paper-crossing", 3, 11);
    let (id, spec) = session(&mut h.client, req.clone()).await;
    h.client.reset(reset_all(&id)).await.expect("reset");
    let first = h
        .client
        .step(from(&id, &spec, &actions(&spec, 0), 0))
        .await
        .expect("step from 0")
        .into_inner();
    assert_eq!(first.step_index, 1);
    let again = h
        .client
        .step(from(&id, &spec, &actions(&spec, 0), 0))
        .await
        .expect("retry from 0")
        .into_inner();
    assert_eq!(again.encode_to_vec(), first.encode_to_vec());
    assert_eq!(step_index(&mut h, &id).await, 1, "the retry stepped");

    // A "retry" with other actions is another Step from the same index: refused.
    let m = refused(
        h.client
            .step(from(&id, &spec, &actions(&spec, 5), 0))
            .await
            .expect_err("other actions from 0"),
    );
    assert!(
        m.contains("expected_step_index is 0") && m.contains("other actions"),
        "{m}"
    );

    let second = h
        .client
        .step(from(&id, &spec, &actions(&spec, 1), 1))
        .await
        .expect("step from 1")
        .into_inner();
    assert_eq!(second.step_index, 2);
    let once = replay(&mut h, req, 2).await;
    assert_eq!(first.encode_to_vec(), once[0]);
    assert_eq!(second.encode_to_vec(), once[1]);

    // Neither the index nor a retry of the last Step: both indices named.
    for wrong in [0, 3, 9] {
        let m = refused(
            h.client
                .step(from(&id, &spec, &actions(&spec, 2), wrong))
                .await
                .expect_err("a wrong index"),
        );
        assert!(
            m.contains(&format!("expected_step_index is {wrong}")) && m.contains("step_index is 2"),
            "{m}"
        );
    }
    // A Reset changes what the last Step answered: it can no longer be answered again, and
    // the next Step goes on from the same index (Reset does not change it).
    h.client.reset(reset_all(&id)).await.expect("reset");
    let m = refused(
        h.client
            .step(from(&id, &spec, &actions(&spec, 1), 1))
            .await
            .expect_err("a retry across a Reset"),
    );
    assert!(
        m.contains("no longer") && m.contains("step_index is 2"),
        "{m}"
    );
    let r = h
        .client
        .step(from(&id, &spec, &actions(&spec, 2), 2))
        .await
        .expect("step from 2")
        .into_inner();
    assert_eq!(r.step_index, 3);
}

#[tokio::test]
async fn a_step_applied_after_its_deadline_is_retried_exactly_once() {
    let _turn = HEAVY.lock().await;
    let mut h = start(&["--max-step-work", "0"]).await;
    // Heavy enough that a step outlasts a 1 ms deadline on any machine.
    let req = heavy_city(8, 4);
    let (id, spec) = session(&mut h.client, req.clone()).await;
    h.client.reset(reset_all(&id)).await.expect("reset");
    // The pool drops a call whose deadline passed before a thread took it (the session is then
    // untouched); try until one started in time and was applied after its client gave up.
    let mut applied = false;
    for _ in 0..20 {
        let mut call = tonic::Request::new(from(&id, &spec, &actions(&spec, 0), 0));
        call.set_timeout(std::time::Duration::from_millis(1));
        let e = h.client.step(call).await.expect_err("a 1 ms deadline");
        assert!(
            matches!(e.code(), Code::DeadlineExceeded | Code::Cancelled),
            "{e:?}"
        );
        // Queued behind the abandoned call on the session's lock: it sees its outcome.
        if step_index(&mut h, &id).await == 1 {
            applied = true;
            break;
        }
    }
    assert!(
        applied,
        "no call was applied after its deadline in 20 tries"
    );
    let retried = h
        .client
        .step(from(&id, &spec, &actions(&spec, 0), 0))
        .await
        .expect("the retry")
        .into_inner();
    assert_eq!(retried.step_index, 1);
    assert_eq!(step_index(&mut h, &id).await, 1, "the retry stepped again");
    let once = replay(&mut h, req, 1).await;
    assert_eq!(
        retried.encode_to_vec(),
        once[0],
        "not the bytes of one step"
    );
}

#[tokio::test]
async fn step_stream_messages_are_exactly_once_too() {
    let mut h = start(&[]).await;
    let req = create("paper-crossing", 2, 8);
    let (id, spec) = session(&mut h.client, req.clone()).await;
    h.client.reset(reset_all(&id)).await.expect("reset");
    let requests = [
        from(&id, &spec, &actions(&spec, 0), 0),
        from(&id, &spec, &actions(&spec, 0), 0),
        from(&id, &spec, &actions(&spec, 1), 1),
        from(&id, &spec, &actions(&spec, 2), 7),
    ];
    let mut responses = h
        .client
        .step_stream(tokio_stream::iter(requests))
        .await
        .expect("stream")
        .into_inner();
    let mut got = Vec::new();
    let status = loop {
        match responses.message().await {
            Ok(Some(r)) => got.push(r),
            Ok(None) => panic!("the stream ended without refusing index 7"),
            Err(s) => break s,
        }
    };
    let m = refused(status);
    assert!(
        m.contains("expected_step_index is 7") && m.contains("step_index is 2"),
        "{m}"
    );
    let indices: Vec<u64> = got.iter().map(|r| r.step_index).collect();
    assert_eq!(indices, [1, 1, 2]);
    assert_eq!(got[0].encode_to_vec(), got[1].encode_to_vec());
    let once = replay(&mut h, req, 2).await;
    assert_eq!(got[1].encode_to_vec(), once[0]);
    assert_eq!(got[2].encode_to_vec(), once[1]);
}

#[tokio::test]
async fn a_shared_memory_step_is_answered_again_from_the_file() {
    let mut h = start(&[]).await;
    let (id, _spec) = session(&mut h.client, create("paper-crossing", 2, 6)).await;
    h.client
        .map_shared_memory(pb::MapSharedMemoryRequest {
            session_id: id.clone(),
            doorbell: false,
        })
        .await
        .expect("map");
    h.client.reset(reset_all(&id)).await.expect("reset");
    // The file's actions region is zero-filled: every UAV hovers.
    let shared = |expected| pb::StepRequest {
        session_id: id.clone(),
        shared_memory: true,
        expected_step_index: Some(expected),
        ..Default::default()
    };
    let first = h.client.step(shared(0)).await.expect("step").into_inner();
    assert!(first.shared_memory);
    let again = h.client.step(shared(0)).await.expect("retry").into_inner();
    assert_eq!(again.encode_to_vec(), first.encode_to_vec());
    assert_eq!(step_index(&mut h, &id).await, 1, "the retry stepped");
    // The same Step retried over the other path (in-message tensors) is refused.
    let in_message = pb::StepRequest {
        session_id: id.clone(),
        actions: Some(f32_tensor(&[2, 4, 2], &[0.0; 16])),
        shared_memory: false,
        expected_step_index: Some(0),
    };
    let m = refused(h.client.step(in_message).await.expect_err("other path"));
    assert!(m.contains("shared_memory"), "{m}");
    // A new file drops the old one's outputs: the last Step can no longer be answered again.
    h.client
        .map_shared_memory(pb::MapSharedMemoryRequest {
            session_id: id.clone(),
            doorbell: false,
        })
        .await
        .expect("map again");
    let m = refused(
        h.client
            .step(shared(0))
            .await
            .expect_err("after a new file"),
    );
    assert!(m.contains("no longer"), "{m}");
    let next = h
        .client
        .step(shared(1))
        .await
        .expect("step from 1")
        .into_inner();
    assert_eq!(next.step_index, 2);
}

#[tokio::test]
async fn the_rust_client_retries_a_timed_out_step_and_it_is_applied_once() {
    rust_client_retries(Path::Unary).await;
}

#[tokio::test]
async fn the_rust_clients_step_stream_retries_a_timed_out_step_on_a_new_stream() {
    rust_client_retries(Path::Stream).await;
}

#[tokio::test]
async fn the_rust_clients_timed_out_doorbell_step_is_retried_over_grpc() {
    rust_client_retries(Path::Doorbell).await;
}

/// How the Rust client steps.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Path {
    Unary,
    Stream,
    /// A `StepStream` through shared memory, ringing its doorbell.
    Doorbell,
}

/// Steps of a heavy session with a call timeout shorter than a step, on `path`: each is
/// retried and applied once, the bytes of one step each.
async fn rust_client_retries(path: Path) {
    use std::time::Instant;
    let _turn = HEAVY.lock().await;
    use uav_env_client::{Client, SessionOptions};
    let h = start(&["--max-step-work", "0"]).await;
    let client = Client::connect(h.server.addr()).await.expect("connect");
    let heavy = heavy_city(48, 9);
    let options = SessionOptions {
        config_json: Some(heavy.config_json.clone()),
        seed: heavy.seed,
        ..SessionOptions::new(heavy.preset.clone(), heavy.num_arenas)
    };
    let open = |client: Client, options: SessionOptions| async move {
        let s = client.create_session(options).await.expect("session");
        s.reset(None, &[]).await.expect("reset");
        s
    };
    // Each step first on a reference session without a timeout (its bytes, and how long a
    // step takes just now), then on the session under test with a timeout it outlasts but a
    // retry (which waits for the step, then is answered without stepping) meets within its
    // attempts: 3/4 of that step, so the three attempts last 2.25 of them.
    let reference = open(client.clone(), options.clone()).await;
    let mut session = open(client, options).await;
    let mut retried = 0;
    for k in 0..4 {
        let values = actions(session.spec(), k);
        let t = Instant::now();
        let once = reference.step(&values).await.expect("reference step");
        let timeout = t.elapsed() * 3 / 4;
        session.set_call_timeout(Some(timeout));
        // A new stream each step, as it takes the timeout when opened (with shared memory: a
        // new file and doorbell, which the session then steps through).
        let t = Instant::now();
        let out = match path {
            Path::Unary => session.step(&values).await,
            Path::Stream => session.stream().step(&values).await,
            Path::Doorbell => {
                let mut s = session.stream_shared().await.expect("shared memory");
                assert!(s.uses_doorbell(), "no doorbell");
                s.step(&values).await
            }
        }
        .expect("a step within its attempts");
        // Longer than one attempt's timeout: the first attempt timed out.
        retried += usize::from(t.elapsed() > timeout);
        assert_eq!(
            output_bytes(&out),
            output_bytes(&once),
            "step {k} differs from one step"
        );
    }
    assert!(retried > 0, "no step needed a retry");
    let mut raw = connect(h.server.addr()).await;
    let state = raw
        .get_arena_state(pb::GetArenaStateRequest {
            session_id: session.id().into(),
            ..Default::default()
        })
        .await
        .expect("state")
        .into_inner();
    assert_eq!(
        state.step_index, 4,
        "{retried} retried steps doubled or skipped a step"
    );
}
