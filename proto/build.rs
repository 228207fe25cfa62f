//! Compiles `uav_env/v1/*.proto` into Rust (messages via prost, client and
//! server via tonic) and writes the file descriptor set used for gRPC
//! reflection and the compatibility test.

use std::error::Error;
use std::path::PathBuf;

/// Directory (relative to the crate root) holding the v1 `.proto` files.
const PROTO_DIR: &str = "uav_env/v1";

fn main() -> Result<(), Box<dyn Error>> {
    println!("cargo:rerun-if-changed={PROTO_DIR}");
    println!("cargo:rerun-if-changed=build.rs");

    // Use the vendored protoc so that no system protobuf install is needed.
    // It is handed to prost-build directly (equivalent to setting `PROTOC`,
    // without the `unsafe` `std::env::set_var` of edition 2024).
    let mut config = tonic_prost_build::Config::new();
    config.protoc_executable(protoc_bin_vendored::protoc_bin_path()?);

    let mut protos: Vec<PathBuf> = std::fs::read_dir(PROTO_DIR)?
        .map(|entry| entry.map(|e| e.path()))
        .collect::<Result<_, _>>()?;
    protos.retain(|p| p.extension().is_some_and(|ext| ext == "proto"));
    protos.sort();

    let out_dir = PathBuf::from(std::env::var("OUT_DIR")?);
    tonic_prost_build::configure()
        .build_client(true)
        .build_server(true)
        // We emit our own rerun-if-changed for the proto directory above.
        .emit_rerun_if_changed(false)
        .file_descriptor_set_path(out_dir.join("uav_env_v1_descriptor.bin"))
        .compile_with_config(config, &protos, &[PathBuf::from(".")])?;
    Ok(())
}
