//! The drive-bridge binary: `wrenchflow_drive_bridge::DriveBridge` served on Zenoh.
fn main() -> anyhow::Result<()> {
    wrenchflow_bus::serve::main::<wrenchflow_drive_bridge::DriveBridge>()
}
