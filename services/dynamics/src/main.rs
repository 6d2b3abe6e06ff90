//! The dynamics binary: `wrenchflow_core::stage::DynamicsStage`, whose loop is the bus's `Step` loop.
fn main() -> std::process::ExitCode {
    wrenchflow_bus::serve::main::<wrenchflow_core::stage::DynamicsStage>()
}
