//! The estimator binary: `wrenchflow_core::stage::EstimatorStage`, whose loop is the bus's `Step` loop.
fn main() -> std::process::ExitCode {
    wrenchflow_bus::serve::main::<wrenchflow_core::stage::EstimatorStage>()
}
