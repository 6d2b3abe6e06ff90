//! The dynamics stage: JointState → the model terms every estimator needs
//! (τ_model, g, τ_friction, p = M q̇, β = g − Cᵀq̇ + τ_friction, M, J, tool pose).
//!
//! `DynamicsModel` is the swappable part (rigid-body RNEA today; learned models plug in
//! beside it); `ModelStage` wraps one with the velocity/acceleration filtering and input
//! checks, allocation-free per step.

pub mod gbt;
pub mod rigid_body;

use nalgebra::{DMatrix, DVector, Matrix3, Vector3};

use crate::filter::LowPass2;
use crate::msg::{JointState, ModelSample, Pose};
use crate::time::ClockCheck;

pub use gbt::{LearnedDynamics, LearnedMode};
pub use rigid_body::RigidBodyDynamics;

/// Model terms at one state, preallocated for `n` joints.
#[derive(Debug, Clone)]
pub struct DynamicsTerms {
    /// M q̈ + C q̇ + g + τ_friction at the filtered acceleration.
    pub tau_model: DVector<f64>,
    pub gravity: DVector<f64>,
    pub tau_friction: DVector<f64>,
    /// p = M(q) q̇
    pub momentum: DVector<f64>,
    /// β = g − C(q,q̇)ᵀ q̇ + τ_friction (De Luca's observer input)
    pub beta: DVector<f64>,
    pub mass: DMatrix<f64>,
    /// Tool Jacobian, 6×n, LOCAL_WORLD_ALIGNED, linear rows first.
    pub jacobian: DMatrix<f64>,
    pub tool_position: Vector3<f64>,
    pub tool_rotation: Matrix3<f64>,
}

impl DynamicsTerms {
    pub fn new(n: usize) -> Self {
        DynamicsTerms {
            tau_model: DVector::zeros(n),
            gravity: DVector::zeros(n),
            tau_friction: DVector::zeros(n),
            momentum: DVector::zeros(n),
            beta: DVector::zeros(n),
            mass: DMatrix::zeros(n, n),
            jacobian: DMatrix::zeros(6, n),
            tool_position: Vector3::zeros(),
            tool_rotation: Matrix3::identity(),
        }
    }
}

/// A model of the arm's joint-space dynamics. One file per implementation.
pub trait DynamicsModel: Send {
    /// Name carried in every ModelSample ("rnea", ...).
    fn name(&self) -> &str;
    fn n_joints(&self) -> usize;
    /// Fills every term of `out` at (q, q̇, q̈). Must not allocate.
    fn compute(&mut self, q: &[f64], qd: &[f64], qdd: &[f64], out: &mut DynamicsTerms);
}

/// Filtering of the dynamics stage.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ModelStageConfig {
    /// Nominal input rate, Hz (the filters are designed at it).
    pub sample_hz: f64,
    /// Low-pass of the reported velocity before it enters p, C and friction. `None`
    /// uses q̇ as reported. Finite-difference velocities of a fine encoder are noisy
    /// enough to dominate a momentum observer's error, hence the option.
    pub qd_cutoff_hz: Option<f64>,
    /// Low-pass of the finite-difference acceleration used in τ_model.
    pub qdd_cutoff_hz: f64,
}

impl ModelStageConfig {
    /// Defaults: q̇ as reported (no velocity filter) and q̈ low-passed at min(20 Hz,
    /// fs/25). The velocity noise is removed downstream, in the momentum observer, by
    /// filtering its residual — equivalent to filtering p and τ − β alike, which keeps
    /// the observer exact. Filtering q̇ here instead would make p = M q̇ lag τ and turn
    /// every acceleration into a residual error (≈ lag · d/dt(M q̇)); the option stays
    /// for inputs whose q̇ is too noisy even for the model terms (C q̇, friction).
    pub fn for_rate(sample_hz: f64) -> Self {
        ModelStageConfig { sample_hz, qd_cutoff_hz: None, qdd_cutoff_hz: (0.04 * sample_hz).min(20.0) }
    }
}

/// Why a joint state was rejected.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum StepError {
    #[error("wrong joint count: {field} has {got} values, the model has {expected}")]
    JointCount { field: &'static str, got: usize, expected: usize },
    #[error("{field}[{index}] is not finite")]
    NonFinite { field: &'static str, index: usize },
    #[error("time went backwards or stood still: t = {t} after {prev}")]
    Time { t: f64, prev: f64 },
}

impl StepError {
    /// Short cause for reject counters.
    pub fn cause(&self) -> &'static str {
        match self {
            StepError::JointCount { .. } => "joint_count",
            StepError::NonFinite { .. } => "non_finite",
            StepError::Time { .. } => "time",
        }
    }
}

/// Checks a per-joint input: the right length and every value finite.
pub fn check_joint_vector(field: &'static str, v: &[f64], n: usize) -> Result<(), StepError> {
    if v.len() != n {
        return Err(StepError::JointCount { field, got: v.len(), expected: n });
    }
    match v.iter().position(|x| !x.is_finite()) {
        Some(index) => Err(StepError::NonFinite { field, index }),
        None => Ok(()),
    }
}

/// The pure step of the dynamics service.
pub struct ModelStage {
    model: Box<dyn DynamicsModel>,
    config: ModelStageConfig,
    qd_filter: Option<LowPass2>,
    qdd_filter: LowPass2,
    prev_qd: DVector<f64>,
    clock: crate::time::SourceClock,
    /// Times the source's clock was resynced (see `SourceClock`).
    resyncs: u64,
    qd: DVector<f64>,
    qdd_raw: DVector<f64>,
    qdd: DVector<f64>,
    pub terms: DynamicsTerms,
}

impl ModelStage {
    pub fn new(model: Box<dyn DynamicsModel>, config: ModelStageConfig) -> Result<Self, String> {
        let n = model.n_joints();
        let qd_filter = match config.qd_cutoff_hz {
            Some(fc) => Some(LowPass2::butterworth(n, fc, config.sample_hz)?),
            None => None,
        };
        Ok(ModelStage {
            qdd_filter: LowPass2::butterworth(n, config.qdd_cutoff_hz, config.sample_hz)?,
            qd_filter,
            model,
            config,
            prev_qd: DVector::zeros(n),
            clock: crate::time::SourceClock::default(),
            resyncs: 0,
            qd: DVector::zeros(n),
            qdd_raw: DVector::zeros(n),
            qdd: DVector::zeros(n),
            terms: DynamicsTerms::new(n),
        })
    }

    pub fn n_joints(&self) -> usize {
        self.model.n_joints()
    }
    pub fn model_name(&self) -> &str {
        self.model.name()
    }
    pub fn config(&self) -> &ModelStageConfig {
        &self.config
    }
    /// Velocity the last terms were computed at.
    pub fn qd(&self) -> &[f64] {
        self.qd.as_slice()
    }
    /// Filtered acceleration used in τ_model.
    pub fn qdd(&self) -> &[f64] {
        self.qdd.as_slice()
    }
    pub fn qd_lag(&self) -> f64 {
        self.qd_filter.as_ref().map(|f| f.lag()).unwrap_or(0.0)
    }
    /// Lag of q̈ relative to q (velocity filter + acceleration filter + half a sample of
    /// the backward difference).
    pub fn qdd_lag(&self) -> f64 {
        self.qd_lag() + self.qdd_filter.lag() + 0.5 / self.config.sample_hz
    }

    /// Forgets the filters and the previous sample (the source started again: its time
    /// and its velocities restart, so neither a difference nor a filter may span it).
    pub fn reset(&mut self) {
        if let Some(f) = &mut self.qd_filter {
            f.clear();
        }
        self.qdd_filter.clear();
        self.clock.reset();
    }

    /// How many times the source's time stepped back for good and the filters started
    /// over (a stray stamp ahead, or a clock set back).
    pub fn clock_resyncs(&self) -> u64 {
        self.resyncs
    }

    /// Computes the model terms for one joint state. A rejected state leaves the
    /// filters untouched, so one bad sample does not corrupt the following ones.
    pub fn step(&mut self, t: f64, q: &[f64], qd: &[f64]) -> Result<&DynamicsTerms, StepError> {
        let n = self.n_joints();
        check_joint_vector("q", q, n)?;
        check_joint_vector("qd", qd, n)?;
        if !t.is_finite() {
            return Err(StepError::NonFinite { field: "t", index: 0 });
        }
        let dt = match self.clock.check(t) {
            Err(prev) => return Err(StepError::Time { t, prev }),
            Ok(ClockCheck::After(dt)) => Some(dt),
            Ok(ClockCheck::First) => None,
            Ok(ClockCheck::Resync { .. }) => {
                // Nothing may span the step: the filters start over at this sample.
                if let Some(f) = &mut self.qd_filter {
                    f.clear();
                }
                self.qdd_filter.clear();
                self.resyncs += 1;
                None
            }
        };
        match &mut self.qd_filter {
            Some(f) => f.step(qd, self.qd.as_mut_slice()),
            None => self.qd.copy_from_slice(qd),
        }
        match dt {
            None => self.qdd_raw.fill(0.0),
            Some(dt) => {
                for i in 0..n {
                    self.qdd_raw[i] = (self.qd[i] - self.prev_qd[i]) / dt;
                }
            }
        }
        self.qdd_filter.step(self.qdd_raw.as_slice(), self.qdd.as_mut_slice());
        self.prev_qd.copy_from(&self.qd);
        self.model.compute(q, self.qd.as_slice(), self.qdd.as_slice(), &mut self.terms);
        Ok(&self.terms)
    }

    /// The ModelSample of the joint state just stepped: the wire form of the terms.
    /// Shared by the dynamics service and the offline pipeline, so both carry the same
    /// numbers. The header moves to the outer sample; the state keeps the signals.
    pub fn to_model_sample(&self, mut js: JointState) -> ModelSample {
        let t = &self.terms;
        let n = self.n_joints();
        let row_major = |m: &DMatrix<f64>, rows: usize, cols: usize| {
            let mut v = Vec::with_capacity(rows * cols);
            for r in 0..rows {
                for c in 0..cols {
                    v.push(m[(r, c)]);
                }
            }
            v
        };
        let mut rotation = Vec::with_capacity(9);
        for r in 0..3 {
            for c in 0..3 {
                rotation.push(t.tool_rotation[(r, c)]);
            }
        }
        ModelSample {
            header: js.header.take(),
            model: self.model_name().to_string(),
            qdd: self.qdd().to_vec(),
            tau_model: t.tau_model.as_slice().to_vec(),
            gravity: t.gravity.as_slice().to_vec(),
            tau_friction: t.tau_friction.as_slice().to_vec(),
            momentum: t.momentum.as_slice().to_vec(),
            beta: t.beta.as_slice().to_vec(),
            mass: row_major(&t.mass, n, n),
            jacobian: row_major(&t.jacobian, 6, n),
            tool_pose: Some(Pose { position: t.tool_position.as_slice().to_vec(), rotation }),
            qdd_filter_lag: self.qdd_lag(),
            qd: self.qd().to_vec(),
            qd_filter_lag: self.qd_lag(),
            state: Some(js),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The campaign's clock jump (docs/faults.md): one joint state stamped 1 s ahead used
    /// to make dynamics reject every later one for that second (a stale-input stop).
    #[test]
    fn a_stray_stamp_ahead_costs_two_samples_and_the_filters_start_over() {
        let robot = crate::model::Robot::load("ur5").unwrap();
        let n = robot.model.nv;
        let mut stage = ModelStage::new(Box::new(RigidBodyDynamics::new(&robot)), ModelStageConfig::for_rate(1000.0)).unwrap();
        let (q, qd) = (vec![0.1; n], vec![0.2; n]);
        for k in 0..10 {
            stage.step(k as f64 * 1e-3, &q, &qd).unwrap();
        }
        stage.step(1.010, &q, &qd).unwrap();
        assert!(matches!(stage.step(0.011, &q, &qd), Err(StepError::Time { .. })));
        assert!(matches!(stage.step(0.012, &q, &qd), Err(StepError::Time { .. })));
        stage.step(0.013, &q, &qd).expect("the clock resyncs to the stream");
        assert_eq!(stage.clock_resyncs(), 1);
        assert!(stage.qdd().iter().all(|a| *a == 0.0), "no difference spans the step: {:?}", stage.qdd());
        stage.step(0.014, &q, &qd).unwrap();
    }
}
