//! Accuracy of the default estimators on excerpts of the simulated recordings
//! (`tests/fixtures/accuracy/`, see its PROVENANCE.md), through exactly the data path of
//! `wrenchflow estimate`: replay → dynamics stage → estimator → damped least-squares
//! mapping → the default collision rule (35 N for 10 ms) → `eval`.
//!
//! The bars are the (|F| RMSE ≤ 1 N, τ_ext RMSE ≤ 0.3 N·m per joint, every pulse
//! detected within 20 ms, no false alarm), applied to what an excerpt can show: a load
//! step's transient weighs far more in 1.4 s than in the 11 s file, so on that excerpt the
//! RMSE bars are checked on the loaded part and the step on its response time; and every
//! excerpt starts mid-motion, so its first `STARTUP` s (the estimator's start from an
//! unknown state, paid once per stream, ≈ 2–3 N for ≈ 60 ms) are left out of the RMSE
//! bars — the start-up is bounded by its own check. The full files, start included, are
//! scored by `scripts/accuracy.sh`.

use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicUsize, Ordering};

use wrenchflow_offline::drive::{DriveSource, ReplayOptions, ReplaySource};
use wrenchflow_offline::dynamics::{ModelStageConfig, RigidBodyDynamics};
use wrenchflow_offline::estimator::{self, EstimatorParams};
use wrenchflow_offline::eval::{self, EvalOptions, EvalReport};
use wrenchflow_offline::mapping::DampingConfig;
use wrenchflow_offline::model::Robot;
use wrenchflow_offline::pipeline::{write_estimate_csv, EstimateRow, Pipeline};
use wrenchflow_offline::safety::CollisionRule;

const FIXTURES: &str = concat!(env!("CARGO_MANIFEST_DIR"), "/tests/fixtures/accuracy");
// The URDFs the simulations were generated from (byte-identical to shared/oracle/urdf/).
const PANDA_URDF: &str = include_str!("../../core/robots/panda_arm_hand.urdf");
const UR5_URDF: &str = include_str!("../../core/robots/ur5_robot.urdf");

const F_BAR: f64 = 1.0;
const TAU_BAR: f64 = 0.3;
const DELAY_BAR: f64 = 0.020;
/// Start-up left out of the RMSE bars on excerpts, s.
const STARTUP: f64 = 0.1;

fn fixture(name: &str) -> PathBuf {
    Path::new(FIXTURES).join(name)
}

fn scratch(name: &str) -> PathBuf {
    static N: AtomicUsize = AtomicUsize::new(0);
    let dir = PathBuf::from(env!("CARGO_TARGET_TMPDIR")).join("accuracy-tests");
    std::fs::create_dir_all(&dir).unwrap();
    dir.join(format!("{}-{}-{name}", std::process::id(), N.fetch_add(1, Ordering::Relaxed)))
}

/// The robot as `wrenchflow estimate --urdf … --tool-frame …` builds it: rigid body only,
/// no friction (the simulated arm has none).
fn robot(name: &str) -> Robot {
    match name {
        "panda" => Robot::from_urdf_str(PANDA_URDF, "panda_hand_tcp", "panda_arm_hand", "panda_arm_hand.urdf").unwrap(),
        "ur5" => Robot::from_urdf_str(UR5_URDF, "tool0", "ur5_robot", "ur5_robot.urdf").unwrap(),
        other => panic!("no robot {other}"),
    }
}

/// Runs the in-process pipeline on `input` with `params` (or the rate's defaults).
fn estimate(robot_name: &str, input: &Path, algorithm: &str, params: Option<EstimatorParams>) -> Vec<EstimateRow> {
    let robot = robot(robot_name);
    let n = robot.model.nv;
    let opts = ReplayOptions::for_robot(&robot, robot_name);
    let mut source = ReplaySource::open(input, opts).unwrap();
    // As `estimate`: the nominal rate from the median period, rounded to mHz.
    let rate = ((1.0 / source.period()) * 1000.0).round() / 1000.0;
    let params = params.unwrap_or_else(|| EstimatorParams::for_rate(rate));
    let est = estimator::build(algorithm, n, &params).unwrap();
    let mut pipeline = Pipeline::new(
        robot_name,
        Box::new(RigidBodyDynamics::new(&robot)),
        ModelStageConfig::for_rate(rate),
        est,
        algorithm,
        DampingConfig::default(),
        CollisionRule::default(),
    )
    .unwrap();
    let (rows, rejected) = pipeline.run(&mut source).unwrap();
    assert!(rejected.is_empty(), "{rejected:?}");
    rows
}

fn evaluate(robot_name: &str, input: &Path, rows: &[EstimateRow], opts: &EvalOptions) -> EvalReport {
    let n = robot(robot_name).model.nv;
    let est = scratch("est.csv");
    write_estimate_csv(&est, rows, n).unwrap();
    let report = eval::evaluate(input, &est, opts).unwrap();
    let _ = std::fs::remove_file(&est);
    report
}

fn rmse(report: &EvalReport, channel: &str) -> f64 {
    report.metrics("estimate", channel).unwrap_or_else(|| panic!("no channel {channel}")).rmse
}

/// The largest joint RMSE and its joint.
fn worst_tau(report: &EvalReport, n: usize) -> (f64, usize) {
    (1..=n).map(|j| (rmse(report, &format!("tau_ext_{j}")), j)).fold((0.0, 0), |a, b| if b.0 > a.0 { b } else { a })
}

#[test]
fn momentum_meets_the_bars_in_free_motion_without_false_alarms() {
    let input = fixture("ur5_free_motion_excerpt.csv");
    let rows = estimate("ur5", &input, "momentum", None);
    let t0 = rows[0].t;
    let report = evaluate("ur5", &input, &rows, &EvalOptions { from: Some(t0 + STARTUP), ..EvalOptions::default() });
    let f = rmse(&report, "|F|");
    let (tau, j) = worst_tau(&report, 6);
    assert!(f <= F_BAR, "|F| RMSE {f:.3} N");
    assert!(tau <= TAU_BAR, "tau_ext_{j} RMSE {tau:.3} N·m");
    // The start-up itself: bounded, and far from a collision.
    let start = evaluate("ur5", &input, &rows, &EvalOptions { to: Some(t0 + STARTUP), ..EvalOptions::default() });
    assert!(rmse(&start, "|F|") <= 5.0, "start-up |F| RMSE {:.3} N", rmse(&start, "|F|"));
    assert!(rows.iter().all(|r| !r.collision), "collision flagged in free motion");
    let report = evaluate("ur5", &input, &rows, &EvalOptions::default());
    let d = report.detection.as_ref().unwrap();
    assert!(d.false_alarms.is_empty() && d.scored == 0, "{d:?}");
}

#[test]
fn momentum_follows_a_load_step_fast_and_holds_it_quietly() {
    let input = fixture("panda_constant_wrench_excerpt.csv");
    let rows = estimate("panda", &input, "momentum", None);
    // The loaded part, once the step is through (3.0 s + 100 ms).
    let loaded = evaluate("panda", &input, &rows, &EvalOptions { from: Some(3.1), ..EvalOptions::default() });
    let f = rmse(&loaded, "|F|");
    let (tau, j) = worst_tau(&loaded, 7);
    assert!(f <= 0.5 * F_BAR, "loaded |F| RMSE {f:.3} N");
    assert!(tau <= 0.5 * TAU_BAR, "loaded tau_ext_{j} RMSE {tau:.3} N·m");
    // The unloaded start, warm-up included (the excerpt starts mid-motion at 2.2 s).
    let before = evaluate("panda", &input, &rows, &EvalOptions { from: Some(2.2 + STARTUP), to: Some(2.999), ..EvalOptions::default() });
    assert!(rmse(&before, "|F|") <= F_BAR, "unloaded |F| RMSE {:.3} N", rmse(&before, "|F|"));
    // The step: 90 % of the 15.8 N within 12 ms (the fast stage's ≈ 6 ms lag, a sample,
    // and the rise of a 2nd-order filter); the output stage alone would need ≈ 40 ms.
    let whole = evaluate("panda", &input, &rows, &EvalOptions::default());
    let step = &whole.changes.iter().find(|c| c.source == "estimate").unwrap().windows[0];
    assert!((step.t_change - 3.0).abs() < 1e-9 && (step.truth_step - 15.81).abs() < 0.1, "{step:?}");
    let response = step.response_s.unwrap();
    assert!(response <= 0.012, "90 % response {:.1} ms", response * 1e3);
    // After the start-up, step included, within the |F| bar.
    let after_start = evaluate("panda", &input, &rows, &EvalOptions { from: Some(2.2 + STARTUP), ..EvalOptions::default() });
    assert!(rmse(&after_start, "|F|") <= F_BAR, "|F| RMSE {:.3} N", rmse(&after_start, "|F|"));
    // A 15.8 N load is no collision for a 35 N rule: not missed, not flagged.
    let d = whole.detection.as_ref().unwrap();
    assert_eq!((d.scored, d.missed, d.not_collisions), (0, 0, 1), "{d:?}");
    assert!(d.false_alarms.is_empty(), "{:?}", d.false_alarms);
    assert!(!d.events[0].collision && d.events[0].peak_force_n.is_some_and(|p| (p - 15.81).abs() < 0.1));
}

fn assert_pulse_detected(robot_name: &str, file: &str) {
    let input = fixture(file);
    let rows = estimate(robot_name, &input, "momentum", None);
    let report = evaluate(robot_name, &input, &rows, &EvalOptions::default());
    let d = report.detection.as_ref().unwrap();
    assert_eq!((d.scored, d.detected, d.missed), (1, 1, 0), "{d:?}");
    assert!(d.false_alarms.is_empty(), "{:?}", d.false_alarms);
    let delay = d.max_delay_s.unwrap();
    // The rule alone needs 10 ms of the 35 N: the estimate crosses it ≤ 10 ms after onset.
    assert!(delay <= DELAY_BAR, "{robot_name}: detected after {:.1} ms", delay * 1e3);
    // Before the pulse: quiet.
    let opts = EvalOptions { from: Some(rows[0].t + STARTUP), to: Some(d.events[0].onset), ..EvalOptions::default() };
    let before = evaluate(robot_name, &input, &rows, &opts);
    assert!(rmse(&before, "|F|") <= F_BAR, "{robot_name}: |F| RMSE before the pulse {:.3} N", rmse(&before, "|F|"));
}

#[test]
fn momentum_detects_a_panda_pulse_within_20_ms() {
    assert_pulse_detected("panda", "panda_collision_pulse_excerpt.csv");
}

#[test]
fn momentum_detects_the_weakest_ur5_pulse_within_20_ms() {
    assert_pulse_detected("ur5", "ur5_collision_pulse_excerpt.csv");
}

#[test]
fn the_textbook_observer_is_far_noisier() {
    // Gain 50/s on the raw finite-difference q̇, no filter, no switch: the velocity noise
    // dominates (the "2–4 N |F| RMSE"). The defaults must do much better.
    let input = fixture("ur5_free_motion_excerpt.csv");
    let textbook =
        EstimatorParams { gain: vec![50.0], momentum_cutoff_hz: None, switch_sigma: f64::INFINITY, ..EstimatorParams::for_rate(1000.0) };
    let opts = EvalOptions { from: Some(4.0 + STARTUP), ..EvalOptions::default() };
    let rows = estimate("ur5", &input, "momentum", Some(textbook));
    let f_textbook = rmse(&evaluate("ur5", &input, &rows, &opts), "|F|");
    let rows = estimate("ur5", &input, "momentum", None);
    let f_default = rmse(&evaluate("ur5", &input, &rows, &opts), "|F|");
    assert!(f_textbook > 1.5, "textbook |F| RMSE {f_textbook:.3} N");
    assert!(f_default < 0.3 * f_textbook, "default {f_default:.3} N vs textbook {f_textbook:.3} N");
}

#[test]
fn direct_has_the_external_torque_sign_and_its_stated_lag() {
    let input = fixture("panda_constant_wrench_excerpt.csv");
    let rows = estimate("panda", &input, "direct", None);
    let loaded = evaluate("panda", &input, &rows, &EvalOptions { from: Some(3.2), ..EvalOptions::default() });
    // Sign: τ_ext, not the torque the drives add (a sign error keeps |F| but flips fz).
    let fz = loaded.metrics("estimate", "fz").unwrap();
    assert!(fz.bias.abs() < 0.5 && fz.rmse < 1.0, "fz {fz:?}");
    assert!(rmse(&loaded, "|F|") <= F_BAR, "loaded |F| RMSE {:.3} N", rmse(&loaded, "|F|"));
    // Lag: 2nd-order output filter at 10 Hz (22.5 ms) on top of the acceleration's: 90 %
    // of the step takes 25–60 ms.
    let whole = evaluate("panda", &input, &rows, &EvalOptions::default());
    let response = whole.changes.iter().find(|c| c.source == "estimate").unwrap().windows[0].response_s.unwrap();
    assert!((0.025..=0.060).contains(&response), "90 % response {:.1} ms", response * 1e3);
}

#[test]
fn estimates_are_deterministic() {
    let input = fixture("panda_collision_pulse_excerpt.csv");
    let a = estimate("panda", &input, "momentum", None);
    let b = estimate("panda", &input, "momentum", None);
    assert_eq!(a, b);
}

#[test]
fn defaults_stay_stable_and_useful_at_125_hz() {
    // The UR5 excerpt decimated to 125 Hz (every 8th row: the real UR5's rate; qd keeps
    // its 1 kHz finite-difference noise, so this is harsher than a 125 Hz drive). The
    // rate-aware defaults must stay stable (K·dt ≤ 0.4) and quiet.
    let text = std::fs::read_to_string(fixture("ur5_free_motion_excerpt.csv")).unwrap();
    let mut lines = text.lines();
    let mut out = String::from(lines.next().unwrap());
    out.push('\n');
    for l in lines.step_by(8) {
        out.push_str(l);
        out.push('\n');
    }
    let input = scratch("ur5_free_125hz.csv");
    std::fs::write(&input, out).unwrap();
    let p = EstimatorParams::for_rate(125.0);
    assert!(p.gain[0] / 125.0 <= 0.4 && p.fast_gain / 125.0 <= 0.4, "{p:?}");
    let rows = estimate("ur5", &input, "momentum", None);
    assert_eq!(rows.len(), 188);
    assert!(rows.iter().all(|r| r.wrench.iter().all(|v| v.is_finite())));
    assert!(rows.iter().all(|r| !r.collision));
    let report = evaluate("ur5", &input, &rows, &EvalOptions::default());
    assert!(rmse(&report, "|F|") <= 2.0 * F_BAR, "|F| RMSE at 125 Hz {:.3} N", rmse(&report, "|F|"));
    let _ = std::fs::remove_file(&input);
}
