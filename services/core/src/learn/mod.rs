//! Learned models, trained off the hot path and evaluated allocation-free: the SVR-PSO
//! estimator of papers/000 (`svr`, `pso`, `metrics`, `svr_train`) and the
//! gradient-boosted trees of papers/003 (`gbt`, `xgboost` import).

pub mod gbt;
pub mod svr;
pub mod xgboost;
