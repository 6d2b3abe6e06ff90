//! `wrenchflow estimate` + `wrenchflow eval` in one core-only program (no Zenoh build
//! needed): the same in-process pipeline (replay → dynamics stage → estimator → mapping →
//! default collision rule) with the defaults of the recording's rate, on a rigid-body
//! robot from a URDF, then the evaluation against the recording's truth. Prints one line:
//! |F| RMSE, the worst joint's τ_ext RMSE, detection delay and false alarms.
//!
//! Run: `cargo run -p wrenchflow-offline --example estimate_eval -- (URDF|ROBOT) TOOL_FRAME ESTIMATOR
//! INPUT.csv [CALIBRATION.toml] [--calibrate-from FREE.csv] [--params P] [--cutoff HZ] [--from T] [--to T] [-o EST.csv]`
//!
//! `--calibrate-from FREE.csv` runs `wrenchflow calibrate`'s routine (defaults) on that
//! free-motion recording through the same dynamics stage and uses the result (`ckf`, `akf`).

use std::path::PathBuf;

use wrenchflow_offline::drive::{DriveSource, ReplayOptions, ReplaySource};
use wrenchflow_offline::dynamics::{ModelStageConfig, RigidBodyDynamics};
use wrenchflow_offline::estimator::{self, kalman_calibration, EstimatorParams};
use wrenchflow_offline::eval::{self, EvalOptions};
use wrenchflow_offline::mapping::DampingConfig;
use wrenchflow_offline::model::Robot;
use wrenchflow_offline::pipeline::{write_estimate_csv, Pipeline};
use wrenchflow_offline::safety::CollisionRule;

fn main() -> Result<(), String> {
    let mut pos = Vec::new();
    let mut opts = EvalOptions::default();
    let mut out: Option<PathBuf> = None;
    let mut params_file: Option<String> = None;
    let mut cutoff: Option<f64> = None;
    let mut calibrate_from: Option<PathBuf> = None;
    let mut it = std::env::args().skip(1);
    while let Some(a) = it.next() {
        let mut val = |name: &str| it.next().ok_or(format!("{name} needs a value"));
        match a.as_str() {
            "--from" => opts.from = Some(val("--from")?.parse().map_err(|e| format!("--from: {e}"))?),
            "--to" => opts.to = Some(val("--to")?.parse().map_err(|e| format!("--to: {e}"))?),
            "-o" => out = Some(val("-o")?.into()),
            "--params" => params_file = Some(val("--params")?),
            "--calibrate-from" => calibrate_from = Some(val("--calibrate-from")?.into()),
            "--cutoff" => cutoff = Some(val("--cutoff")?.parse().map_err(|e| format!("--cutoff: {e}"))?),
            _ => pos.push(a),
        }
    }
    if pos.len() < 4 {
        return Err("usage: estimate_eval URDF TOOL_FRAME ESTIMATOR INPUT.csv [CALIBRATION.toml] [--from T] [--to T] [-o EST.csv]".into());
    }
    let (urdf, tool, algo, input) = (&pos[0], &pos[1], &pos[2], PathBuf::from(&pos[3]));
    // A `.urdf` path: the rigid body alone (`--urdf P --tool-frame F`); else a preset or
    // robot TOML with its friction (`--robot R`, TOOL_FRAME ignored).
    let robot =
        if urdf.ends_with(".urdf") { Robot::from_urdf(urdf.as_ref(), tool) } else { Robot::load(urdf) }.map_err(|e| e.to_string())?;
    let mut robot = robot;
    if let Some(p) = &params_file {
        let params = wrenchflow_offline::identify::params::Params::load(p)?;
        wrenchflow_offline::identify::params::apply(&mut robot, &params)?;
    }
    let n = robot.model.nv;
    let ropts = ReplayOptions::for_robot(&robot, "robot");
    let mut source = ReplaySource::open(&input, ropts.clone()).map_err(|e| e.to_string())?;
    let rate = ((1.0 / source.period()) * 1000.0).round() / 1000.0;
    let mut params = EstimatorParams::for_robot(rate, &robot);
    params.calibration = pos.get(4).map(PathBuf::from);
    if let Some(free) = &calibrate_from {
        let open = |p: &std::path::Path| -> Result<_, String> {
            let src = ReplaySource::open(p, ropts.clone()).map_err(|e| e.to_string())?;
            let stage =
                wrenchflow_offline::dynamics::ModelStage::new(Box::new(RigidBodyDynamics::new(&robot)), ModelStageConfig::for_rate(rate))?;
            Ok((stage, Box::new(src) as Box<dyn DriveSource>))
        };
        let opts = kalman_calibration::CalibrateOptions::for_rate(rate);
        let report = kalman_calibration::calibrate_files(std::slice::from_ref(free), open, &opts)?;
        let path = std::env::temp_dir().join(format!("estimate_eval-{}.calib.toml", std::process::id()));
        report.calibration.save(&path, "# estimate_eval --calibrate-from\n")?;
        params.calibration = Some(path);
    }
    if let Some(c) = cutoff {
        params.cutoff_hz = c;
    }
    let est = estimator::build(algo, n, &params)?;
    if calibrate_from.is_some() {
        // Read by `build`; the temporary file is not needed past it.
        if let Some(p) = &params.calibration {
            std::fs::remove_file(p).ok();
        }
    }
    let mut pipeline = Pipeline::new(
        "robot",
        Box::new(RigidBodyDynamics::new(&robot)),
        ModelStageConfig::for_rate(rate),
        est,
        algo,
        DampingConfig::default(),
        CollisionRule::default(),
    )?;
    let (rows, rejected) = pipeline.run(&mut source)?;
    if !rejected.is_empty() {
        eprintln!("{} samples rejected, first: {}", rejected.len(), rejected[0]);
    }
    let est_path = out.unwrap_or_else(|| std::env::temp_dir().join(format!("estimate_eval-{}.csv", std::process::id())));
    write_estimate_csv(&est_path, &rows, n).map_err(|e| e.to_string())?;
    let report = eval::evaluate(&input, &est_path, &opts).map_err(|e| e.to_string())?;
    let f = report.metrics("estimate", "|F|").map(|m| m.rmse).unwrap_or(f64::NAN);
    let (tau, j) = (1..=n)
        .map(|j| (report.metrics("estimate", &format!("tau_ext_{j}")).map(|m| m.rmse).unwrap_or(f64::NAN), j))
        .fold((0.0, 0), |a, b| if b.0 > a.0 { b } else { a });
    let det = report.detection.as_ref();
    println!(
        "{algo} {}: |F| RMSE {f:.3} N, worst tau_ext RMSE {tau:.3} N·m (joint {j}), detected {}/{}, mean delay {}, false alarms {}",
        input.display(),
        det.map_or(0, |d| d.detected),
        det.map_or(0, |d| d.scored),
        det.and_then(|d| d.mean_delay_s).map_or("-".into(), |s| format!("{:.1} ms", s * 1e3)),
        det.map_or(0, |d| d.false_alarms.len()),
    );
    Ok(())
}
