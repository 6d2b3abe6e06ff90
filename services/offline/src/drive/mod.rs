//! Drive sources read from files: the replay of a recording (CSV or MCAP), the CSV table
//! reader it stands on and the torque-lag alignment; the live side (`DriveSource`,
//! `DriveSample`, the bridge's hold logic) is re-exported from the core.

pub mod csv_table;
pub mod replay;

pub use replay::{ReplayOptions, ReplaySource};
pub use wrenchflow_core::drive::*;
