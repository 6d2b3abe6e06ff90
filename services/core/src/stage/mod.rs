//! The one shape every stage of the graph has. A stage names itself, is configured by
//! typed flags (`Args`: the same struct the binary's clap parser, the graph file and the
//! offline pipeline use) and is built from them once. A stage with one input stream and
//! one output stream is a [`Step`]: the bus crate's `serve` runs it on Zenoh (admission,
//! stamping, publishing, status) and `pipeline::Pipeline` chains the same `step`s in one
//! process, so the graph and `wrenchflow estimate` compute the same numbers by
//! construction. Nothing here touches Zenoh.

pub mod args;
pub mod dynamics;
pub mod estimator;

use std::fmt::Debug;

use serde::de::DeserializeOwned;
use serde::Serialize;

use crate::keys::Keys;
use crate::model::Robot;
use crate::msg::{Headed, MessageName};

pub use args::{to_argv, RobotArgs};
pub use dynamics::{DynamicsArgs, DynamicsStage, DynamicsStageArgs, FilterArgs, RateArgs};
pub use estimator::{EstimatorArgs, EstimatorStage, EstimatorStageArgs};

/// What a stage's flags are: parsed by clap, read from a graph file (serde, every field
/// defaulted), compared in tests, handed to another thread.
pub trait StageArgs:
    clap::Args + clap::FromArgMatches + Clone + Debug + Default + PartialEq + Serialize + DeserializeOwned + Send + Sync + 'static
{
}
impl<T> StageArgs for T where
    T: clap::Args + clap::FromArgMatches + Clone + Debug + Default + PartialEq + Serialize + DeserializeOwned + Send + Sync + 'static
{
}

/// A stage of the graph.
pub trait Stage: Sized + Send + 'static {
    /// The stage's name: its binary, `status/{NAME}/…`, `alive/{NAME}/…` (see `keys::stage`).
    const NAME: &'static str;
    /// One line for `--help`.
    const ABOUT: &'static str;
    type Args: StageArgs;
    /// One per robot: a second instance refuses to start while another one's liveliness
    /// token is alive (two sources, mappers, monitors or controllers for one arm would
    /// interleave their streams and orders, and nothing downstream could tell them apart).
    const UNIQUE: bool = false;

    /// Builds the stage from its flags; errors name the flag.
    fn build(args: &Self::Args, ctx: &StageContext) -> Result<Self, StageError>;
    /// Instance id (status, liveliness).
    fn instance(&self) -> &str;
    /// The status' detail line at start-up.
    fn detail(&self) -> String {
        String::new()
    }
}

/// One input message in, one output message out.
pub trait Step: Stage {
    type In: prost::Message + Default + Headed + MessageName;
    type Out: prost::Message + Headed;
    fn input_key(&self, keys: &Keys) -> String;
    fn output_key(&self, keys: &Keys) -> String;
    /// Steps one admitted input. A `Reject` leaves the stage as it was before.
    fn step(&mut self, input: Self::In) -> Result<Self::Out, Reject>;
}

/// The source's run as a stage last saw it (`Header::epoch`): a change — a looping
/// replay's wrap, a restarted source — tells a stateful stage to forget its state first.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct EpochWatch(Option<u32>);

impl EpochWatch {
    /// Whether `epoch` starts a new run (never for the first sample seen).
    pub fn changed(&mut self, epoch: u32) -> bool {
        let changed = self.0.is_some_and(|e| e != epoch);
        self.0 = Some(epoch);
        changed
    }
}

/// An input the stage refused: counted under `cause` in its status.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[error("{message}")]
pub struct Reject {
    pub cause: &'static str,
    pub message: String,
}

impl Reject {
    pub fn new(cause: &'static str, message: impl Into<String>) -> Self {
        Reject { cause, message: message.into() }
    }
}

/// Why a stage could not be built.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum StageError {
    #[error("{flag}: {message}")]
    Flag { flag: &'static str, message: String },
    #[error("{stage} needs a robot model: give --robot R (a preset or a robot TOML) or --urdf PATH --tool-frame NAME")]
    NeedsRobot { stage: &'static str },
    #[error("give --robot R (a preset or a robot TOML), --urdf PATH --tool-frame NAME, or --name NAME")]
    NoName,
    #[error("{0}")]
    Robot(String),
    #[error("{0}")]
    Invalid(String),
}

impl StageError {
    pub fn flag(flag: &'static str, message: impl std::fmt::Display) -> Self {
        StageError::Flag { flag, message: message.to_string() }
    }
    pub fn invalid(message: impl std::fmt::Display) -> Self {
        StageError::Invalid(message.to_string())
    }
}

/// What every stage is built against: the robot model (when the flags name one) and the
/// robot's name on the wire.
#[derive(Clone)]
pub struct StageContext {
    pub robot: Option<Robot>,
    /// `wf/{name}/…`
    pub name: String,
}

impl StageContext {
    /// Resolves `--robot / --urdf / --params / --name`: a model when one is named, and
    /// the wire name from `--name`, else the model's own name.
    pub fn from_args(args: &RobotArgs) -> Result<Self, StageError> {
        let robot = if args.names_model() { Some(args.load()?) } else { None };
        let name = match (&args.name, &robot) {
            (Some(n), _) => n.clone(),
            (None, Some(r)) => r.config.name.clone(),
            (None, None) => return Err(StageError::NoName),
        };
        crate::keys::check_name(&name).map_err(|e| StageError::flag("--name", e))?;
        Ok(StageContext { robot, name })
    }

    /// The model, for stages that cannot run without one.
    pub fn robot(&self, stage: &'static str) -> Result<&Robot, StageError> {
        self.robot.as_ref().ok_or(StageError::NeedsRobot { stage })
    }

    pub fn keys(&self) -> Keys {
        Keys::new(&self.name)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::msg::{Header, JointState};

    fn state(seq: u64, t: f64, epoch: u32) -> JointState {
        JointState {
            header: Some(Header::source("ur5", seq, 0, t).with_epoch(epoch)),
            q: vec![0.1, -1.5, 1.5, -1.6, -1.5, 0.0],
            qd: vec![0.0; 6],
            tau: vec![0.0; 6],
            ..Default::default()
        }
    }

    #[test]
    fn a_new_epoch_restarts_the_dynamics_time_base() {
        let ctx = StageContext::from_args(&RobotArgs::preset("ur5")).unwrap();
        let mut st = DynamicsStage::build(&DynamicsStageArgs::default(), &ctx).unwrap();
        for k in 0..5 {
            st.step(state(k + 1, 9.995 + 0.001 * k as f64, 0)).unwrap();
        }
        // Same run, time back: refused. The next run starts at t = 0: taken.
        assert_eq!(st.step(state(6, 0.0, 0)).unwrap_err().cause, "time");
        st.step(state(6, 0.0, 1)).unwrap();
        st.step(state(7, 0.001, 1)).unwrap();
    }

    #[test]
    fn the_first_epoch_seen_is_not_a_change() {
        let mut w = EpochWatch::default();
        assert!(!w.changed(3));
        assert!(!w.changed(3));
        assert!(w.changed(4));
        assert!(!w.changed(4));
    }
}
