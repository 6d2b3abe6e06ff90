//! Learned dynamics (paper 003): gradient-boosted trees per joint on (q, q̇) → τ, as
//! `--dynamics gbt` (the trees are the whole model) or `--dynamics rnea+gbt` (the trees learn
//! what the rigid body misses — the direction of paper 003's conclusion).
//!
//! What goes in each `DynamicsTerms` field. Every estimator reads more than τ_model (the
//! momentum observer p and β, the wrench mapper J, Kalman filters M), and trees of (q, q̇)
//! give a torque, not an inertia. So both models keep the rigid body's M, J, tool pose,
//! p = M q̇ and g, and put the learned correction c where the friction term goes:
//!   τ_friction += c,   β += c,   τ_model += c,
//! which keeps τ_model = M q̈ + C q̇ + g + τ_friction, the identity the estimators rely on,
//! so `direct` (τ_model − τ) and `momentum` (β) see the same correction. For `rnea+gbt`,
//! c = the trees' output. For `gbt`, c = trees − τ_rnea, so τ_model is exactly the trees'
//! torque and the rigid body's only role is the kinematics and the split of that torque
//! into an inertial part (p) and the rest (β) for the observer.
//! The inputs are q and the velocity the stage computes at (q̇ as reported unless the
//! stage filters it), in the order q_1..q_n, qd_1..qd_n, the same as in training.

use nalgebra::DVector;

use super::{DynamicsModel, DynamicsTerms, ModelStage, RigidBodyDynamics};
use crate::drive::{DriveSample, DriveSource};
use crate::learn::gbt::{GbtModel, Target};
use crate::model::Robot;

/// `gbt` or `rnea+gbt`.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum LearnedMode {
    /// The trees predict the whole measured torque.
    Full,
    /// The trees predict measured torque − rigid-body model.
    Residual,
}

impl LearnedMode {
    pub fn name(self) -> &'static str {
        match self {
            LearnedMode::Full => "gbt",
            LearnedMode::Residual => "rnea+gbt",
        }
    }
    pub fn target(self) -> Target {
        match self {
            LearnedMode::Full => Target::Torque,
            LearnedMode::Residual => Target::Residual,
        }
    }
}

pub struct LearnedDynamics {
    rigid: RigidBodyDynamics,
    trees: GbtModel,
    mode: LearnedMode,
    x: Vec<f64>,
    y: Vec<f64>,
}

impl LearnedDynamics {
    /// Errors when the model's shape does not fit the robot (2n inputs, n outputs) or it
    /// was trained for the other mode. `source` names the model file in messages.
    pub fn new(robot: &Robot, trees: GbtModel, mode: LearnedMode, source: &str) -> Result<Self, String> {
        let n = robot.model.nv;
        if trees.n_inputs != 2 * n {
            return Err(format!("{source}: n_inputs = {}, the robot needs 2 × {n} (q, qd)", trees.n_inputs));
        }
        if trees.n_outputs() != n {
            return Err(format!("{source}: {} outputs, the robot has {n} joints", trees.n_outputs()));
        }
        if trees.target != Target::Unspecified && trees.target != mode.target() {
            let other = if mode == LearnedMode::Full { LearnedMode::Residual } else { LearnedMode::Full };
            return Err(format!("{source}: target = {:?} was trained for --model {}, not {}", trees.target, other.name(), mode.name()));
        }
        Ok(LearnedDynamics { rigid: RigidBodyDynamics::new(robot), trees, mode, x: vec![0.0; 2 * n], y: vec![0.0; n] })
    }

    pub fn load(robot: &Robot, path: &std::path::Path, mode: LearnedMode) -> Result<Self, String> {
        let trees = GbtModel::load(path)?;
        Self::new(robot, trees, mode, &path.display().to_string())
    }
}

impl DynamicsModel for LearnedDynamics {
    fn name(&self) -> &str {
        self.mode.name()
    }
    fn n_joints(&self) -> usize {
        self.y.len()
    }
    fn compute(&mut self, q: &[f64], qd: &[f64], qdd: &[f64], out: &mut DynamicsTerms) {
        self.rigid.compute(q, qd, qdd, out);
        let n = self.y.len();
        self.x[..n].copy_from_slice(q);
        self.x[n..].copy_from_slice(qd);
        self.trees.predict_into(&self.x, &mut self.y);
        for i in 0..n {
            let c = match self.mode {
                LearnedMode::Residual => self.y[i],
                LearnedMode::Full => self.y[i] - out.tau_model[i],
            };
            out.tau_friction[i] += c;
            out.beta[i] += c;
            out.tau_model[i] += c;
        }
    }
}

/// Rows for training: inputs (q, q̇) and targets per joint, from recordings.
#[derive(Debug, Clone, Default)]
pub struct TrainingSet {
    pub n: usize,
    /// rows × 2n, row-major.
    pub x: Vec<f64>,
    /// rows × n: the measured torque (`Full`) or measured − rigid body (`Residual`).
    pub y: Vec<f64>,
    /// Index of each row's recording in the caller's list.
    pub file: Vec<usize>,
    /// Each row's time, s.
    pub t: Vec<f64>,
}

impl TrainingSet {
    pub fn new(n: usize) -> Self {
        TrainingSet { n, ..Default::default() }
    }
    pub fn len(&self) -> usize {
        self.file.len()
    }
    pub fn is_empty(&self) -> bool {
        self.file.is_empty()
    }
    /// Target column `j` of the rows in `rows`.
    pub fn target(&self, j: usize, rows: &[usize]) -> Vec<f64> {
        rows.iter().map(|&r| self.y[r * self.n + j]).collect()
    }
    /// Inputs of the rows in `rows`, row-major.
    pub fn inputs(&self, rows: &[usize]) -> Vec<f64> {
        let d = 2 * self.n;
        let mut v = Vec::with_capacity(rows.len() * d);
        for &r in rows {
            v.extend_from_slice(&self.x[r * d..(r + 1) * d]);
        }
        v
    }

    /// Appends one recording, stepped through a rigid-body `ModelStage` exactly as the
    /// dynamics stage steps it at run time (same q̇, same filtered q̈ in τ_rnea), so the
    /// residual the trees learn is the one they will be asked to correct. The first
    /// `skip_s` seconds (the acceleration filter's start-up) are left out; a sample the
    /// stage rejects is an error naming the file and its sequence number.
    pub fn add_recording(
        &mut self,
        file: usize,
        name: &str,
        source: &mut dyn DriveSource,
        stage: &mut ModelStage,
        mode: LearnedMode,
        skip_s: f64,
    ) -> Result<usize, String> {
        let n = self.n;
        if source.n_joints() != n || stage.n_joints() != n {
            return Err(format!("{name}: {} joints, the model has {n}", source.n_joints()));
        }
        let mut s = DriveSample::with_joints(n);
        let mut t0 = None;
        let mut seq = 0u64;
        let mut added = 0;
        let mut tau_model = DVector::zeros(n);
        while source.next_sample(&mut s).map_err(|e| format!("{name}: {e}"))? {
            seq += 1;
            let terms = stage.step(s.t, &s.q, &s.qd).map_err(|e| format!("{name}: sample {seq}: {e}"))?;
            tau_model.copy_from(&terms.tau_model);
            if let Some(i) = s.tau.iter().position(|v| !v.is_finite()) {
                return Err(format!("{name}: sample {seq}: tau[{i}] is not finite"));
            }
            let t0 = *t0.get_or_insert(s.t);
            if s.t - t0 < skip_s {
                continue;
            }
            self.x.extend_from_slice(&s.q);
            self.x.extend_from_slice(stage.qd());
            for j in 0..n {
                self.y.push(match mode {
                    LearnedMode::Full => s.tau[j],
                    LearnedMode::Residual => s.tau[j] - tau_model[j],
                });
            }
            self.file.push(file);
            self.t.push(s.t);
            added += 1;
        }
        Ok(added)
    }
}
