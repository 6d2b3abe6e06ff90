//! `wrenchflow up`: start a graph and keep it up until interrupted.

use std::path::PathBuf;
use std::time::Duration;

use wrenchflow_bus::{CancellationToken, RobotArgs};
use wrenchflow_core::stage::{EstimatorArgs, EstimatorStageArgs};
use wrenchflow_drive_bridge::BridgeArgs;
use wrenchflow_force_controller::ForceControllerArgs;

use crate::estimate::open_replay;
use crate::graph::{Graph, Health, Running};
use wrenchflow_core::stage::Stage as _;

/// `up`'s shorthand flags: they build the same `Graph` a graph file describes.
#[derive(clap::Args, Debug, Clone, Default)]
pub struct UpArgs {
    #[command(flatten)]
    pub robot: RobotArgs,
    /// Simulator scenario (shipped name or TOML path) [default: free_motion].
    #[arg(long, conflicts_with = "replay")]
    pub sim: Option<String>,
    /// Recording to replay.
    #[arg(long)]
    pub replay: Option<PathBuf>,
    /// Start the source again at its end (a replay or the simulator), in a loop.
    #[arg(long = "loop")]
    pub looping: bool,
    /// Estimator instances, ALGO[:ID] (repeatable) [default: momentum].
    #[arg(long = "estimator", value_name = "ALGO[:ID]")]
    pub estimators: Vec<String>,
    /// Id of the active estimator [default: the first].
    #[arg(long)]
    pub active: Option<String>,
    /// Fail-over order: estimator ids that may take over when the active one is lost or
    /// late (comma list or repeated).
    #[arg(long, value_name = "ID", value_delimiter = ',')]
    pub standby: Vec<String>,
    /// Nominal rate, Hz [default: the scenario's for sim (a different one is refused), the recording's for replay].
    #[arg(long)]
    pub rate: Option<f64>,
    /// Without the force controller.
    #[arg(long)]
    pub no_controller: bool,
    /// The hub's loopback TCP port, the stages' ports after it [default: 17447, or the
    /// graph file's base_port].
    #[arg(long)]
    pub port: Option<u16>,
    /// The wrench mapper's prior, F,M or off, as on `estimate` [default: 30,3 when the
    /// robot carries identified torque σ (--params), else the damped pseudo-inverse].
    #[arg(long, value_name = "F,M|off")]
    pub wrench_prior: Option<String>,
}

/// Parses `ALGO[:ID]`.
pub fn estimator_spec(s: &str) -> anyhow::Result<EstimatorStageArgs> {
    let (algo, id) = s.split_once(':').unwrap_or((s, s));
    if algo.is_empty() {
        anyhow::bail!("--estimator {s:?}: expected ALGO[:ID]");
    }
    wrenchflow_core::keys::check_name(id).map_err(|e| anyhow::anyhow!("--estimator {s:?}: the id {e}"))?;
    Ok(EstimatorStageArgs {
        estimator: EstimatorArgs { estimator: algo.to_string(), ..Default::default() },
        id: Some(id.to_string()),
        ..Default::default()
    })
}

impl UpArgs {
    /// The graph the flags describe.
    pub fn graph(&self) -> anyhow::Result<Graph> {
        let robot_args =
            if self.robot.names_model() { self.robot.clone() } else { RobotArgs { robot: Some("ur5".into()), ..self.robot.clone() } };
        let robot = robot_args.load()?;
        let wire = robot_args.wire_name(&robot);
        // The simulator publishes at its scenario's period, whatever the stages are told:
        // its rate is the graph's, and a --rate that disagrees is refused (the stages'
        // filters would be designed for the wrong rate).
        let (bridge, default_rate) = match (&self.sim, &self.replay) {
            (Some(_), Some(_)) => anyhow::bail!("--sim and --replay exclude each other"),
            (None, Some(p)) => {
                let src = open_replay(&robot, &wire, p)?;
                let r = wrenchflow_core::stage::RateArgs::default().nominal(&src);
                (BridgeArgs { replay: Some(p.clone()), looping: self.looping, ..Default::default() }, r)
            }
            (s, None) => {
                let s = s.clone().unwrap_or_else(|| "free_motion".into());
                let sc = wrenchflow_offline::sim::Scenario::load(&s).map_err(|e| anyhow::anyhow!("--sim {s}: {e}"))?;
                let r = 1.0 / sc.period_s;
                if let Some(given) = self.rate {
                    if (given - r).abs() > 1e-6 * r {
                        anyhow::bail!("--rate {given} disagrees with scenario {s}, which publishes every {} s ({r} Hz)", sc.period_s);
                    }
                }
                (BridgeArgs { sim: Some(s), looping: self.looping, ..Default::default() }, r)
            }
        };
        let mut g = Graph::new(robot_args, bridge);
        if let Some(p) = self.port {
            g.base_port = p;
        }
        let specs = if self.estimators.is_empty() { vec!["momentum".to_string()] } else { self.estimators.clone() };
        g.estimators = specs.iter().map(|e| estimator_spec(e)).collect::<anyhow::Result<_>>()?;
        g.set_rate(self.rate.unwrap_or(default_rate));
        g.wrench_mapper.active = self.active.clone().unwrap_or_else(|| g.estimators[0].id());
        g.wrench_mapper.standby = self.standby.clone();
        g.wrench_mapper.wrench_prior = self.wrench_prior.clone();
        if !self.no_controller {
            g.force_controller = Some(ForceControllerArgs::default());
        }
        g.check()?;
        Ok(g)
    }
}

pub async fn up(graph: &Graph, in_process: bool, shutdown: CancellationToken) -> anyhow::Result<()> {
    let session = wrenchflow_bus::open_session(&graph.hub_args()).await?;
    let w = graph.wire_name()?;
    let mut running = Running::start(graph, &session, &[], in_process, &[])?;
    if in_process {
        outln!("graph up in this process ({} stages on one Zenoh session)", running.len());
    } else {
        for (name, pid) in running.pids() {
            outln!("  {name:<24} pid {pid}");
        }
    }
    let hub = graph.hub_endpoint();
    // How a tool reaches the hub: the loopback endpoint, or on a secure graph an
    // identity's config file (which names the endpoint and the certificates).
    let (watch, reset) =
        match (graph.identity_config(wrenchflow_bus::secure::MONITOR), graph.identity_config(wrenchflow_bus::secure::OPERATOR)) {
            (Some(m), Some(o)) => (format!("-c {m} -e {hub}"), format!("-c {o} -e {hub}")),
            _ => (format!("-e {hub}"), format!("-e {hub}")),
        };
    let what = if graph.secure.is_some() { "Zenoh router, mutual TLS + access control" } else { "Zenoh peer" };
    outln!("watch it ({what} on {hub}):");
    outln!("  wrenchflow record {watch} --name {w} -o run.mcap       # everything, to MCAP (Foxglove opens it)");
    outln!("  keys: wf/{w}/wrench (active), wf/{w}/wrench/<id> (shadows), wf/{w}/safety/state,");
    outln!("        wf/{w}/status/<stage>/<instance> (also answers queries), wf/{w}/alive/**");
    outln!("  reset a protective stop: wrenchflow safety reset {reset} --name {w} --reason TEXT");
    outln!("Ctrl-C stops the graph.");
    loop {
        tokio::select! {
            _ = shutdown.cancelled() => break,
            _ = tokio::time::sleep(Duration::from_millis(200)) => {}
        }
        match running.poll() {
            // The graph stays up: the safety monitor holds the arm for a lost required
            // stage, a lost shadow is only one estimator fewer; what is left can be
            // inspected, and the stage rejoins when started again.
            Health::Crashed { stage, detail } => {
                tracing::error!("stage {stage} exited ({detail}); the graph stays up (a required stage's loss stops the arm)");
                if let Some(cmd) = running.command_line(&stage) {
                    outln!("stage {stage} exited ({detail}); to start it again, run:\n  {cmd}");
                }
            }
            Health::SourceFinished { ok: true, detail } => outln!("source finished ({detail}); the graph stays up until Ctrl-C"),
            Health::SourceFinished { ok: false, detail } => {
                let stage = format!("{}/{}", wrenchflow_drive_bridge::DriveBridge::NAME, graph.drive_bridge.id);
                tracing::error!("the drive bridge exited ({detail}); the graph stays up, the arm held");
                if let Some(cmd) = running.command_line(&stage) {
                    outln!("stage {stage} exited ({detail}); to start it again, run:\n  {cmd}");
                }
            }
            Health::Up => {}
        }
    }
    running.shutdown();
    Ok(())
}
