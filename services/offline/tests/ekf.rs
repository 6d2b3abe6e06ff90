//! The `ekf` estimator (paper 004) on data of the built-in simulator, through the data
//! path of `wrenchflow estimate` (simulator → dynamics stage → estimator → mapping):
//! a constant wrench recovered, a step followed, a sinusoid tracked, bad input handled,
//! and a step that does not allocate.
//!
//! The simulated arm's model mismatch is switched off (the UR5 preset then is the true
//! model, as for the public MuJoCo sets); sensor noise and quantisation stay on.

use wrenchflow_offline::drive::{DriveSample, DriveSource};
use wrenchflow_offline::dynamics::{ModelStageConfig, RigidBodyDynamics};
use wrenchflow_offline::estimator::{self, ekf::EkfNoise, Ekf, Estimator, EstimatorInput, EstimatorOutput, EstimatorParams};
use wrenchflow_offline::mapping::DampingConfig;
use wrenchflow_offline::model::Robot;
use wrenchflow_offline::pipeline::Pipeline;
use wrenchflow_offline::safety::CollisionRule;
use wrenchflow_offline::sim::{Scenario, Simulator};

#[path = "common/count_alloc.rs"]
mod count_alloc;
use count_alloc::ALLOCS;

/// One row of a run: time, estimated and true wrench, the estimator's flags.
struct Row {
    t: f64,
    est: [f64; 6],
    truth: [f64; 6],
    warmed_up: bool,
    std_ok: bool,
}

fn scenario(name: &str, duration: f64) -> Scenario {
    let mut sc = Scenario::load(name).unwrap();
    sc.mismatch.enabled = false;
    sc.duration_s = Some(duration);
    sc
}

/// Runs the `ekf` through the in-process pipeline on a simulator run.
fn run(sc: Scenario) -> Vec<Row> {
    let robot = Robot::load(&sc.robot).unwrap();
    let n = robot.model.nv;
    let mut sim = Simulator::new(&robot, sc).unwrap();
    let rate = 1000.0;
    let est = estimator::build("ekf", n, &EstimatorParams::for_rate(rate)).unwrap();
    let mut pipeline = Pipeline::new(
        "sim",
        Box::new(RigidBodyDynamics::new(&robot)),
        ModelStageConfig::for_rate(rate),
        est,
        "ekf",
        DampingConfig::default(),
        CollisionRule::default(),
    )
    .unwrap();
    let mut s = DriveSample::with_joints(n);
    let mut rows = Vec::new();
    let mut seq = 0;
    while sim.next_sample(&mut s).unwrap() {
        seq += 1;
        let (ext, w, _) = pipeline.step(seq, &s).unwrap();
        assert_eq!(ext.algorithm, "ekf");
        assert!(ext.has_wrench, "the ekf produces the wrench itself");
        let truth = s.truth.as_ref().and_then(|t| t.wrench).unwrap_or([0.0; 6]);
        let mut est = [0.0; 6];
        est.copy_from_slice(&w.wrench);
        let std_ok = ext.tau_ext_std.len() == n && ext.tau_ext_std.iter().all(|v| v.is_finite() && *v > 0.0);
        rows.push(Row { t: s.t, est, truth, warmed_up: ext.warmed_up, std_ok });
    }
    rows
}

fn rmse(rows: &[Row], from: f64, to: f64, axis: usize) -> f64 {
    let sel: Vec<&Row> = rows.iter().filter(|r| r.t >= from && r.t < to).collect();
    (sel.iter().map(|r| (r.est[axis] - r.truth[axis]).powi(2)).sum::<f64>() / sel.len() as f64).sqrt()
}

fn mean(rows: &[Row], from: f64, to: f64, axis: usize) -> f64 {
    let sel: Vec<&Row> = rows.iter().filter(|r| r.t >= from && r.t < to).collect();
    sel.iter().map(|r| r.est[axis]).sum::<f64>() / sel.len() as f64
}

#[test]
fn constant_wrench_is_recovered_and_its_step_followed() {
    // UR5 holding home; [10, −5, −20 N, 0.5, 0, 1 N·m] ramped in over 50 ms at 2 s.
    let rows = run(scenario("constant_wrench", 4.0));
    let want = [10.0, -5.0, -20.0, 0.5, 0.0, 1.0];
    for (axis, w) in want.iter().enumerate() {
        let m = mean(&rows, 2.5, 4.0, axis);
        let tol = if axis < 3 { 0.3 } else { 0.05 };
        assert!((m - w).abs() < tol, "axis {axis}: mean {m:.3} vs {w}");
        let e = rmse(&rows, 2.5, 4.0, axis);
        assert!(e < 2.0 * tol, "axis {axis}: RMSE {e:.3}");
    }
    // Unloaded before the step: quiet, and converged well before it.
    for axis in 0..3 {
        let e = rmse(&rows, 0.5, 2.0, axis);
        assert!(e < 0.3, "unloaded axis {axis}: RMSE {e:.3} N");
    }
    let warm = rows.iter().find(|r| r.warmed_up).expect("never warmed up");
    assert!(warm.t < 0.5, "warmed up only at {:.3} s", warm.t);
    assert!(rows.iter().all(|r| r.std_ok), "tau_ext_std missing or not positive");
    // The step: |F| reaches 90 % of 22.9 N within 50 ms of the end of the ramp.
    let f_ss = want[0] * want[0] + want[1] * want[1] + want[2] * want[2];
    let norm = |r: &Row| (r.est[0].powi(2) + r.est[1].powi(2) + r.est[2].powi(2)).sqrt();
    let t90 = rows.iter().find(|r| r.t >= 2.0 && norm(r) >= 0.9 * f_ss.sqrt()).map(|r| r.t).expect("never reached 90 %");
    assert!(t90 - 2.05 < 0.05, "90 % at {:.3} s (ramp ends 2.05 s)", t90);
    // No large overshoot into the unloaded axis directions.
    let peak = rows.iter().filter(|r| r.t >= 2.0 && r.t < 2.5).map(norm).fold(0.0, f64::max);
    assert!(peak < 1.2 * f_ss.sqrt(), "overshoot to {peak:.2} N");
}

#[test]
fn sinusoid_is_tracked() {
    // UR5 in slow motion; fz 15 N at 0.5 Hz from 1 s, mz 0.5 N·m at 1 Hz from 2 s,
    // fx 10 N at 2 Hz from 3 s.
    let rows = run(scenario("sinusoid", 5.0));
    let sel: Vec<&Row> = rows.iter().filter(|r| r.t >= 3.2 && r.t < 5.0).collect();
    for (axis, bar) in [(0usize, 1.5), (2, 1.0), (5, 0.1)] {
        let e = rmse(&rows, 3.2, 5.0, axis);
        assert!(e < bar, "axis {axis}: RMSE {e:.3}");
        // Correlation with the truth.
        let n = sel.len() as f64;
        let (mx, my) = (sel.iter().map(|r| r.est[axis]).sum::<f64>() / n, sel.iter().map(|r| r.truth[axis]).sum::<f64>() / n);
        let cov: f64 = sel.iter().map(|r| (r.est[axis] - mx) * (r.truth[axis] - my)).sum();
        let vx: f64 = sel.iter().map(|r| (r.est[axis] - mx).powi(2)).sum();
        let vy: f64 = sel.iter().map(|r| (r.truth[axis] - my).powi(2)).sum();
        let r = cov / (vx * vy).sqrt();
        assert!(r > 0.97, "axis {axis}: correlation {r:.4}");
    }
}

/// A ModelSample-like input of a 2-joint arm at rest.
struct Input {
    q: Vec<f64>,
    qd: Vec<f64>,
    tau: Vec<f64>,
    tau_model: Vec<f64>,
    zeros: Vec<f64>,
    mass: Vec<f64>,
    jac: Vec<f64>,
}

impl Input {
    fn new() -> Self {
        Input {
            q: vec![0.1, -0.2],
            qd: vec![0.0; 2],
            tau: vec![1.0, 0.5],
            tau_model: vec![1.0, 0.5],
            zeros: vec![0.0; 2],
            mass: vec![2.0, 0.3, 0.3, 1.0],
            jac: vec![0.5, 0.2, 0.1, 0.4, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 1.0, 1.0],
        }
    }
    fn at(&self, t: f64) -> EstimatorInput<'_> {
        EstimatorInput {
            t,
            q: &self.q,
            qd: &self.qd,
            tau: &self.tau,
            tau_model: &self.tau_model,
            gravity: &self.zeros,
            tau_friction: &self.zeros,
            momentum: &self.zeros,
            beta: &self.tau_model,
            mass: &self.mass,
            jacobian: &self.jac,
            qdd_lag: 0.0,
            q_cmd: &[],
        }
    }
}

#[test]
fn bad_input_gives_nan_or_an_error_never_a_panic() {
    let n = 2;
    let mut ekf = Ekf::new(n, EkfNoise::defaults(n, 1000.0), 1000.0).unwrap();
    let mut out = EstimatorOutput::new(n);
    let mut x = Input::new();
    for k in 0..50 {
        ekf.step(&x.at(k as f64 * 1e-3), &mut out);
    }
    assert!(out.tau_ext.iter().all(|v| v.is_finite()) && out.wrench.is_some());
    // Wrong joint count.
    let short = vec![0.0; 1];
    let mut bad = x.at(0.05);
    bad.q = &short;
    ekf.step(&bad, &mut out);
    assert!(out.tau_ext.iter().all(|v| v.is_nan()) && out.wrench.is_none());
    // NaN in the torque.
    x.tau[1] = f64::NAN;
    ekf.step(&x.at(0.051), &mut out);
    assert!(out.tau_ext.iter().all(|v| v.is_nan()));
    x.tau[1] = 0.5;
    // A mass matrix that is not positive definite (a non-physical identified model) is
    // shifted to positive definite: the output stays finite.
    x.mass = vec![1.0, 2.0, 2.0, 1.0];
    ekf.step(&x.at(0.052), &mut out);
    assert!(out.tau_ext.iter().all(|v| v.is_finite()), "{:?}", out.tau_ext);
    // An infinite one cannot be fixed: NaN, never a panic.
    x.mass = vec![f64::INFINITY, 0.0, 0.0, 1.0];
    ekf.step(&x.at(0.0525), &mut out);
    assert!(out.tau_ext.iter().all(|v| v.is_nan()));
    x.mass = vec![2.0, 0.3, 0.3, 1.0];
    // Time going backwards restarts the joint state; the output stays finite.
    ekf.step(&x.at(0.053), &mut out);
    ekf.step(&x.at(0.010), &mut out);
    assert_eq!(ekf.restarts(), 1);
    assert!(out.tau_ext.iter().all(|v| v.is_finite()));
    // Construction errors name what is wrong.
    let e = Ekf::new(n, EkfNoise { q_sigma: vec![1e-5; 3], ..EkfNoise::defaults(n, 1000.0) }, 1000.0).err().unwrap();
    assert!(e.contains("q_sigma") && e.contains("3 values"), "{e}");
    let e = Ekf::new(n, EkfNoise { wrench_bandwidth_hz: 800.0, ..EkfNoise::defaults(n, 1000.0) }, 1000.0).err().unwrap();
    assert!(e.contains("bandwidth"), "{e}");
    let p = EstimatorParams { calibration: Some("/nonexistent/cal.toml".into()), ..EstimatorParams::for_rate(1000.0) };
    let e = estimator::build("ekf", n, &p).err().unwrap();
    assert!(e.contains("/nonexistent/cal.toml"), "{e}");
}

#[test]
fn step_does_not_allocate() {
    let n = 2;
    let mut ekf = Ekf::new(n, EkfNoise::defaults(n, 1000.0), 1000.0).unwrap();
    let mut out = EstimatorOutput::new(n);
    let x = Input::new();
    // The first step sizes the caller's tau_ext_std buffer once.
    ekf.step(&x.at(0.0), &mut out);
    let before = ALLOCS.with(|c| c.get());
    for k in 1..200 {
        ekf.step(&x.at(k as f64 * 1e-3), &mut out);
    }
    assert_eq!(ALLOCS.with(|c| c.get()) - before, 0, "step allocated");
    // At rest with τ = β the wrench stays ≈ 0 (the prior mean τ_model − τ = 0 too).
    let h = out.wrench.unwrap();
    assert!(h.iter().all(|v| v.abs() < 1e-6), "{h:?}");
}
