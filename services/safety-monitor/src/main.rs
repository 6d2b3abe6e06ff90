//! The safety-monitor binary: `wrenchflow_safety_monitor::SafetyMonitorStage` served on Zenoh.
fn main() -> std::process::ExitCode {
    wrenchflow_bus::serve::main::<wrenchflow_safety_monitor::SafetyMonitorStage>()
}
