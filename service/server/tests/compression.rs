//! gzip-compressed requests (`grpc-encoding: gzip`) are accepted and answered like plain ones;
//! a compressed request that decompresses past `max_message_bytes` is RESOURCE_EXHAUSTED, as
//! an uncompressed one that large is.

mod common;

use tonic::Code;
use tonic::codec::CompressionEncoding;
use uav_env_proto::v1 as pb;
use uav_env_server::ServerConfig;

#[tokio::test]
async fn gzip_requests_are_answered_as_plain_ones() {
    let server = common::start(ServerConfig::default()).await;
    let plain = common::client(&server).await;
    let gzip = common::client(&server)
        .await
        .send_compressed(CompressionEncoding::Gzip);
    let mut outputs = Vec::new();
    for mut c in [plain, gzip] {
        let created = c
            .create_session(common::create("paper-crossing", "", 4))
            .await
            .expect("create")
            .into_inner();
        let (id, spec) = (created.session_id, created.spec.expect("spec"));
        c.reset(pb::ResetRequest {
            session_id: id.clone(),
            ..Default::default()
        })
        .await
        .expect("reset");
        let step = c
            .step(pb::StepRequest {
                session_id: id.clone(),
                actions: Some(common::actions(&spec, 0.25)),
                shared_memory: false,
                expected_step_index: None,
            })
            .await
            .expect("a gzip-compressed Step is accepted")
            .into_inner();
        outputs.push(step.observations.expect("observations"));
    }
    assert_eq!(
        outputs[0], outputs[1],
        "same seed, same actions: same bytes"
    );
}

#[tokio::test]
async fn a_gzip_request_that_inflates_past_the_limit_is_resource_exhausted() {
    let server = common::start(ServerConfig {
        max_message_bytes: 1 << 20,
        ..ServerConfig::default()
    })
    .await;
    let mut c = common::client(&server)
        .await
        .send_compressed(CompressionEncoding::Gzip);
    // 4 MiB of zeros: a few KiB on the wire, 4x the limit once inflated.
    let zeros = pb::Tensor::from_f32(vec![1 << 20], &vec![0.0; 1 << 20]).expect("tensor");
    let e = c
        .step(pb::StepRequest {
            session_id: "x".repeat(32),
            actions: Some(zeros),
            shared_memory: false,
            expected_step_index: None,
        })
        .await
        .expect_err("over the limit once inflated");
    assert_eq!(e.code(), Code::ResourceExhausted, "{e:?}");
}
