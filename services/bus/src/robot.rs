//! The `--robot R | --urdf PATH --tool-frame NAME` flags every model-using command takes.

use std::path::PathBuf;

use wrenchflow_core::model::Robot;

#[derive(clap::Args, Clone, Debug, Default, PartialEq)]
pub struct RobotArgs {
    /// Robot preset (`ur5`, `panda`) or path to a robot TOML.
    #[arg(long, value_name = "R")]
    pub robot: Option<String>,
    /// A URDF instead of (or, with --robot, overriding) the preset's URDF.
    #[arg(long, value_name = "PATH")]
    pub urdf: Option<PathBuf>,
    /// Tool frame of the URDF given with --urdf.
    #[arg(long, value_name = "NAME")]
    pub tool_frame: Option<String>,
    /// Name used in key expressions (wf/{name}/...); default: the robot's own name.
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

    /// Loads the robot the flags describe; errors name the file and the problem.
    pub fn load(&self) -> anyhow::Result<Robot> {
        let robot = match (&self.robot, &self.urdf) {
            (Some(spec), None) => Robot::load(spec).map_err(|e| anyhow::anyhow!("{e}"))?,
            (None, Some(urdf)) => {
                let tool = self.tool_frame.as_deref().ok_or_else(|| anyhow::anyhow!("--urdf needs --tool-frame NAME"))?;
                Robot::from_urdf(urdf, tool).map_err(|e| anyhow::anyhow!("{e}"))?
            }
            (Some(spec), Some(urdf)) => {
                let mut robot = Robot::load(spec).map_err(|e| anyhow::anyhow!("{e}"))?;
                let tool = self.tool_frame.clone().unwrap_or_else(|| robot.config.tool_frame.clone());
                // The preset's parameters on another URDF of the same joint count.
                robot.urdf_xml = std::fs::read_to_string(urdf).map_err(|e| anyhow::anyhow!("{}: {e}", urdf.display()))?;
                robot.config.tool_frame = tool;
                robot.rebuild_model().map_err(|e| anyhow::anyhow!("{e}"))?;
                robot
            }
            (None, None) => anyhow::bail!("give --robot R (a preset or a robot TOML) or --urdf PATH --tool-frame NAME"),
        };
        let mut robot = robot;
        // Last: the params' inertial parameters replace the rebuilt model's.
        if let Some(path) = &self.params {
            let params = wrenchflow_core::identify::Params::load(path).map_err(|e| anyhow::anyhow!("{e}"))?;
            wrenchflow_core::identify::apply(&mut robot, &params).map_err(|e| anyhow::anyhow!("--params {}: {e}", path.display()))?;
        }
        Ok(robot)
    }

    /// The robot's name on the wire.
    pub fn wire_name(&self, robot: &Robot) -> String {
        self.name.clone().unwrap_or_else(|| robot.config.name.clone())
    }

    /// The flags as command-line arguments, to pass on to a child process.
    pub fn to_cli(&self) -> Vec<String> {
        let mut v = Vec::new();
        if let Some(r) = &self.robot {
            v.extend(["--robot".into(), r.clone()]);
        }
        if let Some(u) = &self.urdf {
            v.extend(["--urdf".into(), u.display().to_string()]);
        }
        if let Some(t) = &self.tool_frame {
            v.extend(["--tool-frame".into(), t.clone()]);
        }
        if let Some(n) = &self.name {
            v.extend(["--name".into(), n.clone()]);
        }
        if let Some(p) = &self.params {
            v.extend(["--params".into(), p.display().to_string()]);
        }
        v
    }
}
