//! Leave-one-file-out check of the `svr` estimator: for each recording, train on all the
//! others (the same `svr_train::train` as `wrenchflow train svr`, default options), then
//! run the trained estimator through the graph's in-process data path on the held-out
//! file and print R and RMSE per joint against its `tau_ext_*` truth.
//!
//! Run: cargo run --release -p wrenchflow-offline --example svr_lofo -- URDF TOOL_FRAME FILE.csv...
//! A joint "carries load" in a file when its true τ_ext has a standard deviation of at
//! least 0.5 N·m (ten times the simulated torque noise σ of 0.05 N·m).
use std::path::Path;

use wrenchflow_offline::drive::replay::{ReplayOptions, ReplaySource};
use wrenchflow_offline::dynamics::{ModelStage, ModelStageConfig, RigidBodyDynamics};
use wrenchflow_offline::estimator::svr::SvrEstimator;
use wrenchflow_offline::learn::svr_train::{self, TrainOptions};
use wrenchflow_offline::mapping::DampingConfig;
use wrenchflow_offline::model::Robot;
use wrenchflow_offline::pipeline::Pipeline;
use wrenchflow_offline::safety::CollisionRule;

fn main() -> Result<(), String> {
    let args: Vec<String> = std::env::args().skip(1).collect();
    if args.len() < 4 {
        return Err("usage: svr_lofo URDF TOOL_FRAME FILE.csv FILE.csv...".into());
    }
    let robot = Robot::from_urdf(Path::new(&args[0]), &args[1]).map_err(|e| e.to_string())?;
    let n = robot.model.nv;
    let files = &args[2..];
    let open = |f: &str| ReplaySource::open(f, ReplayOptions { expected_joints: Some(n), ..Default::default() }).map_err(|e| e.to_string());
    let stage = || ModelStage::new(Box::new(RigidBodyDynamics::new(&robot)), ModelStageConfig::for_rate(1000.0));
    let mut recs = Vec::new();
    for f in files {
        recs.push(svr_train::collect(f, &mut open(f)?, &mut stage()?)?);
    }
    // SVR_SAMPLES / SVR_ITERATIONS / SVR_PARTICLES override the defaults (to size a run
    // to the CPU at hand).
    let env = |k: &str, d: usize| std::env::var(k).ok().and_then(|v| v.parse().ok()).unwrap_or(d);
    let d = TrainOptions::default();
    let opts = TrainOptions {
        samples: env("SVR_SAMPLES", d.samples),
        iterations: env("SVR_ITERATIONS", d.iterations),
        particles: env("SVR_PARTICLES", d.particles),
        ..d
    };
    let carries_load = |v: &[f64]| {
        let mean = v.iter().sum::<f64>() / v.len() as f64;
        (v.iter().map(|x| (x - mean).powi(2)).sum::<f64>() / v.len() as f64).sqrt() >= 0.5
    };
    println!("samples {} iterations {} particles {}", opts.samples, opts.iterations, opts.particles);
    let mut all_r = Vec::new();
    for (h, held) in files.iter().enumerate() {
        if !recs[h].y.iter().any(|y| carries_load(y)) {
            // No R to report on a file without load (free motion): not worth a training run.
            println!("{held}: no joint carries load, fold skipped");
            continue;
        }
        let train: Vec<_> = recs.iter().enumerate().filter(|(i, _)| *i != h).map(|(_, r)| r.clone()).collect();
        let t0 = std::time::Instant::now();
        let (model, _) = svr_train::train(&train, &[], &opts, &mut |_, _| {})?;
        let secs = t0.elapsed().as_secs_f64();
        let est = SvrEstimator::from_model(n, &model)?;
        let mut p = Pipeline::new(
            "lofo",
            Box::new(RigidBodyDynamics::new(&robot)),
            ModelStageConfig::for_rate(1000.0),
            Box::new(est),
            "svr",
            DampingConfig::default(),
            CollisionRule::default(),
        )?;
        let (rows, rejected) = p.run(&mut open(held)?)?;
        if !rejected.is_empty() {
            return Err(format!("{held}: {} rejected: {}", rejected.len(), rejected[0]));
        }
        let name = Path::new(held).file_stem().and_then(|s| s.to_str()).unwrap_or(held);
        print!("{name:<20} trained {secs:>5.0} s, {:>5} SVs |", model.n_support());
        let mut loaded = Vec::new();
        for j in 0..n {
            let truth = &recs[h].y[j];
            let est: Vec<f64> = rows.iter().map(|r| r.tau_ext[j]).collect();
            let m = wrenchflow_offline::eval::metrics::compute(truth, &est);
            let r = m.r.unwrap_or(f64::NAN);
            let mark = if carries_load(truth) {
                loaded.push(r);
                "*"
            } else {
                " "
            };
            print!(" j{}{mark} R {r:>6.3} RMSE {:>6.3} |", j + 1, m.rmse);
        }
        let mean_r = if loaded.is_empty() { f64::NAN } else { loaded.iter().sum::<f64>() / loaded.len() as f64 };
        println!(" mean R over loaded joints {mean_r:.3} ({} joints)", loaded.len());
        if !loaded.is_empty() {
            all_r.push(mean_r);
        }
    }
    println!("mean of the per-file means: {:.3}", all_r.iter().sum::<f64>() / all_r.len().max(1) as f64);
    Ok(())
}
