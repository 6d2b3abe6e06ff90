//! wrenchflow's live core: wire messages, key expressions, the robot model and its
//! dynamics, the estimators, wrench mapping, safety rules, the control law and the
//! `Stage` shape every stage of the graph has. Nothing here touches Zenoh, so every piece
//! is testable and benchmarkable in one process (docs/design.md, principle 1); the
//! offline tools (evaluation, identification, training, the simulator, replay) are
//! `wrenchflow-offline`.

pub mod control;
pub mod drive;
pub mod dynamics;
pub mod estimator;
pub mod filter;
pub mod fuzz;
pub mod keys;
pub mod learn;
pub mod linalg;
pub mod mapping;
pub mod model;
pub mod msg;
pub mod safety;
pub mod seq;
pub mod stage;
pub mod sync;
pub mod time;
