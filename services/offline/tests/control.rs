//! Closed-loop hybrid position/force control, fully in process: the loop `wrenchflow demo`
//! runs over Zenoh, stage by stage with the same step functions:
//!
//!   sim → DriveSample::to_joint_state → ModelStage → to_model_sample
//!       → momentum observer (estimator::step_model_sample) → mapping::wrench_sample
//!       → HybridController::step_wrench → sim.command(q, qd)
//!
//! Force accuracy is measured against the simulator's TRUE contact force, so it
//! includes the virtual sensor's error (model mismatch, friction, noise), as in paper 003
//! Table 7 where the reference is a real F/T sensor.
#![allow(clippy::approx_constant)] // the scenarios' home pose is written as ±1.5708

use nalgebra::Vector3;
use wrenchflow_offline::control::{ControlInput, ControllerConfig, HybridController, Outcome, Phase};
use wrenchflow_offline::drive::{DriveSample, DriveSource};
use wrenchflow_offline::dynamics::{ModelStage, ModelStageConfig, RigidBodyDynamics};
use wrenchflow_offline::estimator::{self, EstimatorOutput, EstimatorParams};
use wrenchflow_offline::mapping::{wrench_sample, DampingConfig};
use wrenchflow_offline::model::Robot;
use wrenchflow_offline::msg::Header;
use wrenchflow_offline::sim::{Scenario, Simulator};

#[path = "common/count_alloc.rs"]
mod count_alloc;
use count_alloc::ALLOCS;

fn allocations() -> usize {
    ALLOCS.with(|c| c.get())
}

/// The UR5 at home, 10 mm above a horizontal table (k = 2·10⁴ N/m, c = 200 N·s/m,
/// μ = 0.3, as the built-in `contact` scenario), with the default model mismatch and
/// sensor noise. The scenario's own trajectory is a hold at home: the controller moves it.
fn table_scenario(seconds: f64, stiffness: f64, drive_scale: f64) -> Scenario {
    let text = format!(
        r#"
name = "control_table"
description = "UR5 above a table 10 mm under the tool; moved only by the force controller"
robot = "ur5"
duration_s = {seconds}
seed = 21
preroll_s = 0.5

[drive]
kp = [{kp0}, {kp0}, {kp0}, {kp1}, {kp1}, {kp2}]
kd = [{kd0}, {kd1}, {kd2}, {kd3}, {kd3}, {kd4}]

[trajectory]
home = [0.0, -1.5708, 1.5708, -1.5708, -1.5708, 0.0]

[[loads]]
kind = "contact_plane"
home_offset = [0.0, 0.0, -0.01]
normal = [0.0, 0.0, 1.0]
stiffness = {stiffness:e}
damping = 200.0
friction = 0.3
start_s = -1.0
"#,
        kp0 = 800.0 * drive_scale,
        kp1 = 200.0 * drive_scale,
        kp2 = 50.0 * drive_scale,
        // Damping scales with √kp to keep the damping ratio.
        kd0 = 50.0 * drive_scale.sqrt(),
        kd1 = 70.0 * drive_scale.sqrt(),
        kd2 = 36.0 * drive_scale.sqrt(),
        kd3 = 10.0 * drive_scale.sqrt(),
        kd4 = 1.3 * drive_scale.sqrt(),
    );
    Scenario::parse(&text, "tests/control.rs").unwrap()
}

#[derive(Debug, Default)]
struct Run {
    /// Time of the first path sample, s.
    path_start: f64,
    /// Per path sample: (t, true applied force along task z, estimated, path s, path v).
    trace: Vec<(f64, f64, f64, f64, f64)>,
    phases: Vec<(f64, Phase)>,
    max_true_force: f64,
    /// True tool travel during the path, task frame: (min, max) along the path axis,
    /// largest |deviation| across it (the other of task x, y).
    travel: (f64, f64),
    lateral: f64,
}

struct Stats {
    mae: f64,
    rmse: f64,
    max_abs: f64,
    est_mae: f64,
}

fn stats(samples: &[(f64, f64, f64, f64, f64)], setpoint: f64) -> Stats {
    let n = samples.len().max(1) as f64;
    let mae = samples.iter().map(|s| (s.1 - setpoint).abs()).sum::<f64>() / n;
    let rmse = (samples.iter().map(|s| (s.1 - setpoint).powi(2)).sum::<f64>() / n).sqrt();
    let max_abs = samples.iter().map(|s| (s.1 - setpoint).abs()).fold(0.0, f64::max);
    let est_mae = samples.iter().map(|s| (s.2 - setpoint).abs()).sum::<f64>() / n;
    Stats { mae, rmse, max_abs, est_mae }
}

/// Runs the whole loop for `seconds` of sim time at `setpoint` N; returns the trace
/// from the start of the path on.
fn run_loop(setpoint: f64, seconds: f64, stiffness: f64, drive_scale: f64, edit: impl Fn(&mut ControllerConfig)) -> Run {
    let robot = Robot::load("ur5").unwrap();
    let mut sim = Simulator::new(&robot, table_scenario(seconds, stiffness, drive_scale)).unwrap();
    let n = robot.model.nv;
    let rate = 1.0 / sim.period();
    let mut stage = ModelStage::new(Box::new(RigidBodyDynamics::new(&robot)), ModelStageConfig::for_rate(rate)).unwrap();
    let mut est = estimator::build("momentum", n, &EstimatorParams::for_rate(rate)).unwrap();
    let mut est_out = EstimatorOutput::new(n);
    let mut cfg = ControllerConfig::default();
    cfg.setpoint[2] = setpoint;
    edit(&mut cfg);
    let mut ctrl = HybridController::new(&robot, cfg).unwrap();
    // Travel along the path axis; lateral error along the other in-plane axis (x or y).
    let path_axis = ctrl.config().path_axis.index();
    assert!(path_axis < 2 && ctrl.config().force_axes.contains(wrenchflow_offline::control::Axis::Z));
    let damping = DampingConfig::default();

    let mut ds = DriveSample::with_joints(n);
    let mut run = Run::default();
    let mut seq = 0u64;
    let mut last_phase = None;
    while sim.next_sample(&mut ds).unwrap() {
        seq += 1;
        let js = ds.to_joint_state(Header::source("ur5", seq, 0, ds.t), false);
        stage.step(ds.t, &js.q, &js.qd).unwrap();
        let ms = stage.to_model_sample(js);
        let ext = estimator::step_model_sample(est.as_mut(), "momentum", &ms, &mut est_out).unwrap();
        let w = wrench_sample(&ext, true, &damping).unwrap();
        let outcome = ctrl.step_wrench(&w).unwrap();
        if outcome == Outcome::Command {
            let (q, qd) = ctrl.command();
            sim.command(q, qd).unwrap();
        }
        if last_phase != Some(ctrl.phase()) {
            run.phases.push((ds.t, ctrl.phase()));
            last_phase = Some(ctrl.phase());
        }
        // True force the tool applies, along the task frame's z.
        let truth = ds.truth.as_ref().and_then(|t| t.wrench).unwrap();
        let (_, r) = ctrl.task_frame();
        let f_true = -(r.transpose() * Vector3::new(truth[0], truth[1], truth[2]))[2];
        run.max_true_force = run.max_true_force.max(f_true);
        if ctrl.phase() == Phase::Path {
            if run.trace.is_empty() {
                run.path_start = ds.t;
            }
            let (p0, _) = ctrl.task_frame();
            let p = Vector3::from(sim.true_tool_position());
            let d = r.transpose() * (p - p0);
            let (along, across) = (d[path_axis], d[1 - path_axis]);
            run.travel = if run.trace.is_empty() { (along, along) } else { (run.travel.0.min(along), run.travel.1.max(along)) };
            run.lateral = run.lateral.max(across.abs());
            let st = ctrl.state();
            run.trace.push((ds.t, f_true, st.applied[2], st.path.s, st.path.v));
        }
    }
    run
}

#[test]
fn closed_loop_holds_40_n_along_the_grinding_path() {
    let path_seconds = 30.0;
    let run = run_loop(40.0, path_seconds + 6.0, 2.0e4, 1.0, |_| {});
    println!("phases: {:?}", run.phases);
    assert!(!run.trace.is_empty(), "never reached the path phase: {:?}", run.phases);
    assert!(run.path_start < 6.0, "approach + settle took {} s", run.path_start);
    // The first 30 s of path (the run is long enough for it).
    let end = run.path_start + path_seconds;
    let path: Vec<_> = run.trace.iter().cloned().filter(|s| s.0 < end).collect();
    assert!(path.len() as f64 >= 0.99 * path_seconds * 1000.0, "only {} path samples", path.len());
    let all = stats(&path, 40.0);
    // Turning points: within ±0.3 s of each turn (the path speed is zero there).
    let ctrl_path = wrenchflow_offline::control::LinePath::new(0.2, 0.1, 0.5).unwrap();
    let ts = ctrl_path.stroke_time();
    let near_turn: Vec<_> = path
        .iter()
        .cloned()
        .filter(|s| {
            let tau = (s.0 - run.path_start) % ts;
            s.0 - run.path_start > 0.5 && (tau < 0.3 || tau > ts - 0.3)
        })
        .collect();
    let turns = stats(&near_turn, 40.0);
    let first = stats(&path.iter().cloned().filter(|s| s.0 < run.path_start + 10.0).collect::<Vec<_>>(), 40.0);
    let last = stats(&path.iter().cloned().filter(|s| s.0 >= end - 10.0).collect::<Vec<_>>(), 40.0);
    let s_max = path.iter().map(|s| s.3).fold(0.0, f64::max);
    let v_max = path.iter().map(|s| s.4.abs()).fold(0.0, f64::max);
    println!(
        "40 N, 30 s path: MAE {:.2} N, RMSE {:.2} N, max |e| {:.2} N (estimate vs set-point MAE {:.2} N); \
         at the turns MAE {:.2} RMSE {:.2} max {:.2}; first 10 s RMSE {:.2}, last 10 s RMSE {:.2}; \
         commanded stroke {:.3} m, peak speed {:.3} m/s; true tool travel {:.4}..{:.4} m, lateral {:.2} mm; \
         peak true force {:.1} N",
        all.mae,
        all.rmse,
        all.max_abs,
        all.est_mae,
        turns.mae,
        turns.rmse,
        turns.max_abs,
        first.rmse,
        last.rmse,
        s_max,
        v_max,
        run.travel.0,
        run.travel.1,
        run.lateral * 1e3,
        run.max_true_force
    );
    // The tool really slides the stroke (the drive lags and friction deflects it a bit).
    assert!(run.travel.0 > -0.01 && (run.travel.1 - 0.2).abs() < 0.01, "travel {:?}", run.travel);
    assert!(run.lateral < 0.005, "lateral {} m", run.lateral);
    assert!((s_max - 0.2).abs() < 1e-3 && (v_max - 0.1).abs() < 1e-3);
    assert!(all.mae <= 3.0, "MAE {:.2} N", all.mae);
    assert!(all.rmse <= 4.0, "RMSE {:.2} N", all.rmse);
    // Stable at the turning points: bounded error, and no growth over the run.
    assert!(turns.max_abs <= 12.0, "max error at the turns {:.2} N", turns.max_abs);
    assert!(last.rmse <= first.rmse * 1.5 + 0.5, "error grows: {:.2} → {:.2} N", first.rmse, last.rmse);
    // Never lifts off, never slams.
    assert!(path.iter().all(|s| s.1 > 20.0), "lift-off during the path");
    assert!(run.max_true_force < 60.0, "peak {} N", run.max_true_force);
}

#[test]
fn closed_loop_tracks_20_and_30_n() {
    for sp in [20.0, 30.0] {
        let run = run_loop(sp, 15.0, 2.0e4, 1.0, |_| {});
        assert!(!run.trace.is_empty(), "{sp} N: never reached the path phase: {:?}", run.phases);
        let s = stats(&run.trace, sp);
        println!(
            "{sp} N, {:.1} s path: MAE {:.2} N, RMSE {:.2} N, max |e| {:.2} N",
            run.trace.len() as f64 / 1000.0,
            s.mae,
            s.rmse,
            s.max_abs
        );
        assert!(s.mae <= 3.0 && s.rmse <= 4.0, "{sp} N: MAE {:.2}, RMSE {:.2}", s.mae, s.rmse);
    }
}

#[test]
fn closed_loop_is_stable_on_a_16x_stiffer_arm() {
    // Drive gains ×16 (damping ×4): the series stiffness rises from ≈ 1.5·10³ to
    // ≈ 1.1·10⁴ N/m, the crossover with it from 2 to ≈ 15 rad/s.
    let run = run_loop(40.0, 15.0, 2.0e4, 16.0, |_| {});
    assert!(!run.trace.is_empty(), "never reached the path phase: {:?}", run.phases);
    let s = stats(&run.trace, 40.0);
    println!("16x drive stiffness: MAE {:.2} N, RMSE {:.2} N, max |e| {:.2} N, peak {:.1} N", s.mae, s.rmse, s.max_abs, run.max_true_force);
    assert!(s.mae <= 3.0 && s.rmse <= 4.0 && s.max_abs <= 12.0);
    assert!(run.max_true_force < 60.0);
}

#[test]
fn step_does_not_allocate_and_is_deterministic() {
    let robot = Robot::load("ur5").unwrap();
    let q = [0.0, -1.5708, 1.5708, -1.5708, -1.5708, 0.0];
    let run = |robot: &Robot| {
        let mut c = HybridController::new(robot, ControllerConfig::default()).unwrap();
        let mut out = Vec::new();
        let mut allocs = 0;
        // Through every phase: approach, contact, settle, path.
        for k in 0..4000 {
            let f = if k < 300 { 0.0 } else { 40.0 * (1.0 - (-(k as f64 - 300.0) / 200.0).exp()) };
            let (_, r) = c.task_frame();
            let fe = r * Vector3::new(0.0, 0.0, -f);
            let w = [fe[0], fe[1], fe[2], 0.0, 0.0, 0.0];
            let x = ControlInput { t: k as f64 * 1e-3, q: &q, wrench: &w, warmed_up: true };
            let before = allocations();
            let o = c.step(&x).unwrap();
            allocs += allocations() - before;
            assert_eq!(o, Outcome::Command);
            out.push(c.command().0[1]);
        }
        assert_eq!(c.phase(), Phase::Path);
        (out, allocs)
    };
    let (a, allocs) = run(&robot);
    assert_eq!(allocs, 0, "step allocated {allocs} times");
    let (b, _) = run(&robot);
    assert_eq!(a, b, "two runs differ");
}

#[test]
fn closed_loop_holds_40_n_on_a_radial_stroke() {
    // Along tool y the stroke runs towards the base: shoulder lift, elbow and wrist move,
    // and their unmodelled friction maps straight into the estimated F_z (the
    // estimate's error vs truth is about 3× that of the tangential stroke).
    let run = run_loop(40.0, 20.0, 2.0e4, 1.0, |c| c.path_axis = wrenchflow_offline::control::Axis::Y);
    assert!(!run.trace.is_empty(), "never reached the path phase: {:?}", run.phases);
    let s = stats(&run.trace, 40.0);
    println!(
        "40 N radial stroke, {:.1} s path: MAE {:.2} N, RMSE {:.2} N, max |e| {:.2} N (estimate vs set-point MAE {:.2} N); \
         travel {:.4}..{:.4} m, lateral {:.2} mm",
        run.trace.len() as f64 / 1000.0,
        s.mae,
        s.rmse,
        s.max_abs,
        s.est_mae,
        run.travel.0,
        run.travel.1,
        run.lateral * 1e3
    );
    assert!(s.mae <= 3.0 && s.rmse <= 4.0, "MAE {:.2}, RMSE {:.2}", s.mae, s.rmse);
    assert!(s.max_abs <= 12.0 && run.max_true_force < 60.0);
    assert!(run.travel.0 > -0.01 && (run.travel.1 - 0.2).abs() < 0.01, "travel {:?}", run.travel);
}
