//! The flags every model-using stage shares, and how any stage's flags become a command
//! line again (for a stage started as a child process) without restating them by hand.

use std::path::PathBuf;

use serde::{Deserialize, Serialize};

use super::StageError;
use crate::model::Robot;

/// `--robot R | --urdf PATH --tool-frame NAME`, `--params P` and the wire name `--name`.
#[derive(clap::Args, Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct RobotArgs {
    /// Robot model: a preset (`ur5`, `panda`) or a robot TOML.
    #[arg(long, value_name = "R")]
    pub robot: Option<String>,
    /// A URDF instead of (or, with --robot, overriding) the preset's URDF.
    #[arg(long, value_name = "PATH")]
    pub urdf: Option<PathBuf>,
    /// Tool frame of the URDF given with --urdf.
    #[arg(long, value_name = "NAME")]
    pub tool_frame: Option<String>,
    /// The robot's name on the wire (wf/{name}/...) [default: the model's own name].
    #[arg(long, value_name = "NAME")]
    pub name: Option<String>,
    /// Identified parameters (`wrenchflow identify -o P`) applied onto the robot: drive
    /// gains, friction, payload, inertial parameters.
    #[arg(long, value_name = "PATH")]
    pub params: Option<PathBuf>,
}

impl RobotArgs {
    pub fn preset(spec: &str) -> Self {
        RobotArgs { robot: Some(spec.to_string()), ..Default::default() }
    }

    /// The flags name a model (`--robot` or `--urdf`), not only a wire name.
    pub fn names_model(&self) -> bool {
        self.robot.is_some() || self.urdf.is_some()
    }

    /// Loads the robot the flags describe; errors name the file and the problem.
    pub fn load(&self) -> Result<Robot, StageError> {
        let e = |x: String| StageError::Robot(x);
        let mut robot = match (&self.robot, &self.urdf) {
            (Some(spec), None) => Robot::load(spec).map_err(|x| e(x.to_string()))?,
            (None, Some(urdf)) => {
                let tool = self.tool_frame.as_deref().ok_or_else(|| StageError::flag("--urdf", "needs --tool-frame NAME"))?;
                Robot::from_urdf(urdf, tool).map_err(|x| e(x.to_string()))?
            }
            (Some(spec), Some(urdf)) => {
                let mut robot = Robot::load(spec).map_err(|x| e(x.to_string()))?;
                let tool = self.tool_frame.clone().unwrap_or_else(|| robot.config.tool_frame.clone());
                // The preset's parameters on another URDF of the same joint count.
                robot.urdf_xml = std::fs::read_to_string(urdf).map_err(|x| e(format!("{}: {x}", urdf.display())))?;
                robot.config.tool_frame = tool;
                robot.rebuild_model().map_err(|x| e(x.to_string()))?;
                robot
            }
            (None, None) => return Err(StageError::NeedsRobot { stage: "this command" }),
        };
        // Last: the params' inertial parameters replace the rebuilt model's.
        if let Some(path) = &self.params {
            let params = crate::model::params::Params::load(path).map_err(|x| e(x.to_string()))?;
            crate::model::params::apply(&mut robot, &params).map_err(|x| e(format!("--params {}: {x}", path.display())))?;
        }
        Ok(robot)
    }

    /// The robot's name on the wire.
    pub fn wire_name(&self, robot: &Robot) -> String {
        self.name.clone().unwrap_or_else(|| robot.config.name.clone())
    }
}

/// The command line that parses back into `args`: every flag of `A`'s clap definition
/// whose value differs from `A::default()`, as `--long=value` (so a negative number is
/// never taken for a flag). Derived from the clap definition and the serde form of the
/// same struct, so no stage's flags are restated by hand; `stage_args_round_trip` checks
/// `parse(to_argv(a)) == a` for every stage. The serde form is TOML's, which keeps a NaN
/// or an infinity (JSON would turn it into null, and the flag would silently vanish): the
/// child refuses it as the in-process stage does.
pub fn to_argv<A: clap::Args + Serialize + Default>(args: &A) -> Result<Vec<String>, StageError> {
    let table = |a: &A| toml::Table::try_from(a).map_err(|e| StageError::invalid(format!("flags to a command line: {e}")));
    let (value, default) = (table(args)?, table(&A::default())?);
    let cmd = A::augment_args(clap::Command::new("args"));
    let scalar = |v: &toml::Value| match v {
        toml::Value::String(s) => s.clone(),
        // Rust's shortest form that parses back to the same bits (and `NaN`, `inf`).
        toml::Value::Float(f) => f.to_string(),
        other => other.to_string(),
    };
    let mut argv = Vec::new();
    for arg in cmd.get_arguments() {
        let id = arg.get_id().as_str();
        let (Some(long), Some(v)) = (arg.get_long(), value.get(id)) else { continue };
        if default.get(id) == Some(v) {
            continue;
        }
        match v {
            toml::Value::Boolean(true) if !arg.get_action().takes_values() => argv.push(format!("--{long}")),
            toml::Value::Boolean(false) if !arg.get_action().takes_values() => {}
            toml::Value::Array(items) => argv.extend(items.iter().map(|x| format!("--{long}={}", scalar(x)))),
            other => argv.push(format!("--{long}={}", scalar(other))),
        }
    }
    Ok(argv)
}
