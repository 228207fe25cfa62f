//! Wire/API compatibility check of the `uav_env.v1` protocol.
//!
//! The committed `uav_env/v1/descriptor_snapshot.json` records, for every
//! message, enum and service of the v1 descriptor, what clients depend on:
//! field name -> {number, type, label, type_name, oneof, proto3_optional},
//! enum value name -> number, method -> {input, output, streaming}. The test
//! decodes the current [`uav_env_proto::FILE_DESCRIPTOR_SET`] and fails if
//! anything in the snapshot was removed, renamed, renumbered or retyped.
//! Additions pass.
//!
//! Regenerate the snapshot (after adding things, or for a deliberate break,
//! which for v1 should not happen) with
//! `UPDATE_PROTO_SNAPSHOT=1 cargo test -p uav-env-proto --test compat`.

use std::collections::BTreeMap;
use std::path::PathBuf;

use prost::Message;
use prost_types::field_descriptor_proto::{Label, Type};
use prost_types::{DescriptorProto, EnumDescriptorProto, FileDescriptorSet};
use serde::{Deserialize, Serialize};

/// What clients depend on in one field.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
struct FieldSnap {
    number: i32,
    #[serde(rename = "type")]
    ty: String,
    label: String,
    /// Fully qualified message/enum type name, for message and enum fields.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    type_name: Option<String>,
    /// Name of the (real, non-synthetic) oneof the field belongs to.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    oneof: Option<String>,
    /// Whether the field is a proto3 `optional` (explicit presence) field.
    #[serde(default, skip_serializing_if = "is_false")]
    proto3_optional: bool,
}

fn is_false(b: &bool) -> bool {
    !*b
}

/// What clients depend on in one method.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
struct MethodSnap {
    input: String,
    output: String,
    client_streaming: bool,
    server_streaming: bool,
}

/// Normalized view of a descriptor set. `BTreeMap`s keep the JSON sorted
/// and therefore stable.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
struct Snapshot {
    #[serde(rename = "_note")]
    note: String,
    /// Fully qualified message name -> field name -> field.
    messages: BTreeMap<String, BTreeMap<String, FieldSnap>>,
    /// Fully qualified enum name -> value name -> number.
    enums: BTreeMap<String, BTreeMap<String, i32>>,
    /// Fully qualified service name -> method name -> method.
    services: BTreeMap<String, BTreeMap<String, MethodSnap>>,
}

const NOTE: &str = "Generated from uav_env_proto::FILE_DESCRIPTOR_SET by proto/tests/compat.rs; \
     do not edit. Regenerate with UPDATE_PROTO_SNAPSHOT=1 cargo test -p uav-env-proto --test compat";

fn type_str(raw: i32) -> String {
    Type::try_from(raw).map_or_else(
        |_| format!("TYPE_UNKNOWN_{raw}"),
        |t| t.as_str_name().to_owned(),
    )
}

fn label_str(raw: i32) -> String {
    Label::try_from(raw).map_or_else(
        |_| format!("LABEL_UNKNOWN_{raw}"),
        |l| l.as_str_name().to_owned(),
    )
}

fn add_enum(prefix: &str, e: &EnumDescriptorProto, snap: &mut Snapshot) {
    let values = e
        .value
        .iter()
        .map(|v| (v.name().to_owned(), v.number()))
        .collect();
    snap.enums.insert(format!("{prefix}.{}", e.name()), values);
}

fn add_message(prefix: &str, m: &DescriptorProto, snap: &mut Snapshot) {
    let full_name = format!("{prefix}.{}", m.name());
    let fields = m
        .field
        .iter()
        .map(|f| {
            let proto3_optional = f.proto3_optional();
            let oneof = match f.oneof_index {
                Some(i) if !proto3_optional => usize::try_from(i)
                    .ok()
                    .and_then(|i| m.oneof_decl.get(i))
                    .map(|o| o.name().to_owned()),
                _ => None,
            };
            let snap_field = FieldSnap {
                number: f.number(),
                ty: type_str(f.r#type.unwrap_or_default()),
                label: label_str(f.label.unwrap_or_default()),
                type_name: f.type_name.clone().filter(|t| !t.is_empty()),
                oneof,
                proto3_optional,
            };
            (f.name().to_owned(), snap_field)
        })
        .collect();
    snap.messages.insert(full_name.clone(), fields);
    for nested in &m.nested_type {
        add_message(&full_name, nested, snap);
    }
    for e in &m.enum_type {
        add_enum(&full_name, e, snap);
    }
}

fn snapshot_of(fds: &FileDescriptorSet) -> Snapshot {
    let mut snap = Snapshot {
        note: NOTE.to_owned(),
        messages: BTreeMap::new(),
        enums: BTreeMap::new(),
        services: BTreeMap::new(),
    };
    for file in &fds.file {
        let package = file.package();
        for m in &file.message_type {
            add_message(package, m, &mut snap);
        }
        for e in &file.enum_type {
            add_enum(package, e, &mut snap);
        }
        for s in &file.service {
            let methods = s
                .method
                .iter()
                .map(|m| {
                    let method = MethodSnap {
                        input: m.input_type().to_owned(),
                        output: m.output_type().to_owned(),
                        client_streaming: m.client_streaming(),
                        server_streaming: m.server_streaming(),
                    };
                    (m.name().to_owned(), method)
                })
                .collect();
            snap.services
                .insert(format!("{package}.{}", s.name()), methods);
        }
    }
    snap
}

/// Every way in which `new` breaks something recorded in `old`; empty when
/// `new` is a compatible extension of `old`.
fn incompatibilities(old: &Snapshot, new: &Snapshot) -> Vec<String> {
    let mut problems = Vec::new();

    for (msg, old_fields) in &old.messages {
        let Some(new_fields) = new.messages.get(msg) else {
            problems.push(format!("message {msg} was removed or renamed"));
            continue;
        };
        let by_number: BTreeMap<i32, &str> = new_fields
            .iter()
            .map(|(name, f)| (f.number, name.as_str()))
            .collect();
        for (name, old_f) in old_fields {
            match new_fields.get(name) {
                None => problems.push(format!(
                    "field {msg}.{name} (number {}) was removed or renamed",
                    old_f.number
                )),
                Some(new_f) if new_f != old_f => problems.push(format!(
                    "field {msg}.{name} changed from {old_f:?} to {new_f:?}"
                )),
                Some(_) => {}
            }
            match by_number.get(&old_f.number) {
                Some(&other) if other != name => problems.push(format!(
                    "field number {} of {msg} now belongs to {other:?} instead of {name:?}",
                    old_f.number
                )),
                _ => {}
            }
        }
    }

    for (en, old_values) in &old.enums {
        let Some(new_values) = new.enums.get(en) else {
            problems.push(format!("enum {en} was removed or renamed"));
            continue;
        };
        for (name, &number) in old_values {
            match new_values.get(name) {
                None => problems.push(format!(
                    "enum value {en}.{name} (= {number}) was removed or renamed"
                )),
                Some(&n) if n != number => problems.push(format!(
                    "enum value {en}.{name} was renumbered from {number} to {n}"
                )),
                Some(_) => {}
            }
        }
    }

    for (svc, old_methods) in &old.services {
        let Some(new_methods) = new.services.get(svc) else {
            problems.push(format!("service {svc} was removed or renamed"));
            continue;
        };
        for (name, old_m) in old_methods {
            match new_methods.get(name) {
                None => problems.push(format!("method {svc}.{name} was removed or renamed")),
                Some(new_m) if new_m != old_m => problems.push(format!(
                    "method {svc}.{name} changed from {old_m:?} to {new_m:?}"
                )),
                Some(_) => {}
            }
        }
    }

    problems
}

/// Names present in `new` but not in `old` (for information only).
fn additions(old: &Snapshot, new: &Snapshot) -> Vec<String> {
    let mut added = Vec::new();
    for (msg, fields) in &new.messages {
        let old_fields = old.messages.get(msg);
        for name in fields.keys() {
            if old_fields.is_none_or(|f| !f.contains_key(name)) {
                added.push(format!("{msg}.{name}"));
            }
        }
    }
    for (en, values) in &new.enums {
        let old_values = old.enums.get(en);
        for name in values.keys() {
            if old_values.is_none_or(|v| !v.contains_key(name)) {
                added.push(format!("{en}.{name}"));
            }
        }
    }
    for (svc, methods) in &new.services {
        let old_methods = old.services.get(svc);
        for name in methods.keys() {
            if old_methods.is_none_or(|m| !m.contains_key(name)) {
                added.push(format!("{svc}.{name}"));
            }
        }
    }
    added
}

fn current_descriptor() -> FileDescriptorSet {
    FileDescriptorSet::decode(uav_env_proto::FILE_DESCRIPTOR_SET)
        .expect("FILE_DESCRIPTOR_SET decodes as a FileDescriptorSet")
}

fn snapshot_path() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("uav_env/v1/descriptor_snapshot.json")
}

fn to_json(snap: &Snapshot) -> String {
    let mut json = serde_json::to_string_pretty(snap).expect("snapshot serializes");
    json.push('\n');
    json
}

#[test]
fn descriptor_is_compatible_with_committed_snapshot() {
    let current = snapshot_of(&current_descriptor());
    let path = snapshot_path();
    let committed = std::fs::read_to_string(&path).ok().map(|text| {
        serde_json::from_str::<Snapshot>(&text)
            .unwrap_or_else(|e| panic!("{} is not a valid snapshot: {e}", path.display()))
    });

    if std::env::var_os("UPDATE_PROTO_SNAPSHOT").is_some_and(|v| v == "1") {
        if let Some(committed) = &committed {
            for problem in incompatibilities(committed, &current) {
                eprintln!("warning: snapshot update records a breaking change: {problem}");
            }
        }
        std::fs::write(&path, to_json(&current))
            .unwrap_or_else(|e| panic!("writing {}: {e}", path.display()));
        eprintln!("wrote {}", path.display());
        return;
    }

    let committed = committed.unwrap_or_else(|| {
        panic!(
            "{} is missing; create it with UPDATE_PROTO_SNAPSHOT=1 cargo test -p uav-env-proto --test compat",
            path.display()
        )
    });
    let problems = incompatibilities(&committed, &current);
    assert!(
        problems.is_empty(),
        "uav_env.v1 changed incompatibly with {}:\n  {}\n\
         v1 may only grow: add new fields/values/methods with new numbers and \
         keep existing ones (mark obsolete ones `deprecated = true`).",
        path.display(),
        problems.join("\n  ")
    );
    let added = additions(&committed, &current);
    if !added.is_empty() {
        eprintln!(
            "note: {} compatible addition(s) not yet in the snapshot (run with \
             UPDATE_PROTO_SNAPSHOT=1 to record them): {}",
            added.len(),
            added.join(", ")
        );
    }
}

/// Sanity checks of what the snapshot must cover, so that a broken
/// normalizer cannot make the compatibility check vacuous.
#[test]
fn snapshot_covers_the_protocol() {
    let snap = snapshot_of(&current_descriptor());
    let methods = snap
        .services
        .get("uav_env.v1.UavEnv")
        .expect("service uav_env.v1.UavEnv is in the descriptor");
    for method in [
        "GetServerInfo",
        "CreateSession",
        "GetSpec",
        "Reset",
        "Step",
        "StepStream",
        "GetArenaState",
        "CloseSession",
        "ListSessions",
    ] {
        assert!(methods.contains_key(method), "method {method} missing");
    }
    let stream = &methods["StepStream"];
    assert!(stream.client_streaming && stream.server_streaming);
    assert_eq!(stream.input, ".uav_env.v1.StepRequest");

    let tensor = &snap.messages["uav_env.v1.Tensor"];
    assert_eq!(tensor["shape"].number, 2);
    assert_eq!(tensor["shape"].label, "LABEL_REPEATED");
    assert_eq!(
        tensor["dtype"].type_name.as_deref(),
        Some(".uav_env.v1.DType")
    );

    let metrics = &snap.messages["uav_env.v1.EpisodeMetrics"];
    assert!(metrics["time_to_goal_s"].proto3_optional);
    assert_eq!(metrics["time_to_goal_s"].oneof, None);
    // protocol_minor 4: mapping off is told by absence, so both are message fields.
    assert_eq!(
        metrics["mapping"].type_name.as_deref(),
        Some(".uav_env.v1.MappingMetrics")
    );
    let state = &snap.messages["uav_env.v1.GetArenaStateResponse"];
    assert_eq!(
        state["maps"].type_name.as_deref(),
        Some(".uav_env.v1.ArenaMaps")
    );
    let obstacle = &snap.messages["uav_env.v1.Obstacle"];
    assert_eq!(obstacle["sphere"].oneof.as_deref(), Some("shape"));

    assert_eq!(snap.enums["uav_env.v1.DType"]["DTYPE_UNSPECIFIED"], 0);
    for (name, values) in &snap.enums {
        assert!(
            values
                .iter()
                .any(|(v, &n)| n == 0 && v.ends_with("_UNSPECIFIED")),
            "enum {name} has no *_UNSPECIFIED zero value"
        );
    }
}

// ---------------------------------------------------------------------------
// Tests of the checker itself.

/// The current descriptor with `edit` applied to message `name` of package
/// `uav_env.v1`.
fn with_message_edit(name: &str, edit: impl FnOnce(&mut DescriptorProto)) -> FileDescriptorSet {
    let mut fds = current_descriptor();
    let message = fds
        .file
        .iter_mut()
        .filter(|f| f.package() == "uav_env.v1")
        .flat_map(|f| f.message_type.iter_mut())
        .find(|m| m.name() == name)
        .unwrap_or_else(|| panic!("message {name} exists"));
    edit(message);
    fds
}

fn field_mut<'a>(
    m: &'a mut DescriptorProto,
    name: &str,
) -> &'a mut prost_types::FieldDescriptorProto {
    m.field
        .iter_mut()
        .find(|f| f.name() == name)
        .unwrap_or_else(|| panic!("field {name} exists"))
}

fn problems_after(fds: &FileDescriptorSet) -> Vec<String> {
    incompatibilities(&snapshot_of(&current_descriptor()), &snapshot_of(fds))
}

#[test]
fn checker_accepts_identical_descriptor() {
    assert_eq!(problems_after(&current_descriptor()), Vec::<String>::new());
}

#[test]
fn checker_catches_renumbered_field() {
    let fds = with_message_edit("StepRequest", |m| field_mut(m, "actions").number = Some(7));
    let problems = problems_after(&fds);
    assert!(
        problems
            .iter()
            .any(|p| p.contains("uav_env.v1.StepRequest.actions") && p.contains("number: 7")),
        "{problems:?}"
    );
}

#[test]
fn checker_accepts_added_field() {
    let fds = with_message_edit("StepRequest", |m| {
        m.field.push(prost_types::FieldDescriptorProto {
            name: Some("new_option".to_owned()),
            number: Some(99),
            label: Some(Label::Optional as i32),
            r#type: Some(Type::Bool as i32),
            json_name: Some("newOption".to_owned()),
            ..Default::default()
        });
    });
    let new = snapshot_of(&fds);
    assert!(new.messages["uav_env.v1.StepRequest"].contains_key("new_option"));
    assert_eq!(problems_after(&fds), Vec::<String>::new());
    assert_eq!(
        additions(&snapshot_of(&current_descriptor()), &new),
        vec!["uav_env.v1.StepRequest.new_option".to_owned()]
    );
}

#[test]
fn checker_catches_renamed_field() {
    let fds = with_message_edit("StepRequest", |m| {
        field_mut(m, "actions").name = Some("action".to_owned());
    });
    let problems = problems_after(&fds);
    assert!(
        problems
            .iter()
            .any(|p| p.contains("StepRequest.actions (number ") && p.contains("was removed"))
    );
    assert!(
        problems
            .iter()
            .any(|p| p.contains("now belongs to \"action\""))
    );
}

#[test]
fn checker_catches_removed_field_and_number_reuse() {
    let fds = with_message_edit("StepRequest", |m| {
        let freed = field_mut(m, "actions").number;
        m.field.retain(|f| f.name() != "actions");
        // Reuse the freed number for a new field.
        m.field.push(prost_types::FieldDescriptorProto {
            name: Some("other".to_owned()),
            number: freed,
            label: Some(Label::Optional as i32),
            r#type: Some(Type::Int32 as i32),
            ..Default::default()
        });
    });
    let problems = problems_after(&fds);
    assert_eq!(problems.len(), 2, "{problems:?}");
}

#[test]
fn checker_catches_type_and_label_changes() {
    let fds = with_message_edit("Tensor", |m| {
        field_mut(m, "shape").r#type = Some(Type::Uint32 as i32);
        field_mut(m, "data").label = Some(Label::Repeated as i32);
    });
    assert_eq!(problems_after(&fds).len(), 2);
}

#[test]
fn checker_catches_lost_presence() {
    let fds = with_message_edit("EpisodeMetrics", |m| {
        field_mut(m, "time_to_goal_s").proto3_optional = Some(false);
    });
    assert_eq!(problems_after(&fds).len(), 1);
}

#[test]
fn checker_catches_enum_and_method_changes() {
    let mut fds = current_descriptor();
    let tensor_file = fds
        .file
        .iter_mut()
        .find(|f| f.enum_type.iter().any(|e| e.name() == "DType"))
        .expect("a file defines DType");
    let dtype = tensor_file
        .enum_type
        .iter_mut()
        .find(|e| e.name() == "DType")
        .expect("DType exists");
    // Added value: fine. Renumbered value: breaks.
    dtype.value.push(prost_types::EnumValueDescriptorProto {
        name: Some("DTYPE_FLOAT16".to_owned()),
        number: Some(100),
        options: None,
    });
    let f64_value = dtype
        .value
        .iter_mut()
        .find(|v| v.name() == "DTYPE_FLOAT64")
        .expect("DTYPE_FLOAT64 exists");
    f64_value.number = Some(42);

    let service_file = fds
        .file
        .iter_mut()
        .find(|f| !f.service.is_empty())
        .expect("a file defines the service");
    let methods = &mut service_file.service[0].method;
    let step = methods
        .iter_mut()
        .find(|m| m.name() == "Step")
        .expect("Step exists");
    step.server_streaming = Some(true);
    methods.retain(|m| m.name() != "ListSessions");

    let problems = problems_after(&fds);
    assert_eq!(problems.len(), 3, "{problems:?}");
    assert!(
        problems
            .iter()
            .any(|p| p.contains("DTYPE_FLOAT64 was renumbered from 2 to 42"))
    );
    assert!(problems.iter().any(|p| p.contains("UavEnv.Step changed")));
    assert!(
        problems
            .iter()
            .any(|p| p.contains("UavEnv.ListSessions was removed"))
    );
}

#[test]
fn checker_catches_removed_message() {
    let mut fds = current_descriptor();
    for file in &mut fds.file {
        file.message_type.retain(|m| m.name() != "ArenaSeed");
    }
    let problems = problems_after(&fds);
    assert_eq!(
        problems,
        vec!["message uav_env.v1.ArenaSeed was removed or renamed".to_owned()]
    );
}

#[test]
fn snapshot_json_round_trips() {
    let snap = snapshot_of(&current_descriptor());
    let back: Snapshot = serde_json::from_str(&to_json(&snap)).expect("snapshot JSON parses");
    assert_eq!(back, snap);
}
