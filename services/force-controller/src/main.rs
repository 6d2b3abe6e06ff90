//! The force-controller binary: `wrenchflow_force_controller::ForceController` served on Zenoh.
fn main() -> std::process::ExitCode {
    wrenchflow_bus::serve::main::<wrenchflow_force_controller::ForceController>()
}
