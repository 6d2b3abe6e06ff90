//! The drive bridge's own flags and how they build a source.

use std::path::PathBuf;
use std::time::Duration;

use wrenchflow_core::drive::DriveSource;
use wrenchflow_core::model::Robot;
use wrenchflow_offline::drive::replay::{ReplayOptions, ReplaySource};
use wrenchflow_offline::sim::{Scenario, Simulator};

use crate::{DriveBridgeConfig, Pacing};

#[derive(clap::Args, Clone, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct BridgeArgs {
    /// Replay a recording (CSV of ../shared/data/README.md, or a wrenchflow MCAP).
    #[arg(long, value_name = "FILE", conflicts_with = "sim")]
    pub replay: Option<PathBuf>,
    /// Run the built-in simulator on a scenario (shipped name or TOML path).
    #[arg(long, value_name = "SCENARIO")]
    pub sim: Option<String>,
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
            (None, None) => anyhow::bail!("give --replay FILE or --sim SCENARIO"),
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
}
