//! Free-motion recordings for identification: read, split at time gaps, zero-phase
//! filtered, differentiated. Offline only (not the hot path), so it allocates freely.
use std::path::Path;

use crate::drive::csv_table::{family_names, CsvTable};
use crate::filter::LowPass2;

/// One recording's signals: `n` values per sample, row-major.
#[derive(Clone, Debug, PartialEq)]
pub struct Recording {
    /// How the recording is named in messages (the path as given).
    pub name: String,
    pub n: usize,
    pub t: Vec<f64>,
    pub q: Vec<f64>,
    pub qd: Vec<f64>,
    /// Motor current, A (or joint torque when `is_torque`).
    pub current: Vec<f64>,
    /// The "current" columns are joint torques (`tau_*`, the drive reports torque).
    pub is_torque: bool,
    /// 1-based file line of each sample (0 when not from a file), for messages.
    pub lines: Vec<u64>,
}

impl Recording {
    /// Reads `t`, `q_*`, `qd_*` and `i_*` (or `tau_*` when there are no currents).
    pub fn from_csv(path: &Path, n: usize) -> Result<Recording, String> {
        let table = CsvTable::read(path).map_err(|e| e.to_string())?;
        Self::from_table(&table, n)
    }

    pub fn from_csv_bytes(name: &str, bytes: &[u8], n: usize) -> Result<Recording, String> {
        let table = CsvTable::parse(name, bytes).map_err(|e| e.to_string())?;
        Self::from_table(&table, n)
    }

    fn from_table(table: &CsvTable, n: usize) -> Result<Recording, String> {
        let name = table.name().to_string();
        let (cur, is_torque) = if table.has("i_1") {
            ("i", false)
        } else if table.has("tau_1") {
            ("tau", true)
        } else {
            return Err(format!("{name}: no motor currents (i_1..i_{n}) and no joint torques (tau_1..tau_{n})"));
        };
        let t_col = vec!["t".to_string()];
        let groups = [t_col, family_names("q", n), family_names("qd", n), family_names(cur, n)];
        let refs: Vec<&[String]> = groups.iter().map(|g| g.as_slice()).collect();
        let mut v = table.numeric_groups(&refs).map_err(|e| e.to_string())?;
        let current = v.pop().unwrap_or_default();
        let qd = v.pop().unwrap_or_default();
        let q = v.pop().unwrap_or_default();
        let t = v.pop().unwrap_or_default();
        let lines = (0..t.len()).map(|r| table.line(r)).collect();
        let rec = Recording { name, n, t, q, qd, current, is_torque, lines };
        rec.check()?;
        Ok(rec)
    }

    /// Delays q and q̇ by the drive's torque lag (`drive::align`), as a replay does.
    pub fn align_torque(&mut self, lag: f64) {
        if lag > 0.0 {
            self.q = crate::drive::align::delay(&self.t, &self.q, self.n, lag);
            self.qd = crate::drive::align::delay(&self.t, &self.qd, self.n, lag);
        }
    }

    pub fn len(&self) -> usize {
        self.t.len()
    }
    pub fn is_empty(&self) -> bool {
        self.t.is_empty()
    }

    fn at(&self, k: usize) -> String {
        match self.lines.get(k) {
            Some(&l) if l > 0 => format!("{}:{l}", self.name),
            _ => format!("{} (sample {})", self.name, k + 1),
        }
    }

    /// Lengths, finiteness and strictly increasing time.
    pub fn check(&self) -> Result<(), String> {
        let m = self.t.len();
        for (what, v) in [("q", &self.q), ("qd", &self.qd), ("current", &self.current)] {
            if v.len() != m * self.n {
                return Err(format!("{}: {what} has {} values for {m} samples × {} joints", self.name, v.len(), self.n));
            }
        }
        for k in 0..m {
            let row = |v: &Vec<f64>| v[k * self.n..(k + 1) * self.n].iter().all(|x| x.is_finite());
            if !self.t[k].is_finite() || !row(&self.q) || !row(&self.qd) || !row(&self.current) {
                return Err(format!("{}: non-finite value", self.at(k)));
            }
            if k > 0 && self.t[k] <= self.t[k - 1] {
                return Err(format!("{}: t = {} is not after the previous sample's {}", self.at(k), self.t[k], self.t[k - 1]));
            }
        }
        Ok(())
    }
}

/// Preprocessed samples ready for the regressor: filtered q, q̇, current and the
/// differentiated q̈, with the recording each came from.
#[derive(Clone, Debug, Default)]
pub struct Prepared {
    pub n: usize,
    pub q: Vec<f64>,
    pub qd: Vec<f64>,
    pub qdd: Vec<f64>,
    pub current: Vec<f64>,
    /// Friction regressor columns per joint (4 per joint: tanh(q̇/v_s) and q̇ for q̇ ≥ 0,
    /// then for q̇ < 0), computed on the raw q̇ and then filtered like the current, so the
    /// Coulomb step at a reversal is smeared exactly as the filtered current smears it.
    pub friction: Vec<f64>,
    /// Index into the input list of each sample's recording.
    pub file: Vec<usize>,
    /// Rate of the kept samples (the last recording's, after decimation), Hz.
    pub sample_hz: f64,
    /// Per input (by index): its "current" columns are joint torques (`tau_*`).
    pub torque: Vec<bool>,
}

impl Prepared {
    pub fn len(&self) -> usize {
        self.file.len()
    }
    pub fn is_empty(&self) -> bool {
        self.file.is_empty()
    }
    /// The 4 friction columns of joint `j` at sample `k`.
    pub fn friction_columns(&self, k: usize, j: usize) -> &[f64] {
        let o = (k * self.n + j) * 4;
        &self.friction[o..o + 4]
    }
    pub fn sample(&self, k: usize) -> (&[f64], &[f64], &[f64], &[f64]) {
        let r = k * self.n..(k + 1) * self.n;
        (&self.q[r.clone()], &self.qd[r.clone()], &self.qdd[r.clone()], &self.current[r])
    }
}

fn median(mut v: Vec<f64>) -> f64 {
    v.sort_by(|a, b| a.total_cmp(b));
    v.get(v.len() / 2).copied().unwrap_or(f64::NAN)
}

/// Forward-backward 2nd-order Butterworth (zero phase, 4th-order magnitude) of one channel.
fn filtfilt(x: &mut [f64], cutoff_hz: f64, sample_hz: f64) -> Result<(), String> {
    let mut y = [0.0];
    for pass in 0..2 {
        let mut f = LowPass2::butterworth(1, cutoff_hz, sample_hz)?;
        let mut run = |v: &mut f64| {
            f.step(&[*v], &mut y);
            *v = y[0];
        };
        if pass == 0 {
            x.iter_mut().for_each(&mut run);
        } else {
            x.iter_mut().rev().for_each(&mut run);
        }
    }
    Ok(())
}

/// Splits `rec` at time gaps (> 5 median periods), filters every signal of each piece with
/// the same zero-phase low-pass at `cutoff_hz` (so currents and kinematics stay aligned),
/// differentiates q̇ by central differences, drops `trim` periods of filter transient at
/// each end (`trim_s` seconds), keeps every `decimate`-th sample, appends to `out`.
pub fn prepare(
    rec: &Recording,
    file: usize,
    cutoff_hz: f64,
    trim_s: f64,
    decimate: usize,
    velocity_scale: f64,
    out: &mut Prepared,
) -> Result<(), String> {
    let n = rec.n;
    out.n = n;
    if out.torque.len() <= file {
        out.torque.resize(file + 1, false);
    }
    out.torque[file] = rec.is_torque;
    if rec.len() < 3 {
        return Ok(());
    }
    let dts: Vec<f64> = rec.t.windows(2).map(|w| w[1] - w[0]).collect();
    let dt = median(dts.clone());
    let fs = 1.0 / dt;
    if !(cutoff_hz > 0.0 && cutoff_hz < 0.5 * fs) {
        return Err(format!("{}: filter cutoff {cutoff_hz} Hz must be in (0, {}) at its {fs:.1} Hz rate", rec.name, 0.5 * fs));
    }
    let trim = (trim_s * fs).ceil() as usize;
    out.sample_hz = fs / decimate.max(1) as f64;
    let mut start = 0;
    for end in 1..=rec.len() {
        if end < rec.len() && dts[end - 1] <= 5.0 * dt {
            continue;
        }
        let m = end - start;
        if m > 2 * trim + 3 {
            let chan = |v: &Vec<f64>, j: usize| -> Result<Vec<f64>, String> {
                let mut c: Vec<f64> = (start..end).map(|k| v[k * n + j]).collect();
                filtfilt(&mut c, cutoff_hz, fs)?;
                Ok(c)
            };
            let t = &rec.t[start..end];
            let mut sig = Vec::with_capacity(n);
            for j in 0..n {
                let qd = chan(&rec.qd, j)?;
                let qdd: Vec<f64> = (0..m)
                    .map(|k| {
                        let (a, b) = (k.saturating_sub(1), (k + 1).min(m - 1));
                        (qd[b] - qd[a]) / (t[b] - t[a])
                    })
                    .collect();
                let mut fr: Vec<Vec<f64>> = Vec::with_capacity(4);
                for p in 0..4 {
                    let mut c: Vec<f64> = (start..end)
                        .map(|k| {
                            let v = rec.qd[k * n + j];
                            let side = if p % 2 == 0 { v >= 0.0 } else { v < 0.0 };
                            match (side, p < 2) {
                                (false, _) => 0.0,
                                (true, true) => (v / velocity_scale).tanh(),
                                (true, false) => v,
                            }
                        })
                        .collect();
                    filtfilt(&mut c, cutoff_hz, fs)?;
                    fr.push(c);
                }
                sig.push((chan(&rec.q, j)?, qd, qdd, chan(&rec.current, j)?, fr));
            }
            for k in (trim..m - trim).step_by(decimate.max(1)) {
                for s in &sig {
                    out.q.push(s.0[k]);
                    out.qd.push(s.1[k]);
                    out.qdd.push(s.2[k]);
                    out.current.push(s.3[k]);
                    // Order: coulomb_pos, coulomb_neg, viscous_pos, viscous_neg.
                    out.friction.extend([s.4[0][k], s.4[1][k], s.4[2][k], s.4[3][k]]);
                }
                out.file.push(file);
            }
        }
        start = end;
    }
    Ok(())
}
