//! `wrenchflow bench`: what one sample costs each stage of a graph, computed by the
//! stage's own code on a recording without the bus: the dynamics stage, every estimator,
//! the wrench mapping and the safety monitor's rules. Run it on the machine a stage is
//! meant for (a Pi: the aarch64 build, deploy/README.md) for the number that matters.

use std::path::Path;
use std::time::Instant;

use wrenchflow_core::drive::{DriveSample, DriveSource};
use wrenchflow_core::mapping::wrench_sample_with;
use wrenchflow_core::msg::{Header, JointState};
use wrenchflow_core::safety::{Now, SafetyMonitor};
use wrenchflow_core::stage::{DynamicsStage, EstimatorStage, Stage, StageContext, Step};

use crate::estimate::open_replay;
use crate::graph::Graph;

/// One stage's step cost, µs.
#[derive(Debug, Clone, PartialEq)]
pub struct BenchRow {
    pub stage: String,
    pub samples: usize,
    pub mean_us: f64,
    pub p50_us: f64,
    pub p99_us: f64,
    pub max_us: f64,
}

impl BenchRow {
    fn from_times(stage: String, mut t: Vec<f64>) -> Self {
        t.sort_by(|a, b| a.total_cmp(b));
        let q = |p: f64| t[((t.len() - 1) as f64 * p).round() as usize];
        BenchRow {
            stage,
            samples: t.len(),
            mean_us: t.iter().sum::<f64>() / t.len() as f64,
            p50_us: q(0.5),
            p99_us: q(0.99),
            max_us: q(1.0),
        }
    }

    /// The share of a period at `rate_hz` the mean step takes, %.
    pub fn load_percent(&self, rate_hz: f64) -> f64 {
        self.mean_us * rate_hz / 1e4
    }
}

/// Times every stage of `graph` on `input` (a recording for the graph's robot), `passes`
/// times over the whole file (the first pass also warms the caches and is not counted
/// when there are more).
pub fn bench(graph: &Graph, input: &Path, passes: usize) -> anyhow::Result<Vec<BenchRow>> {
    let ctx = StageContext::from_args(&graph.robot)?;
    let robot = ctx.robot("bench")?;
    let mut source = open_replay(robot, &ctx.name, input)?;
    let mut sample = DriveSample::with_joints(robot.model.nv);
    let mut states: Vec<JointState> = Vec::new();
    while source.next_sample(&mut sample).map_err(|e| anyhow::anyhow!("{}: {e}", input.display()))? {
        let seq = states.len() as u64 + 1;
        states.push(sample.to_joint_state(Header::source(&ctx.name, seq, 0, sample.t), false));
    }
    if states.len() < 2 {
        anyhow::bail!("{}: {} samples, too few to time a stage", input.display(), states.len());
    }
    let counted = |pass: usize| passes == 1 || pass > 0;
    let time = |f: &mut dyn FnMut()| {
        let t0 = Instant::now();
        f();
        t0.elapsed().as_secs_f64() * 1e6
    };
    let mut rows = Vec::new();

    // Each stage is built afresh per pass, so every pass sees the same stream from its start.
    let mut times = Vec::new();
    let mut models = Vec::new();
    for pass in 0..passes.max(1) {
        let mut st = DynamicsStage::build(&graph.dynamics, &ctx)?;
        models.clear();
        for js in &states {
            let (mut arg, mut out) = (Some(js.clone()), None);
            let dt = time(&mut || out = arg.take().map(|js| st.step(js)));
            match out {
                Some(Ok(ms)) => models.push(ms),
                Some(Err(e)) => anyhow::bail!("dynamics refused a sample of {}: {e}", input.display()),
                None => unreachable!(),
            }
            if counted(pass) {
                times.push(dt);
            }
        }
    }
    rows.push(BenchRow::from_times(format!("dynamics ({})", graph.dynamics.dynamics.dynamics), times));

    let mut ext = Vec::new();
    for (k, e) in graph.estimators.iter().enumerate() {
        let mut times = Vec::new();
        for pass in 0..passes.max(1) {
            let mut st = EstimatorStage::build(e, &ctx)?;
            for ms in &models {
                let (mut arg, mut out) = (Some(ms.clone()), None);
                let dt = time(&mut || out = arg.take().map(|ms| st.step(ms)));
                let x = out.expect("timed").map_err(|r| anyhow::anyhow!("estimator {} refused a sample: {r}", e.id()))?;
                if k == 0 && pass == 0 {
                    ext.push(x);
                }
                if counted(pass) {
                    times.push(dt);
                }
            }
        }
        rows.push(BenchRow::from_times(format!("estimator {} ({})", e.id(), e.estimator.estimator), times));
    }

    let mapper = graph.wrench_mapper.config(&ctx)?;
    let mut times = Vec::new();
    let mut wrenches = Vec::new();
    for pass in 0..passes.max(1) {
        wrenches.clear();
        for x in &ext {
            let mut out = None;
            let dt = time(&mut || out = Some(wrench_sample_with(x, true, &mapper.damping, mapper.prior.as_ref())));
            wrenches.push(out.expect("timed").map_err(|e| anyhow::anyhow!("wrench mapping: {e}"))?);
            if counted(pass) {
                times.push(dt);
            }
        }
    }
    rows.push(BenchRow::from_times("wrench-mapper (mapping)".into(), times));

    let safety = graph.safety_monitor.build(Some(robot), &ctx.name)?;
    let mut times = Vec::new();
    for pass in 0..passes.max(1) {
        let mut mon = SafetyMonitor::new(safety.monitor.clone(), Now::new(0.0, 0)).map_err(|e| anyhow::anyhow!("safety monitor: {e}"))?;
        for (k, w) in wrenches.iter().enumerate() {
            // Wall time at the sample's own stamp: every sample fresh, so every rule runs.
            let now = Now::new(k as f64 * 1e-3, w.header.as_ref().map_or(0, |h| h.stamp_ns));
            let dt = time(&mut || {
                mon.on_wrench(w, now);
            });
            if counted(pass) {
                times.push(dt);
            }
        }
    }
    rows.push(BenchRow::from_times("safety-monitor (rules)".into(), times));
    Ok(rows)
}
