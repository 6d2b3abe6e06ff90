//! wrenchflow's pure core: wire messages, key expressions, robot model and dynamics,
//! drive sources and the algorithm step functions. Nothing here touches Zenoh, so every
//! piece is testable and benchmarkable in one process (../shared/DESIGN.md, principle 1).

pub mod control;
pub mod drive;
pub mod dynamics;
pub mod estimator;
pub mod filter;
pub mod keys;
pub mod learn;
pub mod linalg;
pub mod mapping;
pub mod model;
pub mod msg;
pub mod safety;
pub mod seq;
pub mod stage;
pub mod time;
