//! The wrench-mapper binary: `wrenchflow_wrench_mapper::WrenchMapper` served on Zenoh.
fn main() -> std::process::ExitCode {
    wrenchflow_bus::serve::main::<wrenchflow_wrench_mapper::WrenchMapper>()
}
