//! The real UR5 bar of issue 3 on the F/T-sensor recording (`tests/fixtures/eval/
//! ur5_standstill_forcesensor_fx.csv`, byte-identical to shared/data/ur5-ntnu/
//! movement_no10_standstill_forcesensor_fx.csv, see that folder's PROVENANCE.md), through
//! the data path of `wrenchflow estimate --robot ur5 --params robots/ur5_ntnu_params.toml`:
//! replay → dynamics → momentum observer → stiction dead-zone → mapping → eval against the
//! sensor (|F|, both sides tared over the first 20 samples).
//!
//! The params were identified on the free-motion recordings only (not on this file); the
//! dead-zone's band is the identified Coulomb friction / √3 (`estimator::stiction`), a
//! choice derived from the friction model, not fitted here. The file is the one the band
//! was looked at on, so this is a regression check of the bar, not a held-out score.

use std::path::{Path, PathBuf};

use wrenchflow_offline::drive::{DriveSource, ReplayOptions, ReplaySource};
use wrenchflow_offline::dynamics::{ModelStageConfig, RigidBodyDynamics};
use wrenchflow_offline::estimator::{self, stiction, EstimatorParams, StictionDeadband};
use wrenchflow_offline::eval::{self, EvalOptions, Segment};
use wrenchflow_offline::identify::{apply, Params};
use wrenchflow_offline::mapping::{DampingConfig, WrenchPrior};
use wrenchflow_offline::model::Robot;
use wrenchflow_offline::pipeline::{write_estimate_csv, Pipeline};
use wrenchflow_offline::safety::CollisionRule;

const INPUT: &str = concat!(env!("CARGO_MANIFEST_DIR"), "/tests/fixtures/eval/ur5_standstill_forcesensor_fx.csv");
const PARAMS: &str = concat!(env!("CARGO_MANIFEST_DIR"), "/../core/robots/ur5_ntnu_params.toml");

/// |F| RMSE of (ours, UR's own) against the sensor at `fraction` of the Coulomb band.
fn score(fraction: f64) -> (f64, f64) {
    let (ours, vendor, _) = score_with(fraction, None);
    (ours, vendor)
}

/// As [`score`], mapped with the MAP prior (force, moment σ) when given; also our slope α.
fn score_with(fraction: f64, prior: Option<(f64, f64)>) -> (f64, f64, f64) {
    let mut robot = Robot::load("ur5").unwrap();
    apply(&mut robot, &Params::load(PARAMS).unwrap()).unwrap();
    let n = robot.model.nv;
    let opts = ReplayOptions::for_robot(&robot, "ur5");
    let mut source = ReplaySource::open(Path::new(INPUT), opts).unwrap();
    let rate = ((1.0 / source.period()) * 1000.0).round() / 1000.0;
    // What `estimate` builds: the robot's velocity timing, friction and σ at rest.
    let est = estimator::build("momentum", n, &EstimatorParams::for_robot(rate, &robot)).unwrap();
    let est = StictionDeadband::wrap_for(est, &robot, fraction).unwrap();
    let pipeline = Pipeline::new(
        "ur5",
        Box::new(RigidBodyDynamics::new(&robot)),
        ModelStageConfig::for_rate(rate),
        est,
        "momentum",
        DampingConfig::default(),
        CollisionRule::default(),
    )
    .unwrap();
    let prior = prior.map(|(f, m)| {
        let sigma: Vec<f64> = robot.config.joints.iter().map(|j| j.torque_sigma.expect("params carry residual_sigma")).collect();
        WrenchPrior::new(sigma, f, m).unwrap()
    });
    let mapped_by_prior = prior.is_some();
    let mut pipeline = pipeline.with_wrench_prior(prior).unwrap();
    let (rows, rejected) = pipeline.run(&mut source).unwrap();
    assert!(rejected.is_empty(), "{rejected:?}");
    let out =
        PathBuf::from(env!("CARGO_TARGET_TMPDIR")).join(format!("ur5-real-{}-{fraction}-{}.csv", std::process::id(), mapped_by_prior));
    write_estimate_csv(&out, &rows, n).unwrap();
    let report = eval::evaluate(Path::new(INPUT), &out, &EvalOptions::default()).unwrap();
    let _ = std::fs::remove_file(&out);
    let f = |source: &str| *report.table(source, Segment::All).and_then(|t| t.get("|F|")).unwrap();
    let (e, v) = (f("estimate"), f("vendor"));
    (e.rmse, v.rmse, e.slope.unwrap_or(f64::NAN))
}

#[test]
fn stiction_dead_zone_beats_the_vendor_on_the_ft_file() {
    let (ours, vendor) = score(stiction::DEFAULT_FRACTION);
    assert!((vendor - 8.02).abs() < 0.05, "UR's own |F| RMSE {vendor:.3} N (data README: 8.0)");
    assert!(ours <= 6.0, "|F| RMSE {ours:.3} N vs the bar 6 N");
    // Without it, the joints' stiction at rest dominates (≈ 11.6 N): the dead-zone is what
    // makes the difference, not something else in the path.
    let (off, _) = score(0.0);
    assert!(off > 9.0 && ours < off - 3.0, "without the dead-zone {off:.3} N, with it {ours:.3} N");
}

/// The MAP mapping (σ_F 30 N, σ_M 3 N·m, Σ_τ = the params' residual_sigma ⊕ the σ at rest,
/// max(F_c/√3, rest_sigma)) keeps the bar; it shrinks the wrench by what the joints'
/// uncertainty at rest hides (slope measured 0.86, 1.05 without it).
#[test]
fn map_mapping_keeps_the_bar_on_the_ft_file() {
    let (ours, _, alpha) = score_with(stiction::DEFAULT_FRACTION, Some((30.0, 3.0)));
    assert!(ours <= 6.0, "|F| RMSE {ours:.3} N vs the bar 6 N");
    assert!(alpha > 0.75 && alpha < 1.1, "slope {alpha:.3}");
}
