//! The force-controller binary: `wrenchflow_force_controller::ForceController` served on Zenoh.
fn main() -> anyhow::Result<()> {
    wrenchflow_bus::serve::main::<wrenchflow_force_controller::ForceController>()
}
