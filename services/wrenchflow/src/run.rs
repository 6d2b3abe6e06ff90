//! `wrenchflow run`: the same estimate as `wrenchflow estimate`, but through the real
//! graph of separate processes over Zenoh; the launcher subscribes to the active wrench
//! and writes the same CSV.

use std::path::Path;
use std::time::{Duration, Instant};

use prost::Message;
use wrenchflow_bus::RobotArgs;
use wrenchflow_core::model::Robot;
use wrenchflow_core::msg::Wrench;
use wrenchflow_core::pipeline::EstimateRow;
use wrenchflow_core::safety::{CollisionDetector, CollisionRule};

use crate::estimate::{nominal_rate, open_replay, EstimateOutcome, PipelineArgs};
use crate::graph::{EstimatorSpec, GraphSpec, InProcessGraph, ProcessGraph, SourceSpec};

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

/// Either form of the graph, behind the few calls `run` needs.
enum Graph {
    Processes(ProcessGraph),
    InProcess(InProcessGraph),
}

impl Graph {
    fn check(&mut self) -> anyhow::Result<bool> {
        match self {
            Graph::Processes(g) => {
                if let Some((name, status)) = g.crashed() {
                    anyhow::bail!("stage {name} exited ({status}) before the run finished");
                }
                match g.source_finished() {
                    Some(status) if !status.success() => anyhow::bail!("drive-bridge failed: {status}"),
                    Some(_) => Ok(true),
                    None => Ok(false),
                }
            }
            Graph::InProcess(g) => {
                if let Some(name) = g.crashed() {
                    anyhow::bail!("stage {name} ended before the run finished");
                }
                Ok(g.source_finished())
            }
        }
    }
    fn shutdown(&mut self) {
        match self {
            Graph::Processes(g) => g.shutdown(),
            Graph::InProcess(g) => g.shutdown.cancel(),
        }
    }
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
    for (k, a) in all_args.iter().enumerate() {
        if a.rate != args.rate || a.dynamics_cli() != args.dynamics_cli() {
            anyhow::bail!(
                "run: estimator {} has other dynamics flags or rate than the first (one graph has one dynamics stage)",
                a.estimator
            );
        }
        if a.wrench_prior != args.wrench_prior {
            anyhow::bail!("run: estimator {} has another --wrench-prior than the first (one graph has one wrench mapper)", a.estimator);
        }
        if all_args[..k].iter().any(|b| b.estimator == a.estimator) {
            anyhow::bail!("run: estimator {} appears twice", a.estimator);
        }
    }
    let wire = robot_args.wire_name(robot);
    // Validate the file here first: a broken recording fails before any process starts.
    let source = open_replay(robot, &wire, input)?;
    let expected = source.len();
    let rate = nominal_rate(args.rate, &source);
    drop(source);

    let estimators: Vec<EstimatorSpec> =
        all_args.iter().map(|a| EstimatorSpec { algo: a.estimator.clone(), id: a.estimator.clone(), extra: a.estimator_cli() }).collect();
    let spec = GraphSpec {
        robot: robot_args.clone(),
        wire_name: wire.clone(),
        source: SourceSpec::Replay { path: input.to_path_buf(), speed: opts.speed, fast: opts.fast, looping: false },
        estimators,
        active: args.estimator.clone(),
        rate,
        dynamics_extra: args.dynamics_cli(),
        mapper_extra: crate::estimate::mapper_flags(args.wrench_prior(robot)?.as_ref()),
        safety_extra: Vec::new(),
        force_controller: if opts.force_controller { Some(Vec::new()) } else { None },
        base_port: opts.base_port,
        safety_monitor: true,
    };
    let session = wrenchflow_bus::open_session(&spec.hub_args()).await?;
    let keys = wrenchflow_core::keys::Keys::new(&wire);
    // `wrench/**` also matches `wrench` itself: the active and every shadow.
    let active_key = keys.wrench();
    let shadow_prefix = keys.wrench_shadow("");
    let sub = wrenchflow_bus::subscribe(&session, format!("{active_key}/**")).await?;
    // The bridge waits for this token too, so the first sample is not missed here.
    let _token = session.liveliness().declare_token(format!("wf/{wire}/alive/collector/run")).await.map_err(|e| anyhow::anyhow!("{e}"))?;
    let wait = [format!("wf/{wire}/alive/collector/*")];
    let mut graph = if opts.in_process {
        Graph::InProcess(InProcessGraph::spawn(&spec, &session, &wait)?)
    } else {
        Graph::Processes(ProcessGraph::spawn_with_extra_wait(&spec, &wait)?)
    };

    struct Collected {
        id: String,
        detector: CollisionDetector,
        rows: Vec<EstimateRow>,
        rejected: Vec<String>,
    }
    let mut per: Vec<Collected> = spec
        .estimators
        .iter()
        .map(|e| Collected {
            id: e.id.clone(),
            detector: CollisionDetector::new(CollisionRule::default()),
            rows: Vec::with_capacity(expected),
            rejected: Vec::new(),
        })
        .collect();
    let mut stray = Vec::new();
    let started = Instant::now();
    let mut source_done_at: Option<Instant> = None;
    loop {
        if per.iter().all(|c| c.rows.len() + c.rejected.len() >= expected) {
            break;
        }
        if started.elapsed() > opts.timeout {
            let got: Vec<String> = per.iter().map(|c| format!("{} {}", c.id, c.rows.len())).collect();
            anyhow::bail!("run timed out after {:?} with {} of {expected} samples", opts.timeout, got.join(", "));
        }
        if graph.check()? && source_done_at.is_none() {
            source_done_at = Some(Instant::now());
        }
        // After the source ends, whatever has not arrived within a few seconds was
        // rejected by a stage (it counts them in its status).
        if let Some(t) = source_done_at {
            if t.elapsed() > Duration::from_secs(5) {
                break;
            }
        }
        match tokio::time::timeout(Duration::from_millis(100), sub.recv_async()).await {
            Ok(Ok(s)) => {
                let key = s.key_expr().as_str();
                let id = if key == active_key { Some(args.estimator.as_str()) } else { key.strip_prefix(&shadow_prefix) };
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
    graph.shutdown();
    if let Some(k) = stray.first() {
        tracing::warn!("{} wrench samples on keys of no estimator of this run (first: {k})", stray.len());
    }
    Ok(per.into_iter().map(|c| EstimateOutcome { rows: c.rows, rejected: c.rejected, n: robot.model.nv }).collect())
}
