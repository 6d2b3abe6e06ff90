//! Compiles `proto/*.proto` with the pure-Rust `protox` compiler, so a fresh machine
//! needs no `protoc`. The encoded descriptor set is also kept: the recorder embeds it in
//! MCAP files so Foxglove and Python readers can decode every channel.
use std::path::PathBuf;

fn main() {
    // Read at run time, not with env!(): a build-script binary reused from another
    // checkout of the same sources must not look for the schema there.
    let manifest = std::env::var("CARGO_MANIFEST_DIR").expect("cargo sets CARGO_MANIFEST_DIR");
    let proto_dir = PathBuf::from(manifest).join("../../proto");
    let file = proto_dir.join("wrenchflow.proto");
    println!("cargo:rerun-if-changed={}", file.display());
    let fds = protox::compile([&file], [&proto_dir]).expect("proto/wrenchflow.proto must compile");
    let out = PathBuf::from(std::env::var("OUT_DIR").unwrap());
    let bytes = prost::Message::encode_to_vec(&fds);
    std::fs::write(out.join("wrenchflow_descriptor.bin"), bytes).unwrap();
    prost_build::Config::new().compile_fds(fds).expect("prost code generation");
}
