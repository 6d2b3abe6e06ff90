//! wrenchflow's offline tools, off the hot path: evaluation against ground truth, parameter
//! identification, training, the simulator, replay of recordings, MCAP recording and the
//! in-process pipeline that chains the live stages' steps over a recording. The live
//! core's modules are re-exported under their own names, so a tool reads
//! `wrenchflow_offline::model::Robot` as the core does.

pub mod drive;
pub mod eval;
pub mod fuzz;
pub mod identify;
pub mod learn;
pub mod model_csv;
pub mod pipeline;
pub mod recording;
pub mod sim;

pub use wrenchflow_core::{control, dynamics, estimator, filter, keys, linalg, mapping, model, msg, safety, seq, stage, time};
