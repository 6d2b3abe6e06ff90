#![no_main]
// The entry is shared with the bounded corpus replay of `cargo test` (fuzz/README.md).
libfuzzer_sys::fuzz_target!(|data: &[u8]| wrenchflow_core::fuzz::run(wrenchflow_core::fuzz::urdf, data));
