//! `Policy` (feature `onnx`) on ONNX models built here, checked against the same network
//! computed by hand: a two-layer MLP (Gemm, Tanh, Gemm, Clip-free), its metadata, and the
//! refusals of a mismatched spec or a model without `uav_env.*` metadata; a recurrent model
//! (state in, state out) whose actions count the steps since each row's last reset.
#![cfg(feature = "onnx")]

use prost::Message;
use tract_onnx::pb::{
    AttributeProto, GraphProto, ModelProto, NodeProto, OperatorSetIdProto, StringStringEntryProto,
    TensorProto, TypeProto, ValueInfoProto, attribute_proto, tensor_proto, tensor_shape_proto,
    type_proto,
};
use uav_env_client::policy::layout_signature;
use uav_env_client::proto::v1::{EnvSpec, ObservationSegment};
use uav_env_client::{Policy, PolicyError};

const OBS: usize = 5;
const HIDDEN: usize = 8;
const ACT: usize = 2;

/// Deterministic pseudo-random weights in [-1, 1).
fn values(len: usize, seed: u64) -> Vec<f32> {
    let mut x = seed.wrapping_mul(0x9E37_79B9_7F4A_7C15) | 1;
    (0..len)
        .map(|_| {
            x ^= x << 13;
            x ^= x >> 7;
            x ^= x << 17;
            (x >> 40) as f32 / (1u64 << 23) as f32 - 1.0
        })
        .collect()
}

fn dim(d: tensor_shape_proto::dimension::Value) -> tensor_shape_proto::Dimension {
    tensor_shape_proto::Dimension {
        value: Some(d),
        ..Default::default()
    }
}

fn value_info(name: &str, cols: usize) -> ValueInfoProto {
    use tensor_shape_proto::dimension::Value;
    typed(
        name,
        vec![
            dim(Value::DimParam("N".into())),
            dim(Value::DimValue(cols as i64)),
        ],
    )
}

/// A recurrent state input or output: `[1, N, ACT]` (one layer of ACT cells).
fn state_info(name: &str) -> ValueInfoProto {
    use tensor_shape_proto::dimension::Value;
    let dims = vec![
        dim(Value::DimValue(1)),
        dim(Value::DimParam("N".into())),
        dim(Value::DimValue(ACT as i64)),
    ];
    typed(name, dims)
}

fn typed(name: &str, dims: Vec<tensor_shape_proto::Dimension>) -> ValueInfoProto {
    let shape = tract_onnx::pb::TensorShapeProto { dim: dims };
    ValueInfoProto {
        name: name.into(),
        r#type: Some(TypeProto {
            value: Some(type_proto::Value::TensorType(type_proto::Tensor {
                elem_type: tensor_proto::DataType::Float as i32,
                shape: Some(shape),
            })),
            ..Default::default()
        }),
        ..Default::default()
    }
}

fn initializer(name: &str, dims: &[usize], data: &[f32]) -> TensorProto {
    TensorProto {
        name: name.into(),
        dims: dims.iter().map(|&d| d as i64).collect(),
        data_type: tensor_proto::DataType::Float as i32,
        float_data: data.to_vec(),
        ..Default::default()
    }
}

/// Gemm(x, W, b) with W stored [out, in] (transB = 1), as torch's Linear exports.
fn gemm(input: &str, w: &str, b: &str, output: &str) -> NodeProto {
    NodeProto {
        input: vec![input.into(), w.into(), b.into()],
        output: vec![output.into()],
        op_type: "Gemm".into(),
        attribute: vec![AttributeProto {
            name: "transB".into(),
            r#type: attribute_proto::AttributeType::Int as i32,
            i: 1,
            ..Default::default()
        }],
        ..Default::default()
    }
}

struct Net {
    w1: Vec<f32>,
    b1: Vec<f32>,
    w2: Vec<f32>,
    b2: Vec<f32>,
}

impl Net {
    fn new() -> Net {
        Net {
            w1: values(HIDDEN * OBS, 1),
            b1: values(HIDDEN, 2),
            w2: values(ACT * HIDDEN, 3),
            b2: values(ACT, 4),
        }
    }

    /// The same network, computed by hand (f64 accumulation).
    fn forward(&self, x: &[f32]) -> Vec<f32> {
        let hidden: Vec<f64> = (0..HIDDEN)
            .map(|j| {
                let s: f64 = (0..OBS).map(|i| (self.w1[j * OBS + i] * x[i]) as f64).sum();
                (s + self.b1[j] as f64).tanh()
            })
            .collect();
        (0..ACT)
            .map(|k| {
                let s: f64 = (0..HIDDEN)
                    .map(|j| self.w2[k * HIDDEN + j] as f64 * hidden[j])
                    .sum();
                (s + self.b2[k] as f64) as f32
            })
            .collect()
    }

    fn model(&self, metadata: &[(&str, String)]) -> Vec<u8> {
        encode(self.graph(), metadata)
    }

    fn graph(&self) -> GraphProto {
        GraphProto {
            name: "actor".into(),
            node: vec![
                gemm("obs", "w1", "b1", "h"),
                NodeProto {
                    input: vec!["h".into()],
                    output: vec!["t".into()],
                    op_type: "Tanh".into(),
                    ..Default::default()
                },
                gemm("t", "w2", "b2", "action"),
            ],
            initializer: vec![
                initializer("w1", &[HIDDEN, OBS], &self.w1),
                initializer("b1", &[HIDDEN], &self.b1),
                initializer("w2", &[ACT, HIDDEN], &self.w2),
                initializer("b2", &[ACT], &self.b2),
            ],
            input: vec![value_info("obs", OBS)],
            output: vec![value_info("action", ACT)],
            ..Default::default()
        }
    }

    /// A recurrent net with `uav-env-export`'s state inputs and outputs: `state_h_out` =
    /// `state_h` + 1, `state_c_out` = `state_c` − 1, and `action` = the MLP's output +
    /// `state_h_out` − `state_c_out` / 2, so after t steps from the zero state a row's action is
    /// the MLP's + 1.5 t; feeding h and c back swapped, or not at all, changes it.
    fn recurrent_model(&self, metadata: &[(&str, String)]) -> Vec<u8> {
        let mut graph = self.graph();
        let node = |op: &str, inputs: &[&str], output: &str| NodeProto {
            input: inputs.iter().map(|&i| i.into()).collect(),
            output: vec![output.into()],
            op_type: op.into(),
            ..Default::default()
        };
        graph.output[0].name = "mlp".into();
        graph.node.last_mut().expect("a node").output[0] = "mlp".into();
        graph.node.extend([
            node("Add", &["state_h", "one"], "state_h_out"),
            node("Sub", &["state_c", "one"], "state_c_out"),
            node("Squeeze", &["state_h_out", "axis0"], "h2"),
            node("Squeeze", &["state_c_out", "axis0"], "c2"),
            node("Mul", &["c2", "half"], "c_half"),
            node("Add", &["mlp", "h2"], "with_h"),
            node("Sub", &["with_h", "c_half"], "action"),
        ]);
        graph.initializer.extend([
            initializer("one", &[ACT], &[1.0; ACT]),
            initializer("half", &[ACT], &[0.5; ACT]),
            TensorProto {
                name: "axis0".into(),
                dims: vec![1],
                data_type: tensor_proto::DataType::Int64 as i32,
                int64_data: vec![0],
                ..Default::default()
            },
        ]);
        graph
            .input
            .extend([state_info("state_h"), state_info("state_c")]);
        graph.output = vec![
            value_info("action", ACT),
            state_info("state_h_out"),
            state_info("state_c_out"),
        ];
        encode(graph, metadata)
    }
}

fn encode(graph: GraphProto, metadata: &[(&str, String)]) -> Vec<u8> {
    let model = ModelProto {
        ir_version: 8,
        opset_import: vec![OperatorSetIdProto {
            domain: String::new(),
            version: 17,
        }],
        graph: Some(graph),
        metadata_props: metadata
            .iter()
            .map(|(k, v)| StringStringEntryProto {
                key: (*k).into(),
                value: v.clone(),
            })
            .collect(),
        ..Default::default()
    };
    model.encode_to_vec()
}

fn spec() -> EnvSpec {
    let segment = |name: &str, offset: u32, length: u32| ObservationSegment {
        name: name.into(),
        offset,
        length,
        ..Default::default()
    };
    EnvSpec {
        obs_dim: OBS as u32,
        act_dim: ACT as u32,
        obs_layout: vec![segment("target_direction", 0, 2), segment("lidar", 2, 3)],
        action_low: vec![-1.0; ACT],
        action_high: vec![1.0; ACT],
        ..Default::default()
    }
}

fn metadata(spec: &EnvSpec) -> Vec<(&'static str, String)> {
    vec![
        ("uav_env.format", "1".into()),
        ("uav_env.obs_dim", spec.obs_dim.to_string()),
        ("uav_env.act_dim", spec.act_dim.to_string()),
        ("uav_env.obs_layout", layout_signature(spec)),
        ("uav_env.action_low", "-1.0,-1.0".into()),
        ("uav_env.action_high", "1.0,1.0".into()),
        ("uav_env.scenario", "paper-crossing".into()),
        ("uav_env.source", "sb3".into()),
    ]
}

#[test]
fn actions_equal_the_network_computed_by_hand_for_any_batch() {
    let net = Net::new();
    let spec = spec();
    let policy = Policy::from_bytes(&net.model(&metadata(&spec))).expect("loads");
    policy.check(&spec).expect("the spec it was exported for");
    assert_eq!((policy.obs_dim(), policy.act_dim()), (OBS, ACT));
    assert_eq!(policy.metadata().scenario, "paper-crossing");
    for rows in [1usize, 7, 64] {
        let obs: Vec<f32> = values(rows * OBS, 10 + rows as u64)
            .iter()
            .map(|v| v * 3.0)
            .collect();
        let actions = policy.act(&obs).expect("runs");
        assert_eq!(actions.len(), rows * ACT);
        for r in 0..rows {
            let expected = net.forward(&obs[r * OBS..(r + 1) * OBS]);
            for k in 0..ACT {
                let got = actions[r * ACT + k];
                assert!(
                    (got - expected[k]).abs() <= 1e-5,
                    "row {r} action {k}: tract {got}, by hand {}",
                    expected[k]
                );
            }
        }
    }
    assert!(policy.act(&[]).expect("no rows").is_empty());
}

#[test]
fn a_session_with_another_layout_or_other_bounds_is_refused() {
    let net = Net::new();
    let trained = spec();
    let policy = Policy::from_bytes(&net.model(&metadata(&trained))).expect("loads");

    let mut renamed = trained.clone();
    renamed.obs_layout[1].name = "velocity".into();
    match policy.check(&renamed) {
        Err(PolicyError::Mismatch {
            what,
            model,
            session,
        }) => {
            assert_eq!(what, "observation layout");
            assert!(model.contains("lidar:2:3") && session.contains("velocity:2:3"));
        }
        other => panic!("expected a layout mismatch, got {other:?}"),
    }
    let mut wider = trained.clone();
    wider.action_high = vec![2.0; ACT];
    let err = policy.check(&wider).expect_err("other bounds");
    assert!(err.to_string().contains("action bounds"), "{err}");
    let mut longer = trained.clone();
    longer.obs_dim = 6;
    let err = policy.check(&longer).expect_err("other obs_dim");
    assert!(
        err.to_string().contains("obs_dim 5") && err.to_string().contains("has 6"),
        "{err}"
    );
}

#[test]
fn a_model_without_uav_env_metadata_is_refused_naming_the_key() {
    let net = Net::new();
    let spec = spec();
    let err = Policy::from_bytes(&net.model(&[])).expect_err("no metadata");
    assert!(err.to_string().contains("uav_env.format"), "{err}");

    let mut bad = metadata(&spec);
    bad[1].1 = "five".into();
    let err = Policy::from_bytes(&net.model(&bad)).expect_err("bad obs_dim");
    assert!(
        matches!(&err, PolicyError::Metadata { key, .. } if key == "uav_env.obs_dim"),
        "{err}"
    );

    let mut short = metadata(&spec);
    short[4].1 = "-1.0".into();
    let err = Policy::from_bytes(&net.model(&short)).expect_err("one bound for two actions");
    assert!(err.to_string().contains("uav_env.action_low"), "{err}");

    let err = Policy::from_bytes(b"not a model").expect_err("garbage");
    assert!(matches!(err, PolicyError::Load { .. }), "{err}");
}

#[test]
fn observations_that_are_not_whole_rows_are_an_error() {
    let net = Net::new();
    let policy = Policy::from_bytes(&net.model(&metadata(&spec()))).expect("loads");
    let err = policy.act(&[0.0; OBS + 1]).expect_err("ragged");
    assert!(
        matches!(err, PolicyError::Rows { len: 6, obs_dim: 5 }),
        "{err}"
    );
}

fn recurrent_metadata() -> Vec<(&'static str, String)> {
    let mut m = metadata(&spec());
    m.push(("uav_env.state", "lstm".into()));
    m.push(("uav_env.state_shape", format!("1,{ACT}")));
    m
}

#[test]
fn a_recurrent_policy_carries_each_rows_state_and_zeroes_it_on_reset() {
    let net = Net::new();
    let policy = Policy::from_bytes(&net.recurrent_model(&recurrent_metadata())).expect("loads");
    assert!(policy.is_recurrent());
    assert_eq!(policy.metadata().state_shape, Some((1, ACT)));
    let rows = 3;
    let obs: Vec<f32> = values(rows * OBS, 21);
    let mut state = policy.initial_state(rows);
    let mut steps = [0.0f32; 3];
    for t in 0..5 {
        if t == 3 {
            state.reset(1..2); // row 1's UAV starts a new episode
            steps[1] = 0.0;
        }
        let actions = policy.step(&obs, &mut state).expect("runs");
        for (r, s) in steps.iter_mut().enumerate() {
            *s += 1.0;
            let mlp = net.forward(&obs[r * OBS..(r + 1) * OBS]);
            for k in 0..ACT {
                let expected = mlp[k] + 1.5 * *s;
                let got = actions[r * ACT + k];
                assert!(
                    (got - expected).abs() <= 1e-5,
                    "step {t} row {r} action {k}: tract {got}, by hand {expected}"
                );
            }
        }
    }
    let (h, c) = state.values();
    assert_eq!(h.len(), rows * ACT);
    assert_eq!((h[0], h[ACT], c[0], c[ACT]), (5.0, 2.0, -5.0, -2.0));
}

#[test]
fn a_recurrent_policy_is_refused_without_its_state_or_with_a_state_of_other_rows() {
    let net = Net::new();
    let policy = Policy::from_bytes(&net.recurrent_model(&recurrent_metadata())).expect("loads");
    let obs = values(2 * OBS, 5);
    let err = policy.act(&obs).expect_err("no state");
    assert!(err.to_string().contains("Policy::step"), "{err}");
    let mut three = policy.initial_state(3);
    let err = policy
        .step(&obs, &mut three)
        .expect_err("3 rows of state, 2 of obs");
    assert!(matches!(err, PolicyError::State(_)), "{err}");

    let mut bad = recurrent_metadata();
    bad.last_mut().expect("state_shape").1 = "1".into();
    let err = Policy::from_bytes(&net.recurrent_model(&bad)).expect_err("no hidden size");
    assert!(err.to_string().contains("uav_env.state_shape"), "{err}");
    let mut gru = recurrent_metadata();
    let kind = gru.len() - 2;
    gru[kind].1 = "gru".into();
    let err = Policy::from_bytes(&net.recurrent_model(&gru)).expect_err("unknown kind");
    assert!(err.to_string().contains("uav_env.state"), "{err}");
}

#[test]
fn a_policy_without_a_state_steps_as_it_acts() {
    let net = Net::new();
    let policy = Policy::from_bytes(&net.model(&metadata(&spec()))).expect("loads");
    let obs = values(4 * OBS, 9);
    let mut state = policy.initial_state(4);
    assert_eq!(
        policy.step(&obs, &mut state).expect("runs"),
        policy.act(&obs).expect("runs")
    );
    assert!(state.values().0.is_empty());
}
