//! The graph's data path in one process: drive sample → JointState → dynamics →
//! ModelSample → estimator → ExternalTorque → mapper → Wrench, through exactly the same
//! conversion and step functions the services call, so `wrenchflow estimate` and
//! `wrenchflow run` (the same steps over Zenoh) agree sample for sample.

use std::io::Write;
use std::path::Path;

use crate::drive::{DriveSample, DriveSource};
use crate::dynamics::{DynamicsModel, ModelStage, ModelStageConfig};
use crate::estimator::Estimator;
use crate::mapping::{self, DampingConfig};
use crate::msg::{ExternalTorque, Header, Wrench};
use crate::safety::{CollisionDetector, CollisionRule};
use crate::stage::{DynamicsStage, EstimatorStage, Step};

/// One output row of `estimate` / `run`.
#[derive(Debug, Clone, PartialEq)]
pub struct EstimateRow {
    pub t: f64,
    pub seq: u64,
    pub tau_ext: Vec<f64>,
    pub wrench: [f64; 6],
    pub collision: bool,
}

impl EstimateRow {
    /// The row of a Wrench sample as the graph delivers it, with the collision flag of
    /// the default rule fed in order.
    pub fn from_wrench(w: &Wrench, detector: &mut CollisionDetector) -> Result<Self, String> {
        let h = w.header.as_ref().ok_or("Wrench without header")?;
        crate::msg::check_len("wrench", &w.wrench, 6)?;
        let mut wrench = [0.0; 6];
        wrench.copy_from_slice(&w.wrench);
        let collision = detector.update(h.source_time, &wrench);
        Ok(EstimateRow { t: h.source_time, seq: h.seq, tau_ext: w.tau_ext.clone(), wrench, collision })
    }
}

/// The in-process data path: the dynamics and estimator stages' own `Step`s, then the
/// wrench mapping.
pub struct Pipeline {
    robot: String,
    dynamics: DynamicsStage,
    estimator: EstimatorStage,
    damping: DampingConfig,
    prior: Option<mapping::WrenchPrior>,
    detector: CollisionDetector,
}

impl Pipeline {
    pub fn new(
        robot: &str,
        model: Box<dyn DynamicsModel>,
        stage: ModelStageConfig,
        estimator: Box<dyn Estimator>,
        estimator_id: &str,
        damping: DampingConfig,
        rule: CollisionRule,
    ) -> Result<Self, String> {
        let dynamics = DynamicsStage::new(ModelStage::new(model, stage)?, "main");
        Self::from_stages(robot, dynamics, EstimatorStage::new(estimator, estimator_id), damping, rule)
    }

    /// The pipeline of two built stages (what `estimate` builds from the same flags as
    /// the graph's binaries).
    pub fn from_stages(
        robot: &str,
        dynamics: DynamicsStage,
        estimator: EstimatorStage,
        damping: DampingConfig,
        rule: CollisionRule,
    ) -> Result<Self, String> {
        let n = estimator.estimator().n_joints();
        if dynamics.stage.n_joints() != n {
            return Err(format!("dynamics model has {} joints, estimator {n}", dynamics.stage.n_joints()));
        }
        Ok(Pipeline { robot: robot.to_string(), dynamics, estimator, damping, prior: None, detector: CollisionDetector::new(rule) })
    }

    /// Maps τ_ext by the MAP mapping with `prior` (see `mapping`) instead of the DLS.
    pub fn with_wrench_prior(mut self, prior: Option<mapping::WrenchPrior>) -> Result<Self, String> {
        if let Some(p) = &prior {
            let n = self.estimator.estimator().n_joints();
            if p.tau_sigma.len() != n {
                return Err(format!("wrench prior has {} torque sigmas, the estimator {n} joints", p.tau_sigma.len()));
            }
        }
        self.prior = prior;
        Ok(self)
    }

    /// Steps one drive sample with sequence number `seq`. `Err` when a stage rejected it;
    /// like the services, the caller counts it and goes on with the next sample.
    pub fn step(&mut self, seq: u64, sample: &DriveSample) -> Result<(ExternalTorque, Wrench, EstimateRow), String> {
        let header = Header::source(&self.robot, seq, 0, sample.t);
        let js = sample.to_joint_state(header, false);
        let ms = self.dynamics.step(js).map_err(|e| format!("seq {seq}: {e}"))?;
        let ext = self.estimator.step(ms).map_err(|e| format!("seq {seq}: {e}"))?;
        let w = mapping::wrench_sample_with(&ext, true, &self.damping, self.prior.as_ref()).map_err(|e| format!("seq {seq}: {e}"))?;
        let row = EstimateRow::from_wrench(&w, &mut self.detector)?;
        Ok((ext, w, row))
    }

    /// Runs a whole finite source. Sequence numbers start at 1, as the drive bridge's.
    /// Returns the rows and the reasons of the samples a stage rejected.
    pub fn run(&mut self, source: &mut dyn DriveSource) -> Result<(Vec<EstimateRow>, Vec<String>), String> {
        let mut sample = DriveSample::with_joints(source.n_joints());
        let mut rows = Vec::new();
        let mut rejected = Vec::new();
        let mut seq = 0;
        while source.next_sample(&mut sample).map_err(|e| e.to_string())? {
            seq += 1;
            match self.step(seq, &sample) {
                Ok((_, _, row)) => rows.push(row),
                Err(e) => rejected.push(e),
            }
        }
        Ok((rows, rejected))
    }
}

/// Writes rows as the `estimate` CSV: t, seq, tau_ext_1..n, fext_fx..fext_mz, collision.
/// Full round-trip precision, so two runs compare exactly.
pub fn write_estimate_csv(path: &Path, rows: &[EstimateRow], n: usize) -> std::io::Result<()> {
    let mut f = std::io::BufWriter::new(std::fs::File::create(path)?);
    let mut header = vec!["t".to_string(), "seq".to_string()];
    header.extend((1..=n).map(|i| format!("tau_ext_{i}")));
    header.extend(["fext_fx", "fext_fy", "fext_fz", "fext_mx", "fext_my", "fext_mz", "collision"].map(String::from));
    writeln!(f, "{}", header.join(","))?;
    for r in rows {
        write!(f, "{:?},{}", r.t, r.seq)?;
        for i in 0..n {
            write!(f, ",{:?}", r.tau_ext.get(i).copied().unwrap_or(f64::NAN))?;
        }
        for v in r.wrench {
            write!(f, ",{v:?}")?;
        }
        writeln!(f, ",{}", r.collision as u8)?;
    }
    f.flush()
}
