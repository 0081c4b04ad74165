//! Compiles `proto/spac/v1/*.proto` with protox (pure Rust, no system `protoc`) and generates
//! prost messages and tonic clients and servers; the descriptor set is kept for reflection.

use std::path::PathBuf;

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let root = PathBuf::from(std::env::var("CARGO_MANIFEST_DIR")?).join("../../proto");
    let files = [
        "spac/v1/common.proto",
        "spac/v1/learner.proto",
        "spac/v1/league.proto",
        "spac/v1/env.proto",
    ];
    for f in &files {
        println!("cargo:rerun-if-changed={}", root.join(f).display());
    }
    let fds = protox::compile(files, [&root])?;
    let out = PathBuf::from(std::env::var("OUT_DIR")?);
    std::fs::write(
        out.join("spac_descriptor.bin"),
        prost::Message::encode_to_vec(&fds),
    )?;
    tonic_prost_build::configure()
        .bytes(".spac.v1")
        .compile_fds(fds)?;
    Ok(())
}
