//! Starting the whole graph: as separate processes (the six binaries) or as tasks of one
//! process sharing one Zenoh session (`--in-process`). Both take the same `GraphSpec`;
//! only the process boundaries differ (../shared/DESIGN.md, principle 6).

use std::path::PathBuf;
use std::process::{Child, Command, Stdio};
use std::time::Duration;

use wrenchflow_bus::{CancellationToken, RobotArgs, ZenohArgs};

/// One estimator instance of the graph.
#[derive(Debug, Clone, PartialEq)]
pub struct EstimatorSpec {
    pub algo: String,
    pub id: String,
    /// Extra flags for the estimator (e.g. `--gain 30`).
    pub extra: Vec<String>,
}

impl EstimatorSpec {
    /// Parses `ALGO[:ID]`.
    pub fn parse(s: &str) -> anyhow::Result<Self> {
        let (algo, id) = match s.split_once(':') {
            Some((a, i)) => (a.to_string(), i.to_string()),
            None => (s.to_string(), s.to_string()),
        };
        if algo.is_empty() || id.is_empty() || id.contains('/') || id.contains('*') {
            anyhow::bail!("--estimator {s:?}: expected ALGO[:ID] with an id free of '/' and '*'");
        }
        Ok(EstimatorSpec { algo, id, extra: Vec::new() })
    }
}

/// Where the joint states come from.
#[derive(Debug, Clone, PartialEq)]
pub enum SourceSpec {
    Sim { scenario: String, duration: Option<f64> },
    Replay { path: PathBuf, speed: f64, fast: bool, looping: bool },
}

/// Everything that describes one graph.
#[derive(Debug, Clone)]
pub struct GraphSpec {
    pub robot: RobotArgs,
    /// Robot name in the key expressions.
    pub wire_name: String,
    pub source: SourceSpec,
    pub estimators: Vec<EstimatorSpec>,
    /// Id of the active estimator (default: the first).
    pub active: String,
    /// Nominal rate, Hz, for the filters of dynamics and estimators. It must be the
    /// source's: the simulator publishes at its scenario's period whatever this says.
    pub rate: f64,
    /// Extra flags per stage.
    pub dynamics_extra: Vec<String>,
    pub mapper_extra: Vec<String>,
    pub safety_extra: Vec<String>,
    pub force_controller: Option<Vec<String>>,
    /// Loopback ports: the hub (the launcher's own session) and one per child.
    pub base_port: u16,
    /// Safety monitor in the graph (the drive bridge's watchdog needs it).
    pub safety_monitor: bool,
}

impl GraphSpec {
    pub fn hub_endpoint(&self) -> String {
        format!("tcp/127.0.0.1:{}", self.base_port)
    }
    /// The launcher's own session: listens on the hub port.
    pub fn hub_args(&self) -> ZenohArgs {
        ZenohArgs::loopback(&[self.hub_endpoint()], &[])
    }
    fn child_zenoh(&self, k: u16) -> Vec<String> {
        ZenohArgs::loopback(&[format!("tcp/127.0.0.1:{}", self.base_port + k)], &[self.hub_endpoint()]).to_cli()
    }
}

/// Where the stage binaries are: `WRENCHFLOW_BIN_DIR`, else beside the running
/// executable (a test executable in `target/<profile>/deps` looks one level up).
pub fn bin_dir() -> PathBuf {
    if let Some(d) = std::env::var_os("WRENCHFLOW_BIN_DIR") {
        return PathBuf::from(d);
    }
    let dir = std::env::current_exe().ok().and_then(|p| p.parent().map(|d| d.to_path_buf())).unwrap_or_else(|| PathBuf::from("."));
    if dir.file_name().is_some_and(|n| n == "deps") {
        dir.parent().map(|d| d.to_path_buf()).unwrap_or(dir)
    } else {
        dir
    }
}

/// The graph as child processes; killed (SIGTERM, then SIGKILL) on drop.
pub struct ProcessGraph {
    pub children: Vec<(String, Child)>,
}

impl ProcessGraph {
    /// Command lines of every stage, in start order (source last, so every subscriber is
    /// up before the first sample; the bridge also waits for the dynamics token).
    pub fn command_lines(spec: &GraphSpec, extra_wait: &[String]) -> Vec<(String, Vec<String>)> {
        Self::stage_lines(spec, extra_wait)
            .into_iter()
            .map(|(bin, zenoh, mut args)| {
                let mut v = zenoh;
                v.append(&mut args);
                (bin, v)
            })
            .collect()
    }

    /// (binary, Zenoh flags, stage flags) of every stage, in start order.
    pub fn stage_lines(spec: &GraphSpec, extra_wait: &[String]) -> Vec<(String, Vec<String>, Vec<String>)> {
        let robot = spec.robot.to_cli();
        let name = ["--name".to_string(), spec.wire_name.clone()];
        let rate = spec.rate.to_string();
        let mut k = 1u16;
        let mut next = || {
            k += 1;
            k - 1
        };
        let mut lines = Vec::new();
        let with_name = |mut v: Vec<String>| {
            if !robot.iter().any(|a| a == "--name") {
                v.extend(name.iter().cloned());
            }
            v
        };
        let z = spec.child_zenoh(next());
        let mut a: Vec<String> = Vec::new();
        a.extend(robot.clone());
        a.extend(["--rate".into(), rate.clone()]);
        a.extend(spec.dynamics_extra.clone());
        lines.push(("dynamics".to_string(), z, with_name(a)));
        for e in &spec.estimators {
            let z = spec.child_zenoh(next());
            let mut a: Vec<String> = Vec::new();
            a.extend(robot.clone());
            a.extend(["--algo".into(), e.algo.clone(), "--id".into(), e.id.clone(), "--rate".into(), rate.clone()]);
            a.extend(e.extra.clone());
            lines.push(("estimator".to_string(), z, with_name(a)));
        }
        let z = spec.child_zenoh(next());
        let mut a: Vec<String> = Vec::new();
        a.extend(["--robot-name".into(), spec.wire_name.clone(), "--active".into(), spec.active.clone()]);
        a.extend(spec.mapper_extra.clone());
        lines.push(("wrench-mapper".to_string(), z, a));
        if spec.safety_monitor {
            let z = spec.child_zenoh(next());
            let mut a: Vec<String> = Vec::new();
            a.extend(robot.clone());
            a.extend(spec.safety_extra.clone());
            lines.push(("safety-monitor".to_string(), z, with_name(a)));
        }
        if let Some(extra) = &spec.force_controller {
            let z = spec.child_zenoh(next());
            let mut a: Vec<String> = Vec::new();
            a.extend(robot.clone());
            a.extend(extra.clone());
            lines.push(("force-controller".to_string(), z, with_name(a)));
        }
        let z = spec.child_zenoh(next());
        let mut a: Vec<String> = Vec::new();
        a.extend(robot.clone());
        match &spec.source {
            SourceSpec::Sim { scenario, duration } => {
                a.extend(["--sim".into(), scenario.clone()]);
                if let Some(d) = duration {
                    a.extend(["--duration".into(), d.to_string()]);
                }
            }
            SourceSpec::Replay { path, speed, fast, looping } => {
                a.extend(["--replay".into(), path.display().to_string(), "--speed".into(), speed.to_string()]);
                if *fast {
                    a.push("--fast".into());
                }
                if *looping {
                    a.push("--loop".into());
                }
            }
        }
        let w = &spec.wire_name;
        a.extend(["--wait-for".into(), format!("wf/{w}/alive/dynamics/*")]);
        for e in &spec.estimators {
            a.extend(["--wait-for".into(), format!("wf/{w}/alive/estimator/{}", e.id)]);
        }
        a.extend(["--wait-for".into(), format!("wf/{w}/alive/wrench-mapper/*")]);
        for k in extra_wait {
            a.extend(["--wait-for".into(), k.clone()]);
        }
        if spec.safety_monitor {
            a.extend(["--wait-for".into(), format!("wf/{w}/alive/safety-monitor/*")]);
        } else {
            a.push("--no-safety-watchdog".into());
        }
        lines.push(("drive-bridge".to_string(), z, with_name(a)));
        lines
    }

    pub fn spawn(spec: &GraphSpec) -> anyhow::Result<Self> {
        Self::spawn_with_extra_wait(spec, &[])
    }

    /// As `spawn`, the drive bridge also waiting for the given liveliness tokens (the
    /// launcher's own subscribers).
    pub fn spawn_with_extra_wait(spec: &GraphSpec, extra_wait: &[String]) -> anyhow::Result<Self> {
        let dir = bin_dir();
        let mut children = Vec::new();
        for (bin, args) in Self::command_lines(spec, extra_wait) {
            let path = dir.join(&bin);
            if !path.exists() {
                anyhow::bail!("stage binary {} not found (build the workspace: cargo build --release)", path.display());
            }
            tracing::debug!("starting {} {}", bin, args.join(" "));
            let child = Command::new(&path)
                .args(&args)
                .stdin(Stdio::null())
                .spawn()
                .map_err(|e| anyhow::anyhow!("starting {}: {e}", path.display()))?;
            children.push((bin, child));
        }
        Ok(ProcessGraph { children })
    }

    /// The drive bridge (the last child) exited by itself (end of a finite source).
    pub fn source_finished(&mut self) -> Option<std::process::ExitStatus> {
        self.children.last_mut().and_then(|(_, c)| c.try_wait().ok().flatten())
    }

    /// A child other than the source that died: (binary, status).
    pub fn crashed(&mut self) -> Option<(String, std::process::ExitStatus)> {
        let n = self.children.len();
        for (name, c) in self.children.iter_mut().take(n.saturating_sub(1)) {
            if let Ok(Some(s)) = c.try_wait() {
                return Some((name.clone(), s));
            }
        }
        None
    }

    pub fn pids(&self) -> Vec<(String, u32)> {
        self.children.iter().map(|(n, c)| (n.clone(), c.id())).collect()
    }

    /// SIGTERM everyone, wait a little, then SIGKILL what is left.
    pub fn shutdown(&mut self) {
        for (_, c) in &mut self.children {
            if let Ok(None) = c.try_wait() {
                let _ = Command::new("kill").args(["-TERM", &c.id().to_string()]).stderr(Stdio::null()).status();
            }
        }
        let deadline = std::time::Instant::now() + Duration::from_secs(3);
        for (_, c) in &mut self.children {
            while std::time::Instant::now() < deadline {
                if let Ok(Some(_)) = c.try_wait() {
                    break;
                }
                std::thread::sleep(Duration::from_millis(20));
            }
            let _ = c.kill();
            let _ = c.wait();
        }
    }
}

impl Drop for ProcessGraph {
    fn drop(&mut self) {
        self.shutdown();
    }
}

/// Cancels the in-process graph when dropped.
pub struct InProcessGraph {
    pub shutdown: CancellationToken,
    pub tasks: Vec<(String, StageHandle)>,
}

impl Drop for InProcessGraph {
    fn drop(&mut self) {
        self.shutdown.cancel();
    }
}

/// Each stage's flags exactly as its binary parses them (minus the Zenoh flags): the
/// in-process graph parses the same argument lists the process graph passes on, so both
/// run the same configuration.
mod stage_cli {
    use clap::Parser;
    use wrenchflow_bus::RobotArgs;

    #[derive(Parser, Debug)]
    pub struct DriveBridge {
        #[command(flatten)]
        pub robot: RobotArgs,
        #[command(flatten)]
        pub bridge: wrenchflow_drive_bridge::BridgeArgs,
    }
    #[derive(Parser, Debug)]
    pub struct Dynamics {
        #[command(flatten)]
        pub robot: RobotArgs,
        #[command(flatten)]
        pub dynamics: wrenchflow_dynamics::DynamicsArgs,
    }
    #[derive(Parser, Debug)]
    pub struct Estimator {
        #[command(flatten)]
        pub robot: RobotArgs,
        #[command(flatten)]
        pub estimator: wrenchflow_estimator::EstimatorArgs,
    }
    #[derive(Parser, Debug)]
    pub struct WrenchMapper {
        #[arg(long, default_value = "ur5")]
        pub robot_name: String,
        #[command(flatten)]
        pub mapper: wrenchflow_wrench_mapper::MapperArgs,
    }
    #[derive(Parser, Debug)]
    pub struct SafetyMonitor {
        #[command(flatten)]
        pub robot: RobotArgs,
        #[command(flatten)]
        pub safety: wrenchflow_safety_monitor::SafetyArgs,
    }
    #[derive(Parser, Debug)]
    pub struct ForceController {
        #[command(flatten)]
        pub robot: RobotArgs,
        #[command(flatten)]
        pub controller: wrenchflow_force_controller::ForceControllerArgs,
    }
}

fn parse<P: clap::Parser>(bin: &str, args: &[String]) -> anyhow::Result<P> {
    P::try_parse_from(std::iter::once(bin.to_string()).chain(args.iter().cloned())).map_err(|e| anyhow::anyhow!("{bin} flags: {e}"))
}

/// A stage of an in-process graph: its own thread, so it is stopped by `shutdown` and
/// watched by `is_finished`.
pub type StageHandle = std::thread::JoinHandle<anyhow::Result<()>>;

/// Runs a stage on its own thread with its own runtime. Zenoh delivers a local put by
/// calling the subscriber's handler in the publisher's thread, and a full FIFO blocks that
/// thread until the consumer drains it. With every stage a task of one shared runtime, a
/// consumer that had fallen behind (a loaded host) could so block every worker, and then
/// never run again: a deadlock, seen in `tests/graph_replay.rs`. One thread per stage keeps
/// the back-pressure what it is between processes — the publisher waits, the consumer runs.
fn on_own_thread<F>(bin: &str, stage: F) -> anyhow::Result<StageHandle>
where
    F: std::future::Future<Output = anyhow::Result<()>> + Send + 'static,
{
    // Multi-thread with one worker, not current-thread: Zenoh refuses the current-thread
    // scheduler for its blocking calls, and the stages' status reporters run beside them.
    let rt = tokio::runtime::Builder::new_multi_thread()
        .worker_threads(1)
        .thread_name(format!("{bin}-rt"))
        .enable_all()
        .build()
        .map_err(|e| anyhow::anyhow!("{bin}: starting its runtime: {e}"))?;
    std::thread::Builder::new()
        .name(bin.to_string())
        .spawn(move || rt.block_on(stage))
        .map_err(|e| anyhow::anyhow!("{bin}: starting its thread: {e}"))
}

/// Starts one stage on its own thread on a shared session, from its binary's flags.
pub fn spawn_stage(bin: &str, args: &[String], session: &zenoh::Session, shutdown: &CancellationToken) -> anyhow::Result<StageHandle> {
    let session = session.clone();
    let shutdown = shutdown.clone();
    match bin {
        "drive-bridge" => {
            let c: stage_cli::DriveBridge = parse(bin, args)?;
            let robot = c.robot.load()?;
            let (config, source) = c.bridge.build(&robot, &c.robot.wire_name(&robot))?;
            on_own_thread(bin, async move { wrenchflow_drive_bridge::run(session, config, source, shutdown).await.map(|_| ()) })
        }
        "dynamics" => {
            let c: stage_cli::Dynamics = parse(bin, args)?;
            let robot = c.robot.load()?;
            let (config, model) = c.dynamics.build(&robot, &c.robot.wire_name(&robot))?;
            on_own_thread(bin, wrenchflow_dynamics::run(session, config, model, shutdown))
        }
        "estimator" => {
            let c: stage_cli::Estimator = parse(bin, args)?;
            let robot = c.robot.load()?;
            let est = c.estimator.build_for(&robot)?;
            let config = wrenchflow_estimator::EstimatorConfig { robot: c.robot.wire_name(&robot), id: c.estimator.id() };
            on_own_thread(bin, wrenchflow_estimator::run(session, config, est, shutdown))
        }
        "wrench-mapper" => {
            let c: stage_cli::WrenchMapper = parse(bin, args)?;
            let config = c.mapper.config(&c.robot_name)?;
            on_own_thread(bin, wrenchflow_wrench_mapper::run(session, config, shutdown))
        }
        "safety-monitor" => {
            let c: stage_cli::SafetyMonitor = parse(bin, args)?;
            let config = c.safety.resolve(&c.robot)?;
            on_own_thread(bin, wrenchflow_safety_monitor::run(session, config, shutdown))
        }
        "force-controller" => {
            let c: stage_cli::ForceController = parse(bin, args)?;
            let robot = c.robot.load()?;
            let config = c.controller.build(&c.robot.wire_name(&robot))?;
            on_own_thread(bin, wrenchflow_force_controller::run(session, config, robot, shutdown))
        }
        other => anyhow::bail!("unknown stage {other}"),
    }
}

impl InProcessGraph {
    /// Every stage as a task of this process on one shared session (the hot path on one
    /// Pi), in the same order and with the same flags as `ProcessGraph`.
    pub fn spawn(spec: &GraphSpec, session: &zenoh::Session, extra_wait: &[String]) -> anyhow::Result<Self> {
        let shutdown = CancellationToken::new();
        let mut tasks = Vec::new();
        for (bin, _zenoh, args) in ProcessGraph::stage_lines(spec, extra_wait) {
            let handle = spawn_stage(&bin, &args, session, &shutdown)?;
            tasks.push((bin, handle));
        }
        Ok(InProcessGraph { shutdown, tasks })
    }

    /// The drive bridge (last task) finished.
    pub fn source_finished(&self) -> bool {
        self.tasks.last().is_some_and(|(_, t)| t.is_finished())
    }

    /// A stage other than the source that ended.
    pub fn crashed(&self) -> Option<String> {
        let n = self.tasks.len();
        self.tasks.iter().take(n.saturating_sub(1)).find(|(_, t)| t.is_finished()).map(|(b, _)| b.clone())
    }
}
