//! `wrenchflow compare`: every estimator of the registry on the same recordings, one
//! table. Each pair runs exactly `wrenchflow estimate`'s data path (same flags, same
//! defaults per rate) with the estimator's steps timed, and is scored by eval's code
//! (`wrenchflow_offline::eval::compare`).

use std::path::{Path, PathBuf};

use wrenchflow_bus::RobotArgs;
use wrenchflow_offline::eval::compare::{self, CompareOptions, Comparison, EstimatorRun, TimedEstimator};
use wrenchflow_offline::pipeline::write_estimate_csv;

use crate::estimate::{estimate_with, PipelineArgs};

/// Flags of `compare` beyond the robot's.
#[derive(clap::Args, Clone, Debug)]
pub struct CompareArgs {
    /// Recordings (CSV with truth `fext_*`/`tau_ext_*`, or an F/T sensor `ft_*`).
    #[arg(long, num_args = 1.., required = true)]
    pub input: Vec<PathBuf>,
    /// Estimators to compare, comma-separated (any name of the registry).
    #[arg(long, value_delimiter = ',', default_value = "direct,momentum")]
    pub estimators: Vec<String>,
    /// Learned estimators (svr): the trained model file, for every estimator that uses one.
    #[arg(long)]
    pub model: Option<PathBuf>,
    /// Kalman filters (ckf, akf): the noise calibration, for every estimator that uses one.
    #[arg(long)]
    pub calibration: Option<PathBuf>,
    /// Each recording's rate [default: its median period], as in `estimate`.
    #[command(flatten)]
    pub rate: wrenchflow_core::stage::RateArgs,
    /// Directory for compare.json, compare.md, cost.json and the plots [default: ./compare].
    #[arg(short = 'o', long)]
    pub output: Option<PathBuf>,
    /// Also write each estimate CSV (`<recording stem>.<estimator>.csv`) into the output
    /// directory, for `wrenchflow eval`.
    #[arg(long)]
    pub write_estimates: bool,
    /// The recordings without truth or an F/T sensor have no contact (free motion): their
    /// reference wrench is zero, so every newton is error and every stop a false alarm.
    #[arg(long)]
    pub no_contact: bool,
}

/// Runs the comparison; the estimate CSVs are written on the way when asked.
pub fn compare(robot_args: &RobotArgs, args: &CompareArgs) -> anyhow::Result<Comparison> {
    let robot = robot_args.load()?;
    let wire = robot_args.wire_name(&robot);
    let mut names: Vec<String> = Vec::new();
    for e in &args.estimators {
        let e = e.trim();
        if e.is_empty() {
            anyhow::bail!("--estimators: empty name in {:?}", args.estimators.join(","));
        }
        if names.iter().any(|n| n == e) {
            anyhow::bail!("--estimators: {e} appears twice");
        }
        names.push(e.to_string());
    }
    let out_dir = output_dir(args);
    if args.write_estimates {
        std::fs::create_dir_all(&out_dir).map_err(|e| anyhow::anyhow!("{}: {e}", out_dir.display()))?;
    }
    let n = robot.model.nv;
    let run = |input: &Path, name: &str| -> Result<EstimatorRun, String> {
        let mut pipeline = PipelineArgs::algo(name);
        pipeline.rate = args.rate.clone();
        pipeline.estimator.model = args.model.clone();
        pipeline.estimator.calibration = args.calibration.clone();
        let mut log = None;
        let outcome = estimate_with(&robot, &wire, &pipeline, input, |est, len| {
            let (est, l) = TimedEstimator::wrap(est, len);
            log = Some(l);
            est
        })
        .map_err(|e| format!("{e:#}"))?;
        if args.write_estimates {
            let stem = input.file_stem().map(|s| s.to_string_lossy().into_owned()).unwrap_or_default();
            let path = out_dir.join(format!("{stem}.{name}.csv"));
            write_estimate_csv(&path, &outcome.rows, n).map_err(|e| format!("{}: {e}", path.display()))?;
        }
        let step_ns = log.and_then(|l| l.lock().ok().map(|mut l| std::mem::take(&mut l.ns))).unwrap_or_default();
        Ok(EstimatorRun { rows: outcome.rows, rejected: outcome.rejected, step_ns })
    };
    let mut opts = CompareOptions::default();
    opts.eval.no_contact = args.no_contact;
    compare::compare(&args.input, &names, &opts, run).map_err(|e| anyhow::anyhow!("{e}"))
}

pub fn output_dir(args: &CompareArgs) -> PathBuf {
    args.output.clone().unwrap_or_else(|| PathBuf::from("compare"))
}
