//! `svr`: papers/000's learned estimator. Per joint, an ε-SVR with an RBF kernel maps
//! (position error, previous position error, joint velocity) to τ_ext, where the position
//! error is commanded − measured position (eq. 14), the previous error is carried as the
//! increment e_k − e_{k−1} (see `learn::svr::FEATURES`), and the velocity is the one the
//! dynamics stage passes on (eq. 15: the drive's finite difference unless `--qd-cutoff` filters it).
//! No dynamic model enters: the regression learns how the arm's position controller
//! yields to an external load. The model comes from `wrenchflow train svr`
//! (`crate::learn::svr_train`), which computes its inputs with the same `Features`.
//!
//! The step is allocation-free: the support vectors are stored standardised and flat, and
//! a step costs one exp per support vector (see `benches/svr.rs`).

use std::path::Path;

use super::{Estimator, EstimatorInput, EstimatorOutput};
use crate::learn::svr::{rbf, SvrModel, FEATURES};

const D: usize = FEATURES.len();

/// The regression inputs of every joint, with the one sample of memory the previous
/// position error needs. Shared by training and inference so both see the same numbers.
#[derive(Debug, Clone)]
pub struct Features {
    prev_e: Vec<f64>,
    started: bool,
}

impl Features {
    pub fn new(n: usize) -> Self {
        Features { prev_e: vec![0.0; n], started: false }
    }
    pub fn reset(&mut self) {
        self.started = false;
    }
    /// Writes [e_k, e_k − e_{k−1}, q̇_k] of each joint into `out`. On the first sample the
    /// increment is 0 (no earlier sample; a previous error of 0 would be a fake jump).
    pub fn step(&mut self, q_cmd: &[f64], q: &[f64], qd: &[f64], out: &mut [[f64; D]]) {
        for j in 0..self.prev_e.len() {
            let e = q_cmd[j] - q[j];
            let prev = if self.started { self.prev_e[j] } else { e };
            out[j] = [e, e - prev, qd[j]];
            self.prev_e[j] = e;
        }
        self.started = true;
    }
}

/// One joint's regression in the layout the step reads.
#[derive(Debug, Clone)]
struct JointRegression {
    gamma: f64,
    bias: f64,
    x_mean: [f64; D],
    x_inv_std: [f64; D],
    y_mean: f64,
    y_std: f64,
    support: Vec<f64>,
    coef: Vec<f64>,
}

pub struct SvrEstimator {
    joints: Vec<JointRegression>,
    features: Features,
    x: Vec<[f64; D]>,
    n_support: usize,
}

impl SvrEstimator {
    pub fn from_model(n: usize, model: &SvrModel) -> Result<Self, String> {
        model.validate()?;
        if model.n_joints() != n {
            return Err(format!("svr model has {} joints, the robot {n}", model.n_joints()));
        }
        let joints = model
            .joints
            .iter()
            .map(|m| {
                let mut x_mean = [0.0; D];
                let mut x_inv_std = [0.0; D];
                for i in 0..D {
                    x_mean[i] = m.x_mean[i];
                    x_inv_std[i] = 1.0 / m.x_std[i];
                }
                JointRegression {
                    gamma: m.gamma,
                    bias: m.bias,
                    x_mean,
                    x_inv_std,
                    y_mean: m.y_mean,
                    y_std: m.y_std,
                    support: m.support.iter().flatten().copied().collect(),
                    coef: m.coef.clone(),
                }
            })
            .collect();
        Ok(SvrEstimator { joints, features: Features::new(n), x: vec![[0.0; D]; n], n_support: model.n_support() })
    }

    /// Loads the model file `wrenchflow train svr` wrote.
    pub fn load(n: usize, path: &Path) -> Result<Self, String> {
        let model = SvrModel::load(path)?;
        Self::from_model(n, &model).map_err(|e| format!("svr model {}: {e}", path.display()))
    }

    /// Support vectors over all joints (the step costs one kernel each).
    pub fn n_support(&self) -> usize {
        self.n_support
    }
}

impl Estimator for SvrEstimator {
    fn algorithm(&self) -> &'static str {
        "svr"
    }
    fn n_joints(&self) -> usize {
        self.joints.len()
    }
    fn reset(&mut self) {
        self.features.reset();
    }
    fn check_input(&self, input: &EstimatorInput<'_>) -> Result<(), String> {
        if input.q_cmd.len() != self.joints.len() {
            return Err(format!(
                "svr needs the commanded position (JointState.q_cmd, the recordings' q_target_*): got {} values for {} joints",
                input.q_cmd.len(),
                self.joints.len()
            ));
        }
        Ok(())
    }
    fn step(&mut self, input: &EstimatorInput<'_>, out: &mut EstimatorOutput) {
        if input.q_cmd.len() != self.joints.len() {
            // Unreachable through step_model_sample (check_input); a direct caller gets
            // NaN, which step_model_sample would refuse to publish.
            out.tau_ext.fill(f64::NAN);
            out.warmed_up = false;
            return;
        }
        self.features.step(input.q_cmd, input.q, input.qd, &mut self.x);
        for (j, m) in self.joints.iter().enumerate() {
            let mut z = [0.0; D];
            for i in 0..D {
                z[i] = (self.x[j][i] - m.x_mean[i]) * m.x_inv_std[i];
            }
            let mut f = m.bias;
            for (sv, c) in m.support.chunks_exact(D).zip(&m.coef) {
                f += c * rbf(m.gamma, &z, sv);
            }
            out.tau_ext[j] = m.y_mean + m.y_std * f;
        }
        out.tau_ext_std = None;
        out.wrench = None;
        // Stateless but for the previous error, which the second sample has.
        out.warmed_up = true;
    }
}
