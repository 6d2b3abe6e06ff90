//! `wrenchflow eval`: how well an estimate (the CSV `wrenchflow estimate` writes) agrees
//! with the ground truth of the recording it was computed from.
//!
//! The reference is the simulation's truth (`fext_*`, `tau_ext_*`: compared per axis, per
//! joint and as |F|, |M|) or, for the real UR5, the external F/T sensor (`ft_*`, in its
//! own frame: compared as |F|, both sides tared over their first samples, exactly as the
//! data README computes "UR's own: 8.0 N |F| RMSE"; the controller's `vendor_*` estimate
//! is scored the same way beside ours). Rows are matched on `t` exactly. The metrics are
//! those of the papers (R, α, β, MAE, RMSE, MSE; error variance before/after a change,
//! response time), split into moving / standing still when the recording has `qd_*`,
//! plus collision-detection delay, misses and false alarms against the truth's events.
//!
//! ```no_run
//! # use wrenchflow_offline::eval::{evaluate, EvalOptions};
//! # use std::path::Path;
//! let report = evaluate(Path::new("rec.csv"), Path::new("est.csv"), &EvalOptions::default()).unwrap();
//! println!("{report}");
//! report.write_outputs(Path::new("report_dir")).unwrap();
//! ```

pub mod compare;
pub mod csv;
pub mod events;
pub mod metrics;
pub mod plot;
mod report;

use std::collections::HashMap;
use std::path::{Path, PathBuf};

use serde::Serialize;

pub use events::{ChangeWindow, Detection, Event, EventDetection};
pub use metrics::Metrics;

use self::csv::Table;

/// What [`EvalReport::plot_series`] gives: time, the reference's label, the event bands,
/// and per panel (y label, reference, estimate, vendor).
pub type PlotSeries<'a> = (&'a [f64], &'a str, &'a [(f64, f64)], Vec<(&'a str, &'a [f64], &'a [f64], Option<&'a [f64]>)>);

/// Everything that can go wrong; each names the file, and where it can the line and
/// column.
#[derive(Debug, thiserror::Error)]
pub enum EvalError {
    #[error("{}: {source}", path.display())]
    Io { path: PathBuf, source: std::io::Error },
    #[error("{}:{line}{}: {message}", path.display(), column.as_ref().map(|c| format!(", column `{c}`")).unwrap_or_default())]
    Csv { path: PathBuf, line: u64, column: Option<String>, message: String },
    #[error("{}: no column `{column}`", path.display())]
    MissingColumn { path: PathBuf, column: String },
    #[error("{}: no reference to compare with: needs truth `fext_fx..fext_mz` / `tau_ext_1..n` (simulation) or an F/T sensor `ft_fx, ft_fy, ft_fz`", path.display())]
    NoReference { path: PathBuf },
    #[error("{}: sidecar: {message}", path.display())]
    Sidecar { path: PathBuf, message: String },
    #[error("no estimate row matches a recording row by `t` (recording {}, estimate {}){hint}", input.display(), estimate.display())]
    NoMatchedRows { input: PathBuf, estimate: PathBuf, hint: String },
    #[error("invalid option: {0}")]
    Options(String),
    #[error("{}: {message}", path.display())]
    Output { path: PathBuf, message: String },
}

/// Options of one evaluation. `Default` is what the CLI uses without flags.
#[derive(Debug, Clone, Serialize)]
pub struct EvalOptions {
    /// Only rows with `from <= t <= to` are scored (the tare still uses the first rows
    /// of the file: it must see the unloaded start).
    pub from: Option<f64>,
    pub to: Option<f64>,
    /// A row is "moving" when max_i |qd_i| exceeds this, else "standing still" (rad/s).
    pub standstill_qd: f64,
    /// Samples averaged for the tare of each side in F/T-sensor mode (the README's 20).
    pub tare_samples: usize,
    /// A detection counts for an event until this long after the event's end (s); a
    /// collision flag rising outside every [onset, end + tolerance] is a false alarm.
    /// Events less than this apart are merged into one.
    pub detection_tolerance: f64,
    /// Only events whose reference |F| exceeds this are collisions to detect (N; the
    /// default rule's 35 N). Lighter loads are reported as "not a collision", and a flag
    /// during one counts as a false alarm. 0 counts every event.
    pub collision_limit_n: f64,
    /// Half-window W of the error-variance comparison before/after a change (s).
    pub change_window: f64,
    /// Change times given explicitly; otherwise from the sidecar, the `contact` column,
    /// or steps of the reference |F|.
    pub change_times: Option<Vec<f64>>,
    /// Fraction of the truth's step the estimate must reach for the response time.
    pub response_fraction: f64,
    /// Smallest |F| step (N) that is a change for step detection and response time.
    pub min_step: f64,
    /// F/T-sensor mode, no `contact` column: a load acts while the tared sensor |F|
    /// exceeds this (N).
    pub contact_threshold: f64,
    /// Sidecar JSON with the events; `None`: the recording's path with `.json`, if it
    /// exists.
    pub sidecar: Option<PathBuf>,
    /// The recording is known to have no contact (free motion): when it carries neither
    /// truth nor an F/T sensor, the reference wrench is zero, so every newton is error
    /// and every collision flag a false alarm (`Reference::NoContact`).
    pub no_contact: bool,
}

impl Default for EvalOptions {
    fn default() -> Self {
        EvalOptions {
            from: None,
            to: None,
            standstill_qd: 0.01,
            tare_samples: 20,
            detection_tolerance: 0.1,
            collision_limit_n: crate::safety::CollisionRule::default().force_limit_n,
            change_window: 0.5,
            change_times: None,
            response_fraction: 0.9,
            min_step: 2.0,
            contact_threshold: 5.0,
            sidecar: None,
            no_contact: false,
        }
    }
}

impl EvalOptions {
    fn check(&self) -> Result<(), EvalError> {
        let bad = |m: &str| Err(EvalError::Options(m.to_string()));
        if let (Some(a), Some(b)) = (self.from, self.to) {
            if a > b {
                return bad("--from must not be after --to");
            }
        }
        if self.from.is_some_and(|v| !v.is_finite()) || self.to.is_some_and(|v| !v.is_finite()) {
            return bad("--from/--to must be finite");
        }
        if self.standstill_qd.is_nan() || self.standstill_qd < 0.0 {
            return bad("standstill threshold must be >= 0");
        }
        if !(self.collision_limit_n >= 0.0 && self.collision_limit_n.is_finite()) {
            return bad("collision limit must be finite and >= 0");
        }
        if !(self.detection_tolerance >= 0.0 && self.detection_tolerance.is_finite()) {
            return bad("detection tolerance must be finite and >= 0");
        }
        if !(self.change_window > 0.0 && self.change_window.is_finite()) {
            return bad("change window must be finite and > 0");
        }
        if !(self.response_fraction > 0.0 && self.response_fraction <= 1.0) {
            return bad("response fraction must be in (0, 1]");
        }
        if [self.min_step, self.contact_threshold].iter().any(|v| v.is_nan() || *v < 0.0) {
            return bad("thresholds must be >= 0");
        }
        if self.change_times.as_ref().is_some_and(|c| c.iter().any(|v| !v.is_finite())) {
            return bad("change times must be finite");
        }
        Ok(())
    }
}

/// What the estimate was compared with.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum Reference {
    /// Simulation truth `fext_*` / `tau_ext_*`.
    SimTruth,
    /// External F/T sensor `ft_*`, magnitudes, both sides tared.
    ForceSensor,
    /// None, by the user's word (`no_contact`): a zero wrench, |F| compared as with a
    /// sensor (estimate and vendor tared).
    NoContact,
}

/// Which rows a table covers.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum Segment {
    All,
    /// max |qd| above the threshold.
    Moving,
    Standing,
}

impl Segment {
    pub fn name(self) -> &'static str {
        match self {
            Segment::All => "all",
            Segment::Moving => "moving",
            Segment::Standing => "standing still",
        }
    }
}

#[derive(Debug, Clone, Serialize)]
pub struct ChannelMetrics {
    pub channel: String,
    #[serde(flatten)]
    pub metrics: Metrics,
}

/// Metrics of one source (our estimate, or the vendor's) on one segment.
#[derive(Debug, Clone, Serialize)]
pub struct MetricTable {
    /// "estimate" or "vendor".
    pub source: String,
    /// What it is compared with, in words.
    pub reference: String,
    pub segment: Segment,
    pub rows: usize,
    pub channels: Vec<ChannelMetrics>,
}

impl MetricTable {
    pub fn get(&self, channel: &str) -> Option<&Metrics> {
        self.channels.iter().find(|c| c.channel == channel).map(|c| &c.metrics)
    }
}

/// How the two files' rows matched.
#[derive(Debug, Clone, Default, Serialize)]
pub struct RowCounts {
    pub input_rows: usize,
    pub estimate_rows: usize,
    /// Estimate rows whose `t` is a recording row's `t`.
    pub matched: usize,
    /// Estimate rows whose `t` is in no recording row.
    pub estimate_unmatched: usize,
    /// Recording rows without an estimate row (e.g. a stage rejected the sample).
    pub input_without_estimate: usize,
    /// Matched rows inside --from/--to: the rows scored.
    pub scored: usize,
    /// Of those, moving / standing still (absent without `qd_*`).
    pub moving: Option<usize>,
    pub standing: Option<usize>,
}

/// Error variance and response around the changes, for one source.
#[derive(Debug, Clone, Serialize)]
pub struct ChangeTable {
    pub source: String,
    pub channel: String,
    pub windows: Vec<ChangeWindow>,
}

/// The result of one evaluation. `Display` prints it; `write_outputs` writes
/// `report.json`, `wrench.svg` and `scatter.svg`.
#[derive(Debug, Clone, Serialize)]
pub struct EvalReport {
    pub input: PathBuf,
    pub estimate: PathBuf,
    pub reference: Reference,
    pub options: EvalOptions,
    pub rows: RowCounts,
    /// For each source, the segment tables: all, then moving and standing still.
    pub tables: Vec<MetricTable>,
    /// Where the change times came from; `None` if there are none.
    pub change_source: Option<String>,
    pub changes: Vec<ChangeTable>,
    /// `None` when the estimate has no `collision` column.
    pub detection: Option<Detection>,
    /// Things the caller should know that are not errors (columns compared partially,
    /// rows unmatched, splits unavailable).
    pub warnings: Vec<String>,
    #[serde(skip)]
    plot: PlotData,
}

/// (label, truth, estimate, vendor) of one time-series panel.
type PlotPanel = (String, Vec<f64>, Vec<f64>, Option<Vec<f64>>);

/// The matched, windowed series the plots draw.
#[derive(Debug, Clone, Default)]
struct PlotData {
    t: Vec<f64>,
    panels: Vec<PlotPanel>,
    truth_label: String,
    bands: Vec<(f64, f64)>,
}

impl EvalReport {
    /// The table of `source` ("estimate" / "vendor") on `segment`.
    pub fn table(&self, source: &str, segment: Segment) -> Option<&MetricTable> {
        self.tables.iter().find(|t| t.source == source && t.segment == segment)
    }

    /// Metrics of one channel ("fx", "|F|", "tau_ext_3", …) over all scored rows.
    pub fn metrics(&self, source: &str, channel: &str) -> Option<&Metrics> {
        self.table(source, Segment::All)?.get(channel)
    }

    /// The matched series `wrench_svg` draws: time, the reference's label, the event
    /// bands and per panel (y label, reference, estimate, vendor) — for plots that
    /// overlay several estimates (`compare`).
    pub fn plot_series(&self) -> PlotSeries<'_> {
        let p = &self.plot;
        let panels = p.panels.iter().map(|(l, tr, e, v)| (l.as_str(), tr.as_slice(), e.as_slice(), v.as_deref())).collect();
        (&p.t, &p.truth_label, &p.bands, panels)
    }

    pub fn to_json(&self) -> String {
        // Serialising plain structs of numbers and strings cannot fail; NaN becomes null.
        serde_json::to_string_pretty(self).unwrap_or_else(|e| format!("{{\"error\": \"{e}\"}}"))
    }

    /// The stacked time series of estimate against truth (fx, fy, fz, |F|; |F| only for
    /// an F/T sensor, whose frame is not the base frame).
    pub fn wrench_svg(&self) -> String {
        let p = &self.plot;
        let panels: Vec<plot::Panel> = p
            .panels
            .iter()
            .map(|(label, truth, est, vendor)| {
                let mut series = vec![
                    plot::Series { label: p.truth_label.clone(), color: plot::TRUTH_COLOR, values: truth.clone() },
                    plot::Series { label: "estimate".into(), color: plot::ESTIMATE_COLOR, values: est.clone() },
                ];
                if let Some(v) = vendor {
                    series.push(plot::Series { label: "vendor (controller)".into(), color: plot::VENDOR_COLOR, values: v.clone() });
                }
                plot::Panel { y_label: label.clone(), series }
            })
            .collect();
        let title = format!("{} — estimate vs {}", file_name(&self.estimate), p.truth_label);
        plot::time_series_svg(&title, &p.t, &panels, &p.bands)
    }

    /// Estimate |F| against reference |F| with the fitted line.
    pub fn scatter_svg(&self) -> String {
        let p = &self.plot;
        let (truth, est) = p.panels.iter().find(|x| x.0.starts_with("|F|")).map(|x| (&x.1[..], &x.2[..])).unwrap_or((&[], &[]));
        let m = self.metrics("estimate", "|F|");
        let fit = m.and_then(|m| Some((m.slope?, m.intercept?)));
        let label = match m {
            Some(Metrics { slope: Some(a), intercept: Some(b), r, .. }) => {
                format!(
                    "fit: est = {a:.4}·truth {} {:.4} N{}",
                    if *b < 0.0 { '-' } else { '+' },
                    b.abs(),
                    r.map(|r| format!(", R = {r:.4}")).unwrap_or_default()
                )
            }
            _ => String::new(),
        };
        plot::scatter_svg(
            &format!("|F|: estimate vs {}", p.truth_label),
            &format!("{} |F| [N]", p.truth_label),
            "estimate |F| [N]",
            truth,
            est,
            fit,
            &label,
        )
    }

    /// Writes `report.json`, `wrench.svg` and `scatter.svg` into `dir` (created if
    /// missing); returns the paths written.
    pub fn write_outputs(&self, dir: &Path) -> Result<Vec<PathBuf>, EvalError> {
        std::fs::create_dir_all(dir).map_err(|e| EvalError::Io { path: dir.to_path_buf(), source: e })?;
        let files = [("report.json", self.to_json()), ("wrench.svg", self.wrench_svg()), ("scatter.svg", self.scatter_svg())];
        let mut out = Vec::new();
        for (name, text) in files {
            let path = dir.join(name);
            std::fs::write(&path, text).map_err(|e| EvalError::Io { path: path.clone(), source: e })?;
            out.push(path);
        }
        Ok(out)
    }
}

fn file_name(p: &Path) -> String {
    p.file_name().map(|n| n.to_string_lossy().into_owned()).unwrap_or_else(|| p.display().to_string())
}

const AXES: [&str; 6] = ["fx", "fy", "fz", "mx", "my", "mz"];

/// `{prefix}{digits}` (so `qd_` matches `qd_3` but not `qd_target_3`).
fn is_indexed(name: &str, prefix: &str) -> bool {
    name.strip_prefix(prefix).is_some_and(|s| !s.is_empty() && s.bytes().all(|b| b.is_ascii_digit()))
}

pub(crate) fn input_wanted(name: &str) -> bool {
    name == "t"
        || name == "contact"
        || name.starts_with("fext_")
        || name.starts_with("ft_")
        || name.starts_with("vendor_")
        || is_indexed(name, "tau_ext_")
        || is_indexed(name, "qd_")
}

pub(crate) fn estimate_wanted(name: &str) -> bool {
    name == "t" || name == "collision" || name.starts_with("fext_") || is_indexed(name, "tau_ext_")
}

/// One compared channel over the scored rows.
struct Channel {
    name: String,
    truth: Vec<f64>,
    est: Vec<f64>,
}

/// Evaluates the estimate CSV against the recording it was computed from.
pub fn evaluate(input: &Path, estimate: &Path, opts: &EvalOptions) -> Result<EvalReport, EvalError> {
    opts.check()?;
    let rec = Table::read(input, input_wanted)?;
    let est = Table::read(estimate, estimate_wanted)?;
    let sidecar_path = match &opts.sidecar {
        Some(p) => Some(p.clone()),
        None => Some(input.with_extension("json")).filter(|p| p.is_file()),
    };
    let sidecar = sidecar_path.as_deref().map(events::read_sidecar).transpose()?;
    evaluate_tables(&rec, &est, sidecar.as_ref().map(|s| (sidecar_path.as_deref().unwrap_or(input), s)), opts)
}

/// [`evaluate`] on tables already read (and the sidecar, if any, with its path).
pub fn evaluate_tables(
    rec: &Table,
    est: &Table,
    sidecar: Option<(&Path, &events::Sidecar)>,
    opts: &EvalOptions,
) -> Result<EvalReport, EvalError> {
    opts.check()?;
    let mut warnings = Vec::new();
    let rt = rec.require("t")?;
    let et = est.require("t")?;
    check_times(rec, rt, true)?;
    check_times(est, et, false)?;

    // Match on the exact value of t: the estimate copies the recording's t.
    let key = |t: f64| (t + 0.0).to_bits(); // + 0.0 folds -0 into 0
    let index: HashMap<u64, usize> = rt.iter().enumerate().map(|(k, &t)| (key(t), k)).collect();
    let mut est_of = vec![None; rt.len()];
    let mut unmatched = Vec::new();
    for (j, &t) in et.iter().enumerate() {
        match index.get(&key(t)) {
            Some(&k) => est_of[k] = Some(j),
            None => unmatched.push(j),
        }
    }
    let matched = rt.len() - est_of.iter().filter(|e| e.is_none()).count();
    if matched == 0 {
        let hint = match (rt.first(), et.first()) {
            (Some(a), Some(b)) => format!("; first t: recording {a:?}, estimate {b:?}"),
            _ => String::new(),
        };
        return Err(EvalError::NoMatchedRows { input: rec.path.clone(), estimate: est.path.clone(), hint });
    }
    if let Some(&j) = unmatched.first() {
        warnings.push(format!(
            "{} estimate rows have a t that is in no recording row (first: line {}, t = {:?})",
            unmatched.len(),
            est.line(j),
            et[j]
        ));
    }

    // Reference.
    let has3 = |t: &Table, p: &str| ["fx", "fy", "fz"].iter().all(|a| t.has(&format!("{p}{a}")));
    let n_tau_rec = rec.family_len("tau_ext_");
    let reference = if has3(rec, "fext_") || n_tau_rec > 0 {
        Reference::SimTruth
    } else if has3(rec, "ft_") {
        Reference::ForceSensor
    } else if opts.no_contact {
        Reference::NoContact
    } else {
        return Err(EvalError::NoReference { path: rec.path.clone() });
    };

    // Scored rows: matched and in the window, in recording order.
    let in_window = |t: f64| !opts.from.is_some_and(|f| t < f) && !opts.to.is_some_and(|to| t > to);
    let rows: Vec<(usize, usize)> = (0..rt.len()).filter_map(|k| Some((k, est_of[k]?))).filter(|&(k, _)| in_window(rt[k])).collect();
    if rows.is_empty() {
        return Err(EvalError::Options(format!(
            "no matched rows inside the window [{}, {}]",
            opts.from.map_or("-∞".into(), |v| v.to_string()),
            opts.to.map_or("∞".into(), |v| v.to_string())
        )));
    }
    let t: Vec<f64> = rows.iter().map(|&(k, _)| rt[k]).collect();
    let pick_rec = |c: &[f64]| rows.iter().map(|&(k, _)| c[k]).collect::<Vec<f64>>();
    let pick_est = |c: &[f64]| rows.iter().map(|&(_, j)| c[j]).collect::<Vec<f64>>();
    // Estimate columns in recording order (for the tare, which must see the file's start).
    let est_matched = |c: &[f64]| (0..rt.len()).filter_map(|k| est_of[k].map(|j| c[j])).collect::<Vec<f64>>();
    let matched_index_of_row: Vec<usize> = {
        // Position of each scored row among all matched rows, to cut tared columns.
        let mut pos = Vec::with_capacity(rows.len());
        let mut m = 0usize;
        let mut r = rows.iter().peekable();
        for (k, e) in est_of.iter().enumerate() {
            if e.is_some() {
                if r.peek().is_some_and(|&&(rk, _)| rk == k) {
                    pos.push(m);
                    r.next();
                }
                m += 1;
            }
        }
        pos
    };

    let est_f = |a: &str| est.require(&format!("fext_{a}"));
    let mut channels: Vec<Channel> = Vec::new();
    let mut vendor_channels: Vec<Channel> = Vec::new();
    let truth_label;
    let mut plot_panels = Vec::new();
    let mut events_found: Option<(String, Vec<Event>)> = None;
    let mut contact_flags: Option<Vec<bool>> = None;

    match reference {
        Reference::SimTruth => {
            truth_label = "truth".to_string();
            if has3(rec, "fext_") {
                let mut full = true;
                for a in AXES {
                    let (Some(tc), Some(ec)) = (rec.col(&format!("fext_{a}")), est.col(&format!("fext_{a}"))) else {
                        if ["fx", "fy", "fz"].contains(&a) {
                            est_f(a)?; // the forces are required: error naming the column
                        }
                        full = false;
                        continue;
                    };
                    channels.push(Channel { name: a.to_string(), truth: pick_rec(tc), est: pick_est(ec) });
                }
                let norm = |p: &str, t: &Table, m: &[&str; 3], sel: &dyn Fn(&[f64]) -> Vec<f64>| -> Option<Vec<f64>> {
                    let c: Vec<&[f64]> = m.iter().map(|a| t.col(&format!("{p}{a}"))).collect::<Option<_>>()?;
                    Some(metrics::norm3(&sel(c[0]), &sel(c[1]), &sel(c[2])))
                };
                let (tf, ef) = (norm("fext_", rec, &["fx", "fy", "fz"], &pick_rec), norm("fext_", est, &["fx", "fy", "fz"], &pick_est));
                if let (Some(tf), Some(ef)) = (tf, ef) {
                    channels.push(Channel { name: "|F|".into(), truth: tf, est: ef });
                }
                let (tm, em) = (norm("fext_", rec, &["mx", "my", "mz"], &pick_rec), norm("fext_", est, &["mx", "my", "mz"], &pick_est));
                if let (Some(tm), Some(em)) = (tm, em) {
                    channels.push(Channel { name: "|M|".into(), truth: tm, est: em });
                }
                if !full {
                    warnings.push("moment columns missing on one side: moments not compared".into());
                }
                for name in ["fx", "fy", "fz", "|F|"] {
                    if let Some(c) = channels.iter().find(|c| c.name == name) {
                        let unit = if name == "|F|" { "|F| [N]".to_string() } else { format!("{name} [N]") };
                        plot_panels.push((unit, c.truth.clone(), c.est.clone(), None));
                    }
                }
            }
            let n_tau_est = est.family_len("tau_ext_");
            let n = n_tau_rec.min(n_tau_est);
            if n_tau_rec != n_tau_est {
                warnings.push(format!("recording has {n_tau_rec} tau_ext columns, estimate {n_tau_est}: compared {n}"));
            }
            for i in 1..=n {
                let name = format!("tau_ext_{i}");
                if let (Some(tc), Some(ec)) = (rec.col(&name), est.col(&name)) {
                    channels.push(Channel { name, truth: pick_rec(tc), est: pick_est(ec) });
                }
            }
            if channels.is_empty() {
                return Err(EvalError::MissingColumn { path: est.path.clone(), column: "fext_fx or tau_ext_1".into() });
            }
            if let Some(c) = rec.col("contact") {
                contact_flags = Some(pick_rec(c).iter().map(|&v| v > 0.5).collect());
            }
        }
        Reference::ForceSensor | Reference::NoContact => {
            let n_tare = opts.tare_samples;
            let ft = if reference == Reference::ForceSensor {
                truth_label = "F/T sensor (tared)".to_string();
                let (fx, fy, fz) = (rec.require("ft_fx")?, rec.require("ft_fy")?, rec.require("ft_fz")?);
                metrics::tared_norm(fx, fy, fz, n_tare)
            } else {
                truth_label = "no contact (zero)".to_string();
                vec![0.0; rec.len()]
            };
            let (ex, ey, ez) = (est_f("fx")?, est_f("fy")?, est_f("fz")?);
            // Our side is tared over its own first matched rows, as the vendor's and the
            // sensor's over the recording's first rows.
            let ef = metrics::tared_norm(&est_matched(ex), &est_matched(ey), &est_matched(ez), n_tare);
            let truth = pick_rec(&ft);
            let est_norm: Vec<f64> = matched_index_of_row.iter().map(|&m| ef[m]).collect();
            let mut vendor = None;
            if has3(rec, "vendor_") {
                let (vx, vy, vz) = (rec.require("vendor_fx")?, rec.require("vendor_fy")?, rec.require("vendor_fz")?);
                let v = pick_rec(&metrics::tared_norm(vx, vy, vz, n_tare));
                vendor_channels.push(Channel { name: "|F|".into(), truth: truth.clone(), est: v.clone() });
                vendor = Some(v);
            }
            plot_panels.push(("|F| (tared) [N]".to_string(), truth.clone(), est_norm.clone(), vendor));
            channels.push(Channel { name: "|F|".into(), truth, est: est_norm });
            if rec.len() < n_tare {
                warnings.push(format!("only {} rows: tared over fewer than {n_tare} samples", rec.len()));
            }
            if reference == Reference::NoContact {
                // No load at all: every collision flag is a false alarm.
                events_found = Some(("no contact (by --no-contact)".into(), Vec::new()));
            } else if rec.has("contact") {
                contact_flags = rec.col("contact").map(|c| pick_rec(c).iter().map(|&v| v > 0.5).collect());
            } else {
                let tf = &channels[0].truth;
                let ev = events::events_from_flags(&t, |k| tf[k] > opts.contact_threshold);
                events_found = Some((format!("F/T sensor |F| > {} N", opts.contact_threshold), ev));
            }
        }
    }

    // Events: sidecar first (exact times), then the contact column.
    if let Some((path, sc)) = sidecar {
        if let Some((name, ev)) = sc.events() {
            events_found = Some((format!("{name} ({})", file_name(path)), ev));
        }
    }
    if events_found.is_none() {
        if let Some(flags) = &contact_flags {
            events_found = Some(("contact column".into(), events::events_from_flags(&t, |k| flags[k])));
        }
    }

    // Loads separated by less than the tolerance are one event (sim-ur5 contact_surface
    // lists one contact as two intervals 1 ms apart); a flag there is not a new detection.
    let events_found = events_found.map(|(name, ev)| (name, events::merge_close(ev, opts.detection_tolerance)));

    // Moving / standing still.
    let n_qd = rec.family_len("qd_");
    let moving: Option<Vec<Option<bool>>> = (n_qd > 0).then(|| {
        let cols: Vec<&[f64]> = (1..=n_qd).filter_map(|i| rec.col(&format!("qd_{i}"))).collect();
        rows.iter()
            .map(|&(k, _)| {
                let m = cols.iter().map(|c| c[k].abs()).fold(0.0f64, |a, b| if b.is_nan() || a.is_nan() { f64::NAN } else { a.max(b) });
                // A row with a non-finite qd belongs to neither segment.
                m.is_finite().then_some(m > opts.standstill_qd)
            })
            .collect()
    });
    if moving.is_none() {
        warnings.push("recording has no qd_* columns: no moving / standing-still split".into());
    }

    let reference_words = match reference {
        Reference::SimTruth => "simulation truth (fext_*, tau_ext_*)".to_string(),
        Reference::ForceSensor => format!("F/T sensor |F|, both sides tared over the first {} samples", opts.tare_samples),
        Reference::NoContact => format!("no contact (zero wrench, --no-contact), |F| tared over the first {} samples", opts.tare_samples),
    };
    let mut tables = Vec::new();
    for (source, chans) in [("estimate", &channels), ("vendor", &vendor_channels)] {
        if chans.is_empty() {
            continue;
        }
        let mut segs = vec![(Segment::All, None)];
        if moving.is_some() {
            segs.push((Segment::Moving, Some(true)));
            segs.push((Segment::Standing, Some(false)));
        }
        for (segment, want) in segs {
            let sel = |k: usize| want.is_none() || moving.as_ref().is_some_and(|m| m[k] == want);
            let n_rows = (0..t.len()).filter(|&k| sel(k)).count();
            let channels = chans
                .iter()
                .map(|c| ChannelMetrics {
                    channel: c.name.clone(),
                    metrics: metrics::compute_iter((0..t.len()).filter(|&k| sel(k)).map(|k| (c.truth[k], c.est[k]))),
                })
                .collect();
            tables.push(MetricTable { source: source.into(), reference: reference_words.clone(), segment, rows: n_rows, channels });
        }
    }

    // Changes.
    let (change_source, change_times): (Option<String>, Vec<f64>) = if let Some(c) = &opts.change_times {
        (Some("given".into()), c.clone())
    } else if let Some((name, ev)) = &events_found {
        (Some(format!("onsets and ends of the events ({name})")), ev.iter().flat_map(|e| [e.onset, e.end]).collect())
    } else if let Some(c) = channels.iter().find(|c| c.name == "|F|") {
        (
            Some(format!("steps of the reference |F| of at least {} N", opts.min_step)),
            events::detect_steps(&t, &c.truth, opts.min_step.max(f64::MIN_POSITIVE), opts.change_window),
        )
    } else {
        (None, vec![])
    };
    let (t_first, t_last) = (t[0], t[t.len() - 1]);
    let mut change_times: Vec<f64> = change_times.into_iter().filter(|&c| c.is_finite() && c > t_first && c <= t_last).collect();
    change_times.sort_by(f64::total_cmp);
    change_times.dedup();
    let mut changes = Vec::new();
    if !change_times.is_empty() {
        let chan_name = if channels.iter().any(|c| c.name == "|F|") { "|F|" } else { channels[0].name.as_str() };
        for (source, chans) in [("estimate", &channels), ("vendor", &vendor_channels)] {
            let Some(c) = chans.iter().find(|c| c.name == chan_name) else { continue };
            let windows = change_times
                .iter()
                .enumerate()
                .map(|(i, &tc)| {
                    let prev = if i > 0 { change_times[i - 1] } else { f64::NEG_INFINITY };
                    let next = change_times.get(i + 1).copied().unwrap_or(f64::INFINITY);
                    events::analyse_change(&t, &c.truth, &c.est, tc, prev, next, opts.change_window, opts.response_fraction, opts.min_step)
                })
                .collect();
            changes.push(ChangeTable { source: source.into(), channel: chan_name.to_string(), windows });
        }
    }

    // Detection.
    let detection = match (est.col("collision"), &events_found) {
        (Some(c), Some((name, ev))) => {
            let flags: Vec<bool> = pick_est(c).iter().map(|&v| v > 0.5).collect();
            // The reference |F| (truth, or the tared sensor) decides which events are
            // collisions the rule should catch.
            let reference = channels.iter().find(|c| c.name == "|F|").map(|c| (c.truth.as_slice(), opts.collision_limit_n));
            Some(events::detect_collisions(&t, &flags, ev, opts.detection_tolerance, name, reference))
        }
        (Some(c), None) => {
            // No events known: every rising edge is a false alarm only if the truth says
            // nothing acts; without any truth of events, score against none.
            let flags: Vec<bool> = pick_est(c).iter().map(|&v| v > 0.5).collect();
            warnings.push("no events (no sidecar, contact column or F/T sensor): every collision flag counts as a false alarm".into());
            Some(events::detect(&t, &flags, &[], opts.detection_tolerance, "none"))
        }
        (None, _) => {
            warnings.push("estimate has no collision column: detection not scored".into());
            None
        }
    };

    let bands = events_found.as_ref().map(|(_, ev)| ev.iter().map(|e| (e.onset, e.end)).collect()).unwrap_or_default();
    let counts = RowCounts {
        input_rows: rec.len(),
        estimate_rows: est.len(),
        matched,
        estimate_unmatched: unmatched.len(),
        input_without_estimate: rec.len() - matched,
        scored: rows.len(),
        moving: moving.as_ref().map(|m| m.iter().filter(|&&v| v == Some(true)).count()),
        standing: moving.as_ref().map(|m| m.iter().filter(|&&v| v == Some(false)).count()),
    };
    if counts.input_without_estimate > 0 {
        warnings.push(format!("{} recording rows have no estimate row (not scored)", counts.input_without_estimate));
    }
    Ok(EvalReport {
        input: rec.path.clone(),
        estimate: est.path.clone(),
        reference,
        options: opts.clone(),
        rows: counts,
        tables,
        change_source: change_source.filter(|_| !changes.is_empty()),
        changes,
        detection,
        warnings,
        plot: PlotData { t, panels: plot_panels, truth_label, bands },
    })
}

/// Every t finite; in the recording strictly increasing (the events and windows rely on
/// order), in the estimate at least unique (matching relies on it).
fn check_times(table: &Table, t: &[f64], increasing: bool) -> Result<(), EvalError> {
    let err =
        |k: usize, message: String| EvalError::Csv { path: table.path.clone(), line: table.line(k), column: Some("t".into()), message };
    let mut seen = std::collections::HashSet::new();
    for (k, &v) in t.iter().enumerate() {
        if !v.is_finite() {
            return Err(err(k, format!("t = {v} is not finite")));
        }
        if increasing && k > 0 && v <= t[k - 1] {
            return Err(err(k, format!("t = {v:?} does not increase (previous row {:?})", t[k - 1])));
        }
        if !increasing && !seen.insert((v + 0.0).to_bits()) {
            return Err(err(k, format!("t = {v:?} appears twice")));
        }
    }
    if t.is_empty() {
        return Err(EvalError::Csv { path: table.path.clone(), line: 1, column: None, message: "no data rows".into() });
    }
    Ok(())
}
