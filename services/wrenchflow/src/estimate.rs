//! `wrenchflow estimate`: the graph's data path in one process on a recording — the
//! dynamics and estimator stages' own `Step`s, built from the same flag structs their
//! binaries parse, so `estimate` and `run` give the same numbers.

use std::path::Path;

use wrenchflow_core::mapping::{wrench_prior_for, DampingConfig, WrenchPrior};
use wrenchflow_core::model::Robot;
use wrenchflow_core::safety::CollisionRule;
use wrenchflow_core::stage::{DynamicsArgs, DynamicsStage, EstimatorArgs, EstimatorStage, EstimatorStageArgs, RateArgs};
use wrenchflow_offline::drive::replay::{ReplayOptions, ReplaySource};
use wrenchflow_offline::pipeline::{write_estimate_csv, EstimateRow, Pipeline};

/// The data path's flags of `estimate` and `run`: the estimator's and the dynamics
/// stage's own flag structs, the rate and the wrench mapper's prior.
#[derive(clap::Args, Clone, Debug, Default, PartialEq)]
pub struct PipelineArgs {
    #[command(flatten)]
    pub estimator: EstimatorArgs,
    #[command(flatten)]
    pub dynamics: DynamicsArgs,
    #[command(flatten)]
    pub rate: RateArgs,
    /// Map τ_ext to the wrench by MAP / weighted least squares with this prior 1-σ of the
    /// force (N) and the moment (N·m), Σ_τ the per-joint residual σ that `identify` stored
    /// in `--params` (`residual_sigma`); `off`: the damped pseudo-inverse [default: 30,3
    /// when the robot carries those σ, else the damped pseudo-inverse].
    #[arg(long, value_name = "F,M|off")]
    pub wrench_prior: Option<String>,
}

impl PipelineArgs {
    /// The estimator algorithm `ALGO` with every other flag at its default.
    pub fn algo(algo: &str) -> Self {
        PipelineArgs { estimator: EstimatorArgs { estimator: algo.to_string(), ..Default::default() }, ..Default::default() }
    }
    /// The `--wrench-prior` of `robot`, if on.
    pub fn wrench_prior(&self, robot: &Robot) -> anyhow::Result<Option<WrenchPrior>> {
        wrench_prior_for(robot, self.wrench_prior.as_deref()).map_err(|e| anyhow::anyhow!(e))
    }
    /// The estimator stage's flags at `rate`, its id the algorithm's name.
    pub fn estimator_stage(&self, rate: f64) -> EstimatorStageArgs {
        EstimatorStageArgs { estimator: self.estimator.clone(), rate, id: Some(self.estimator.estimator.clone()) }
    }
}

/// Opens a recording for the robot, as the drive bridge would.
pub fn open_replay(robot: &Robot, wire_name: &str, path: &Path) -> anyhow::Result<ReplaySource> {
    ReplaySource::open(path, ReplayOptions::for_robot(robot, wire_name)).map_err(|e| anyhow::anyhow!("{e}"))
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
    let rate = args.rate.nominal(&source);
    let dynamics = DynamicsStage::new(args.dynamics.model_stage(robot, rate)?, "main");
    let est_args = args.estimator_stage(rate);
    let est = wrap(est_args.estimator.build_for(robot, rate)?, source.len());
    let prior = args.wrench_prior(robot)?;
    let mut pipeline = Pipeline::from_stages(
        wire_name,
        dynamics,
        EstimatorStage::new(est, &est_args.id()),
        DampingConfig::default(),
        CollisionRule::default(),
    )
    .and_then(|p| p.with_wrench_prior(prior))
    .map_err(|e| anyhow::anyhow!(e))?;
    let (rows, rejected) = pipeline.run(&mut source).map_err(|e| anyhow::anyhow!(e))?;
    Ok(EstimateOutcome { rows, rejected, n: robot.model.nv })
}

pub fn write(path: &Path, outcome: &EstimateOutcome) -> anyhow::Result<()> {
    write_estimate_csv(path, &outcome.rows, outcome.n).map_err(|e| anyhow::anyhow!("{}: {e}", path.display()))
}

#[cfg(test)]
mod tests {
    /// `PipelineArgs::default()` is what an empty command line gives: `estimate`'s defaults.
    #[test]
    fn pipeline_defaults_are_the_command_lines() {
        #[derive(clap::Parser)]
        struct Flags {
            #[command(flatten)]
            pipeline: super::PipelineArgs,
        }
        let d = super::PipelineArgs::default();
        assert_eq!(<Flags as clap::Parser>::parse_from(["wrenchflow"]).pipeline, d);
        assert_eq!(d.estimator.estimator, "momentum");
        assert!(d.estimator.gain.is_empty() && d.rate.rate.is_none() && d.wrench_prior.is_none());
        assert_eq!(d.estimator.stiction_band, wrenchflow_core::estimator::stiction::DEFAULT_FRACTION);
    }
}
