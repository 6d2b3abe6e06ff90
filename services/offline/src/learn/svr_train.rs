//! Training of the `svr` estimator (papers/000, Fig. 3): recordings with a `tau_ext_*`
//! truth → per-joint inputs through the graph's own dynamics stage → standardisation →
//! PSO over (C, γ) with the validation RMSE as fitness → the final SVR per joint → the
//! paper's table on the training and test splits.
//!
//! Splits (choices; the paper split one recording 14000/6000 without saying how):
//! - test: the `test` recordings when given, else the last `test_fraction` (30 %, the
//!   paper's share) of every training recording — a contiguous tail, so neighbouring
//!   1 ms samples do not sit on both sides;
//! - inside the training part, `block_s` (0.5 s) blocks go to validation with
//!   probability `validation_fraction` (25 %), again so the PSO fitness is measured on
//!   time the SVR did not see, not on the neighbours of its support vectors;
//! - the SVR is fitted on `samples` rows drawn at random from the fitting blocks (1 kHz
//!   recordings are heavily oversampled for a 3-input regression; this also bounds the
//!   support vectors, hence the cost per step) and scored on up to `validation_samples`
//!   rows of the validation blocks.
//!
//! Everything random is drawn from one seeded ChaCha stream: the same call gives the
//! same model.

use rand::seq::SliceRandom;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde::Serialize;

use super::metrics::{fit_row, leverage_basis, FitRow};
use super::pso::{minimize, PsoOptions};
use super::svr::{default_epsilon, train_smo, JointModel, SmoOptions, SvrModel, FEATURES};
use crate::drive::{DriveSample, DriveSource};
use crate::dynamics::ModelStage;
use crate::estimator::svr::Features;
use crate::estimator::EstimatorInput;
use crate::msg::Header;

const D: usize = FEATURES.len();

/// One recording's inputs and targets per joint.
#[derive(Debug, Clone, PartialEq)]
pub struct Recording {
    pub name: String,
    pub t: Vec<f64>,
    /// Per joint, row-major `rows × 3`.
    pub x: Vec<Vec<f64>>,
    /// Per joint, the true τ_ext.
    pub y: Vec<Vec<f64>>,
    /// Samples the dynamics stage rejected (skipped, as the graph would).
    pub rejected: usize,
}

impl Recording {
    pub fn rows(&self) -> usize {
        self.t.len()
    }
    pub fn n_joints(&self) -> usize {
        self.x.len()
    }
}

/// Reads a recording through the dynamics stage (the estimator's inputs exactly as the
/// graph computes them) and the shared `Features`. Needs `q_target_*` and `tau_ext_*`.
pub fn collect(name: &str, source: &mut dyn DriveSource, stage: &mut ModelStage) -> Result<Recording, String> {
    let n = source.n_joints();
    if stage.n_joints() != n {
        return Err(format!("{name}: {n} joints, the model has {}", stage.n_joints()));
    }
    let mut rec = Recording { name: name.to_string(), t: Vec::new(), x: vec![Vec::new(); n], y: vec![Vec::new(); n], rejected: 0 };
    let mut features = Features::new(n);
    let mut xbuf = vec![[0.0; D]; n];
    let mut sample = DriveSample::with_joints(n);
    let mut seq = 0u64;
    while source.next_sample(&mut sample).map_err(|e| e.to_string())? {
        seq += 1;
        let tau_ext = match sample.truth.as_ref().and_then(|t| t.tau_ext.as_ref()) {
            Some(v) => v.clone(),
            None => return Err(format!("{name}: sample {seq} has no true external torque (tau_ext_* columns)")),
        };
        if sample.q_cmd.len() != n {
            return Err(format!("{name}: sample {seq} has no commanded position (q_target_* columns)"));
        }
        if let Some(j) = tau_ext.iter().position(|v| !v.is_finite()) {
            return Err(format!("{name}: sample {seq}: tau_ext_{} is not finite", j + 1));
        }
        let js = sample.to_joint_state(Header::source("train", seq, 0, sample.t), false);
        if stage.step(sample.t, &js.q, &js.qd).is_err() {
            rec.rejected += 1;
            continue;
        }
        let ms = stage.to_model_sample(js);
        let input = EstimatorInput::from_model_sample(&ms, n).map_err(|e| format!("{name}: sample {seq}: {e}"))?;
        features.step(input.q_cmd, input.q, input.qd, &mut xbuf);
        rec.t.push(sample.t);
        for j in 0..n {
            rec.x[j].extend_from_slice(&xbuf[j]);
            rec.y[j].push(tau_ext[j]);
        }
    }
    if rec.rows() < 2 {
        return Err(format!("{name}: {} usable samples", rec.rows()));
    }
    Ok(rec)
}

/// Training settings (defaults: the paper's swarm and bounds; see the module doc).
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct TrainOptions {
    pub samples: usize,
    pub validation_samples: usize,
    pub test_fraction: f64,
    pub validation_fraction: f64,
    pub block_s: f64,
    pub c_bounds: [f64; 2],
    pub gamma_bounds: [f64; 2],
    pub particles: usize,
    pub iterations: usize,
    pub inertia: f64,
    pub c1: f64,
    pub c2: f64,
    pub seed: u64,
    /// Tube half-width in standardised units; `None`: fitrsvm's iqr/13.49 per joint.
    pub epsilon: Option<f64>,
    /// A target whose standard deviation over the fitting rows is below this (N·m) is a
    /// joint that carried no load in training: it gets a constant model.
    pub min_target_std: f64,
}

impl Default for TrainOptions {
    fn default() -> Self {
        let p = PsoOptions::default();
        TrainOptions {
            samples: 1000,
            validation_samples: 2000,
            test_fraction: 0.3,
            validation_fraction: 0.25,
            block_s: 0.5,
            c_bounds: [0.1, 100.0],
            gamma_bounds: [0.01, 1.0],
            particles: p.particles,
            iterations: p.iterations,
            inertia: p.inertia,
            c1: p.c1,
            c2: p.c2,
            seed: 1,
            epsilon: None,
            min_target_std: 1e-6,
        }
    }
}

impl TrainOptions {
    /// PSO evaluations per joint.
    pub fn evaluations_per_joint(&self) -> usize {
        self.particles * (self.iterations + 1)
    }
}

/// What training found for one joint.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct JointReport {
    /// 1-based.
    pub joint: usize,
    pub c: f64,
    pub gamma: f64,
    pub epsilon: f64,
    pub n_support: usize,
    pub smo_iterations: usize,
    pub converged: bool,
    /// Validation RMSE (N·m) of the chosen (C, γ).
    pub validation_rmse: f64,
    /// Global best validation RMSE (standardised) after each PSO iteration.
    pub pso_history: Vec<f64>,
    pub train: FitRow,
    pub test: FitRow,
    /// Whether the joint got a constant model (no load in training).
    pub constant: bool,
}

#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct TrainReport {
    pub train_rows: usize,
    pub test_rows: usize,
    pub fit_rows: usize,
    pub validation_rows: usize,
    pub joints: Vec<JointReport>,
}

/// A joint "carries load" in a test set when its true τ_ext varies by at least this share
/// of the most loaded joint's (standard deviations). A choice, not a fit; on the default
/// training's test set (the public Panda files' last 30 %: τ_ext σ 6.03 / 5.41 / 1.34 N·m
/// on joints 2 / 4 / 6, ≤ 0.47 on the others) any share from 0.23 to 0.89 picks joints 2
/// and 4, 0.08–0.22 adds joint 6 (its mean test R 0.974 → 0.980), and only below 0.077
/// does a joint whose load is within the noise enter (joint 3, R 0.61: mean 0.888).
pub const LOAD_SHARE: f64 = 0.25;

impl TrainReport {
    /// The test R over the joints that carry load ([`LOAD_SHARE`]): (those joints,
    /// 1-based, and their mean R), the figure paper 000's R is compared with.
    pub fn load_carrying_r(&self) -> Option<(Vec<usize>, f64)> {
        let top = self.joints.iter().map(|j| j.test.truth_sd).fold(0.0, f64::max);
        let sel: Vec<(usize, f64)> = self
            .joints
            .iter()
            .filter(|j| top > 0.0 && j.test.truth_sd >= LOAD_SHARE * top)
            .filter_map(|j| j.test.r.map(|r| (j.joint, r)))
            .collect();
        (!sel.is_empty()).then(|| (sel.iter().map(|s| s.0).collect(), sel.iter().map(|s| s.1).sum::<f64>() / sel.len() as f64))
    }

    /// The test R of every joint weighted by its τ_ext variance.
    pub fn variance_weighted_r(&self) -> Option<f64> {
        let (mut num, mut den) = (0.0, 0.0);
        for j in &self.joints {
            if let Some(r) = j.test.r {
                let v = j.test.truth_sd * j.test.truth_sd;
                num += v * r;
                den += v;
            }
        }
        (den > 0.0).then(|| num / den)
    }
}

/// Rows of a split: (recording, row) pairs.
type Rows = Vec<(usize, usize)>;

/// Trains one SVR per joint. `progress(done, total)` is called after each PSO evaluation.
pub fn train(
    train_recs: &[Recording],
    test_recs: &[Recording],
    o: &TrainOptions,
    progress: &mut dyn FnMut(usize, usize),
) -> Result<(SvrModel, TrainReport), String> {
    let n = match train_recs.first() {
        Some(r) => r.n_joints(),
        None => return Err("svr train: no training recordings".to_string()),
    };
    for r in train_recs.iter().chain(test_recs) {
        if r.n_joints() != n {
            return Err(format!("{}: {} joints, the first training recording has {n}", r.name, r.n_joints()));
        }
    }
    if !(0.0..1.0).contains(&o.test_fraction) || !(0.0..1.0).contains(&o.validation_fraction) || !(o.block_s > 0.0) {
        return Err(format!(
            "svr train: test_fraction {}, validation_fraction {} must be in [0, 1), block_s {} > 0",
            o.test_fraction, o.validation_fraction, o.block_s
        ));
    }
    if o.samples < 10 {
        return Err(format!("svr train: samples = {} (at least 10)", o.samples));
    }
    let mut rng = ChaCha8Rng::seed_from_u64(o.seed);

    // Splits.
    let (mut fit_pool, mut val_pool, mut train_rows, mut test_rows): (Rows, Rows, Rows, Rows) = Default::default();
    // Test rows index into `all`: training recordings first, then the test recordings.
    let all: Vec<&Recording> = train_recs.iter().chain(test_recs).collect();
    for (ri, r) in train_recs.iter().enumerate() {
        let cut = if test_recs.is_empty() { ((1.0 - o.test_fraction) * r.rows() as f64).round() as usize } else { r.rows() };
        let t0 = r.t[0];
        let mut block = usize::MAX;
        let mut to_val = false;
        for k in 0..r.rows() {
            if k >= cut {
                test_rows.push((ri, k));
                continue;
            }
            train_rows.push((ri, k));
            let b = ((r.t[k] - t0) / o.block_s).floor() as usize;
            if b != block {
                block = b;
                to_val = rng.gen::<f64>() < o.validation_fraction;
            }
            if to_val {
                val_pool.push((ri, k))
            } else {
                fit_pool.push((ri, k))
            }
        }
    }
    for (ti, r) in test_recs.iter().enumerate() {
        test_rows.extend((0..r.rows()).map(|k| (train_recs.len() + ti, k)));
    }
    if fit_pool.len() < 10 || val_pool.is_empty() {
        return Err(format!("svr train: {} fitting and {} validation rows; give longer recordings", fit_pool.len(), val_pool.len()));
    }
    let mut fit = fit_pool.clone();
    fit.shuffle(&mut rng);
    fit.truncate(o.samples);
    fit.sort_unstable();
    let mut val = val_pool.clone();
    val.shuffle(&mut rng);
    val.truncate(o.validation_samples.max(1));
    val.sort_unstable();
    // The pools are not needed past the draw.
    drop((fit_pool, val_pool));

    let total = n * o.evaluations_per_joint();
    let mut done = 0usize;
    let mut joints = Vec::with_capacity(n);
    let mut reports = Vec::with_capacity(n);
    for j in 0..n {
        let xs = |rows: &Rows| -> Vec<f64> {
            let mut v = Vec::with_capacity(rows.len() * D);
            for &(ri, k) in rows {
                v.extend_from_slice(&all[ri].x[j][k * D..(k + 1) * D]);
            }
            v
        };
        let ys = |rows: &Rows| -> Vec<f64> { rows.iter().map(|&(ri, k)| all[ri].y[j][k]).collect() };
        let (x_fit, y_fit) = (xs(&fit), ys(&fit));
        let (mut x_mean, mut x_std) = ([0.0; D], [0.0; D]);
        for i in 0..D {
            let col: Vec<f64> = x_fit.iter().skip(i).step_by(D).copied().collect();
            let (m, s) = mean_std(&col);
            x_mean[i] = m;
            x_std[i] = if s > 0.0 { s } else { 1.0 };
        }
        let (y_mean, y_std) = mean_std(&y_fit);
        let standardise =
            |x: &[f64]| -> Vec<f64> { x.chunks_exact(D).flat_map(|r| (0..D).map(move |i| (r[i] - x_mean[i]) / x_std[i])).collect() };
        let z_fit = standardise(&x_fit);
        let (x_val, y_val) = (xs(&val), ys(&val));
        let z_val = standardise(&x_val);
        let (model, report_fit) = if y_std < o.min_target_std {
            done += o.evaluations_per_joint();
            progress(done, total);
            (JointModel::constant(y_mean, D), None)
        } else {
            let u_fit: Vec<f64> = y_fit.iter().map(|y| (y - y_mean) / y_std).collect();
            let eps = o.epsilon.unwrap_or_else(|| default_epsilon(&u_fit));
            let pso = PsoOptions {
                particles: o.particles,
                iterations: o.iterations,
                inertia: o.inertia,
                c1: o.c1,
                c2: o.c2,
                seed: o.seed.wrapping_add(1 + j as u64),
                log_scale: true,
            };
            let lower = [o.c_bounds[0], o.gamma_bounds[0]];
            let upper = [o.c_bounds[1], o.gamma_bounds[1]];
            let mut fitness_err: Option<String> = None;
            let result = minimize(&lower, &upper, &pso, |p| {
                let r = match train_smo(&z_fit, D, &u_fit, &SmoOptions::new(p[0], p[1], eps)) {
                    Ok(r) => {
                        let mut se = 0.0;
                        for (k, y) in y_val.iter().enumerate() {
                            let e = r.predict(&z_val[k * D..(k + 1) * D]) - (y - y_mean) / y_std;
                            se += e * e;
                        }
                        (se / y_val.len() as f64).sqrt()
                    }
                    Err(e) => {
                        fitness_err.get_or_insert(e);
                        f64::INFINITY
                    }
                };
                done += 1;
                progress(done, total);
                r
            })?;
            if !result.best_fitness.is_finite() {
                return Err(format!("joint {}: no (C, gamma) trained: {}", j + 1, fitness_err.unwrap_or_default()));
            }
            let (c, gamma) = (result.best[0], result.best[1]);
            let r = train_smo(&z_fit, D, &u_fit, &SmoOptions::new(c, gamma, eps))?;
            let jm = JointModel {
                c,
                gamma,
                epsilon: eps,
                x_mean: x_mean.to_vec(),
                x_std: x_std.to_vec(),
                y_mean,
                y_std,
                bias: r.bias,
                support: r.support.chunks_exact(D).map(|s| s.to_vec()).collect(),
                coef: r.coef.clone(),
            };
            (jm, Some((r.iterations, r.converged, result.best_fitness * y_std, result.history)))
        };
        // The table: every training row and every test row.
        let score = |rows: &Rows, basis: &nalgebra::DMatrix<f64>, n_train: usize| -> FitRow {
            let x = xs(rows);
            let truth = ys(rows);
            let pred: Vec<f64> = x.chunks_exact(D).map(|r| model.predict(r)).collect();
            fit_row(&truth, &pred, &standardise(&x), D, basis, n_train)
        };
        let basis = leverage_basis(&standardise(&xs(&train_rows)), D)?;
        let train_row = score(&train_rows, &basis, train_rows.len());
        let test_row = score(&test_rows, &basis, train_rows.len());
        let constant = report_fit.is_none();
        let (smo_iterations, converged, validation_rmse, pso_history) = report_fit.unwrap_or((0, true, f64::NAN, Vec::new()));
        reports.push(JointReport {
            joint: j + 1,
            c: model.c,
            gamma: model.gamma,
            epsilon: model.epsilon,
            n_support: model.coef.len(),
            smo_iterations,
            converged,
            validation_rmse,
            pso_history,
            train: train_row,
            test: test_row,
            constant,
        });
        joints.push(model);
    }
    let report = TrainReport {
        train_rows: train_rows.len(),
        test_rows: test_rows.len(),
        fit_rows: fit.len(),
        validation_rows: val.len(),
        joints: reports,
    };
    let training = serde_json::json!({ "options": o, "report": report });
    Ok((SvrModel::new(joints, training), report))
}

fn mean_std(v: &[f64]) -> (f64, f64) {
    let n = v.len().max(1) as f64;
    let m = v.iter().sum::<f64>() / n;
    let s = (v.iter().map(|x| (x - m) * (x - m)).sum::<f64>() / n).sqrt();
    (m, s)
}
