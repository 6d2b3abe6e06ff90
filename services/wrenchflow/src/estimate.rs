//! `wrenchflow estimate`: the graph's data path in one process on a recording, and the
//! flags it shares with `wrenchflow run` (which hands the same values to the services,
//! so both give the same numbers).

use std::path::{Path, PathBuf};

use wrenchflow_core::drive::replay::{ReplayOptions, ReplaySource};
use wrenchflow_core::drive::DriveSource;
use wrenchflow_core::mapping::{DampingConfig, WrenchPrior};
use wrenchflow_core::model::Robot;
use wrenchflow_core::pipeline::{write_estimate_csv, EstimateRow, Pipeline};
use wrenchflow_core::safety::CollisionRule;
use wrenchflow_dynamics::DynamicsArgs;
use wrenchflow_estimator::EstimatorArgs;

/// Estimator and filter flags of `estimate` and `run`.
#[derive(clap::Args, Clone, Debug, PartialEq)]
pub struct PipelineArgs {
    /// Estimator algorithm (direct, momentum, ...).
    #[arg(long, default_value = "momentum")]
    pub estimator: String,
    /// momentum: observer gain, 1/s (one value or one per joint, comma-separated).
    #[arg(long, value_delimiter = ',')]
    pub gain: Vec<f64>,
    /// direct: output low-pass cutoff, Hz.
    #[arg(long)]
    pub cutoff: Option<f64>,
    /// Nominal sample rate, Hz [default: from the recording's median period].
    #[arg(long)]
    pub rate: Option<f64>,
    /// Low-pass of the reported velocity, Hz [default: the dynamics stage's].
    #[arg(long)]
    pub qd_cutoff: Option<f64>,
    /// Low-pass of the finite-difference acceleration, Hz.
    #[arg(long)]
    pub qdd_cutoff: Option<f64>,
    /// Learned estimators (svr): the trained model file of `wrenchflow train`.
    #[arg(long)]
    pub model: Option<PathBuf>,
    /// Kalman filters (ckf, akf): the noise calibration of `wrenchflow calibrate`.
    #[arg(long)]
    pub calibration: Option<PathBuf>,
    /// Dynamics model: rnea, gbt or rnea+gbt [default: rnea].
    #[arg(long, value_name = "NAME")]
    pub dynamics: Option<String>,
    /// Trees of `--dynamics gbt | rnea+gbt` (`wrenchflow train gbt`, or XGBoost JSON).
    #[arg(long, value_name = "PATH")]
    pub gbt_model: Option<PathBuf>,
    /// Dead-zone at rest against static friction, as a fraction of each joint's Coulomb
    /// friction (0: off) [default: 1/√3, the friction's 1-σ if uniform over ±F_c].
    #[arg(long)]
    pub stiction_band: Option<f64>,
    /// Map τ_ext to the wrench by MAP / weighted least squares with this prior 1-σ of the
    /// force (N) and the moment (N·m), Σ_τ the per-joint residual σ that `identify` stored
    /// in `--params` (`residual_sigma`); `off`: the damped pseudo-inverse [default: 30,3
    /// when the robot carries those σ, else the damped pseudo-inverse].
    #[arg(long, value_name = "F,M|off")]
    pub wrench_prior: Option<String>,
}

/// The wrench prior a robot with identified torque σ (`residual_sigma` in its params) is
/// mapped with unless told otherwise: 30 N of force, 3 N·m of moment (tens of newtons at a
/// 0.1 m lever). Chosen, not fitted: on free-motion files any smaller prior scores better,
/// so those cannot tune it (README, real UR5).
pub const DEFAULT_WRENCH_PRIOR: [f64; 2] = [30.0, 3.0];

/// `--wrench-prior` for `robot`: `None` (the flag absent) is the default above when the
/// robot carries torque σ and the damped pseudo-inverse otherwise (a URDF's rigid body, a
/// preset); `off` is the pseudo-inverse; `F,M` needs the σ.
pub fn wrench_prior_for(robot: &Robot, spec: Option<&str>) -> anyhow::Result<Option<WrenchPrior>> {
    let sigma: Option<Vec<f64>> = robot.config.joints.iter().map(|j| j.torque_sigma).collect();
    let [force, moment] = match spec.map(str::trim) {
        None => match &sigma {
            Some(_) => DEFAULT_WRENCH_PRIOR,
            None => return Ok(None),
        },
        Some("off") => return Ok(None),
        Some(spec) => {
            let v: Vec<f64> = spec
                .split(',')
                .map(|x| x.trim().parse::<f64>().map_err(|e| anyhow::anyhow!("--wrench-prior `{spec}`: `{x}`: {e}")))
                .collect::<anyhow::Result<_>>()?;
            let [f, m] = v[..] else { anyhow::bail!("--wrench-prior `{spec}`: want F,M (force N, moment N·m) or off") };
            [f, m]
        }
    };
    let Some(sigma) = sigma else {
        anyhow::bail!("--wrench-prior: robot `{}` has no per-joint torque sigma (use --params from `wrenchflow identify`, which stores residual_sigma)", robot.source)
    };
    Ok(Some(WrenchPrior::new(sigma, force, moment).map_err(|e| anyhow::anyhow!("--wrench-prior: {e}"))?))
}

/// The wrench-mapper service's flags for `prior` (`{}` prints each f64 so it parses back
/// to the same bits: the graph maps exactly as `estimate` does).
pub fn mapper_flags(prior: Option<&WrenchPrior>) -> Vec<String> {
    let Some(p) = prior else { return Vec::new() };
    let sig: Vec<String> = p.tau_sigma.iter().map(|s| format!("{s}")).collect();
    vec!["--wrench-prior".into(), format!("{},{}", p.force_sigma, p.moment_sigma), "--tau-sigma".into(), sig.join(",")]
}

/// The command line's defaults (so code that builds the flags gets what a user would),
/// taken from the clap attributes themselves so the two cannot drift apart.
impl Default for PipelineArgs {
    fn default() -> Self {
        #[derive(clap::Parser)]
        struct Flags {
            #[command(flatten)]
            pipeline: PipelineArgs,
        }
        // No flag of PipelineArgs is required, so an empty command line always parses.
        <Flags as clap::Parser>::parse_from(["wrenchflow"]).pipeline
    }
}

impl PipelineArgs {
    /// The `--wrench-prior` of `robot`, if on.
    pub fn wrench_prior(&self, robot: &Robot) -> anyhow::Result<Option<WrenchPrior>> {
        wrench_prior_for(robot, self.wrench_prior.as_deref())
    }
    pub fn dynamics_args(&self, rate: f64) -> DynamicsArgs {
        let mut d = DynamicsArgs { rate, qd_cutoff: self.qd_cutoff, qdd_cutoff: self.qdd_cutoff, ..DynamicsArgs::default() };
        if let Some(m) = &self.dynamics {
            d.model = m.clone();
        }
        d.gbt_model = self.gbt_model.clone();
        d
    }
    pub fn estimator_args(&self, rate: f64) -> EstimatorArgs {
        EstimatorArgs {
            algo: self.estimator.clone(),
            id: Some(self.estimator.clone()),
            rate,
            gain: self.gain.clone(),
            cutoff: self.cutoff,
            model: self.model.clone(),
            calibration: self.calibration.clone(),
            stiction_band: self.stiction_band.unwrap_or(wrenchflow_core::estimator::stiction::DEFAULT_FRACTION),
        }
    }
    /// The same settings as service flags (for `run`).
    pub fn dynamics_cli(&self) -> Vec<String> {
        let mut v = Vec::new();
        if let Some(c) = self.qd_cutoff {
            v.extend(["--qd-cutoff".into(), c.to_string()]);
        }
        if let Some(c) = self.qdd_cutoff {
            v.extend(["--qdd-cutoff".into(), c.to_string()]);
        }
        if let Some(m) = &self.dynamics {
            v.extend(["--model".into(), m.clone()]);
        }
        if let Some(p) = &self.gbt_model {
            let p = std::path::absolute(p).unwrap_or_else(|_| p.clone());
            v.extend(["--gbt-model".into(), p.display().to_string()]);
        }
        v
    }
    pub fn estimator_cli(&self) -> Vec<String> {
        let mut v = Vec::new();
        if !self.gain.is_empty() {
            let g: Vec<String> = self.gain.iter().map(|g| g.to_string()).collect();
            v.extend(["--gain".into(), g.join(",")]);
        }
        if let Some(c) = self.cutoff {
            v.extend(["--cutoff".into(), c.to_string()]);
        }
        if let Some(b) = self.stiction_band {
            v.extend(["--stiction-band".into(), format!("{b:?}")]);
        }
        // Absolute, so a service started in another directory finds the same file.
        for (flag, path) in [("--model", &self.model), ("--calibration", &self.calibration)] {
            if let Some(p) = path {
                let p = std::path::absolute(p).unwrap_or_else(|_| p.clone());
                v.extend([flag.into(), p.display().to_string()]);
            }
        }
        v
    }
}

/// Opens a recording for the robot, as the drive bridge would.
pub fn open_replay(robot: &Robot, wire_name: &str, path: &Path) -> anyhow::Result<ReplaySource> {
    ReplaySource::open(path, ReplayOptions::for_robot(robot, wire_name)).map_err(|e| anyhow::anyhow!("{e}"))
}

/// The nominal rate of a source: the flag, or 1 / the median period.
pub fn nominal_rate(flag: Option<f64>, source: &dyn DriveSource) -> f64 {
    flag.unwrap_or_else(|| {
        // Rounded so the decimal form passed to services parses back to the same value.
        let r = 1.0 / source.period();
        (r * 1000.0).round() / 1000.0
    })
}

pub struct EstimateOutcome {
    pub rows: Vec<EstimateRow>,
    pub rejected: Vec<String>,
    pub n: usize,
}

/// Runs the in-process pipeline over a recording.
pub fn estimate(robot: &Robot, wire_name: &str, args: &PipelineArgs, input: &Path) -> anyhow::Result<EstimateOutcome> {
    estimate_with(robot, wire_name, args, input, |est, _| est)
}

/// As [`estimate`], the estimator passed through `wrap` (given the number of samples)
/// before it goes into the pipeline (`compare` times its steps).
pub fn estimate_with(
    robot: &Robot,
    wire_name: &str,
    args: &PipelineArgs,
    input: &Path,
    wrap: impl FnOnce(Box<dyn wrenchflow_core::estimator::Estimator>, usize) -> Box<dyn wrenchflow_core::estimator::Estimator>,
) -> anyhow::Result<EstimateOutcome> {
    let mut source = open_replay(robot, wire_name, input)?;
    let rate = nominal_rate(args.rate, &source);
    let dynamics = args.dynamics_args(rate);
    let (_, model) = dynamics.build(robot, wire_name)?;
    let est_args = args.estimator_args(rate);
    let prior = args.wrench_prior(robot)?;
    let est = wrap(est_args.build_for(robot)?, source.len());
    let mut pipeline =
        Pipeline::new(wire_name, model, dynamics.stage_config()?, est, &est_args.id(), DampingConfig::default(), CollisionRule::default())
            .and_then(|p| p.with_wrench_prior(prior))
            .map_err(|e| anyhow::anyhow!(e))?;
    let (rows, rejected) = pipeline.run(&mut source).map_err(|e| anyhow::anyhow!(e))?;
    Ok(EstimateOutcome { rows, rejected, n: robot.model.nv })
}

pub fn write(path: &PathBuf, outcome: &EstimateOutcome) -> anyhow::Result<()> {
    write_estimate_csv(path, &outcome.rows, outcome.n).map_err(|e| anyhow::anyhow!("{}: {e}", path.display()))
}

#[cfg(test)]
mod tests {
    /// `PipelineArgs::default()` is what an empty command line gives: `estimate`'s defaults.
    #[test]
    fn pipeline_defaults_are_the_command_lines() {
        let d = super::PipelineArgs::default();
        assert_eq!(d.estimator, "momentum");
        assert!(d.gain.is_empty() && d.rate.is_none() && d.stiction_band.is_none() && d.wrench_prior.is_none());
    }
}
