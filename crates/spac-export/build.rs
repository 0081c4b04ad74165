//! Compiles the crate's ONNX schema subset (`proto/onnx.proto`) with protox (pure Rust, no
//! system `protoc`) into prost messages.

use std::path::PathBuf;

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let root = PathBuf::from(std::env::var("CARGO_MANIFEST_DIR")?).join("proto");
    println!(
        "cargo:rerun-if-changed={}",
        root.join("onnx.proto").display()
    );
    let fds = protox::compile(["onnx.proto"], [&root])?;
    prost_build::Config::new().compile_fds(fds)?;
    Ok(())
}
