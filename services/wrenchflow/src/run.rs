//! `wrenchflow run`: the same estimate as `wrenchflow estimate`, but through the real
//! graph of separate processes over Zenoh (the `Graph` of these flags); the launcher
//! subscribes to the active wrench and writes the same CSV.

use std::path::Path;
use std::time::{Duration, Instant};

use prost::Message;
use wrenchflow_bus::RobotArgs;
use wrenchflow_core::model::Robot;
use wrenchflow_core::msg::Wrench;
use wrenchflow_core::safety::{CollisionDetector, CollisionRule};
use wrenchflow_drive_bridge::BridgeArgs;
use wrenchflow_force_controller::ForceControllerArgs;
use wrenchflow_offline::pipeline::EstimateRow;

use crate::estimate::{open_replay, EstimateOutcome, PipelineArgs};
use crate::graph::{Graph, Health, Running};

pub struct RunOptions {
    pub speed: f64,
    pub fast: bool,
    pub base_port: u16,
    /// Include the force controller (the sixth binary).
    pub force_controller: bool,
    pub timeout: Duration,
    /// All stages as tasks of this process on one session instead of processes.
    pub in_process: bool,
}

pub async fn run(
    robot_args: &RobotArgs,
    robot: &Robot,
    args: &PipelineArgs,
    input: &Path,
    opts: &RunOptions,
) -> anyhow::Result<EstimateOutcome> {
    let mut all = run_many(robot_args, robot, std::slice::from_ref(args), input, opts).await?;
    all.pop().ok_or_else(|| anyhow::anyhow!("no estimator ran"))
}

/// The graph `run` starts for these flags: the replay, one dynamics stage, one estimator
/// per `PipelineArgs` (the first active), the mapper with their wrench prior.
pub fn graph_for(robot_args: &RobotArgs, all_args: &[PipelineArgs], input: &Path, rate: f64, opts: &RunOptions) -> anyhow::Result<Graph> {
    let bridge = BridgeArgs { replay: Some(input.to_path_buf()), speed: opts.speed, fast: opts.fast, ..Default::default() };
    graph_with(robot_args, all_args, bridge, rate, opts)
}

/// As [`graph_for`] with any source: `bridge` is the drive bridge's flags.
pub fn graph_with(
    robot_args: &RobotArgs,
    all_args: &[PipelineArgs],
    bridge: BridgeArgs,
    rate: f64,
    opts: &RunOptions,
) -> anyhow::Result<Graph> {
    let Some(args) = all_args.first() else { anyhow::bail!("run: no estimator") };
    for (k, a) in all_args.iter().enumerate() {
        if a.rate != args.rate || a.dynamics != args.dynamics {
            anyhow::bail!(
                "run: estimator {} has other dynamics flags or rate than the first (one graph has one dynamics stage)",
                a.estimator.estimator
            );
        }
        if a.wrench_prior != args.wrench_prior {
            anyhow::bail!(
                "run: estimator {} has another --wrench-prior than the first (one graph has one wrench mapper)",
                a.estimator.estimator
            );
        }
        if all_args[..k].iter().any(|b| b.estimator.estimator == a.estimator.estimator) {
            anyhow::bail!("run: estimator {} appears twice", a.estimator.estimator);
        }
    }
    let mut g = Graph::new(robot_args.clone(), bridge);
    g.base_port = opts.base_port;
    g.dynamics.dynamics = args.dynamics.clone();
    g.estimators = all_args.iter().map(|a| a.estimator_stage(rate)).collect();
    g.set_rate(rate);
    g.wrench_mapper.active = args.estimator.estimator.clone();
    g.wrench_mapper.wrench_prior = args.wrench_prior.clone();
    if opts.force_controller {
        g.force_controller = Some(ForceControllerArgs::default());
    }
    g.check()?;
    Ok(g)
}

/// As [`run`] with several estimators side by side in one graph: the first is active
/// (on `wrench`), the others shadows (on `wrench/{id}`); one outcome per estimator, in
/// order. The dynamics flags and the rate are the first's (they must agree).
pub async fn run_many(
    robot_args: &RobotArgs,
    robot: &Robot,
    all_args: &[PipelineArgs],
    input: &Path,
    opts: &RunOptions,
) -> anyhow::Result<Vec<EstimateOutcome>> {
    let Some(args) = all_args.first() else { anyhow::bail!("run: no estimator") };
    let wire = robot_args.wire_name(robot);
    // Validate the file here first: a broken recording fails before any process starts.
    let source = open_replay(robot, &wire, input)?;
    let expected = source.len();
    let rate = args.rate.nominal(&source);
    drop(source);
    let graph = graph_for(robot_args, all_args, input, rate, opts)?;
    collect(robot, &graph, &args.estimator.estimator, Some(expected), opts).await
}

/// `run` on a live drive (`bridge` has `--rtde`, and `--duration` to end): the same graph
/// and output, until the bridge's source ends; the number of samples is the bridge's own
/// count (its `source/end`). The rate is `--rate`, else `--rtde-frequency`, else the
/// controller's maximum.
pub async fn run_live(
    robot_args: &RobotArgs,
    robot: &Robot,
    args: &PipelineArgs,
    bridge: BridgeArgs,
    opts: &RunOptions,
) -> anyhow::Result<EstimateOutcome> {
    let Some(host) = bridge.rtde.clone() else { anyhow::bail!("run: a live source needs --rtde HOST") };
    if bridge.duration.is_none() {
        anyhow::bail!("run --rtde: give --duration SECONDS (a live arm does not end by itself)");
    }
    let rate = match (args.rate.rate, bridge.rtde_frequency) {
        (Some(r), _) | (None, Some(r)) => r,
        (None, None) => {
            let addr = if host.contains(':') { host.clone() } else { format!("{host}:{}", wrenchflow_rtde::RTDE_PORT) };
            let v = wrenchflow_rtde::client::RtdeClient::controller_version(&addr, Duration::from_secs(2))
                .map_err(|e| anyhow::anyhow!("{e}"))?;
            v.max_frequency()
        }
    };
    let graph = graph_with(robot_args, std::slice::from_ref(args), bridge, rate, opts)?;
    let mut all = collect(robot, &graph, &args.estimator.estimator, None, opts).await?;
    all.pop().ok_or_else(|| anyhow::anyhow!("no estimator ran"))
}

/// Starts `graph` and collects every estimator's wrench until `expected` samples (None:
/// the count in the bridge's `source/end`) or the source has ended and the graph drained.
async fn collect(
    robot: &Robot,
    graph: &Graph,
    active: &str,
    mut expected: Option<usize>,
    opts: &RunOptions,
) -> anyhow::Result<Vec<EstimateOutcome>> {
    let wire = graph.robot.wire_name(robot);
    let session = wrenchflow_bus::open_session(&graph.hub_args()).await?;
    let keys = wrenchflow_core::keys::Keys::new(&wire);
    // `wrench/**` also matches `wrench` itself: the active and every shadow.
    let active_key = keys.wrench();
    let shadow_prefix = keys.wrench_shadow("");
    let sub = wrenchflow_bus::subscribe(&session, format!("{active_key}/**")).await?;
    let end_sub = wrenchflow_bus::subscribe(&session, keys.source_end()).await?;
    // The bridge waits for this token too, so the first sample is not missed here.
    let _token = session.liveliness().declare_token(keys.alive("collector", "run")).await.map_err(|e| anyhow::anyhow!("{e}"))?;
    let wait = [keys.alive("collector", "*")];
    let mut running = Running::start(graph, &session, &wait, opts.in_process, &[])?;

    struct Collected {
        id: String,
        detector: CollisionDetector,
        rows: Vec<EstimateRow>,
        rejected: Vec<String>,
    }
    let mut per: Vec<Collected> = graph
        .estimators
        .iter()
        .map(|e| Collected {
            id: e.id(),
            detector: CollisionDetector::new(CollisionRule::default()),
            rows: Vec::with_capacity(expected.unwrap_or(0)),
            rejected: Vec::new(),
        })
        .collect();
    let mut stray = Vec::new();
    let started = Instant::now();
    let mut source_done_at: Option<Instant> = None;
    loop {
        if let Ok(Some(s)) = end_sub.try_recv() {
            match wrenchflow_bus::decode::<wrenchflow_core::msg::SourceEnd>(s.key_expr().as_str(), &s.payload().to_bytes()) {
                Ok(end) if expected.is_none() => expected = Some(end.last_seq as usize),
                Ok(_) => {}
                Err(e) => tracing::warn!("{e}"),
            }
        }
        if let Some(n) = expected {
            if per.iter().all(|c| c.rows.len() + c.rejected.len() >= n) {
                break;
            }
        }
        if started.elapsed() > opts.timeout {
            let got: Vec<String> = per.iter().map(|c| format!("{} {}", c.id, c.rows.len())).collect();
            let of = expected.map_or("the source's end".to_string(), |n| n.to_string());
            anyhow::bail!("run timed out after {:?} with {} of {of} samples", opts.timeout, got.join(", "));
        }
        match running.poll() {
            Health::Crashed { stage, detail } => anyhow::bail!("stage {stage} exited ({detail}) before the run finished"),
            Health::SourceFinished { ok: false, detail } => anyhow::bail!("drive-bridge failed: {detail}"),
            Health::SourceFinished { ok: true, .. } => source_done_at = Some(Instant::now()),
            Health::Up => {}
        }
        // After the source ends, whatever has not arrived within 15 s was rejected by a
        // stage (it counts them in its status); a loaded host's graph may still be
        // draining seconds of backlog (the stages block, never drop).
        if let Some(t) = source_done_at {
            if t.elapsed() > Duration::from_secs(15) {
                break;
            }
        }
        match tokio::time::timeout(Duration::from_millis(100), sub.recv_async()).await {
            Ok(Ok(s)) => {
                let key = s.key_expr().as_str();
                let id = if key == active_key { Some(active) } else { key.strip_prefix(&shadow_prefix) };
                let Some(c) = id.and_then(|id| per.iter_mut().find(|c| c.id == id)) else {
                    stray.push(key.to_string());
                    continue;
                };
                match Wrench::decode(&*s.payload().to_bytes()) {
                    Ok(w) => match EstimateRow::from_wrench(&w, &mut c.detector) {
                        Ok(r) => c.rows.push(r),
                        Err(e) => c.rejected.push(e),
                    },
                    Err(e) => c.rejected.push(format!("malformed wrench: {e}")),
                }
            }
            Ok(Err(_)) => break,
            Err(_) => {}
        }
    }
    running.shutdown();
    if let Some(k) = stray.first() {
        tracing::warn!("{} wrench samples on keys of no estimator of this run (first: {k})", stray.len());
    }
    Ok(per.into_iter().map(|c| EstimateOutcome { rows: c.rows, rejected: c.rejected, n: robot.model.nv }).collect())
}
