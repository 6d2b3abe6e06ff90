//! The drive bridge's own flags and how they build a source.

use std::path::PathBuf;
use std::time::Duration;

use wrenchflow_core::drive::DriveSource;
use wrenchflow_core::model::Robot;
use wrenchflow_offline::drive::replay::{ReplayOptions, ReplaySource};
use wrenchflow_offline::sim::{Scenario, Simulator};

use wrenchflow_rtde::drive::{UrDrive, UrDriveConfig};

use crate::{DriveBridgeConfig, Pacing};

#[derive(clap::Args, Clone, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct BridgeArgs {
    /// Replay a recording (CSV of ../shared/data/README.md, or a wrenchflow MCAP).
    #[arg(long, value_name = "FILE", conflicts_with_all = ["sim", "rtde"])]
    pub replay: Option<PathBuf>,
    /// Run the built-in simulator on a scenario (shipped name or TOML path).
    #[arg(long, value_name = "SCENARIO", conflicts_with = "rtde")]
    pub sim: Option<String>,
    /// A Universal Robots controller over RTDE (port 30004 unless given; docs/ur.md).
    #[arg(long, value_name = "HOST[:PORT]")]
    pub rtde: Option<String>,
    /// RTDE stream frequency [default: the controller's maximum, 125 Hz CB3, 500 Hz e-Series].
    #[arg(long, value_name = "HZ", requires = "rtde")]
    pub rtde_frequency: Option<f64>,
    /// An RTDE package later than this is a drive fault (hold), ms.
    #[arg(long, value_name = "MS", default_value_t = 50)]
    pub rtde_deadline_ms: u64,
    /// The controller's dashboard server [default: the RTDE host, port 29999].
    #[arg(long, value_name = "HOST[:PORT]", requires = "rtde")]
    pub rtde_dashboard: Option<String>,
    /// Pass position commands (the force controller's) to the arm; without it they are refused.
    #[arg(long)]
    pub allow_motion: bool,
    /// Replay speed factor (2 = twice as fast as recorded).
    #[arg(long, default_value_t = 1.0)]
    pub speed: f64,
    /// Publish as fast as subscribers take it (replay only; back-pressure, no drops).
    #[arg(long)]
    pub fast: bool,
    /// Start again at the end (sequence numbers keep counting).
    #[arg(long = "loop")]
    pub looping: bool,
    /// Hold position when the safety monitor is silent for this long, ms.
    #[arg(long, default_value_t = 100)]
    pub monitor_timeout_ms: u64,
    /// Run without the safety-monitor watchdog (no monitor in the graph).
    #[arg(long)]
    pub no_safety_watchdog: bool,
    /// Wait for these liveliness tokens before publishing (e.g. wf/ur5/alive/dynamics/*).
    #[arg(long, value_name = "KEYEXPR")]
    pub wait_for: Vec<String>,
    /// Give up waiting for --wait-for tokens after this long, ms.
    #[arg(long, default_value_t = 30000)]
    pub wait_timeout_ms: u64,
    /// Stop after this many seconds of source time (default: the source's own end).
    #[arg(long, value_name = "SECONDS")]
    pub duration: Option<f64>,
    /// Instance id (status, liveliness).
    #[arg(long, default_value = "main")]
    pub id: String,
}

impl Default for BridgeArgs {
    fn default() -> Self {
        BridgeArgs {
            replay: None,
            sim: None,
            rtde: None,
            rtde_frequency: None,
            rtde_deadline_ms: 50,
            rtde_dashboard: None,
            allow_motion: false,
            speed: 1.0,
            fast: false,
            looping: false,
            monitor_timeout_ms: 100,
            no_safety_watchdog: false,
            wait_for: Vec::new(),
            wait_timeout_ms: 30000,
            duration: None,
            id: "main".into(),
        }
    }
}

impl BridgeArgs {
    pub fn build(&self, robot: &Robot, wire_name: &str) -> anyhow::Result<(DriveBridgeConfig, Box<dyn DriveSource>)> {
        let source: Box<dyn DriveSource> = match (&self.replay, &self.sim) {
            _ if self.rtde.is_some() && (self.replay.is_some() || self.sim.is_some()) => {
                anyhow::bail!("--rtde excludes --replay and --sim")
            }
            (None, None) if self.rtde.is_some() => Box::new(self.ur_drive(robot)?),
            (Some(path), None) => {
                Box::new(ReplaySource::open(path, ReplayOptions::for_robot(robot, wire_name)).map_err(|e| anyhow::anyhow!("{e}"))?)
            }
            (None, Some(spec)) => {
                let mut scenario = Scenario::load(spec).map_err(|e| anyhow::anyhow!("{e}"))?;
                if self.duration.is_some() {
                    // --duration decides the length; the bridge stops the source itself.
                    scenario.duration_s = None;
                }
                Box::new(Simulator::new(robot, scenario).map_err(|e| anyhow::anyhow!("{e}"))?)
            }
            (None, None) => anyhow::bail!("give --replay FILE, --sim SCENARIO or --rtde HOST"),
            (Some(_), Some(_)) => anyhow::bail!("--replay and --sim exclude each other"),
        };
        if let Some(d) = self.duration {
            if !(d.is_finite() && d > 0.0) {
                anyhow::bail!("--duration must be a positive number of seconds, got {d}");
            }
        }
        if !(self.speed.is_finite() && self.speed > 0.0) {
            anyhow::bail!("--speed must be a positive number, got {}", self.speed);
        }
        if self.allow_motion && self.rtde.is_none() {
            anyhow::bail!("--allow-motion is for a real arm (--rtde); a replay cannot move and the simulator always follows commands");
        }
        let config = DriveBridgeConfig {
            robot: wire_name.to_string(),
            instance: self.id.clone(),
            pacing: if self.fast { Pacing::AsFastAsPossible } else { Pacing::Realtime { speed: self.speed } },
            looping: self.looping,
            monitor_timeout: if self.no_safety_watchdog { None } else { Some(Duration::from_millis(self.monitor_timeout_ms)) },
            wait_for: self.wait_for.clone(),
            duration: self.duration,
            wait_timeout: Duration::from_millis(self.wait_timeout_ms),
        };
        Ok((config, source))
    }

    /// The arm behind `--rtde`, with the robot file's drive gains and torque lag (the
    /// replay of its log uses the same, so both give the same samples).
    fn ur_drive(&self, robot: &Robot) -> anyhow::Result<UrDrive> {
        let host = self.rtde.as_deref().unwrap_or_default();
        let with_port = |addr: &str, port: u16| if addr.contains(':') { addr.to_string() } else { format!("{addr}:{port}") };
        let rtde = with_port(host, wrenchflow_rtde::RTDE_PORT);
        let dashboard = match &self.rtde_dashboard {
            Some(d) => with_port(d, wrenchflow_rtde::DASHBOARD_PORT),
            None => format!("{}:{}", rtde.rsplit_once(':').map_or(host, |(h, _)| h), wrenchflow_rtde::DASHBOARD_PORT),
        };
        if let Some(f) = self.rtde_frequency {
            if !(f.is_finite() && f > 0.0 && f <= 500.0) {
                anyhow::bail!("--rtde-frequency must be in (0, 500] Hz, got {f}");
            }
        }
        if self.rtde_deadline_ms == 0 {
            anyhow::bail!("--rtde-deadline-ms must be positive");
        }
        if robot.model.nv != 6 {
            anyhow::bail!("--rtde is a Universal Robots arm (6 joints); robot {} has {}", robot.config.name, robot.model.nv);
        }
        let cfg = UrDriveConfig {
            rtde,
            dashboard,
            frequency: self.rtde_frequency,
            deadline: Duration::from_millis(self.rtde_deadline_ms),
            drive_gains: robot.config.joints.iter().map(|j| j.drive_gain).collect(),
            torque_lag_s: robot.config.torque_lag_s,
            allow_motion: self.allow_motion,
        };
        UrDrive::connect(cfg).map_err(|e| anyhow::anyhow!("{e}"))
    }
}
