//! The `wrenchflow` command-line tool's commands, as library functions so tests and
//! `--in-process` graphs call them directly.

#[macro_use]
pub mod out;
pub mod calibrate;
pub mod identify;
pub mod timing;
pub mod record;
pub mod estimate;
pub mod graph;
pub mod run;
pub mod up;
pub mod demo;
pub mod train;
pub mod train_gbt;
pub mod monitor;
pub mod dashboard;
pub mod compare;
