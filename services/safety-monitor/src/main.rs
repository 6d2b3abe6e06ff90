//! The safety-monitor binary: `wrenchflow_safety_monitor::SafetyMonitorStage` served on Zenoh.
fn main() -> anyhow::Result<()> {
    wrenchflow_bus::serve::main::<wrenchflow_safety_monitor::SafetyMonitorStage>()
}
