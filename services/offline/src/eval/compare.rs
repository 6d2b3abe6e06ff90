//! `wrenchflow compare`: every estimator on the same recordings, in one table.
//!
//! Each (recording, estimator) pair runs the offline data path (the caller's closure, as
//! `wrenchflow estimate` builds it, with the estimator wrapped in [`TimedEstimator`]) and
//! is scored by exactly [`super::evaluate_tables`]: the rows are handed over in memory,
//! the same f64s the estimate CSV holds (it writes them with round-trip precision), so a
//! row of the table is what `wrenchflow eval` reports for that estimate. The reference is
//! eval's: simulation truth per axis and |F|, or the tared F/T-sensor |F| (and the
//! controller's own `vendor_*` estimate scored beside ours as a row of its own).
//!
//! Around every change of the load (eval's change times: the sidecar's events, else the
//! `contact` column, else steps of the reference |F|; each onset and each offset is a
//! change), in the style of paper 001's Tables 1–6 (error variance per period after the
//! load changes), on the |F| channel:
//! - *var before*: error variance over [t − 0.5 s, t) — eval's `var_before`;
//! - *var after*: over [t, t + 0.5 s) — eval's `var_after`, the transient included (the
//!   paper's first period, 0–0.45 s, where a faster filter gains);
//! - *var settled*: over [t + 0.2 s, t + 0.7 s), once a reasonable estimator has settled
//!   (the paper's second period, 0.45–1.5 s, is longer than most loads here last).
//!
//! Every window ends at the neighbouring change (a 60 ms pulse has no settled window),
//! and one with fewer than [`MIN_WINDOW_SAMPLES`] samples is left out; the table gives
//! the mean over the changes' windows and how many there were. *Response* is eval's time
//! from the change until the estimate has moved by 90 % of the truth's step (steps of at
//! least `min_step`, 2 N), mean and max over the changes where it did, and "reached /
//! changes with a step". Detection delay and false alarms are eval's, at the default rule.
//!
//! Cost per step is a measurement around `Estimator::step` (wall time, median and p99):
//! it varies between runs and machines, so it is kept out of the accuracy table and of
//! `compare.json` ([`Costs`], printed in a section of its own and in `cost.json`); the
//! accuracy table is byte-identical for the same command on the same files.

use std::collections::HashMap;
use std::fmt::{self, Write as _};
use std::path::{Path, PathBuf};
use std::sync::{Arc, Mutex};
use std::time::Instant;

use serde::Serialize;

use super::csv::Table;
use super::{events, metrics, plot, EvalError, EvalOptions, EvalReport, Reference, Segment};
use crate::estimator::{Estimator, EstimatorInput, EstimatorOutput};
use crate::pipeline::EstimateRow;

/// Windows with fewer samples are left out of the variance means.
pub const MIN_WINDOW_SAMPLES: usize = 10;

/// Options of one comparison.
#[derive(Debug, Clone, Serialize)]
pub struct CompareOptions {
    /// Eval's options (before/after window W = `change_window`, 90 % response, the
    /// default rule's 35 N collision limit, tare samples, ...).
    pub eval: EvalOptions,
    /// Start of the settled window after a change, s.
    pub settle_delay: f64,
    /// Length of the settled window, s.
    pub settle_window: f64,
}

impl Default for CompareOptions {
    fn default() -> Self {
        CompareOptions { eval: EvalOptions::default(), settle_delay: 0.2, settle_window: 0.5 }
    }
}

/// Wall time of every `step` of the wrapped estimator, in ns, into a buffer allocated
/// up front (a step never allocates: past the capacity, steps are counted, not logged).
pub struct TimedEstimator {
    inner: Box<dyn Estimator>,
    log: Arc<Mutex<StepLog>>,
}

/// The step times a [`TimedEstimator`] logged.
#[derive(Debug, Default)]
pub struct StepLog {
    pub ns: Vec<u64>,
    /// Steps past the capacity (not logged).
    pub dropped: usize,
}

impl TimedEstimator {
    /// Wraps `inner`, with room for `capacity` step times; the log is read through the
    /// returned handle after the run.
    pub fn wrap(inner: Box<dyn Estimator>, capacity: usize) -> (Box<dyn Estimator>, Arc<Mutex<StepLog>>) {
        let log = Arc::new(Mutex::new(StepLog { ns: Vec::with_capacity(capacity), dropped: 0 }));
        (Box::new(TimedEstimator { inner, log: log.clone() }), log)
    }
}

impl Estimator for TimedEstimator {
    fn algorithm(&self) -> &'static str {
        self.inner.algorithm()
    }
    fn n_joints(&self) -> usize {
        self.inner.n_joints()
    }
    fn reset(&mut self) {
        self.inner.reset()
    }
    // A wrapper must not hide the inner estimator's input checks.
    fn check_input(&self, input: &EstimatorInput<'_>) -> Result<(), String> {
        self.inner.check_input(input)
    }
    fn step(&mut self, input: &EstimatorInput<'_>, out: &mut EstimatorOutput) {
        let t0 = Instant::now();
        self.inner.step(input, out);
        let ns = t0.elapsed().as_nanos().min(u64::MAX as u128) as u64;
        // The lock is uncontended (the log is read after the run) and outside the span.
        if let Ok(mut log) = self.log.lock() {
            if log.ns.len() < log.ns.capacity() {
                log.ns.push(ns);
            } else {
                log.dropped += 1;
            }
        }
    }
}

/// What one estimator produced on one recording.
#[derive(Debug, Clone, Default)]
pub struct EstimatorRun {
    pub rows: Vec<EstimateRow>,
    /// Why a stage rejected a sample, per rejected sample.
    pub rejected: Vec<String>,
    /// Wall time of every estimator step, ns (empty: not measured).
    pub step_ns: Vec<u64>,
}

/// Mean of per-change window variances.
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize)]
pub struct WindowStat {
    /// Mean over the windows with at least [`MIN_WINDOW_SAMPLES`] samples, N².
    pub mean: Option<f64>,
    pub windows: usize,
}

impl WindowStat {
    fn of(windows: impl Iterator<Item = (f64, usize)>) -> WindowStat {
        let v: Vec<f64> = windows.filter(|&(v, n)| n >= MIN_WINDOW_SAMPLES && v.is_finite()).map(|(v, _)| v).collect();
        WindowStat { mean: (!v.is_empty()).then(|| v.iter().sum::<f64>() / v.len() as f64), windows: v.len() }
    }
}

/// RMSE and R of one channel over all scored rows.
#[derive(Debug, Clone, Serialize)]
pub struct ChannelScore {
    pub channel: String,
    pub rmse: f64,
    pub r: Option<f64>,
}

/// One row of the table: one source (an estimator, or the controller's own estimate) on
/// one recording.
#[derive(Debug, Clone, Default, Serialize)]
pub struct Score {
    /// Estimator name, or "vendor" for the controller's own estimate.
    pub source: String,
    /// The run or the scoring failed: why (every number below is absent).
    pub error: Option<String>,
    pub rows: usize,
    pub rejected: usize,
    pub first_rejection: Option<String>,
    /// Every channel eval compares (fx..mz, |F|, |M|, tau_ext_i; or |F| of a sensor).
    pub channels: Vec<ChannelScore>,
    pub f_rmse: Option<f64>,
    pub f_r: Option<f64>,
    /// |F| RMSE while the arm moves / stands still (eval's split on max |qd|).
    pub f_rmse_moving: Option<f64>,
    pub f_rmse_standing: Option<f64>,
    /// Largest τ_ext RMSE over the joints, N·m, and its joint (1-based).
    pub tau_rmse_max: Option<f64>,
    pub tau_rmse_max_joint: Option<usize>,
    pub var_before: WindowStat,
    pub var_after: WindowStat,
    pub var_settled: WindowStat,
    pub response_mean_s: Option<f64>,
    pub response_max_s: Option<f64>,
    /// Changes where the estimate reached 90 % of the step / changes with a step.
    pub responses_reached: usize,
    pub responses_eligible: usize,
    /// Collisions detected / scored at the default rule (`None`: not scored, e.g. vendor).
    pub detected: Option<usize>,
    pub collisions: Option<usize>,
    pub delay_mean_s: Option<f64>,
    pub delay_max_s: Option<f64>,
    pub false_alarms: Option<usize>,
}

/// Every source on one recording.
#[derive(Debug, Clone, Serialize)]
pub struct RecordingScores {
    pub input: PathBuf,
    /// Absent when no estimator could be scored.
    pub reference: Option<Reference>,
    pub reference_words: Option<String>,
    pub rows: usize,
    /// Where the change times came from, and the times.
    pub change_source: Option<String>,
    pub change_times: Vec<f64>,
    /// Collision events and where they came from.
    pub event_source: Option<String>,
    pub estimators: Vec<Score>,
    /// The controller's own estimate, when the recording has `vendor_*`.
    pub vendor: Option<Score>,
    /// Eval's notes of the first scored estimator (the recording's, mostly).
    pub notes: Vec<String>,
}

/// Per estimator over all recordings.
#[derive(Debug, Clone, Serialize)]
pub struct SummaryRow {
    pub estimator: String,
    /// Recordings where it was scored.
    pub recordings: usize,
    pub failed: usize,
    pub f_rmse_mean: Option<f64>,
    /// Recordings where its |F| RMSE is below `direct`'s (when `direct` is compared).
    pub beats_direct: Option<usize>,
    pub detected: usize,
    pub collisions: usize,
    pub false_alarms: usize,
}

/// The reproducible part of a comparison: `Display` is the accuracy table, `to_json`
/// `compare.json`, `to_markdown` `compare.md`.
#[derive(Debug, Clone, Serialize)]
pub struct CompareReport {
    pub estimators: Vec<String>,
    pub options: CompareOptions,
    pub recordings: Vec<RecordingScores>,
    pub summary: Vec<SummaryRow>,
}

/// Cost per step of one estimator on one recording, ns.
#[derive(Debug, Clone, Serialize)]
pub struct CostRow {
    pub input: PathBuf,
    pub estimator: String,
    pub joints: usize,
    pub steps: usize,
    pub median_ns: Option<u64>,
    pub p99_ns: Option<u64>,
    pub max_ns: Option<u64>,
    pub mean_ns: Option<f64>,
}

/// The machine-dependent part: step times.
#[derive(Debug, Clone, Serialize)]
pub struct Costs {
    /// Median of an empty timed span on this machine, ns (the clock read's own cost,
    /// inside every number below; not subtracted).
    pub timer_overhead_ns: u64,
    pub rows: Vec<CostRow>,
}

/// A comparison: the report, the costs, and one overlay plot per recording.
pub struct Comparison {
    pub report: CompareReport,
    pub costs: Costs,
    /// (file name, SVG) per recording.
    pub plots: Vec<(String, String)>,
}

/// The recording's columns eval reads, and its sidecar (as `evaluate` finds it).
pub struct Recording {
    pub table: Table,
    pub sidecar: Option<(PathBuf, events::Sidecar)>,
}

impl Recording {
    pub fn open(path: &Path, opts: &EvalOptions) -> Result<Recording, EvalError> {
        let table = Table::read(path, super::input_wanted)?;
        let sidecar_path = match &opts.sidecar {
            Some(p) => Some(p.clone()),
            None => Some(path.with_extension("json")).filter(|p| p.is_file()),
        };
        let sidecar = match sidecar_path {
            Some(p) => {
                let s = events::read_sidecar(&p)?;
                Some((p, s))
            }
            None => None,
        };
        Ok(Recording { table, sidecar })
    }
}

/// The estimate rows as the table `evaluate` would read from the estimate CSV.
pub fn estimate_table(name: &Path, rows: &[EstimateRow]) -> Result<Table, EvalError> {
    let n = rows.first().map_or(0, |r| r.tau_ext.len());
    let mut cols: Vec<(String, Vec<f64>)> = vec![("t".into(), rows.iter().map(|r| r.t).collect())];
    for i in 0..n {
        cols.push((format!("tau_ext_{}", i + 1), rows.iter().map(|r| r.tau_ext.get(i).copied().unwrap_or(f64::NAN)).collect()));
    }
    for (k, a) in ["fx", "fy", "fz", "mx", "my", "mz"].iter().enumerate() {
        cols.push((format!("fext_{a}"), rows.iter().map(|r| r.wrench[k]).collect()));
    }
    cols.push(("collision".into(), rows.iter().map(|r| if r.collision { 1.0 } else { 0.0 }).collect()));
    Table::from_columns(name, cols)
}

/// Scores one estimator's rows on a recording: eval's report on them, and the row.
pub fn score_run(rec: &Recording, name: &str, rows: &[EstimateRow], opts: &CompareOptions) -> Result<(Score, EvalReport), EvalError> {
    let label = PathBuf::from(format!("{}.{name}.estimate", rec.table.path.display()));
    let est = estimate_table(&label, rows)?;
    let sidecar = rec.sidecar.as_ref().map(|(p, s)| (p.as_path(), s));
    let report = super::evaluate_tables(&rec.table, &est, sidecar, &opts.eval)?;
    let score = score_source(&report, "estimate", name, opts);
    Ok((score, report))
}

/// The row of one source ("estimate" or "vendor") of an eval report.
fn score_source(report: &EvalReport, source: &str, label: &str, opts: &CompareOptions) -> Score {
    let all = report.table(source, Segment::All);
    let channels: Vec<ChannelScore> = all
        .map(|t| t.channels.iter().map(|c| ChannelScore { channel: c.channel.clone(), rmse: c.metrics.rmse, r: c.metrics.r }).collect())
        .unwrap_or_default();
    let f = all.and_then(|t| t.get("|F|"));
    let seg_rmse = |s: Segment| report.table(source, s).filter(|t| t.rows > 0).and_then(|t| t.get("|F|")).map(|m| m.rmse);
    let tau = channels
        .iter()
        .filter_map(|c| Some((c.channel.strip_prefix("tau_ext_")?.parse::<usize>().ok()?, c.rmse)))
        .filter(|(_, r)| r.is_finite())
        .max_by(|a, b| a.1.total_cmp(&b.1));

    let mut s = Score {
        source: label.to_string(),
        rows: all.map_or(0, |t| t.rows),
        channels,
        f_rmse: f.map(|m| m.rmse).filter(|v| v.is_finite()),
        f_r: f.and_then(|m| m.r),
        f_rmse_moving: seg_rmse(Segment::Moving),
        f_rmse_standing: seg_rmse(Segment::Standing),
        tau_rmse_max: tau.map(|t| t.1),
        tau_rmse_max_joint: tau.map(|t| t.0),
        ..Default::default()
    };

    if let Some(ch) = report.changes.iter().find(|c| c.source == source) {
        let w = &ch.windows;
        s.var_before = WindowStat::of(w.iter().map(|w| (w.var_before, w.n_before)));
        s.var_after = WindowStat::of(w.iter().map(|w| (w.var_after, w.n_after)));
        // The settled window: on the same matched series eval analysed.
        let (t, _, _, panels) = report.plot_series();
        let series = panels.iter().find(|p| p.0.starts_with("|F|")).and_then(|p| match source {
            "vendor" => p.3.map(|v| (p.1, v)),
            _ => Some((p.1, p.2)),
        });
        if let Some((truth, est)) = series {
            let times: Vec<f64> = w.iter().map(|w| w.t_change).collect();
            s.var_settled = WindowStat::of(times.iter().enumerate().map(|(i, &tc)| {
                let next = times.get(i + 1).copied().unwrap_or(f64::INFINITY);
                let (a, b) = (tc + opts.settle_delay, (tc + opts.settle_delay + opts.settle_window).min(next));
                metrics::variance((0..t.len()).filter(|&k| t[k] >= a && t[k] < b).map(|k| est[k] - truth[k]))
            }));
        }
        let eligible: Vec<_> = w.iter().filter(|w| w.truth_step.is_finite() && w.truth_step.abs() >= opts.eval.min_step).collect();
        let reached: Vec<f64> = eligible.iter().filter_map(|w| w.response_s).collect();
        s.responses_eligible = eligible.len();
        s.responses_reached = reached.len();
        s.response_mean_s = (!reached.is_empty()).then(|| reached.iter().sum::<f64>() / reached.len() as f64);
        s.response_max_s = reached.iter().copied().reduce(f64::max);
    }
    if source == "estimate" {
        if let Some(d) = &report.detection {
            s.detected = Some(d.detected);
            s.collisions = Some(d.scored);
            s.delay_mean_s = d.mean_delay_s;
            s.delay_max_s = d.max_delay_s;
            s.false_alarms = Some(d.false_alarms.len());
        }
    }
    s
}

/// Median, p99 (nearest rank) and max of step times.
fn cost_row(input: &Path, estimator: &str, joints: usize, ns: &[u64]) -> CostRow {
    let mut v = ns.to_vec();
    v.sort_unstable();
    let rank = |q: f64| -> Option<u64> {
        if v.is_empty() {
            return None;
        }
        let k = ((q * v.len() as f64).ceil() as usize).clamp(1, v.len()) - 1;
        Some(v[k])
    };
    CostRow {
        input: input.to_path_buf(),
        estimator: estimator.to_string(),
        joints,
        steps: v.len(),
        median_ns: rank(0.5),
        p99_ns: rank(0.99),
        max_ns: v.last().copied(),
        mean_ns: (!v.is_empty()).then(|| v.iter().map(|&x| x as f64).sum::<f64>() / v.len() as f64),
    }
}

/// Median wall time of an empty timed span, ns: what the clock itself adds to a step.
pub fn timer_overhead_ns() -> u64 {
    let mut v: Vec<u64> = (0..10_001)
        .map(|_| {
            let t0 = Instant::now();
            t0.elapsed().as_nanos() as u64
        })
        .collect();
    v.sort_unstable();
    v[v.len() / 2]
}

const PALETTE: [&str; 8] = ["#d62728", "#2ca02c", "#9467bd", "#ff7f0e", "#17becf", "#8c564b", "#e377c2", "#bcbd22"];

/// Runs every estimator on every recording through `run(recording, estimator)` and
/// scores it. A recording that cannot be read is an error; an estimator that fails on a
/// recording (unknown name, missing model file, a broken sample) is a row saying why.
pub fn compare(
    inputs: &[PathBuf],
    estimators: &[String],
    opts: &CompareOptions,
    mut run: impl FnMut(&Path, &str) -> Result<EstimatorRun, String>,
) -> Result<Comparison, EvalError> {
    if inputs.is_empty() || estimators.is_empty() {
        return Err(EvalError::Options("compare needs at least one recording and one estimator".into()));
    }
    if !(opts.settle_delay >= 0.0 && opts.settle_delay.is_finite() && opts.settle_window > 0.0 && opts.settle_window.is_finite()) {
        return Err(EvalError::Options("settled window: delay must be >= 0 and length > 0".into()));
    }
    let mut recordings = Vec::new();
    let mut cost_rows = Vec::new();
    let mut plots = Vec::new();
    for (ri, input) in inputs.iter().enumerate() {
        let rec = Recording::open(input, &opts.eval)?;
        let mut scores = Vec::new();
        let mut reports: Vec<(String, EvalReport)> = Vec::new();
        for name in estimators {
            let outcome = run(input, name).and_then(|r| {
                if r.rows.is_empty() {
                    let why = r.rejected.first().map(|e| format!(": first: {e}")).unwrap_or_default();
                    return Err(format!("no estimate rows ({} samples rejected{why})", r.rejected.len()));
                }
                Ok(r)
            });
            let r = match outcome {
                Ok(r) => r,
                Err(e) => {
                    scores.push(Score { source: name.clone(), error: Some(e), ..Default::default() });
                    continue;
                }
            };
            let joints = r.rows[0].tau_ext.len();
            cost_rows.push(cost_row(input, name, joints, &r.step_ns));
            match score_run(&rec, name, &r.rows, opts) {
                Ok((mut s, report)) => {
                    s.rejected = r.rejected.len();
                    s.first_rejection = r.rejected.first().cloned();
                    scores.push(s);
                    reports.push((name.clone(), report));
                }
                Err(e) => scores.push(Score { source: name.clone(), error: Some(e.to_string()), ..Default::default() }),
            }
        }
        let first = reports.first().map(|r| &r.1);
        let vendor = first.filter(|r| r.table("vendor", Segment::All).is_some()).map(|r| score_source(r, "vendor", "vendor", opts));
        let rs = RecordingScores {
            input: input.clone(),
            reference: first.map(|r| r.reference),
            reference_words: first.and_then(|r| r.tables.first()).map(|t| t.reference.clone()),
            rows: rec.table.len(),
            change_source: first.and_then(|r| r.change_source.clone()),
            change_times: first.and_then(|r| r.changes.first()).map(|c| c.windows.iter().map(|w| w.t_change).collect()).unwrap_or_default(),
            event_source: first.and_then(|r| r.detection.as_ref()).map(|d| d.event_source.clone()),
            estimators: scores,
            vendor,
            notes: first.map(|r| r.warnings.clone()).unwrap_or_default(),
        };
        if let Some(svg) = overlay_svg(input, &reports) {
            let stem = input.file_stem().map(|s| s.to_string_lossy().into_owned()).unwrap_or_else(|| "recording".into());
            plots.push((format!("{:02}_{stem}.svg", ri + 1), svg));
        }
        recordings.push(rs);
    }
    let summary = summarise(estimators, &recordings);
    Ok(Comparison {
        report: CompareReport { estimators: estimators.to_vec(), options: opts.clone(), recordings, summary },
        costs: Costs { timer_overhead_ns: timer_overhead_ns(), rows: cost_rows },
        plots,
    })
}

fn summarise(estimators: &[String], recordings: &[RecordingScores]) -> Vec<SummaryRow> {
    let find = |r: &RecordingScores, name: &str| r.estimators.iter().find(|s| s.source == name && s.error.is_none()).cloned();
    let has_direct = estimators.iter().any(|e| e == "direct");
    estimators
        .iter()
        .map(|name| {
            let scored: Vec<(Score, Option<Score>)> = recordings.iter().filter_map(|r| Some((find(r, name)?, find(r, "direct")))).collect();
            let f: Vec<f64> = scored.iter().filter_map(|(s, _)| s.f_rmse).collect();
            SummaryRow {
                estimator: name.clone(),
                recordings: scored.len(),
                failed: recordings.len() - scored.len(),
                f_rmse_mean: (!f.is_empty()).then(|| f.iter().sum::<f64>() / f.len() as f64),
                beats_direct: has_direct.then(|| {
                    scored
                        .iter()
                        .filter(|(s, d)| matches!((s.f_rmse, d.as_ref().and_then(|d| d.f_rmse)), (Some(a), Some(b)) if a < b))
                        .count()
                }),
                detected: scored.iter().filter_map(|(s, _)| s.detected).sum(),
                collisions: scored.iter().filter_map(|(s, _)| s.collisions).sum(),
                false_alarms: scored.iter().filter_map(|(s, _)| s.false_alarms).sum(),
            }
        })
        .collect()
}

/// Every estimator's panels over the first one's time axis (an estimator that skipped a
/// row has a gap there), the reference on top, the vendor's if the recording has it.
fn overlay_svg(input: &Path, reports: &[(String, EvalReport)]) -> Option<String> {
    let (_, first) = reports.first()?;
    let (t, truth_label, bands, panels) = first.plot_series();
    let index: HashMap<u64, usize> = t.iter().enumerate().map(|(k, &x)| ((x + 0.0).to_bits(), k)).collect();
    let mut out: Vec<plot::Panel> = panels
        .iter()
        .map(|(label, truth, _, _)| plot::Panel {
            y_label: label.to_string(),
            series: vec![plot::Series { label: truth_label.to_string(), color: plot::TRUTH_COLOR, values: truth.to_vec() }],
        })
        .collect();
    for (i, (name, report)) in reports.iter().enumerate() {
        let (te, _, _, pe) = report.plot_series();
        for (panel, (label, _, est, _)) in out.iter_mut().zip(&pe) {
            if panel.y_label != *label {
                continue;
            }
            let mut values = vec![f64::NAN; t.len()];
            for (k, &x) in te.iter().enumerate() {
                if let Some(&j) = index.get(&(x + 0.0).to_bits()) {
                    values[j] = est[k];
                }
            }
            panel.series.push(plot::Series { label: name.clone(), color: PALETTE[i % PALETTE.len()], values });
        }
    }
    for (panel, (_, _, _, vendor)) in out.iter_mut().zip(&panels) {
        if let Some(v) = vendor {
            panel.series.push(plot::Series { label: "vendor (controller)".into(), color: plot::VENDOR_COLOR, values: v.to_vec() });
        }
    }
    let name = input.file_name().map(|n| n.to_string_lossy().into_owned()).unwrap_or_default();
    Some(plot::time_series_svg(&format!("{name} — estimators vs {truth_label}"), t, &out, bands))
}

// ---- text, markdown, JSON ----

fn f3(v: Option<f64>) -> String {
    match v {
        Some(x) if x.is_finite() => format!("{x:.3}"),
        _ => "—".into(),
    }
}

fn r4(v: Option<f64>) -> String {
    match v {
        Some(x) if x.is_finite() => format!("{x:.4}"),
        _ => "—".into(),
    }
}

/// A variance with 4 significant digits ("—" when there is no window).
fn var(w: &WindowStat) -> String {
    match w.mean {
        Some(v) if v.is_finite() && v != 0.0 && (v.abs() >= 1e4 || v.abs() < 1e-3) => format!("{v:.3e}"),
        Some(v) if v.is_finite() => format!("{v:.4}"),
        _ => "—".into(),
    }
}

fn ms(v: Option<f64>) -> String {
    v.map_or_else(|| "—".into(), |s| format!("{:.1}", s * 1e3))
}

impl Score {
    /// The cells of the table, in [`COLUMNS`] order; `sensor`: the F/T-sensor layout
    /// (|F| moving / standing still instead of the axes).
    fn cells(&self, sensor: bool) -> Vec<String> {
        let ch = |name: &str| self.channels.iter().find(|c| c.channel == name).map(|c| c.rmse);
        let mut v = vec![self.source.clone()];
        if sensor {
            v.extend([f3(self.f_rmse_moving), f3(self.f_rmse_standing), "—".into()]);
        } else {
            v.extend([f3(ch("fx")), f3(ch("fy")), f3(ch("fz"))]);
        }
        v.push(f3(self.f_rmse));
        v.push(r4(self.f_r));
        v.push(match (self.tau_rmse_max, self.tau_rmse_max_joint) {
            (Some(r), Some(j)) => format!("{r:.3} (j{j})"),
            _ => "—".into(),
        });
        v.extend([var(&self.var_before), var(&self.var_after), var(&self.var_settled)]);
        v.push(if self.responses_eligible == 0 {
            "—".into()
        } else {
            format!("{} ({}/{})", ms(self.response_mean_s), self.responses_reached, self.responses_eligible)
        });
        v.push(ms(self.response_max_s));
        v.push(match (self.detected, self.collisions) {
            (Some(d), Some(c)) => format!("{d}/{c}"),
            _ => "—".into(),
        });
        v.push(ms(self.delay_mean_s));
        v.push(self.false_alarms.map_or_else(|| "—".into(), |n| n.to_string()));
        v
    }
}

fn headers(sensor: bool) -> Vec<&'static str> {
    let axes: [&'static str; 3] = if sensor { ["|F| mov.", "|F| still", "—"] } else { ["fx", "fy", "fz"] };
    let mut h = vec!["estimator"];
    h.extend(axes);
    h.extend(["|F|", "R |F|", "τ max", "var bef.", "var aft.", "var set.", "resp [ms]", "max [ms]", "detected", "delay [ms]", "f.a."]);
    h
}

const WIDTHS: [usize; 15] = [10, 8, 9, 8, 8, 7, 12, 10, 10, 10, 14, 9, 9, 10, 5];

fn is_sensor(r: &RecordingScores) -> bool {
    matches!(r.reference, Some(Reference::ForceSensor | Reference::NoContact))
}

impl fmt::Display for CompareReport {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        let o = &self.options;
        writeln!(f, "wrenchflow compare — {} × {} recording(s)", self.estimators.join(", "), self.recordings.len())?;
        writeln!(
            f,
            "  RMSE [N] per axis and |F| over all rows; R of |F|; τ max: largest τ_ext RMSE [N·m] over the joints; around each change of |F|: error variance [N²] before [t−{w}, t), after [t, t+{w}), settled [t+{d}, t+{e}) s, mean over the changes' windows; response: time to {p:.0} % of the step, mean (reached/steps ≥ {m} N) and max; detection at the default rule ({lim} N), delay mean, false alarms",
            w = o.eval.change_window,
            d = o.settle_delay,
            e = o.settle_delay + o.settle_window,
            p = o.eval.response_fraction * 100.0,
            m = o.eval.min_step,
            lim = o.eval.collision_limit_n,
        )?;
        for r in &self.recordings {
            writeln!(f)?;
            let changes = match &r.change_source {
                Some(s) => format!("{} change(s): {s}", r.change_times.len()),
                None => "no changes".into(),
            };
            writeln!(f, "{} — {} rows; {}; {changes}", r.input.display(), r.rows, r.reference_words.as_deref().unwrap_or("no reference"))?;
            let sensor = is_sensor(r);
            let row = |f: &mut fmt::Formatter<'_>, cells: Vec<String>| -> fmt::Result {
                let mut line = String::from(" ");
                for (k, c) in cells.iter().enumerate() {
                    let w = WIDTHS[k];
                    if k == 0 {
                        let _ = write!(line, " {c:<w$}");
                    } else {
                        let _ = write!(line, " {c:>w$}");
                    }
                }
                writeln!(f, "{}", line.trim_end())
            };
            row(f, headers(sensor).into_iter().map(String::from).collect())?;
            for s in r.estimators.iter().chain(&r.vendor) {
                match &s.error {
                    Some(e) => writeln!(f, "  {:<10} failed: {e}", s.source)?,
                    None => row(f, s.cells(sensor))?,
                }
            }
            for s in r.estimators.iter().filter(|s| s.rejected > 0) {
                writeln!(f, "  ({}: {} samples rejected; first: {})", s.source, s.rejected, s.first_rejection.as_deref().unwrap_or(""))?;
            }
        }
        writeln!(f)?;
        writeln!(f, "summary over the recordings")?;
        let direct = self.summary.iter().any(|s| s.beats_direct.is_some());
        writeln!(
            f,
            "  {:<10} {:>10} {:>7} {:>14} {:>13} {:>10} {:>6}",
            "estimator",
            "recordings",
            "failed",
            "mean |F| RMSE",
            if direct { "< direct" } else { "" },
            "detected",
            "f.a."
        )?;
        for s in &self.summary {
            writeln!(
                f,
                "  {:<10} {:>10} {:>7} {:>14} {:>13} {:>10} {:>6}",
                s.estimator,
                s.recordings,
                s.failed,
                f3(s.f_rmse_mean),
                s.beats_direct.map_or_else(String::new, |b| format!("{b}/{}", s.recordings)),
                format!("{}/{}", s.detected, s.collisions),
                s.false_alarms
            )?;
        }
        Ok(())
    }
}

impl CompareReport {
    pub fn to_json(&self) -> String {
        // Plain structs of numbers and strings; NaN becomes null.
        serde_json::to_string_pretty(self).unwrap_or_else(|e| format!("{{\"error\": \"{e}\"}}"))
    }

    /// The tables as Markdown (the accuracy part only: reproducible).
    pub fn to_markdown(&self) -> String {
        let mut s = String::new();
        let o = &self.options;
        let _ = writeln!(s, "# wrenchflow compare\n");
        let _ = writeln!(
            s,
            "Estimators: {}. RMSE [N] over all rows; R of |F|; τ max = largest τ_ext RMSE [N·m] over the joints. Around each change of |F|: error variance [N²] before [t−{w}, t), after [t, t+{w}), settled [t+{d}, t+{e}) s (mean over the changes' windows of ≥ {n} samples); response = time to {p:.0} % of the step, mean (reached/steps) and max; detection at the default rule ({lim} N).\n",
            self.estimators.join(", "),
            w = o.eval.change_window,
            d = o.settle_delay,
            e = o.settle_delay + o.settle_window,
            n = MIN_WINDOW_SAMPLES,
            p = o.eval.response_fraction * 100.0,
            lim = o.eval.collision_limit_n,
        );
        for r in &self.recordings {
            let sensor = is_sensor(r);
            let changes = match &r.change_source {
                Some(c) => format!("{} change(s): {c}", r.change_times.len()),
                None => "no changes".into(),
            };
            let _ = writeln!(
                s,
                "## `{}`\n\n{} rows; {}; {changes}\n",
                r.input.display(),
                r.rows,
                r.reference_words.as_deref().unwrap_or("no reference")
            );
            // `|` inside a cell (|F|) would end it: escaped.
            let h: Vec<String> = headers(sensor).iter().map(|c| c.replace('|', "\\|")).collect();
            let _ = writeln!(s, "| {} |", h.join(" | "));
            let _ =
                writeln!(s, "|{}|", h.iter().enumerate().map(|(k, _)| if k == 0 { "---" } else { "---:" }).collect::<Vec<_>>().join("|"));
            for e in r.estimators.iter().chain(&r.vendor) {
                match &e.error {
                    Some(err) => {
                        let _ = writeln!(s, "| {} | failed: {} |{}", e.source, err.replace('|', "\\|"), " |".repeat(h.len() - 2));
                    }
                    None => {
                        let cells: Vec<String> = e.cells(sensor).iter().map(|c| c.replace('|', "\\|")).collect();
                        let _ = writeln!(s, "| {} |", cells.join(" | "));
                    }
                }
            }
            let _ = writeln!(s);
        }
        let _ = writeln!(s, "## Summary\n\n| estimator | recordings | failed | mean \\|F\\| RMSE | < direct | detected | f.a. |\n|---|---:|---:|---:|---:|---:|---:|");
        for e in &self.summary {
            let _ = writeln!(
                s,
                "| {} | {} | {} | {} | {} | {}/{} | {} |",
                e.estimator,
                e.recordings,
                e.failed,
                f3(e.f_rmse_mean),
                e.beats_direct.map_or_else(|| "—".into(), |b| format!("{b}/{}", e.recordings)),
                e.detected,
                e.collisions,
                e.false_alarms
            );
        }
        s
    }
}

impl Costs {
    pub fn to_json(&self) -> String {
        serde_json::to_string_pretty(self).unwrap_or_else(|e| format!("{{\"error\": \"{e}\"}}"))
    }
}

impl fmt::Display for Costs {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        writeln!(
            f,
            "cost per step [ns] — wall time around Estimator::step on this machine (varies between runs; not part of the reproducible table); timer overhead ≈ {} ns included",
            self.timer_overhead_ns
        )?;
        writeln!(
            f,
            "  {:<10} {:<40} {:>6} {:>8} {:>8} {:>8} {:>9} {:>9}",
            "estimator", "recording", "joints", "steps", "median", "p99", "max", "mean"
        )?;
        let mut rows: Vec<&CostRow> = self.rows.iter().collect();
        // Grouped by estimator, in the order they were compared.
        let mut order: Vec<&str> = Vec::new();
        for r in &rows {
            if !order.contains(&r.estimator.as_str()) {
                order.push(&r.estimator);
            }
        }
        rows.sort_by_key(|r| order.iter().position(|o| *o == r.estimator));
        let o = |v: Option<u64>| v.map_or_else(|| "—".into(), |x| x.to_string());
        for r in rows {
            writeln!(
                f,
                "  {:<10} {:<40} {:>6} {:>8} {:>8} {:>8} {:>9} {:>9}",
                r.estimator,
                r.input.display(),
                r.joints,
                r.steps,
                o(r.median_ns),
                o(r.p99_ns),
                o(r.max_ns),
                r.mean_ns.map_or_else(|| "—".into(), |m| format!("{m:.0}"))
            )?;
        }
        Ok(())
    }
}

impl Comparison {
    /// Writes `compare.json`, `compare.md` (reproducible), `cost.json` and the plots into
    /// `dir` (created if missing); returns the paths written.
    pub fn write_outputs(&self, dir: &Path) -> Result<Vec<PathBuf>, EvalError> {
        std::fs::create_dir_all(dir).map_err(|e| EvalError::Io { path: dir.to_path_buf(), source: e })?;
        let mut md = self.report.to_markdown();
        let _ = write!(md, "\n## Cost per step (machine-dependent, not reproducible)\n\n```\n{}```\n", self.costs);
        let mut files = vec![
            ("compare.json".to_string(), self.report.to_json()),
            ("compare.md".to_string(), md),
            ("cost.json".to_string(), self.costs.to_json()),
        ];
        files.extend(self.plots.iter().cloned());
        let mut out = Vec::new();
        for (name, text) in files {
            let path = dir.join(&name);
            std::fs::write(&path, text).map_err(|e| EvalError::Io { path: path.clone(), source: e })?;
            out.push(path);
        }
        Ok(out)
    }
}
