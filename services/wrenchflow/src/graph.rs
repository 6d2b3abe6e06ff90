//! The graph as data: every stage instance with its own typed arguments — the same
//! structs its binary's clap parser fills (docs/design.md, principle 6). A graph file
//! (TOML, e.g. `graphs/demo.toml`) is this structure; `up`'s flags, `run` and `demo`
//! build the same structure. It runs either as child processes (each stage's flags
//! derived from its `Args` by `to_argv`, never written out by hand) or as threads of one
//! process sharing one Zenoh session (each stage built from the very same `Args`).

use std::path::{Path, PathBuf};
use std::process::{Child, Command, ExitStatus, Stdio};
use std::time::Duration;

use serde::{Deserialize, Serialize};
use wrenchflow_bus::{spawn_thread, CancellationToken, RobotArgs, Service, StageThread, ZenohArgs};
use wrenchflow_core::keys::{self, Keys};
use wrenchflow_core::stage::{
    to_argv, DynamicsStage, DynamicsStageArgs, EstimatorStage, EstimatorStageArgs, Stage, StageContext, StageError,
};
use wrenchflow_drive_bridge::{BridgeArgs, DriveBridge};
use wrenchflow_force_controller::{ForceController, ForceControllerArgs};
use wrenchflow_safety_monitor::{SafetyArgs, SafetyMonitorStage};
use wrenchflow_wrench_mapper::{MapperArgs, WrenchMapper};

/// One graph: the robot, the hub and every stage instance.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Graph {
    /// The robot every stage is built for: `robot`, `urdf`, `tool_frame`, `params`, `name`.
    #[serde(default)]
    pub robot: RobotArgs,
    /// Loopback TCP ports: the hub (the launcher's own session, which every stage
    /// connects to) and one listening port per stage after it.
    #[serde(default = "default_port")]
    pub base_port: u16,
    /// The source: `sim = "SCENARIO"`, `replay = "FILE"` or `rtde = "HOST"`, pacing, watchdog.
    pub drive_bridge: BridgeArgs,
    #[serde(default)]
    pub dynamics: DynamicsStageArgs,
    /// Estimator instances, each with its own `id` [default: one momentum observer].
    #[serde(default = "default_estimators", rename = "estimator")]
    pub estimators: Vec<EstimatorStageArgs>,
    /// `active`, `standby`, the fail-over deadlines, the wrench prior.
    #[serde(default)]
    pub wrench_mapper: MapperArgs,
    /// Always in the graph: the drive bridge holds by itself without its heartbeat.
    #[serde(default)]
    pub safety_monitor: SafetyArgs,
    /// Present: the force controller runs.
    #[serde(default)]
    pub force_controller: Option<ForceControllerArgs>,
    /// Present: the graph runs secure — mutual TLS with the certificates `wrenchflow certs
    /// init` wrote to this directory, the hub a router enforcing the access control, every
    /// stage a client of it with its own identity (docs/security.md).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub secure: Option<PathBuf>,
    /// Present: how `wrenchflow deploy compose` places the stages (ignored by `up`).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub deploy: Option<crate::deploy::DeploySpec>,
}

fn flags<A: clap::Args>() -> clap::Command {
    A::augment_args(clap::Command::new("flags"))
}

fn default_port() -> u16 {
    wrenchflow_bus::args::LOCAL_HUB_PORT
}

fn default_estimators() -> Vec<EstimatorStageArgs> {
    vec![EstimatorStageArgs::default()]
}

/// One stage instance of a graph with its arguments.
#[derive(Debug, Clone, PartialEq)]
pub enum StageSpec {
    DriveBridge(BridgeArgs),
    Dynamics(DynamicsStageArgs),
    Estimator(EstimatorStageArgs),
    WrenchMapper(MapperArgs),
    SafetyMonitor(SafetyArgs),
    ForceController(ForceControllerArgs),
}

impl StageSpec {
    /// The stage's binary (and `Stage::NAME`).
    pub fn binary(&self) -> &'static str {
        match self {
            StageSpec::DriveBridge(_) => DriveBridge::NAME,
            StageSpec::Dynamics(_) => DynamicsStage::NAME,
            StageSpec::Estimator(_) => EstimatorStage::NAME,
            StageSpec::WrenchMapper(_) => WrenchMapper::NAME,
            StageSpec::SafetyMonitor(_) => SafetyMonitorStage::NAME,
            StageSpec::ForceController(_) => ForceController::NAME,
        }
    }

    /// `binary/id`, how the launcher names the instance.
    pub fn name(&self) -> String {
        let id = match self {
            StageSpec::DriveBridge(a) => a.id.clone(),
            StageSpec::Dynamics(a) => a.id.clone(),
            StageSpec::Estimator(a) => a.id(),
            StageSpec::WrenchMapper(a) => a.id.clone(),
            StageSpec::SafetyMonitor(a) => a.id.clone(),
            StageSpec::ForceController(a) => a.id.clone(),
        };
        format!("{}/{id}", self.binary())
    }

    /// The stage's own flags, from its `Args`.
    pub fn argv(&self) -> Result<Vec<String>, StageError> {
        match self {
            StageSpec::DriveBridge(a) => to_argv(a),
            StageSpec::Dynamics(a) => to_argv(a),
            StageSpec::Estimator(a) => to_argv(a),
            StageSpec::WrenchMapper(a) => to_argv(a),
            StageSpec::SafetyMonitor(a) => to_argv(a),
            StageSpec::ForceController(a) => to_argv(a),
        }
    }

    /// Builds the stage from the same `Args` and runs it on its own thread.
    pub fn spawn_thread(&self, session: &zenoh::Session, ctx: &StageContext, shutdown: &CancellationToken) -> anyhow::Result<StageThread> {
        fn go<S: Service>(
            a: &S::Args,
            session: &zenoh::Session,
            ctx: &StageContext,
            sd: &CancellationToken,
        ) -> anyhow::Result<StageThread> {
            let stage = S::build(a, ctx).map_err(|e| anyhow::anyhow!("{}: {e}", S::NAME))?;
            spawn_thread(session, stage, ctx.clone(), sd)
        }
        match self {
            StageSpec::DriveBridge(a) => go::<DriveBridge>(a, session, ctx, shutdown),
            StageSpec::Dynamics(a) => go::<DynamicsStage>(a, session, ctx, shutdown),
            StageSpec::Estimator(a) => go::<EstimatorStage>(a, session, ctx, shutdown),
            StageSpec::WrenchMapper(a) => go::<WrenchMapper>(a, session, ctx, shutdown),
            StageSpec::SafetyMonitor(a) => go::<SafetyMonitorStage>(a, session, ctx, shutdown),
            StageSpec::ForceController(a) => go::<ForceController>(a, session, ctx, shutdown),
        }
    }
}

impl Graph {
    /// A graph with the given source and every other stage at its defaults.
    pub fn new(robot: RobotArgs, drive_bridge: BridgeArgs) -> Self {
        Graph {
            robot,
            base_port: default_port(),
            drive_bridge,
            dynamics: DynamicsStageArgs::default(),
            estimators: default_estimators(),
            wrench_mapper: MapperArgs::default(),
            safety_monitor: SafetyArgs::default(),
            force_controller: None,
            secure: None,
            deploy: None,
        }
    }

    /// Reads a graph file; errors name the file and the field.
    pub fn load(path: &Path) -> anyhow::Result<Self> {
        let text = std::fs::read_to_string(path).map_err(|e| anyhow::anyhow!("graph file {}: {e}", path.display()))?;
        Self::parse(&text).map_err(|e| anyhow::anyhow!("graph file {}: {e}", path.display()))
    }

    pub fn parse(text: &str) -> anyhow::Result<Self> {
        let table: toml::Table = toml::from_str(text).map_err(|e| anyhow::anyhow!("{}", e.message()))?;
        // Every key of a stage's section must be one of its flags (serde cannot refuse
        // unknown keys through the flattened flag structs).
        let sections: [(&str, clap::Command); 7] = [
            ("robot", flags::<RobotArgs>()),
            ("drive_bridge", flags::<BridgeArgs>()),
            ("dynamics", flags::<DynamicsStageArgs>()),
            ("estimator", flags::<EstimatorStageArgs>()),
            ("wrench_mapper", flags::<MapperArgs>()),
            ("safety_monitor", flags::<SafetyArgs>()),
            ("force_controller", flags::<ForceControllerArgs>()),
        ];
        for (section, cmd) in &sections {
            let tables: Vec<&toml::Table> = match table.get(*section) {
                Some(toml::Value::Table(t)) => vec![t],
                Some(toml::Value::Array(a)) => a.iter().filter_map(|v| v.as_table()).collect(),
                _ => Vec::new(),
            };
            for t in tables {
                for key in t.keys() {
                    if !cmd.get_arguments().any(|a| a.get_id().as_str() == key) {
                        let known: Vec<&str> = cmd.get_arguments().map(|a| a.get_id().as_str()).collect();
                        anyhow::bail!("[{section}]: unknown field `{key}` (known: {})", known.join(", "));
                    }
                }
            }
        }
        let g: Graph = table.try_into().map_err(|e: toml::de::Error| anyhow::anyhow!("{}", e.message()))?;
        g.check()?;
        Ok(g)
    }

    pub fn to_toml(&self) -> anyhow::Result<String> {
        toml::to_string(self).map_err(|e| anyhow::anyhow!("graph as TOML: {e}"))
    }

    /// What one graph must be: a source, unique estimator ids, an active one among them.
    pub fn check(&self) -> anyhow::Result<()> {
        let b = &self.drive_bridge;
        if [b.sim.is_some(), b.replay.is_some(), b.rtde.is_some()].iter().filter(|&&x| x).count() != 1 {
            anyhow::bail!("[drive_bridge]: give exactly one of sim = \"SCENARIO\", replay = \"FILE\" or rtde = \"HOST\"");
        }
        if self.estimators.is_empty() {
            anyhow::bail!("[[estimator]]: a graph needs at least one estimator");
        }
        let ids: Vec<String> = self.estimators.iter().map(|e| e.id()).collect();
        for (k, id) in ids.iter().enumerate() {
            keys::check_name(id).map_err(|e| anyhow::anyhow!("[[estimator]] id: {e}"))?;
            if ids[..k].contains(id) {
                anyhow::bail!("[[estimator]]: id {id:?} appears twice");
            }
        }
        let m = &self.wrench_mapper;
        for id in std::iter::once(&m.active).chain(&m.standby) {
            if !ids.contains(id) {
                anyhow::bail!("[wrench_mapper]: estimator {id:?} is not in the graph (estimators: {})", ids.join(", "));
            }
        }
        Ok(())
    }

    /// Sets the nominal rate of dynamics and of every estimator (one graph, one rate).
    pub fn set_rate(&mut self, rate: f64) {
        self.dynamics.rate = rate;
        for e in &mut self.estimators {
            e.rate = rate;
        }
    }

    pub fn hub_endpoint(&self) -> String {
        let proto = if self.secure.is_some() { "tls" } else { "tcp" };
        format!("{proto}/127.0.0.1:{}", self.base_port)
    }

    /// An identity's Zenoh config file of the secure graph.
    pub fn identity_config(&self, identity: &str) -> Option<String> {
        self.secure.as_ref().map(|d| d.join(format!("{identity}.json5")).display().to_string())
    }

    /// The launcher's own session: listens on the hub port; on a secure graph it is the
    /// router that authenticates every link and enforces the access control.
    pub fn hub_args(&self) -> ZenohArgs {
        match self.identity_config(wrenchflow_bus::secure::HUB) {
            None => ZenohArgs {
                cfg: vec![format!("qos/network:{}", wrenchflow_bus::HUB_EGRESS_DROP)],
                ..ZenohArgs::loopback(&[self.hub_endpoint()], &[])
            },
            Some(c) => ZenohArgs {
                zenoh_config: Some(c),
                mode: Some(wrenchflow_bus::args::Mode::Router),
                listen: vec![self.hub_endpoint()],
                no_multicast_scouting: true,
                ..Default::default()
            },
        }
    }

    /// The `k`-th stage's session: a loopback peer on its own port that connects to the
    /// hub; on a secure graph a client of the hub with the stage's identity (peers would
    /// gossip links to each other that bypass the hub's access control).
    pub fn stage_zenoh(&self, k: usize, stage: &str) -> ZenohArgs {
        match self.identity_config(stage) {
            None => ZenohArgs::loopback(&[format!("tcp/127.0.0.1:{}", self.base_port as usize + 1 + k)], &[self.hub_endpoint()]),
            Some(c) => ZenohArgs {
                zenoh_config: Some(c),
                mode: Some(wrenchflow_bus::args::Mode::Client),
                connect: vec![self.hub_endpoint()],
                no_multicast_scouting: true,
                ..Default::default()
            },
        }
    }

    /// The robot's name on the wire: `robot.name`, else the model's own.
    pub fn wire_name(&self) -> anyhow::Result<String> {
        Ok(StageContext::from_args(&self.robot)?.name)
    }

    /// Every stage in start order: the source last, so every subscriber is up before the
    /// first sample; the bridge waits for the others' tokens and for `extra_wait` (the
    /// launcher's own subscribers).
    pub fn stages(&self, extra_wait: &[String]) -> anyhow::Result<Vec<StageSpec>> {
        self.check()?;
        let keys = Keys::new(&self.wire_name()?);
        let mut v = vec![StageSpec::Dynamics(self.dynamics.clone())];
        v.extend(self.estimators.iter().cloned().map(StageSpec::Estimator));
        v.push(StageSpec::WrenchMapper(self.wrench_mapper.clone()));
        let mut monitor = self.safety_monitor.clone();
        if self.drive_bridge.fast && monitor.max_age_ms.is_none() {
            // As fast as the graph takes it, the queues fill by design: the samples' age
            // measures that, not a stage falling behind.
            monitor.max_age_ms = Some(0.0);
        }
        v.push(StageSpec::SafetyMonitor(monitor));
        if let Some(fc) = &self.force_controller {
            v.push(StageSpec::ForceController(fc.clone()));
        }
        let mut bridge = self.drive_bridge.clone();
        for s in &v {
            let id = match s {
                StageSpec::Estimator(e) => e.id(),
                // One instance each: any id will do.
                _ => "*".to_string(),
            };
            if !matches!(s, StageSpec::ForceController(_)) {
                bridge.wait_for.push(keys.alive(s.binary(), &id));
            }
        }
        bridge.wait_for.extend(extra_wait.iter().cloned());
        v.push(StageSpec::DriveBridge(bridge));
        Ok(v)
    }

    /// (instance name, binary, full argv) of every stage in start order, as the process
    /// graph starts them.
    pub fn command_lines(&self, extra_wait: &[String]) -> anyhow::Result<Vec<(String, String, Vec<String>)>> {
        let stages = self.stages(extra_wait)?;
        stages.iter().enumerate().map(|(k, s)| Ok((s.name(), s.binary().to_string(), self.argv(k, s)?))).collect()
    }

    /// The full command line of the `k`-th stage: Zenoh flags, robot flags, its own.
    pub fn argv(&self, k: usize, s: &StageSpec) -> Result<Vec<String>, StageError> {
        let mut v = self.stage_zenoh(k, s.binary()).to_cli()?;
        v.extend(to_argv(&self.robot)?);
        v.extend(s.argv()?);
        Ok(v)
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

/// How a running graph is doing.
#[derive(Debug, Clone, PartialEq)]
pub enum Health {
    Up,
    /// The drive bridge ended by itself (a finite source): whether it succeeded.
    SourceFinished {
        ok: bool,
        detail: String,
    },
    /// A stage other than the source ended.
    Crashed {
        stage: String,
        detail: String,
    },
}

enum Instances {
    Processes(Vec<(String, Child)>),
    Threads { shutdown: CancellationToken, ctx: Box<StageContext>, session: zenoh::Session, threads: Vec<(String, StageThread)> },
}

/// A started graph, as processes or as threads of this process; stopped on drop.
pub struct Running {
    graph: Graph,
    /// The graph's stages in start order; a stage's index is its port's offset.
    stages: Vec<StageSpec>,
    instances: Instances,
    source_done: bool,
    /// Ended instances not yet reported: (name, success, detail).
    ended: Vec<(String, bool, String)>,
}

impl Running {
    /// Starts `graph` (every stage; `skip` names binaries left out, to be started later
    /// with [`Self::start_stage`]). `session` is the launcher's hub session (the
    /// threads share it).
    pub fn start(graph: &Graph, session: &zenoh::Session, extra_wait: &[String], in_process: bool, skip: &[&str]) -> anyhow::Result<Self> {
        let instances = if in_process {
            let ctx = Box::new(StageContext::from_args(&graph.robot)?);
            Instances::Threads { shutdown: CancellationToken::new(), ctx, session: session.clone(), threads: Vec::new() }
        } else {
            Instances::Processes(Vec::new())
        };
        let stages = graph.stages(extra_wait)?;
        let mut r = Running { graph: graph.clone(), stages: stages.clone(), instances, source_done: false, ended: Vec::new() };
        for (k, s) in stages.iter().enumerate() {
            if !skip.contains(&s.binary()) {
                r.start_one(k, s)?;
            }
        }
        Ok(r)
    }

    /// Starts one more stage of the graph, with its own arguments `s` (its place in the
    /// graph gives its port).
    pub fn start_stage(&mut self, s: &StageSpec) -> anyhow::Result<()> {
        let Some(k) = self.stages.iter().position(|x| x.binary() == s.binary()) else {
            anyhow::bail!("{} is not a stage of this graph", s.name());
        };
        self.start_one(k, s)
    }

    fn start_one(&mut self, k: usize, s: &StageSpec) -> anyhow::Result<()> {
        match &mut self.instances {
            Instances::Processes(children) => {
                let path = bin_dir().join(s.binary());
                if !path.exists() {
                    anyhow::bail!("stage binary {} not found (build the workspace: cargo build --release)", path.display());
                }
                let args = self.graph.argv(k, s)?;
                tracing::debug!("starting {} {}", s.binary(), args.join(" "));
                let mut cmd = Command::new(&path);
                cmd.args(&args).stdin(Stdio::null());
                end_with_the_launcher(&mut cmd);
                let child = cmd.spawn().map_err(|e| anyhow::anyhow!("starting {}: {e}", path.display()))?;
                let at = if matches!(s, StageSpec::DriveBridge(_)) { children.len() } else { source_index(children) };
                children.insert(at, (s.name(), child));
            }
            Instances::Threads { shutdown, ctx, session, threads } => {
                let t = s.spawn_thread(session, ctx, shutdown)?;
                let at = if matches!(s, StageSpec::DriveBridge(_)) { threads.len() } else { source_index(threads) };
                threads.insert(at, (s.name(), t));
            }
        }
        Ok(())
    }

    /// The shell command that starts stage instance `name` again with its graph
    /// arguments, so that it rejoins the running graph.
    pub fn command_line(&self, name: &str) -> Option<String> {
        let (k, s) = self.stages.iter().enumerate().find(|(_, s)| s.name() == name)?;
        let argv = self.graph.argv(k, s).ok()?;
        let quote = |a: &str| {
            if !a.is_empty() && a.chars().all(|c| c.is_ascii_alphanumeric() || "-_./:=,@%+".contains(c)) {
                a.to_string()
            } else {
                format!("'{}'", a.replace('\'', r"'\''"))
            }
        };
        let path = bin_dir().join(s.binary());
        Some(std::iter::once(quote(&path.display().to_string())).chain(argv.iter().map(|a| quote(a))).collect::<Vec<_>>().join(" "))
    }

    /// (instance, pid) of every process; empty for an in-process graph.
    pub fn pids(&self) -> Vec<(String, u32)> {
        match &self.instances {
            Instances::Processes(c) => c.iter().map(|(n, c)| (n.clone(), c.id())).collect(),
            Instances::Threads { .. } => Vec::new(),
        }
    }

    pub fn len(&self) -> usize {
        match &self.instances {
            Instances::Processes(c) => c.len(),
            Instances::Threads { threads, .. } => threads.len(),
        }
    }

    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }

    /// Checks every instance once: the one watcher of `run`, `up` and `demo`. The source
    /// finishing is reported once; after that the graph is `Up` while the rest runs.
    pub fn poll(&mut self) -> Health {
        let source = DriveBridge::NAME;
        let ended: Vec<(String, bool, String)> = match &mut self.instances {
            Instances::Processes(children) => {
                // An ended process is reaped and reported once; the rest keep running.
                let mut ended = Vec::new();
                while let Some(k) = children.iter_mut().position(|(_, c)| c.try_wait().ok().flatten().is_some()) {
                    let (name, mut c) = children.remove(k);
                    let s: Option<ExitStatus> = c.try_wait().ok().flatten();
                    ended.push((name, s.is_some_and(|s| s.success()), s.map(|s| s.to_string()).unwrap_or_default()));
                }
                ended
            }
            Instances::Threads { threads, .. } => {
                // A finished thread is joined for its result (and so reported once).
                let mut ended = Vec::new();
                while let Some(k) = threads.iter().position(|(_, t)| t.is_finished()) {
                    let (name, t) = threads.remove(k);
                    let (ok, detail) = match t.join() {
                        Ok(Ok(())) => (true, "ended".to_string()),
                        Ok(Err(e)) => (false, format!("{e:#}")),
                        Err(_) => (false, "panicked".to_string()),
                    };
                    ended.push((name, ok, detail));
                }
                ended
            }
        };
        // Several may end between two polls: each is reported by a poll of its own.
        self.ended.extend(ended);
        if let Some(k) = self.ended.iter().position(|(n, _, _)| !n.starts_with(source)) {
            let (stage, _, detail) = self.ended.remove(k);
            return Health::Crashed { stage, detail };
        }
        match self.ended.iter().position(|(n, _, _)| n.starts_with(source)) {
            Some(k) => {
                let (_, ok, detail) = self.ended.remove(k);
                if self.source_done {
                    return Health::Up;
                }
                self.source_done = true;
                Health::SourceFinished { ok, detail }
            }
            None => Health::Up,
        }
    }

    /// Stops every stage: for processes SIGTERM, a little wait, then SIGKILL, one at a
    /// time from the source down the graph — the bridge ends its stream (the monitor
    /// latches an orderly stop), then each consumer goes before what feeds it, so no stage
    /// sees another leave as a fault. The shared cancellation for threads.
    pub fn shutdown(&mut self) {
        match &mut self.instances {
            Instances::Processes(children) => {
                let order = self.stages.iter().rev().map(|s| s.name()).collect::<Vec<_>>();
                children.sort_by_key(|(n, _)| order.iter().position(|o| o == n).unwrap_or(order.len()));
                for (_, c) in children.iter_mut() {
                    if let Ok(None) = c.try_wait() {
                        let _ = Command::new("kill").args(["-TERM", &c.id().to_string()]).stderr(Stdio::null()).status();
                    }
                    let deadline = std::time::Instant::now() + Duration::from_millis(1500);
                    while std::time::Instant::now() < deadline {
                        if let Ok(Some(_)) = c.try_wait() {
                            break;
                        }
                        std::thread::sleep(Duration::from_millis(10));
                    }
                    let _ = c.kill();
                    let _ = c.wait();
                }
            }
            Instances::Threads { shutdown, .. } => shutdown.cancel(),
        }
    }
}

/// A stage started by the launcher gets SIGTERM when the launcher dies, however it dies:
/// an orphan would go on publishing, and rejoin (or, unique, block) the next graph on the
/// same ports. SIGTERM, so the drive bridge still ends its stream in order.
#[cfg(target_os = "linux")]
fn end_with_the_launcher(cmd: &mut Command) {
    use std::os::unix::process::CommandExt;
    // SAFETY: the closure runs in the forked child before exec and only makes two
    // async-signal-safe calls (prctl, getppid).
    unsafe {
        cmd.pre_exec(|| {
            if libc::prctl(libc::PR_SET_PDEATHSIG, libc::SIGTERM) != 0 {
                return Err(std::io::Error::last_os_error());
            }
            // The launcher may have died between fork and prctl.
            if libc::getppid() == 1 {
                return Err(std::io::Error::other("the launcher exited while starting the stage"));
            }
            Ok(())
        });
    }
}

#[cfg(not(target_os = "linux"))]
fn end_with_the_launcher(_: &mut Command) {}

/// The drive bridge stays last (it is the source the watcher tells apart).
fn source_index<T>(v: &[(String, T)]) -> usize {
    v.iter().position(|(n, _)| n.starts_with(DriveBridge::NAME)).unwrap_or(v.len())
}

impl Drop for Running {
    fn drop(&mut self) {
        self.shutdown();
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use clap::{Args, FromArgMatches};

    fn parse<A: Args + FromArgMatches>(argv: &[String]) -> A {
        let cmd = A::augment_args(clap::Command::new("t"));
        let m = cmd.try_get_matches_from(std::iter::once("t".to_string()).chain(argv.iter().cloned())).unwrap();
        A::from_arg_matches(&m).unwrap()
    }

    /// Every stage's flags survive `to_argv` → clap, so the process graph runs exactly
    /// the configuration the in-process graph builds from the structs.
    #[test]
    fn stage_args_round_trip_through_their_command_lines() {
        let mut g = Graph::parse(include_str!("../../../graphs/demo.toml")).unwrap();
        g.estimators.push(EstimatorStageArgs {
            estimator: wrenchflow_core::stage::EstimatorArgs {
                estimator: "direct".into(),
                gain: vec![60.0, 1.0 / 3.0],
                cutoff: Some(7.5),
                stiction_band: 0.1,
                ..Default::default()
            },
            rate: 500.0,
            id: Some("d-1".into()),
        });
        g.wrench_mapper.standby = vec!["momentum".into(), "d-1".into()];
        g.wrench_mapper.wrench_prior = Some("off".into());
        if let Some(fc) = g.force_controller.as_mut() {
            fc.setpoint = vec![-5.0];
            fc.no_safety = true;
        }
        g.robot.params = Some(concat!(env!("CARGO_MANIFEST_DIR"), "/../core/robots/ur5_ntnu_params.toml").into());
        for s in g.stages(&["wf/x/alive/test/*".into()]).unwrap() {
            let argv = s.argv().unwrap();
            let back = match &s {
                StageSpec::DriveBridge(_) => StageSpec::DriveBridge(parse(&argv)),
                StageSpec::Dynamics(_) => StageSpec::Dynamics(parse(&argv)),
                StageSpec::Estimator(_) => StageSpec::Estimator(parse(&argv)),
                StageSpec::WrenchMapper(_) => StageSpec::WrenchMapper(parse(&argv)),
                StageSpec::SafetyMonitor(_) => StageSpec::SafetyMonitor(parse(&argv)),
                StageSpec::ForceController(_) => StageSpec::ForceController(parse(&argv)),
            };
            assert_eq!(back, s, "{argv:?}");
        }
        assert_eq!(parse::<RobotArgs>(&to_argv(&g.robot).unwrap()), g.robot);
        let z = g.stage_zenoh(3, "estimator");
        assert_eq!(parse::<ZenohArgs>(&z.to_cli().unwrap()), z);
        // And the file form.
        assert_eq!(Graph::parse(&g.to_toml().unwrap()).unwrap(), g);
    }

    #[test]
    fn a_fast_source_turns_the_monitors_age_rule_off_unless_it_is_set() {
        let monitor = |g: &Graph| {
            let stages = g.stages(&[]).unwrap();
            stages.into_iter().find_map(|s| if let StageSpec::SafetyMonitor(m) = s { Some(m) } else { None }).unwrap()
        };
        let mut g = Graph::parse("[robot]\nrobot = \"ur5\"\n[drive_bridge]\nsim = \"demo\"\n").unwrap();
        assert_eq!(monitor(&g).max_age_ms, None, "paced: the monitor's default (its deadline)");
        g.drive_bridge.fast = true;
        assert_eq!(monitor(&g).max_age_ms, Some(0.0));
        g.safety_monitor.max_age_ms = Some(500.0);
        assert_eq!(monitor(&g).max_age_ms, Some(500.0), "set in the graph: kept");
    }

    #[test]
    fn bad_graphs_are_refused_with_the_field_named() {
        let base = "[drive_bridge]\nsim = \"demo\"\n";
        assert!(Graph::parse(base).is_ok());
        for (text, want) in [
            ("[drive_bridge]\n", "exactly one of sim"),
            (&format!("{base}[[estimator]]\nid = \"a\"\n[[estimator]]\nid = \"a\"\n"), "appears twice"),
            (&format!("{base}[wrench_mapper]\nactive = \"nope\"\n"), "not in the graph"),
            (&format!("{base}[dynamics]\nrat = 3\n"), "unknown field"),
            (&format!("{base}[[estimator]]\nid = \"a/b\"\n"), "without '/'"),
        ] {
            let e = Graph::parse(text).unwrap_err().to_string();
            assert!(e.contains(want), "{text:?}: {e}");
        }
    }
}
