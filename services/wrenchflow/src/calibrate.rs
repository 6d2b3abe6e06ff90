//! `wrenchflow calibrate`: the noise calibration of the Kalman filters (`ckf`, `akf`) from
//! free-motion recordings (paper 001 §3.2–3.4; the routine is
//! `wrenchflow_core::estimator::kalman_calibration`). Each recording goes through the same
//! dynamics stage `estimate` uses, so the filter is calibrated on exactly what it will see.

use std::path::{Path, PathBuf};

use wrenchflow_core::drive::DriveSource;
use wrenchflow_core::estimator::kalman_calibration::{calibrate_files, CalibrateOptions, CalibrationReport};
use wrenchflow_core::model::Robot;

use wrenchflow_core::stage::{DynamicsArgs, RateArgs};

use crate::estimate::open_replay;

/// Flags of `calibrate` beyond the robot and the inputs.
#[derive(clap::Args, Clone, Debug, PartialEq)]
pub struct CalibrateArgs {
    /// The first recording's rate [default: its median period].
    #[command(flatten)]
    pub rate: RateArgs,
    /// Target bandwidth of the wrench estimate, Hz, which sets the wrench random walk
    /// σ_f [default: min(0.04 × rate, 10 Hz)].
    #[arg(long)]
    pub bandwidth: Option<f64>,
    /// Longest moving-average period scanned for the AKF, s.
    #[arg(long, default_value_t = 0.5)]
    pub max_period: f64,
    /// AKF switching threshold δ, in RMS of the free-motion departure.
    #[arg(long, default_value_t = 4.0)]
    pub delta_sigma: f64,
}

/// Calibrates on `inputs` for `robot`.
pub fn calibrate(robot: &Robot, wire_name: &str, inputs: &[PathBuf], args: &CalibrateArgs) -> anyhow::Result<CalibrationReport> {
    let first = inputs.first().ok_or_else(|| anyhow::anyhow!("--input: at least one free-motion recording"))?;
    let rate = args.rate.nominal(&open_replay(robot, wire_name, first)?);
    let mut opts = CalibrateOptions::for_rate(rate);
    opts.bandwidth_hz = args.bandwidth;
    opts.max_period_s = args.max_period;
    opts.delta_sigma = args.delta_sigma;
    let dynamics = DynamicsArgs::default();
    let open = |p: &Path| -> Result<_, String> {
        let src = open_replay(robot, wire_name, p).map_err(|e| e.to_string())?;
        let r = 1.0 / src.period();
        if (r / rate - 1.0).abs() > 0.05 {
            return Err(format!("{}: recorded at {r:.1} Hz, the first input at {rate} Hz; calibrate one rate at a time", p.display()));
        }
        let stage = dynamics.model_stage(robot, rate).map_err(|e| e.to_string())?;
        Ok((stage, Box::new(src) as Box<dyn DriveSource>))
    };
    calibrate_files(inputs, open, &opts).map_err(|e| anyhow::anyhow!(e))
}
