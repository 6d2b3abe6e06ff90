//! Training the learned models off the hot path: the SVR's particle-swarm search and its
//! fit metrics; the model formats the live stages load are the core's.

pub mod metrics;
pub mod pso;
pub mod svr_train;

pub use wrenchflow_core::learn::{gbt, svr, xgboost};
