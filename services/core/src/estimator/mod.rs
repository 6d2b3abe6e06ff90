//! External-torque estimators: one file per algorithm behind the `Estimator` trait, a
//! line each in `build` (the registry). Inputs are the dynamics stage's terms as they
//! travel in a `ModelSample`, so the service and the offline `estimate` command feed an
//! estimator exactly the same numbers.

use crate::msg::ModelSample;

/// One step's inputs, borrowed from a ModelSample (matrices row-major).
#[derive(Debug, Clone, Copy)]
pub struct EstimatorInput<'a> {
    /// Source time, s.
    pub t: f64,
    pub q: &'a [f64],
    /// Velocity the model terms were computed at (filtered when the dynamics stage is).
    pub qd: &'a [f64],
    /// Measured joint torque.
    pub tau: &'a [f64],
    /// M q̈ + C q̇ + g + τ_friction at the filtered acceleration.
    pub tau_model: &'a [f64],
    pub gravity: &'a [f64],
    pub tau_friction: &'a [f64],
    /// p = M q̇
    pub momentum: &'a [f64],
    /// β = g − Cᵀq̇ + τ_friction
    pub beta: &'a [f64],
    /// M, n×n row-major.
    pub mass: &'a [f64],
    /// Tool Jacobian, 6×n row-major.
    pub jacobian: &'a [f64],
    /// Lag of the acceleration inside τ_model, s.
    pub qdd_lag: f64,
    /// Commanded position (JointState.q_cmd); empty when the source does not know it.
    pub q_cmd: &'a [f64],
}

impl<'a> EstimatorInput<'a> {
    /// Borrows the inputs of a ModelSample, checking every length against `n` so no
    /// estimator indexes out of bounds on a malformed sample.
    pub fn from_model_sample(ms: &'a ModelSample, n: usize) -> Result<Self, String> {
        let state = ms.state.as_ref().ok_or("ModelSample without state")?;
        let header = ms.header.as_ref().ok_or("ModelSample without header")?;
        let chk = |name: &str, v: &[f64], len: usize| -> Result<(), String> {
            if v.len() != len {
                return Err(format!("{name} has {} values, expected {len}", v.len()));
            }
            if let Some(i) = v.iter().position(|x| !x.is_finite()) {
                return Err(format!("{name}[{i}] is not finite"));
            }
            Ok(())
        };
        chk("state.q", &state.q, n)?;
        chk("qd", &ms.qd, n)?;
        chk("state.tau", &state.tau, n)?;
        chk("tau_model", &ms.tau_model, n)?;
        chk("gravity", &ms.gravity, n)?;
        chk("tau_friction", &ms.tau_friction, n)?;
        chk("momentum", &ms.momentum, n)?;
        chk("beta", &ms.beta, n)?;
        chk("mass", &ms.mass, n * n)?;
        chk("jacobian", &ms.jacobian, 6 * n)?;
        if !state.q_cmd.is_empty() {
            chk("state.q_cmd", &state.q_cmd, n)?;
        }
        Ok(EstimatorInput {
            t: header.source_time,
            q: &state.q,
            qd: &ms.qd,
            tau: &state.tau,
            tau_model: &ms.tau_model,
            gravity: &ms.gravity,
            tau_friction: &ms.tau_friction,
            momentum: &ms.momentum,
            beta: &ms.beta,
            mass: &ms.mass,
            jacobian: &ms.jacobian,
            qdd_lag: ms.qdd_filter_lag,
            q_cmd: &state.q_cmd,
        })
    }
}

/// One step's outputs, preallocated.
#[derive(Debug, Clone, PartialEq)]
pub struct EstimatorOutput {
    pub tau_ext: Vec<f64>,
    /// 1-σ per joint, when the algorithm has one.
    pub tau_ext_std: Option<Vec<f64>>,
    /// Direct wrench estimate at the tool (base frame), when the algorithm has one.
    pub wrench: Option<[f64; 6]>,
    /// Converged: a live swap may target this instance.
    pub warmed_up: bool,
}

impl EstimatorOutput {
    pub fn new(n: usize) -> Self {
        EstimatorOutput { tau_ext: vec![0.0; n], tau_ext_std: None, wrench: None, warmed_up: false }
    }
}

/// An external-torque estimator. `step` must not allocate.
pub trait Estimator: Send {
    /// Algorithm name carried on the wire ("direct", "momentum", ...).
    fn algorithm(&self) -> &'static str;
    fn n_joints(&self) -> usize;
    /// Forget all state (e.g. after a stream restart).
    fn reset(&mut self);
    fn step(&mut self, input: &EstimatorInput<'_>, out: &mut EstimatorOutput);
    /// Refuses an input the algorithm cannot use (e.g. `svr` without a commanded
    /// position), with a message naming what is missing. Called before `step`.
    fn check_input(&self, _input: &EstimatorInput<'_>) -> Result<(), String> {
        Ok(())
    }
}

pub mod direct;
pub mod ekf;
pub mod kalman;
pub mod kalman_calibration;
pub mod momentum;
pub mod moving_average;
pub mod stiction;
pub mod svr;

pub use direct::Direct;
pub use ekf::Ekf;
pub use momentum::MomentumObserver;
pub use stiction::StictionDeadband;

/// Tuning shared by the registry's constructors.
#[derive(Debug, Clone, PartialEq)]
pub struct EstimatorParams {
    /// Nominal input rate, Hz.
    pub sample_hz: f64,
    /// `momentum`: gain of the published observer stage per joint, 1/s (one value
    /// applies to every joint).
    pub gain: Vec<f64>,
    /// `direct`: output low-pass cutoff, Hz.
    pub cutoff_hz: f64,
    /// `momentum`: 2nd-order low-pass of the published residual, Hz (`None`: the
    /// textbook observer's raw residual).
    pub momentum_cutoff_hz: Option<f64>,
    /// `momentum`: gain of the fast stage the estimator switches to on a change, 1/s.
    pub fast_gain: f64,
    /// `momentum`: low-pass of the fast stage's residual, Hz.
    pub fast_cutoff_hz: f64,
    /// `momentum`: switch to the fast stage when it departs from the published one by
    /// more than this many of its learnt noise σ on any joint (not finite or ≤ 0: never).
    pub switch_sigma: f64,
    /// Trained model file of a learned estimator (`svr`), from `wrenchflow train`.
    pub model: Option<std::path::PathBuf>,
    /// Noise calibration of a filter (`ckf`, `akf`), from `wrenchflow calibrate`.
    pub calibration: Option<std::path::PathBuf>,
    /// What the drive's q̇ is (`momentum`: how Δp is paired with τ over a period); the
    /// robot's `velocity_timing`.
    pub velocity_timing: crate::model::VelocityTiming,
}

impl EstimatorParams {
    /// Defaults designed at 1 kHz (see `momentum.rs` for the reasoning), scaled down
    /// with the rate so every discrete stage stays well inside its stable range
    /// (K·dt ≤ 0.4, cutoffs ≤ fs/6): at 125 Hz the output stage is K = 25/s, 5 Hz and
    /// the fast one K = 50/s, 20 Hz.
    pub fn for_rate(sample_hz: f64) -> Self {
        EstimatorParams {
            sample_hz,
            gain: vec![DEFAULT_MOMENTUM_GAIN.min(0.2 * sample_hz)],
            cutoff_hz: (0.04 * sample_hz).min(10.0),
            momentum_cutoff_hz: Some((0.04 * sample_hz).min(20.0)),
            fast_gain: 300f64.min(0.4 * sample_hz),
            fast_cutoff_hz: (0.16 * sample_hz).min(80.0),
            switch_sigma: 6.0,
            model: None,
            calibration: None,
            velocity_timing: Default::default(),
        }
    }

    /// [`Self::for_rate`] with what `robot` says about its drives (the velocity timing).
    pub fn for_robot(sample_hz: f64, robot: &crate::model::Robot) -> Self {
        EstimatorParams { velocity_timing: robot.config.velocity_timing, ..Self::for_rate(sample_hz) }
    }
}

/// Default gain of the published momentum-observer stage at 1 kHz, 1/s. With its 20 Hz
/// residual filter it is a ≈ 18 ms lag whose noise from the finite-difference q̇ stays
/// ≈ 0.05 N·m on the big joints; steps and collisions are followed by the fast stage
/// (K = 300/s, 80 Hz, ≈ 6 ms), see `momentum.rs`.
pub const DEFAULT_MOMENTUM_GAIN: f64 = 150.0;

/// Every algorithm by name.
pub const ALGORITHMS: &[&str] = &["direct", "momentum", "ckf", "akf", "ekf", "svr"];

/// The registry: one line per algorithm.
pub fn build(algorithm: &str, n: usize, p: &EstimatorParams) -> Result<Box<dyn Estimator>, String> {
    match algorithm {
        "direct" => Ok(Box::new(Direct::new(n, p.cutoff_hz, p.sample_hz)?)),
        "momentum" => Ok(Box::new(MomentumObserver::with_params(n, p)?)),
        "ckf" => Ok(Box::new(kalman::KalmanFilter::with_params(kalman::KalmanVariant::Classical, n, p)?)),
        "akf" => Ok(Box::new(kalman::KalmanFilter::with_params(kalman::KalmanVariant::Adaptive, n, p)?)),
        "ekf" => Ok(Box::new(Ekf::with_params(n, p)?)),
        "svr" => match &p.model {
            Some(path) => Ok(Box::new(svr::SvrEstimator::load(n, path)?)),
            None => Err("svr needs a trained model: --model PATH (from `wrenchflow train svr`)".to_string()),
        },
        other => Err(format!("unknown estimator {other:?} (known: {})", ALGORITHMS.join(", "))),
    }
}

/// Runs one estimator step on a ModelSample and builds the ExternalTorque sample,
/// forwarding what the wrench mapper needs (q, J, tool pose). Shared by the estimator
/// service and the offline pipeline. Errors name the offending field.
pub fn step_model_sample(
    estimator: &mut dyn Estimator,
    estimator_id: &str,
    ms: &ModelSample,
    out: &mut EstimatorOutput,
) -> Result<crate::msg::ExternalTorque, String> {
    let n = estimator.n_joints();
    let input = EstimatorInput::from_model_sample(ms, n)?;
    estimator.check_input(&input)?;
    estimator.step(&input, out);
    if let Some(i) = out.tau_ext.iter().position(|v| !v.is_finite()) {
        // A diverged filter must never publish a plausible-looking number.
        estimator.reset();
        return Err(format!("estimate tau_ext[{i}] is not finite; estimator reset"));
    }
    Ok(crate::msg::ExternalTorque {
        header: ms.header.clone(),
        estimator_id: estimator_id.to_string(),
        algorithm: estimator.algorithm().to_string(),
        tau_ext: out.tau_ext.clone(),
        tau_ext_std: out.tau_ext_std.clone().unwrap_or_default(),
        wrench: out.wrench.map(|w| w.to_vec()).unwrap_or_default(),
        has_wrench: out.wrench.is_some(),
        warmed_up: out.warmed_up,
        q: input.q.to_vec(),
        jacobian: ms.jacobian.clone(),
        tool_pose: ms.tool_pose.clone(),
    })
}
