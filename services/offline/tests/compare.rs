//! `eval::compare`: a row per estimator, numbers identical to `eval` on the same estimate,
//! the response time of a synthetic step, and a reproducible table. Recordings: the
//! excerpts of `tests/fixtures/accuracy/` (see its PROVENANCE.md) and synthetic files.

use std::path::{Path, PathBuf};

use wrenchflow_offline::drive::{DriveSource, ReplayOptions, ReplaySource};
use wrenchflow_offline::dynamics::{ModelStageConfig, RigidBodyDynamics};
use wrenchflow_offline::estimator::{self, EstimatorParams, ALGORITHMS};
use wrenchflow_offline::eval::compare::{self, CompareOptions, EstimatorRun, TimedEstimator};
use wrenchflow_offline::eval::{self, EvalOptions};
use wrenchflow_offline::mapping::DampingConfig;
use wrenchflow_offline::model::Robot;
use wrenchflow_offline::pipeline::{write_estimate_csv, EstimateRow, Pipeline};
use wrenchflow_offline::safety::CollisionRule;

const FIXTURES: &str = concat!(env!("CARGO_MANIFEST_DIR"), "/tests/fixtures/accuracy");
const PANDA_URDF: &str = include_str!("../../core/robots/panda_arm_hand.urdf");

fn scratch(name: &str) -> PathBuf {
    let dir = PathBuf::from(env!("CARGO_TARGET_TMPDIR")).join("compare-tests").join(format!("{}-{name}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    dir
}

fn panda() -> Robot {
    Robot::from_urdf_str(PANDA_URDF, "panda_hand_tcp", "panda_arm_hand", "panda_arm_hand.urdf").unwrap()
}

/// The registry's estimators that run without a model or calibration file.
fn file_free_algorithms() -> Vec<String> {
    let p = EstimatorParams::for_rate(1000.0);
    ALGORITHMS.iter().filter(|a| estimator::build(a, 7, &p).is_ok()).map(|a| a.to_string()).collect()
}

/// `wrenchflow estimate`'s data path on a Panda recording, the estimator's steps timed.
fn run_pipeline(robot: &Robot, input: &Path, name: &str) -> Result<EstimatorRun, String> {
    let n = robot.model.nv;
    let opts = ReplayOptions::for_robot(robot, "panda");
    let mut source = ReplaySource::open(input, opts).map_err(|e| e.to_string())?;
    let rate = ((1.0 / source.period()) * 1000.0).round() / 1000.0;
    let est = estimator::build(name, n, &EstimatorParams::for_rate(rate))?;
    let (est, log) = TimedEstimator::wrap(est, source.len());
    let mut pipeline = Pipeline::new(
        "panda",
        Box::new(RigidBodyDynamics::new(robot)),
        ModelStageConfig::for_rate(rate),
        est,
        name,
        DampingConfig::default(),
        CollisionRule::default(),
    )?;
    let (rows, rejected) = pipeline.run(&mut source)?;
    let step_ns = std::mem::take(&mut log.lock().unwrap().ns);
    Ok(EstimatorRun { rows, rejected, step_ns })
}

#[test]
fn a_row_per_estimator_with_the_numbers_of_eval() {
    let robot = panda();
    let inputs =
        vec![Path::new(FIXTURES).join("panda_constant_wrench_excerpt.csv"), Path::new(FIXTURES).join("panda_collision_pulse_excerpt.csv")];
    let mut names = file_free_algorithms();
    assert!(names.contains(&"direct".to_string()) && names.contains(&"momentum".to_string()));
    names.push("no_such_estimator".into());
    let dir = scratch("eval");
    let mut kept: Vec<(PathBuf, String, Vec<EstimateRow>)> = Vec::new();
    let c = compare::compare(&inputs, &names, &CompareOptions::default(), |input, name| {
        let r = run_pipeline(&robot, input, name)?;
        kept.push((input.to_path_buf(), name.to_string(), r.rows.clone()));
        Ok(r)
    })
    .unwrap();
    let rep = &c.report;
    assert_eq!(rep.recordings.len(), 2);
    for (rec, input) in rep.recordings.iter().zip(&inputs) {
        assert_eq!(&rec.input, input);
        let got: Vec<&str> = rec.estimators.iter().map(|s| s.source.as_str()).collect();
        assert_eq!(got, names.iter().map(String::as_str).collect::<Vec<_>>(), "a row per estimator, in order");
        let bad = rec.estimators.last().unwrap();
        assert!(bad.error.as_deref().is_some_and(|e| e.contains("unknown estimator")), "{:?}", bad.error);
        assert!(rec.estimators.iter().rev().skip(1).all(|s| s.error.is_none()));
    }
    // The text has a line per estimator per recording.
    let text = rep.to_string();
    for name in &names {
        assert_eq!(text.lines().filter(|l| l.trim_start().starts_with(name.as_str())).count(), 2 + 1, "{name} rows in\n{text}");
    }

    // Every number is what `eval` reports on the CSV `estimate` writes.
    for (input, name, rows) in &kept {
        let csv = dir.join(format!("{}.{name}.csv", input.file_stem().unwrap().to_string_lossy()));
        write_estimate_csv(&csv, rows, 7).unwrap();
        let e = eval::evaluate(input, &csv, &EvalOptions::default()).unwrap();
        let rec = rep.recordings.iter().find(|r| &r.input == input).unwrap();
        let s = rec.estimators.iter().find(|s| &s.source == name).unwrap();
        let m = e.metrics("estimate", "|F|").unwrap();
        assert_eq!(s.f_rmse.map(f64::to_bits), Some(m.rmse.to_bits()), "{name} |F| RMSE");
        assert_eq!(s.f_r, m.r);
        for ch in &s.channels {
            assert_eq!(ch.rmse.to_bits(), e.metrics("estimate", &ch.channel).unwrap().rmse.to_bits(), "{name} {}", ch.channel);
        }
        assert_eq!(s.channels.len(), e.table("estimate", eval::Segment::All).unwrap().channels.len());
        let d = e.detection.as_ref().unwrap();
        assert_eq!((s.detected, s.collisions, s.false_alarms), (Some(d.detected), Some(d.scored), Some(d.false_alarms.len())));
        assert_eq!(s.delay_mean_s, d.mean_delay_s);
        let w = &e.changes.iter().find(|c| c.source == "estimate").unwrap().windows;
        assert!(!w.is_empty(), "{name}: the excerpts hold load changes");
        let ok: Vec<f64> = w.iter().filter(|w| w.n_before >= compare::MIN_WINDOW_SAMPLES).map(|w| w.var_before).collect();
        assert_eq!(s.var_before.windows, ok.len());
        assert_eq!(s.var_before.mean, Some(ok.iter().sum::<f64>() / ok.len() as f64));
        let resp: Vec<f64> = w.iter().filter(|w| w.truth_step.abs() >= 2.0).filter_map(|w| w.response_s).collect();
        assert_eq!(s.responses_reached, resp.len());
        assert_eq!(s.response_max_s, resp.iter().copied().reduce(f64::max));
    }

    // Costs: measured, one row per successful run, outside the report.
    assert_eq!(c.costs.rows.len(), 2 * (names.len() - 1));
    for r in &c.costs.rows {
        assert_eq!(r.joints, 7);
        assert!(r.steps > 900, "{} steps logged", r.steps);
        assert!(r.median_ns.unwrap() <= r.p99_ns.unwrap() && r.p99_ns.unwrap() <= r.max_ns.unwrap());
    }
    assert!(!rep.to_json().contains("median_ns"));
    // A plot per recording with a line per estimator.
    assert_eq!(c.plots.len(), 2);
    for name in names.iter().take(names.len() - 1) {
        assert!(c.plots[0].1.contains(&format!(">{name}</text>")), "{name} in the legend");
    }
}

/// A recording with a 20 N step in fx at 1 s and back at 2 s, and an estimate that
/// follows it as a first-order lag of τ = 20 ms: 90 % is reached ⌈τ·ln 10⌉ = 47 ms after
/// each change. From 150 ms after each change the estimate also alternates by ±0.1 N, so
/// the settled window's error variance is 0.01 N² while loaded.
#[test]
fn response_time_and_window_variances_of_a_synthetic_step() {
    let dir = scratch("step");
    let rec = dir.join("step.csv");
    let n = 3000;
    let t: Vec<f64> = (0..n).map(|k| k as f64 * 1e-3).collect();
    let on = |tk: f64| (1.0..2.0).contains(&tk);
    let mut text = String::from("t,fext_fx,fext_fy,fext_fz,fext_mx,fext_my,fext_mz,contact\n");
    for &tk in &t {
        let f = if on(tk) { 20.0 } else { 0.0 };
        text.push_str(&format!("{tk:?},{f:?},0,0,0,0,0,{}\n", on(tk) as u8));
    }
    std::fs::write(&rec, text).unwrap();
    let tau = 0.020;
    let rows: Vec<EstimateRow> = t
        .iter()
        .enumerate()
        .map(|(k, &tk)| {
            let (since, from, to) = if tk >= 2.0 - 1e-9 {
                (tk - 2.0, 20.0, 0.0)
            } else if tk >= 1.0 - 1e-9 {
                (tk - 1.0, 0.0, 20.0)
            } else {
                (f64::INFINITY, 0.0, 0.0)
            };
            let mut fx = to + (from - to) * (-since / tau).exp();
            if since >= 0.15 && since.is_finite() {
                fx += if k % 2 == 0 { 0.1 } else { -0.1 };
            }
            EstimateRow { t: tk, seq: k as u64 + 1, tau_ext: vec![], wrench: [fx, 0.0, 0.0, 0.0, 0.0, 0.0], collision: false }
        })
        .collect();
    let c = compare::compare(std::slice::from_ref(&rec), &["lag".to_string()], &CompareOptions::default(), |_, _| {
        Ok(EstimatorRun { rows: rows.clone(), rejected: vec![], step_ns: vec![] })
    })
    .unwrap();
    let r = &c.report.recordings[0];
    assert_eq!(r.change_times.len(), 2, "{:?}", r.change_times);
    let s = &r.estimators[0];
    assert_eq!((s.responses_reached, s.responses_eligible), (2, 2));
    for v in [s.response_mean_s.unwrap(), s.response_max_s.unwrap()] {
        assert!((v - 0.047).abs() < 1e-9, "response {v}");
    }
    // Settled [t + 0.2, t + 0.7): only the ±0.1 N alternation — 0.01 N² while loaded,
    // 0 after the offset (|±0.1| is a constant 0.1 N of |F|): a mean of 0.005.
    assert_eq!(s.var_settled.windows, 2);
    assert!((s.var_settled.mean.unwrap() - 0.005).abs() < 1e-6, "settled {:?}", s.var_settled);
    // Before the onset the estimate is exact; before the offset it holds the onset's
    // transient tail and the alternation: the mean of both is positive and finite.
    assert_eq!(s.var_before.windows, 2);
    assert!(s.var_before.mean.unwrap() > 0.0);
    // After [t, t + 0.5) carries the transient: far larger than settled.
    assert!(s.var_after.mean.unwrap() > 10.0 * s.var_settled.mean.unwrap());
    assert_eq!((s.detected, s.collisions, s.false_alarms), (Some(0), Some(0), Some(0)), "20 N is below the 35 N rule: no collision");
    // No costs measured: a row without numbers, not a made-up one.
    assert_eq!(c.costs.rows[0].steps, 0);
    assert!(c.costs.rows[0].median_ns.is_none());
}

#[test]
fn the_same_command_prints_the_same_table() {
    let robot = panda();
    let inputs = vec![Path::new(FIXTURES).join("panda_constant_wrench_excerpt.csv")];
    let names = file_free_algorithms();
    let once = || compare::compare(&inputs, &names, &CompareOptions::default(), |i, n| run_pipeline(&robot, i, n)).unwrap();
    let (a, b) = (once(), once());
    assert_eq!(a.report.to_string(), b.report.to_string());
    assert_eq!(a.report.to_json(), b.report.to_json());
    assert_eq!(a.report.to_markdown(), b.report.to_markdown());
    assert_eq!(a.plots, b.plots);
    let dir = scratch("repro");
    let files = a.write_outputs(&dir).unwrap();
    let json = std::fs::read_to_string(dir.join("compare.json")).unwrap();
    assert_eq!(json, b.report.to_json());
    assert!(files.iter().any(|p| p.ends_with("cost.json")));
    assert!(std::fs::read_to_string(dir.join("compare.md")).unwrap().contains("Cost per step (machine-dependent"));
}

#[test]
fn bad_inputs_are_errors_naming_them() {
    let robot = panda();
    let missing = PathBuf::from("/nonexistent/rec.csv");
    let e = compare::compare(&[missing], &["direct".into()], &CompareOptions::default(), |i, n| run_pipeline(&robot, i, n)).err().unwrap();
    assert!(e.to_string().contains("/nonexistent/rec.csv"), "{e}");
    let e = compare::compare(&[], &["direct".into()], &CompareOptions::default(), |i, n| run_pipeline(&robot, i, n)).err().unwrap();
    assert!(e.to_string().contains("at least one recording"), "{e}");
    // A broken recording: the row says why, the table is still printed.
    let dir = scratch("bad");
    let rec = dir.join("broken.csv");
    std::fs::write(&rec, "t,fext_fx,fext_fy,fext_fz\n0.0,1,2,3\n0.001,x,2,3\n").unwrap();
    let e = compare::compare(&[rec], &["direct".into()], &CompareOptions::default(), |i, n| run_pipeline(&robot, i, n)).err().unwrap();
    assert!(e.to_string().contains("broken.csv:3") && e.to_string().contains("fext_fx"), "{e}");
}
