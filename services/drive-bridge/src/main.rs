//! The drive-bridge binary: `wrenchflow_drive_bridge::DriveBridge` served on Zenoh.
fn main() -> std::process::ExitCode {
    wrenchflow_bus::serve::main::<wrenchflow_drive_bridge::DriveBridge>()
}
