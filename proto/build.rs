//! Generates the gRPC code from `proto/rlflow.proto` with the protoc binary
//! that `protoc-bin-vendored` ships, so nothing has to be installed.

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let mut config = tonic_prost_build::Config::new();
    config.protoc_executable(protoc_bin_vendored::protoc_bin_path()?);
    // Checkpoints and models are opaque blobs: `bytes::Bytes` avoids a copy per message.
    config.bytes(["."]);
    tonic_prost_build::configure().compile_with_config(config, &["proto/rlflow.proto"], &["proto"])?;
    Ok(())
}
