//! Noise calibration of the Kalman filters `ckf` / `akf` from free-motion recordings
//! (paper 001, Cao et al. 2021, §3.2–3.4), so the filter is not hand-tuned per file.
//!
//! What the paper measures, and how it is measured here on any free motion (the paper
//! moves one joint at a time at constant speed; we use a zero-phase smoothed reference
//! instead, so ordinary free-motion recordings serve):
//!
//! - **Measurement noise** (§3.3, eq. 25): σ²_mea = M σ²_q̇ M. σ_q̇ per joint is the RMS of
//!   the reported q̇ about its zero-phase low-pass at fs/20 (the paper: measured speed
//!   about the target speed). The velocity noise of a differentiated encoder lies almost
//!   all above fs/20; a white one would be underestimated by 10 %.
//! - **Predicted state noise σ²_Dyn** (§3.2, Fig. 6): the variance of the error between
//!   the (filtered) measured joint torque and the torque the model says drives the
//!   motion, τ* = β + ṗ (the momentum form of eq. 24), with β and p zero-phase low-passed
//!   at min(fs/50, 10 Hz) before ṗ is taken by central differences. It is measured as a
//!   function of the moving-average period t (the paper's Fig. 6 curve): the WMA and the
//!   HMA at each t of a grid (every t to 16, then steps of 10 %) up to `max_period_s`.
//!   The CKF uses t = 1 (the raw torque). The AKF's maximum period T per joint is where
//!   the HMA curve reaches its plateau: the smallest t within 5 % of the span
//!   var(1) − min above the minimum (the paper's "t = 50, beyond which minimal change").
//! - **Switching threshold δ** (§2.3, "experimentally determined"): δ_j = `delta_sigma`
//!   × the RMS of (τ_k − HMA_{k−1}) at T in free motion, so free motion rarely restarts
//!   the period and a change of several σ does.
//! - **Wrench random walk σ²_f** (§3.4: "larger diagonal elements reduce response time
//!   but increase the effect of noise"): free motion has no wrench, so this is a design
//!   choice, made here by a target bandwidth ω (`bandwidth_hz`). Seen along one wrench
//!   axis a (measurement projected on J_a), the filter is the two-state filter
//!   ṗ_a = f_a + w_p, ḟ_a = w_f, y = p_a + v, whose slow pole sits at ω when
//!   q_f = ω⁴ r_a + ω² q_p,a (r_a, q_p,a: spectral densities of v and w_p projected on
//!   J_a, the exact limits for q_p → 0 and r → 0); the median over the free-motion
//!   samples is taken. Both filters use the CKF's q_p here, so the AKF, with its smaller
//!   σ²_Dyn, is faster at the same σ²_f — the paper's mechanism (§5.2.1).
//!   This σ²_f is for the paper's measurement y = p; a filter that measures the
//!   momentum's integral (backward-difference q̇, see `kalman.rs`) takes its own for the
//!   same bandwidth.

use std::path::{Path, PathBuf};

use serde::{Deserialize, Serialize};

use super::moving_average::{MsmaChannel, WmaFilter};
use crate::drive::{DriveSample, DriveSource};
use crate::dynamics::ModelStage;
use crate::filter::LowPass2;

/// AKF part of the calibration: the MSMA settings and the σ²_Dyn curve per joint.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct AkfCalibration {
    /// Maximum moving-average period T per joint, samples.
    pub period: Vec<usize>,
    /// Switching threshold δ per joint, N·m.
    pub delta: Vec<f64>,
    /// Periods of the σ²_Dyn curve below, samples (ascending, starting at 1).
    pub curve_periods: Vec<usize>,
    /// σ²_Dyn of the WMA-filtered torque at each curve period, per joint, (N·m)².
    pub wma_var: Vec<Vec<f64>>,
    /// σ²_Dyn of the HMA-filtered torque at T, per joint, (N·m)².
    pub hma_var: Vec<f64>,
}

/// The calibration file of `wrenchflow calibrate` (TOML).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct KalmanCalibration {
    /// Rate the calibration was made at, Hz (periods are in samples of it).
    pub sample_hz: f64,
    pub joints: usize,
    /// σ_q̇ per joint, rad/s (measurement noise σ²_mea = M σ²_q̇ M).
    pub qd_noise_std: Vec<f64>,
    /// σ_Dyn per joint for the CKF (raw torque vs model), N·m.
    pub dyn_std: Vec<f64>,
    /// High-frequency torque noise per joint, N·m (information; δ and the curves carry it).
    #[serde(default)]
    pub tau_noise_std: Vec<f64>,
    /// Target bandwidth σ²_f was chosen for, Hz. The filter on the momentum's integral
    /// (`kalman.rs`, backward-difference q̇) takes its own σ²_f for it at the first pose.
    #[serde(default)]
    pub bandwidth_hz: f64,
    /// √ of the wrench random walk's spectral density per axis: N/√s (fx, fy, fz),
    /// N·m/√s (mx, my, mz).
    pub wrench_rate_std: [f64; 6],
    pub akf: AkfCalibration,
    /// Recordings it was made from (information).
    #[serde(default)]
    pub sources: Vec<String>,
}

/// Longest AKF moving-average period a calibration may give, samples (100 s at 1 kHz;
/// `calibrate` finds tens).
pub const MAX_AKF_PERIOD: usize = 100_000;

fn check_vec(file: &str, field: &str, v: &[f64], n: usize, allow_zero: bool) -> Result<(), String> {
    if v.len() != n {
        return Err(format!("{file}: {field} has {} values, expected {n} (one per joint)", v.len()));
    }
    if let Some(i) = v.iter().position(|x| !x.is_finite() || *x < 0.0 || (!allow_zero && *x == 0.0)) {
        return Err(format!("{file}: {field}[{i}] = {} must be a finite number {}", v[i], if allow_zero { "≥ 0" } else { "> 0" }));
    }
    Ok(())
}

impl KalmanCalibration {
    /// Checks every field; errors name the file and the field.
    pub fn validate(&self, file: &str) -> Result<(), String> {
        let n = self.joints;
        if n == 0 {
            return Err(format!("{file}: joints must be ≥ 1"));
        }
        if !(self.sample_hz.is_finite() && self.sample_hz > 0.0) {
            return Err(format!("{file}: sample_hz = {} must be a positive rate", self.sample_hz));
        }
        check_vec(file, "qd_noise_std", &self.qd_noise_std, n, false)?;
        check_vec(file, "dyn_std", &self.dyn_std, n, false)?;
        if !self.tau_noise_std.is_empty() {
            check_vec(file, "tau_noise_std", &self.tau_noise_std, n, true)?;
        }
        if let Some(i) = self.wrench_rate_std.iter().position(|x| !(x.is_finite() && *x > 0.0)) {
            return Err(format!("{file}: wrench_rate_std[{i}] = {} must be > 0", self.wrench_rate_std[i]));
        }
        let a = &self.akf;
        if a.period.len() != n {
            return Err(format!("{file}: akf.period has {} values, expected {n}", a.period.len()));
        }
        if let Some(i) = a.period.iter().position(|&t| t == 0) {
            return Err(format!("{file}: akf.period[{i}] must be ≥ 1 sample"));
        }
        // The filter keeps a window of T samples per joint: a period read from the file
        // must not size that allocation unchecked.
        if let Some(i) = a.period.iter().position(|&t| t > MAX_AKF_PERIOD) {
            return Err(format!("{file}: akf.period[{i}] = {} samples: at most {MAX_AKF_PERIOD}", a.period[i]));
        }
        check_vec(file, "akf.delta", &a.delta, n, false)?;
        check_vec(file, "akf.hma_var", &a.hma_var, n, false)?;
        if a.curve_periods.first() != Some(&1) || a.curve_periods.windows(2).any(|w| w[1] <= w[0]) {
            return Err(format!("{file}: akf.curve_periods must be ascending and start at 1"));
        }
        if a.wma_var.len() != n {
            return Err(format!("{file}: akf.wma_var has {} rows, expected {n}", a.wma_var.len()));
        }
        for (j, row) in a.wma_var.iter().enumerate() {
            check_vec(file, &format!("akf.wma_var[{j}]"), row, a.curve_periods.len(), false)
                .map_err(|e| e.replace("(one per joint)", "(one per curve period)"))?;
        }
        Ok(())
    }

    pub fn from_toml_str(text: &str, file: &str) -> Result<Self, String> {
        let c: KalmanCalibration = toml::from_str(text).map_err(|e| format!("{file}: {e}"))?;
        c.validate(file)?;
        Ok(c)
    }

    pub fn load(path: &Path) -> Result<Self, String> {
        let file = path.display().to_string();
        let text = std::fs::read_to_string(path).map_err(|e| format!("{file}: {e}"))?;
        Self::from_toml_str(&text, &file)
    }

    pub fn to_toml_string(&self, header: &str) -> Result<String, String> {
        let body = toml::to_string(self).map_err(|e| e.to_string())?;
        Ok(format!("{header}{body}"))
    }

    pub fn save(&self, path: &Path, header: &str) -> Result<(), String> {
        std::fs::write(path, self.to_toml_string(header)?).map_err(|e| format!("{}: {e}", path.display()))
    }

    /// σ²_Dyn of the WMA at period `t` of joint `j`, linear in t between curve points.
    pub fn wma_var_at(&self, j: usize, t: usize) -> f64 {
        let p = &self.akf.curve_periods;
        let v = &self.akf.wma_var[j];
        match p.iter().position(|&pt| pt >= t) {
            Some(0) => v[0],
            Some(i) => {
                let (t0, t1) = (p[i - 1] as f64, p[i] as f64);
                let w = (t as f64 - t0) / (t1 - t0);
                v[i - 1] * (1.0 - w) + v[i] * w
            }
            None => *v.last().unwrap_or(&f64::NAN),
        }
    }
}

/// What the filter sees of one free-motion recording, per sample (from the dynamics stage).
#[derive(Debug, Clone, Default)]
pub struct FreeMotionSeries {
    pub name: String,
    pub n: usize,
    pub t: Vec<f64>,
    /// Per joint: the series over the samples.
    pub qd: Vec<Vec<f64>>,
    pub tau: Vec<Vec<f64>>,
    pub beta: Vec<Vec<f64>>,
    pub p: Vec<Vec<f64>>,
    /// Per sample: M (n×n row-major) and J (6×n row-major).
    pub mass: Vec<Vec<f64>>,
    pub jacobian: Vec<Vec<f64>>,
}

/// Runs the dynamics stage over a free-motion source and keeps what the filter sees.
/// Samples the stage rejects are skipped (counted in the error only if none is left).
pub fn collect(name: &str, stage: &mut ModelStage, source: &mut dyn DriveSource) -> Result<FreeMotionSeries, String> {
    let n = stage.n_joints();
    let mut s = FreeMotionSeries {
        name: name.to_string(),
        n,
        qd: vec![Vec::new(); n],
        tau: vec![Vec::new(); n],
        beta: vec![Vec::new(); n],
        p: vec![Vec::new(); n],
        ..Default::default()
    };
    let mut sample = DriveSample::with_joints(source.n_joints());
    let mut rejected = 0usize;
    while source.next_sample(&mut sample).map_err(|e| format!("{name}: {e}"))? {
        if sample.tau.len() != n || sample.tau.iter().any(|v| !v.is_finite()) {
            rejected += 1;
            continue;
        }
        let terms = match stage.step(sample.t, &sample.q, &sample.qd) {
            Ok(t) => t,
            Err(_) => {
                rejected += 1;
                continue;
            }
        };
        s.t.push(sample.t);
        for j in 0..n {
            s.qd[j].push(sample.qd[j]);
            s.tau[j].push(sample.tau[j]);
            s.beta[j].push(terms.beta[j]);
            s.p[j].push(terms.momentum[j]);
        }
        let mut m = Vec::with_capacity(n * n);
        for r in 0..n {
            for c in 0..n {
                m.push(terms.mass[(r, c)]);
            }
        }
        let mut jac = Vec::with_capacity(6 * n);
        for r in 0..6 {
            for c in 0..n {
                jac.push(terms.jacobian[(r, c)]);
            }
        }
        s.mass.push(m);
        s.jacobian.push(jac);
    }
    if s.t.len() < 10 {
        return Err(format!(
            "{name}: only {} usable samples ({rejected} rejected); a calibration needs a free-motion recording of a few seconds",
            s.t.len()
        ));
    }
    Ok(s)
}

/// Options of [`calibrate`].
#[derive(Debug, Clone, PartialEq)]
pub struct CalibrateOptions {
    /// Nominal rate of the recordings, Hz.
    pub sample_hz: f64,
    /// Target bandwidth of the wrench estimate, Hz [default: min(0.04 fs, 10 Hz), see
    /// [`default_bandwidth_hz`]].
    pub bandwidth_hz: Option<f64>,
    /// Longest moving-average period scanned, s (the paper's t_s·t is 0.2–0.4 s).
    pub max_period_s: f64,
    /// δ in RMS of the free-motion departure.
    pub delta_sigma: f64,
    /// Seconds dropped at each end of a file (zero-phase filter edges).
    pub trim_s: f64,
}

impl CalibrateOptions {
    pub fn for_rate(sample_hz: f64) -> Self {
        CalibrateOptions { sample_hz, bandwidth_hz: None, max_period_s: 0.5, delta_sigma: 4.0, trim_s: 0.5 }
    }
}

/// Default target bandwidth at a rate, Hz: min(0.04 fs, 10 Hz). The wrench noise of the
/// filter from a differentiated encoder grows like ω² σ_q (kalman.rs): at 20 Hz and
/// σ_q = 1e-5 rad it was 1.26 N |F| RMSE in free motion on the public UR5 simulation
/// (0.30 N for `direct`), at 10 Hz it is a quarter of that. One bandwidth is a
/// compromise between that noise and the response to a step; 10 Hz was chosen after
/// seeing the public simulated files (not a held-back set).
pub fn default_bandwidth_hz(sample_hz: f64) -> f64 {
    (0.04 * sample_hz).min(10.0)
}

/// The calibration and what it measured per joint, for printing.
#[derive(Debug, Clone)]
pub struct CalibrationReport {
    pub calibration: KalmanCalibration,
    pub samples: usize,
    /// HMA σ²_Dyn at T per joint relative to the CKF's (the paper's Fig. 6 drop).
    pub hma_ratio: Vec<f64>,
}

impl std::fmt::Display for CalibrationReport {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        let c = &self.calibration;
        writeln!(f, "Kalman noise calibration from {} free-motion samples at {} Hz ({})", self.samples, c.sample_hz, c.sources.join(", "))?;
        writeln!(f, "joint  σ_qd[rad/s]  σ_tau,hf[Nm]  σ_Dyn,CKF[Nm]  T[samples]  T[ms]  σ_Dyn,HMA(T)[Nm]  var ratio  δ[Nm]")?;
        for j in 0..c.joints {
            writeln!(
                f,
                "{:>5}  {:>12.3e}  {:>12.4}  {:>13.4}  {:>10}  {:>5.0}  {:>16.4}  {:>9.3}  {:>6.3}",
                j + 1,
                c.qd_noise_std[j],
                c.tau_noise_std.get(j).copied().unwrap_or(f64::NAN),
                c.dyn_std[j],
                c.akf.period[j],
                c.akf.period[j] as f64 / c.sample_hz * 1e3,
                c.akf.hma_var[j].sqrt(),
                self.hma_ratio[j],
                c.akf.delta[j]
            )?;
        }
        let w = &c.wrench_rate_std;
        write!(
            f,
            "wrench random walk for a {:.1} Hz bandwidth: σ_f = [{:.3e}, {:.3e}, {:.3e}] N/√s, [{:.3e}, {:.3e}, {:.3e}] N·m/√s",
            c.bandwidth_hz, w[0], w[1], w[2], w[3], w[4], w[5]
        )
    }
}

/// Zero-phase (forward–backward) 2nd-order Butterworth low-pass of one series.
fn filtfilt(x: &[f64], cutoff_hz: f64, sample_hz: f64) -> Result<Vec<f64>, String> {
    let mut lp = LowPass2::butterworth(1, cutoff_hz, sample_hz)?;
    let mut y = vec![0.0; x.len()];
    let mut o = [0.0];
    for (k, v) in x.iter().enumerate() {
        lp.step(&[*v], &mut o);
        y[k] = o[0];
    }
    lp.clear();
    for k in (0..y.len()).rev() {
        lp.step(&[y[k]], &mut o);
        y[k] = o[0];
    }
    Ok(y)
}

/// Periods of the σ²_Dyn curve: every t to 16, then steps of 10 %, up to `max`.
pub fn curve_grid(max: usize) -> Vec<usize> {
    let mut g: Vec<usize> = (1..=max.min(16)).collect();
    let mut t = 16.0f64;
    while (t as usize) < max {
        t *= 1.1;
        let v = (t.round() as usize).min(max);
        if v > *g.last().unwrap_or(&0) {
            g.push(v);
        }
    }
    g
}

/// Accumulates Σ e² and the count over the kept samples of each series.
#[derive(Default, Clone, Copy)]
struct Acc {
    s: f64,
    c: f64,
}
impl Acc {
    fn add(&mut self, e: f64) {
        if e.is_finite() {
            self.s += e * e;
            self.c += 1.0;
        }
    }
    fn mean(&self) -> f64 {
        if self.c > 0.0 {
            self.s / self.c
        } else {
            f64::NAN
        }
    }
}

fn median(mut v: Vec<f64>) -> f64 {
    v.retain(|x| x.is_finite());
    if v.is_empty() {
        return f64::NAN;
    }
    v.sort_by(|a, b| a.total_cmp(b));
    v[v.len() / 2]
}

/// Calibrates the filters on free-motion series (no contact). See the module docs.
pub fn calibrate(series: &[FreeMotionSeries], opts: &CalibrateOptions) -> Result<CalibrationReport, String> {
    let first = series.first().ok_or("calibration needs at least one free-motion recording")?;
    let n = first.n;
    if let Some(s) = series.iter().find(|s| s.n != n) {
        return Err(format!("{}: {} joints, the first recording has {n}", s.name, s.n));
    }
    let fs = opts.sample_hz;
    if !(fs.is_finite() && fs > 0.0) {
        return Err(format!("sample rate {fs} Hz must be positive"));
    }
    let bw = opts.bandwidth_hz.unwrap_or_else(|| default_bandwidth_hz(fs));
    if !(bw.is_finite() && bw > 0.0 && bw < 0.5 * fs) {
        return Err(format!("bandwidth {bw} Hz must be in (0, {}) Hz", 0.5 * fs));
    }
    let dt = 1.0 / fs;
    let trim = (opts.trim_s * fs).round() as usize;
    let t_max = ((opts.max_period_s * fs).round() as usize).max(2);
    let grid = curve_grid(t_max);
    let hf_cut = fs / 20.0;
    let ref_cut = (fs / 50.0).min(10.0);

    let mut qd_acc = vec![Acc::default(); n];
    let mut hf_acc = vec![Acc::default(); n];
    let mut wma_acc = vec![vec![Acc::default(); grid.len()]; n];
    let mut hma_acc = vec![vec![Acc::default(); grid.len()]; n];
    let mut samples = 0usize;
    for s in series {
        let len = s.t.len();
        if len <= 2 * trim + 10 {
            return Err(format!("{}: {len} samples, too short for the {} s trimmed at each end", s.name, opts.trim_s));
        }
        samples += len - 2 * trim;
        let keep = |k: usize| k >= trim && k + trim < len;
        for j in 0..n {
            let qd_lp = filtfilt(&s.qd[j], hf_cut, fs)?;
            let tau_lp = filtfilt(&s.tau[j], hf_cut, fs)?;
            let p_s = filtfilt(&s.p[j], ref_cut, fs)?;
            let b_s = filtfilt(&s.beta[j], ref_cut, fs)?;
            let mut tref = vec![f64::NAN; len];
            for k in 1..len - 1 {
                let h = s.t[k + 1] - s.t[k - 1];
                if h > 0.0 {
                    tref[k] = b_s[k] + (p_s[k + 1] - p_s[k - 1]) / h;
                }
            }
            for k in 0..len {
                if keep(k) {
                    qd_acc[j].add(s.qd[j][k] - qd_lp[k]);
                    hf_acc[j].add(s.tau[j][k] - tau_lp[k]);
                }
            }
            for (g, &t) in grid.iter().enumerate() {
                let mut w = WmaFilter::new(t);
                let mut h = MsmaChannel::new(t, f64::INFINITY);
                for k in 0..len {
                    let yw = w.step(s.tau[j][k]);
                    let yh = h.step(s.tau[j][k]);
                    if keep(k) {
                        wma_acc[j][g].add(yw - tref[k]);
                        hma_acc[j][g].add(yh - tref[k]);
                    }
                }
            }
        }
    }
    let qd_std: Vec<f64> = qd_acc.iter().map(|a| a.mean().sqrt()).collect();
    let tau_hf: Vec<f64> = hf_acc.iter().map(|a| a.mean().sqrt()).collect();
    let wma_var: Vec<Vec<f64>> = wma_acc.iter().map(|r| r.iter().map(|a| a.mean()).collect()).collect();
    let hma_curve: Vec<Vec<f64>> = hma_acc.iter().map(|r| r.iter().map(|a| a.mean()).collect()).collect();
    let dyn_var: Vec<f64> = (0..n).map(|j| wma_var[j][0]).collect();
    for j in 0..n {
        if !(qd_std[j] > 0.0) {
            return Err(format!("joint {}: the reported velocity has no measurable noise (σ_q̇ = {}); is qd constant?", j + 1, qd_std[j]));
        }
        if !(dyn_var[j] > 0.0) {
            return Err(format!("joint {}: torque-vs-model error has no variance ({}); is tau constant?", j + 1, dyn_var[j]));
        }
    }
    // T per joint: where the HMA curve reaches its plateau.
    let mut period = vec![1usize; n];
    let mut hma_var = vec![0.0; n];
    for j in 0..n {
        let c = &hma_curve[j];
        let vmin = c.iter().cloned().fold(f64::INFINITY, f64::min);
        let lim = vmin + 0.05 * (dyn_var[j] - vmin).max(0.0);
        let g = c.iter().position(|&v| v <= lim).unwrap_or(0);
        period[j] = grid[g];
        hma_var[j] = c[g];
    }
    // δ: RMS of the raw sample's departure from the previous HMA output, at T, free motion.
    let mut delta = vec![0.0; n];
    for j in 0..n {
        let mut acc = Acc::default();
        for s in series {
            let len = s.t.len();
            let mut h = MsmaChannel::new(period[j], f64::INFINITY);
            let mut prev = f64::NAN;
            for k in 0..len {
                let x = s.tau[j][k];
                if k >= trim && k + trim < len {
                    acc.add(x - prev);
                }
                prev = h.step(x);
            }
        }
        delta[j] = opts.delta_sigma * acc.mean().sqrt();
    }
    // σ²_f per axis from the target bandwidth (module docs).
    let w = 2.0 * std::f64::consts::PI * bw;
    let mut rate = [0.0; 6];
    for (a, r) in rate.iter_mut().enumerate() {
        let mut vals = Vec::new();
        for s in series {
            for k in (0..s.t.len()).step_by(10) {
                let (m, jac) = (&s.mass[k], &s.jacobian[k]);
                let row = &jac[a * n..(a + 1) * n];
                let norm2: f64 = row.iter().map(|v| v * v).sum();
                if norm2 < 1e-9 {
                    continue;
                }
                let mut ra = 0.0;
                let mut qa = 0.0;
                for jj in 0..n {
                    // R_jj = Σ_i M_ji² σ²_q̇,i
                    let rjj: f64 = (0..n).map(|i| m[jj * n + i].powi(2) * qd_std[i].powi(2)).sum();
                    ra += row[jj] * row[jj] * rjj * dt;
                    qa += row[jj] * row[jj] * dyn_var[jj] * dt;
                }
                vals.push((w.powi(4) * ra + w * w * qa) / (norm2 * norm2));
            }
        }
        *r = median(vals).sqrt();
        if !(r.is_finite() && *r > 0.0) {
            return Err(format!("wrench axis {a}: no sample with a usable Jacobian row to set its random walk"));
        }
    }
    let hma_ratio = (0..n).map(|j| hma_var[j] / dyn_var[j]).collect();
    let calibration = KalmanCalibration {
        sample_hz: fs,
        joints: n,
        qd_noise_std: qd_std,
        dyn_std: dyn_var.iter().map(|v| v.sqrt()).collect(),
        tau_noise_std: tau_hf,
        bandwidth_hz: bw,
        wrench_rate_std: rate,
        akf: AkfCalibration { period, delta, curve_periods: grid, wma_var, hma_var },
        sources: series.iter().map(|s| s.name.clone()).collect(),
    };
    calibration.validate("calibration")?;
    Ok(CalibrationReport { calibration, samples, hma_ratio })
}

/// Loads and calibrates from paths with a closure that opens a recording as a drive
/// source and builds a fresh dynamics stage for it (so core stays free of CLI types).
pub fn calibrate_files<F>(inputs: &[PathBuf], mut open: F, opts: &CalibrateOptions) -> Result<CalibrationReport, String>
where
    F: FnMut(&Path) -> Result<(ModelStage, Box<dyn DriveSource>), String>,
{
    let mut series = Vec::new();
    for p in inputs {
        let (mut stage, mut src) = open(p)?;
        let name = p.file_name().map(|s| s.to_string_lossy().to_string()).unwrap_or_else(|| p.display().to_string());
        series.push(collect(&name, &mut stage, src.as_mut())?);
    }
    calibrate(&series, opts)
}
