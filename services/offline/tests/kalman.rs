//! The Kalman filters `ckf` / `akf` (paper 001) and their calibration, on data from the
//! built-in simulator (UR5, 1 kHz, encoder-quantised q, backward-difference q̇, torque
//! noise 0.05 / 0.02 N·m): a constant wrench is recovered and a step followed, a
//! calibration survives a round trip through its file and is used, bad input is an error
//! naming what and where, and a step does not allocate.

use std::path::PathBuf;

use wrenchflow_offline::drive::{DriveSample, DriveSource};
use wrenchflow_offline::dynamics::{ModelStage, ModelStageConfig, RigidBodyDynamics};
use wrenchflow_offline::estimator::kalman::{KalmanFilter, KalmanVariant};
use wrenchflow_offline::estimator::kalman_calibration::{self, CalibrateOptions, KalmanCalibration};
use wrenchflow_offline::estimator::{self, Estimator, EstimatorInput, EstimatorOutput, EstimatorParams};
use wrenchflow_offline::mapping::DampingConfig;
use wrenchflow_offline::model::Robot;
use wrenchflow_offline::pipeline::Pipeline;
use wrenchflow_offline::safety::CollisionRule;
use wrenchflow_offline::sim::{Load, Scenario, Simulator};

#[path = "common/count_alloc.rs"]
mod count_alloc;
use count_alloc::ALLOCS;

const RATE: f64 = 1000.0;
const STEP_AT: f64 = 1.5;
const WRENCH: [f64; 6] = [10.0, -5.0, -20.0, 0.5, 0.0, 1.0];

fn scratch(name: &str) -> PathBuf {
    let dir = PathBuf::from(env!("CARGO_TARGET_TMPDIR")).join("kalman-tests");
    std::fs::create_dir_all(&dir).unwrap();
    dir.join(format!("{}-{name}", std::process::id()))
}

/// The UR5 moving freely (the shipped free_motion scenario), model mismatch off so the
/// estimator's model is the true one, optionally with a true step of WRENCH at STEP_AT.
fn scenario(seed: u64, duration: f64, step: bool) -> Scenario {
    let mut sc = Scenario::load("free_motion").unwrap();
    sc.seed = seed;
    sc.duration_s = Some(duration);
    sc.mismatch.enabled = false;
    sc.trajectory.ramp_s = 0.3;
    if step {
        sc.loads.push(Load::ToolWrenchStep { wrench: WRENCH, start_s: STEP_AT, end_s: None, ramp_s: 0.0 });
    }
    sc
}

fn stage(robot: &Robot) -> ModelStage {
    ModelStage::new(Box::new(RigidBodyDynamics::new(robot)), ModelStageConfig::for_rate(RATE)).unwrap()
}

/// A calibration made on 4 s of free motion of another seed than the runs it is used on.
fn calibration(robot: &Robot) -> KalmanCalibration {
    let mut sim = Simulator::from_scenario(scenario(11, 4.0, false)).unwrap();
    let series = kalman_calibration::collect("sim free_motion seed 11", &mut stage(robot), &mut sim).unwrap();
    let mut opts = CalibrateOptions::for_rate(RATE);
    opts.max_period_s = 0.2;
    kalman_calibration::calibrate(&[series], &opts).unwrap().calibration
}

/// (t, estimated wrench, true wrench) per sample through the pipeline of `estimate`.
fn run(robot: &Robot, algorithm: &str, cal: Option<&KalmanCalibration>, sc: Scenario) -> Vec<(f64, [f64; 6], [f64; 6])> {
    let mut params = EstimatorParams::for_rate(RATE);
    if let Some(c) = cal {
        let path = scratch(&format!("{algorithm}-cal.toml"));
        c.save(&path, "").unwrap();
        params.calibration = Some(path);
    }
    let est = estimator::build(algorithm, robot.model.nv, &params).unwrap();
    let mut pipeline = Pipeline::new(
        "ur5",
        Box::new(RigidBodyDynamics::new(robot)),
        ModelStageConfig::for_rate(RATE),
        est,
        algorithm,
        DampingConfig::default(),
        CollisionRule::default(),
    )
    .unwrap();
    let mut sim = Simulator::from_scenario(sc).unwrap();
    let mut sample = DriveSample::with_joints(robot.model.nv);
    let mut rows = Vec::new();
    let mut seq = 0;
    while sim.next_sample(&mut sample).unwrap() {
        seq += 1;
        let (ext, w, _) = pipeline.step(seq, &sample).unwrap();
        assert!(ext.has_wrench, "{algorithm} publishes its wrench");
        let truth = sample.truth.as_ref().and_then(|t| t.wrench).unwrap_or([0.0; 6]);
        let mut est = [0.0; 6];
        est.copy_from_slice(&w.wrench);
        rows.push((sample.t, est, truth));
    }
    rows
}

fn rms(rows: &[(f64, [f64; 6], [f64; 6])], from: f64, to: f64, axes: std::ops::Range<usize>) -> f64 {
    let sel: Vec<_> = rows.iter().filter(|r| r.0 >= from && r.0 < to).collect();
    let s: f64 = sel.iter().map(|r| axes.clone().map(|a| (r.1[a] - r.2[a]).powi(2)).sum::<f64>()).sum();
    (s / sel.len() as f64).sqrt()
}

/// Time after STEP_AT until the force error stays below 10 % of the step's |F|.
fn settle_90(rows: &[(f64, [f64; 6], [f64; 6])]) -> f64 {
    let step = (WRENCH[0].powi(2) + WRENCH[1].powi(2) + WRENCH[2].powi(2)).sqrt();
    let err = |r: &(f64, [f64; 6], [f64; 6])| ((0..3).map(|a| (r.1[a] - r.2[a]).powi(2)).sum::<f64>()).sqrt();
    let last_bad =
        rows.iter().filter(|r| r.0 >= STEP_AT && r.0 < STEP_AT + 1.0 && err(r) > 0.1 * step).map(|r| r.0).fold(STEP_AT, f64::max);
    last_bad - STEP_AT
}

#[test]
fn recovers_a_constant_wrench_and_follows_its_step_while_moving() {
    let robot = Robot::load("ur5").unwrap();
    let cal = calibration(&robot);
    for algo in ["ckf", "akf"] {
        let rows = run(&robot, algo, Some(&cal), scenario(3, 3.5, true));
        let free = rms(&rows, 0.3, STEP_AT, 0..3);
        let loaded = rms(&rows, STEP_AT + 0.3, 3.5, 0..3);
        let moments = rms(&rows, STEP_AT + 0.3, 3.5, 3..6);
        let t90 = settle_90(&rows);
        eprintln!("{algo}: |F| error RMS free {free:.3} N, loaded {loaded:.3} N, moments {moments:.3} N·m, 90 % after {:.1} ms", t90 * 1e3);
        // This sim's q̇ is a backward difference, so the filters measure the momentum's
        // integral (kalman.rs, "Measurement noise"): 0.043 / 0.063 N free, 0.042 / 0.068 N
        // loaded; the momentum itself as the paper does gave 0.067 / 0.073 and 0.067 / 0.079.
        assert!(free < 0.065, "{algo} free motion {free} N");
        assert!(loaded < 0.07, "{algo} under the constant wrench {loaded} N");
        assert!(moments < 0.3, "{algo} moments {moments} N·m");
        // 90 % of the step at 40 ms, within 10 % for good at 57–61 ms (the paper form's
        // measurement: 33–34 ms): a cross-axis transient while the arm moves.
        assert!(t90 < 0.08, "{algo} follows the step within 80 ms, took {t90} s");
    }
}

#[test]
fn runs_with_the_documented_defaults_without_a_calibration() {
    let robot = Robot::load("ur5").unwrap();
    for algo in ["ckf", "akf"] {
        let rows = run(&robot, algo, None, scenario(4, 3.0, true));
        let loaded = rms(&rows, STEP_AT + 0.3, 3.0, 0..3);
        eprintln!("{algo} (defaults): |F| error RMS loaded {loaded:.3} N");
        assert!(loaded < 2.0, "{algo} defaults: {loaded} N");
    }
}

#[test]
fn calibration_round_trips_and_measures_the_simulated_noise() {
    let robot = Robot::load("ur5").unwrap();
    let cal = calibration(&robot);
    let path = scratch("roundtrip.toml");
    cal.save(&path, "# test\n").unwrap();
    let back = KalmanCalibration::load(&path).unwrap();
    assert_eq!(back, cal);
    // q on a 2²⁰-count encoder: σ_q = 2π/2²⁰/√12, so the backward difference at 1 kHz
    // has σ_q̇ = √2 σ_q · 1000 ≈ 2.45e-3 rad/s (the fs/20 high-pass keeps nearly all of it).
    let expect = std::f64::consts::SQRT_2 * 2.0 * std::f64::consts::PI / (1u64 << 20) as f64 / 12f64.sqrt() * RATE;
    for (j, s) in cal.qd_noise_std.iter().enumerate() {
        assert!((s / expect - 1.0).abs() < 0.25, "joint {}: σ_q̇ {s} vs {expect}", j + 1);
    }
    // Torque noise σ 0.05 N·m on joints 1–3, 0.02 on the wrist (sim defaults).
    for (j, s) in cal.tau_noise_std.iter().enumerate() {
        let want = if j < 3 { 0.05 } else { 0.02 };
        assert!((s / want - 1.0).abs() < 0.3, "joint {}: σ_τ {s} vs {want}", j + 1);
    }
    // The moving average lowers σ²_Dyn (the paper's Fig. 6) and the period found is > 1.
    for j in 0..6 {
        assert!(cal.akf.period[j] > 1, "joint {}: T = {}", j + 1, cal.akf.period[j]);
        assert!(cal.akf.hma_var[j] < cal.dyn_std[j].powi(2), "joint {}", j + 1);
    }
}

#[test]
fn broken_calibrations_are_errors_naming_file_and_field() {
    let robot = Robot::load("ur5").unwrap();
    let cal = calibration(&robot);
    let good = cal.to_toml_string("").unwrap();
    let write = |name: &str, text: &str| {
        let p = scratch(name);
        std::fs::write(&p, text).unwrap();
        p
    };
    let build = |p: &PathBuf| {
        let params = EstimatorParams { calibration: Some(p.clone()), ..EstimatorParams::for_rate(RATE) };
        estimator::build("akf", 6, &params).err().expect("must fail")
    };
    // Missing field.
    let p = write("missing.toml", &good.replace("dyn_std", "dyn_sd"));
    let e = build(&p);
    assert!(e.contains("missing.toml") && (e.contains("dyn_sd") || e.contains("dyn_std")), "{e}");
    // Negative noise.
    let mut bad = cal.clone();
    bad.qd_noise_std[2] = -1.0;
    let p = write("negative.toml", &bad.to_toml_string("").unwrap());
    let e = build(&p);
    assert!(e.contains("negative.toml") && e.contains("qd_noise_std[2]"), "{e}");
    // Wrong joint count for the robot.
    let p = write("joints.toml", &good);
    let params = EstimatorParams { calibration: Some(p), ..EstimatorParams::for_rate(RATE) };
    let e = estimator::build("ckf", 7, &params).err().expect("must fail");
    assert!(e.contains("6 joints") && e.contains('7'), "{e}");
    // Another rate than the stream's.
    let e = estimator::build("ckf", 6, &EstimatorParams { sample_hz: 125.0, ..params.clone() }).err().expect("must fail");
    assert!(e.contains("1000") && e.contains("125"), "{e}");
    // Not TOML / not there.
    let p = write("garbage.toml", "this is = = not toml");
    assert!(build(&p).contains("garbage.toml"));
    let e = build(&scratch("does-not-exist.toml"));
    assert!(e.contains("does-not-exist.toml"), "{e}");
}

#[test]
fn bad_samples_are_rejected_by_name_and_the_filter_goes_on() {
    let robot = Robot::load("ur5").unwrap();
    let mut stage = stage(&robot);
    let mut est = estimator::build("akf", 6, &EstimatorParams::for_rate(RATE)).unwrap();
    let mut out = EstimatorOutput::new(6);
    let mut sim = Simulator::from_scenario(scenario(5, 0.3, false)).unwrap();
    let mut sample = DriveSample::with_joints(6);
    let mut seq = 0;
    while sim.next_sample(&mut sample).unwrap() {
        seq += 1;
        let header = wrenchflow_offline::msg::Header::source("ur5", seq, 0, sample.t);
        let js = sample.to_joint_state(header, false);
        stage.step(sample.t, &js.q, &js.qd).unwrap();
        let mut ms = stage.to_model_sample(js);
        if seq == 100 {
            ms.state.as_mut().unwrap().tau[4] = f64::NAN;
            let e = estimator::step_model_sample(est.as_mut(), "akf", &ms, &mut out).unwrap_err();
            assert!(e.contains("state.tau[4]"), "{e}");
            continue;
        }
        if seq == 101 {
            ms.jacobian.pop();
            let e = estimator::step_model_sample(est.as_mut(), "akf", &ms, &mut out).unwrap_err();
            assert!(e.contains("jacobian"), "{e}");
            continue;
        }
        let ext = estimator::step_model_sample(est.as_mut(), "akf", &ms, &mut out).unwrap();
        assert!(ext.wrench.iter().all(|v| v.is_finite()));
        assert_eq!(ext.tau_ext_std.len(), 6);
    }
    assert!(out.warmed_up, "the covariance converges within 0.3 s");
}

#[test]
fn a_step_does_not_allocate() {
    let n = 6;
    let mut f = KalmanFilter::new(KalmanVariant::Adaptive, n, RATE, None, true).unwrap();
    let mut out = EstimatorOutput::new(n);
    let mass: Vec<f64> = (0..n * n).map(|k| if k % (n + 1) == 0 { 1.0 + k as f64 * 0.01 } else { 0.01 }).collect();
    let jac: Vec<f64> = (0..6 * n).map(|k| ((k * 7 % 11) as f64 - 5.0) * 0.1).collect();
    let z = vec![0.0; n];
    let mut tau = vec![0.0; n];
    let mut p = vec![0.0; n];
    let step = |k: usize, f: &mut KalmanFilter, out: &mut EstimatorOutput, tau: &mut Vec<f64>, p: &mut Vec<f64>| {
        for j in 0..n {
            tau[j] = (k as f64 * 0.01 + j as f64).sin();
            p[j] = 0.1 * (k as f64 * 0.003).cos();
        }
        let x = EstimatorInput {
            t: k as f64 / RATE,
            q: &z,
            qd: &z,
            tau,
            tau_model: &z,
            gravity: &z,
            tau_friction: &z,
            momentum: p,
            beta: &z,
            mass: &mass,
            jacobian: &jac,
            qdd_lag: 0.0,
            q_cmd: &[],
        };
        f.step(&x, out);
    };
    for k in 0..5 {
        step(k, &mut f, &mut out, &mut tau, &mut p);
    }
    let before = ALLOCS.with(|c| c.get());
    for k in 5..500 {
        step(k, &mut f, &mut out, &mut tau, &mut p);
    }
    assert_eq!(ALLOCS.with(|c| c.get()) - before, 0, "step allocated");
    assert!(out.wrench.unwrap().iter().all(|v| v.is_finite()));
    let _ = f.algorithm();
}
