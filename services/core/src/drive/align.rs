//! Time alignment of a drive's torque with its joint positions.
//!
//! # Why
//!
//! The momentum observer pairs p_k − p_{k−1} with the torque over the same period (the
//! previous sample's for a backward-difference q̇, the trapezoid for a q̇ taken at the
//! sample, `model::VelocityTiming`). That assumes the drive samples its torque with its
//! positions. A real drive log need not: on the NTNU UR5's RTDE log the current is best
//! paired with the positions of about 3 ms earlier (`identify --torque-lag`, chosen on the
//! free-motion tune files by `scripts/ur5_sweep.sh --torque-lag`). The offline fit hardly sees
//! this, because it low-passes everything at 4 Hz. A causal observer does: it integrates
//! τ against Δp, so a torque that is late by d reads as a phantom d·dτ/dt. When a joint
//! starts or stops accelerating hard, that phantom is 10–20 N·m (60–150 N at the tool).
//! On the fastest free-motion file (`movement_no4_acc`, params from the tune split) the
//! false stops go 12 → 4 with the trapezoid and → 2 with the lag as well.
//!
//! # What this does
//!
//! The kinematic signals (q, q̇, and the commanded ones) are delayed by the lag, so each row
//! pairs the torque with the position of the instant it belongs to: x̃(t_k) = x(t_k − lag),
//! linearly interpolated between the two recorded rows around t_k − lag. Only rows at or
//! before t_k are used, so a live drive could do the same step by step. The price is that
//! every estimate describes the arm `lag` seconds before its row's time. [`DelayLine`] is
//! the live form (the RTDE drive); [`delay`] runs it over a whole recording.

/// The same delay, one row at a time, for a live drive: [`delay`] is this over a whole
/// recording, so a live run and a replay of its log give the same numbers.
#[derive(Debug, Clone)]
pub struct DelayLine {
    n: usize,
    lag: f64,
    /// The first row ever pushed (held before `t_first + lag`).
    t_first: Option<f64>,
    first: Vec<f64>,
    /// The rows from the last one at or before the current target time on: `times[0]`
    /// is row m of [`delay`], `values` holds `n` per row.
    times: std::collections::VecDeque<f64>,
    values: std::collections::VecDeque<f64>,
}

impl DelayLine {
    /// `lag <= 0` passes rows through.
    pub fn new(n: usize, lag: f64) -> Self {
        DelayLine { n, lag, t_first: None, first: Vec::new(), times: Default::default(), values: Default::default() }
    }

    /// Forgets every row (a new run of the source).
    pub fn reset(&mut self) {
        self.t_first = None;
        self.times.clear();
        self.values.clear();
    }

    /// Pushes the row `x` (`n` values) at `t` (increasing) and writes the delayed row into
    /// `out`. An empty `x` (a signal the source does not have) leaves `out` empty.
    pub fn push(&mut self, t: f64, x: &[f64], out: &mut Vec<f64>) {
        out.clear();
        if !(self.lag > 0.0) || self.n == 0 || x.is_empty() {
            out.extend_from_slice(x);
            return;
        }
        debug_assert_eq!(x.len(), self.n);
        let n = self.n;
        let t_first = *self.t_first.get_or_insert_with(|| {
            self.first.clear();
            self.first.extend_from_slice(x);
            t
        });
        self.times.push_back(t);
        self.values.extend(x.iter().copied());
        let target = t - self.lag;
        while self.times.len() >= 2 && self.times[1] <= target {
            self.times.pop_front();
            self.values.drain(..n);
        }
        if target <= t_first {
            out.extend_from_slice(&self.first);
        } else if self.times.len() == 1 {
            // Only reached when lag is 0 up to rounding: the row itself.
            out.extend_from_slice(x);
        } else {
            let (t0, t1) = (self.times[0], self.times[1]);
            let a = (target - t0) / (t1 - t0);
            out.extend((0..n).map(|j| {
                let (x0, x1) = (self.values[j], self.values[n + j]);
                x0 + a * (x1 - x0)
            }));
        }
    }
}

/// `x` (`n` values per row, row-major, rows at times `t`) delayed by `lag` seconds. Rows
/// earlier than `t[0] + lag` hold the first row. `lag <= 0`, or an empty `x` (a column
/// the recording does not have, e.g. no commanded positions), returns `x` unchanged.
pub fn delay(t: &[f64], x: &[f64], n: usize, lag: f64) -> Vec<f64> {
    if !(lag > 0.0) || n == 0 || x.is_empty() {
        return x.to_vec();
    }
    assert_eq!(x.len(), t.len() * n, "delay: {} values for {} rows of {n}", x.len(), t.len());
    let mut line = DelayLine::new(n, lag);
    let mut out = Vec::with_capacity(x.len());
    let mut row = Vec::with_capacity(n);
    for (k, &tk) in t.iter().enumerate() {
        line.push(tk, &x[k * n..(k + 1) * n], &mut row);
        out.extend_from_slice(&row);
    }
    out
}

/// A drive's torque may be sampled later than its positions: `torque_lag_s` (the robot
/// TOML, `--params`) must be finite, >= 0 and < 0.1 s.
pub fn check_lag(lag: f64) -> Result<(), String> {
    if lag.is_finite() && (0.0..0.1).contains(&lag) {
        Ok(())
    } else {
        Err(format!("torque_lag_s = {lag}: must be finite, >= 0 and < 0.1 s"))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn delays_a_ramp_by_the_lag_using_past_rows_only() {
        // x = 10 t on two joints (the second −x); 8 ms rows, a 4 ms lag.
        let t: Vec<f64> = (0..6).map(|k| k as f64 * 0.008).collect();
        let x: Vec<f64> = t.iter().flat_map(|&s| [10.0 * s, -10.0 * s]).collect();
        let y = delay(&t, &x, 2, 0.004);
        assert_eq!(&y[0..2], &[0.0, 0.0]); // before the first row: held
        for k in 1..6 {
            let want = 10.0 * (t[k] - 0.004);
            assert!((y[2 * k] - want).abs() < 1e-12, "row {k}: {} vs {want}", y[2 * k]);
            assert!((y[2 * k + 1] + want).abs() < 1e-12);
        }
        // A step at row 3 reaches the delayed row 3 at half height: nothing from the future.
        let s: Vec<f64> = (0..6).map(|k| if k >= 3 { 1.0 } else { 0.0 }).collect();
        assert_eq!(delay(&t, &s, 1, 0.004), vec![0.0, 0.0, 0.0, 0.5, 1.0, 1.0]);
    }

    #[test]
    fn lags_longer_than_a_row_and_uneven_rows() {
        let t = [0.0, 0.01, 0.015, 0.03, 0.031];
        let x: Vec<f64> = t.iter().map(|s| 3.0 * s + 1.0).collect();
        let y = delay(&t, &x, 1, 0.012);
        for (k, &tk) in t.iter().enumerate() {
            let want = 3.0 * (tk - 0.012).max(0.0) + 1.0;
            assert!((y[k] - want).abs() < 1e-12, "row {k}: {} vs {want}", y[k]);
        }
        assert_eq!(delay(&t, &x, 1, 0.0), x);
    }

    #[test]
    fn the_live_line_gives_the_recording_s_numbers_row_by_row() {
        // Uneven rows, a lag of 1.5 rows, two joints, a reset between two runs.
        let t: Vec<f64> = (0..40).map(|k| k as f64 * 0.008 + if k % 3 == 0 { 0.001 } else { 0.0 }).collect();
        let x: Vec<f64> = t.iter().flat_map(|&s| [(7.0 * s).sin(), s * s]).collect();
        let batch = delay(&t, &x, 2, 0.012);
        let mut line = DelayLine::new(2, 0.012);
        let mut row = Vec::new();
        for run in 0..2 {
            for k in 0..t.len() {
                line.push(t[k], &x[2 * k..2 * k + 2], &mut row);
                assert_eq!(row, &batch[2 * k..2 * k + 2], "run {run} row {k}");
            }
            line.reset();
        }
        line.push(0.0, &[], &mut row);
        assert!(row.is_empty());
    }

    #[test]
    fn lag_values_are_checked() {
        assert!(check_lag(0.004).is_ok() && check_lag(0.0).is_ok());
        for bad in [-0.001, 0.1, f64::NAN, f64::INFINITY] {
            assert!(check_lag(bad).unwrap_err().contains("torque_lag_s"));
        }
    }
}
