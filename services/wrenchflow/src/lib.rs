//! The `wrenchflow` command-line tool's commands, as library functions so tests and
//! `--in-process` graphs call them directly.

#[macro_use]
pub mod out;
pub mod bench;
pub mod calibrate;
pub mod certs;
pub mod compare;
pub mod demo;
pub mod deploy;
pub mod estimate;
pub mod graph;
pub mod identify;
pub mod latency;
pub mod record;
pub mod run;
pub mod soak;
pub mod timing;
pub mod train;
pub mod train_gbt;
pub mod up;
pub mod ur_replay;
