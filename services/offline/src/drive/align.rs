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
//! every estimate describes the arm `lag` seconds before its row's time.

/// `x` (`n` values per row, row-major, rows at times `t`) delayed by `lag` seconds. Rows
/// earlier than `t[0] + lag` hold the first row. `lag <= 0`, or an empty `x` (a column
/// the recording does not have, e.g. no commanded positions), returns `x` unchanged.
pub fn delay(t: &[f64], x: &[f64], n: usize, lag: f64) -> Vec<f64> {
    if !(lag > 0.0) || n == 0 || x.is_empty() {
        return x.to_vec();
    }
    assert_eq!(x.len(), t.len() * n, "delay: {} values for {} rows of {n}", x.len(), t.len());
    let mut out = Vec::with_capacity(x.len());
    // m: the last row at or before the target time (it only moves forward).
    let mut m = 0usize;
    for (k, &tk) in t.iter().enumerate() {
        let target = tk - lag;
        while m < k && t[m + 1] <= target {
            m += 1;
        }
        let row = |r: usize| &x[r * n..(r + 1) * n];
        if target <= t[0] {
            out.extend_from_slice(row(0));
        } else if m >= k {
            // Only reached when lag is 0 up to rounding: the row itself.
            out.extend_from_slice(row(k));
        } else {
            let a = (target - t[m]) / (t[m + 1] - t[m]);
            out.extend(row(m).iter().zip(row(m + 1)).map(|(x0, x1)| x0 + a * (x1 - x0)));
        }
    }
    out
}

pub use crate::drive::check_lag;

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
    fn lag_values_are_checked() {
        assert!(check_lag(0.004).is_ok() && check_lag(0.0).is_ok());
        for bad in [-0.001, 0.1, f64::NAN, f64::INFINITY] {
            assert!(check_lag(bad).unwrap_err().contains("torque_lag_s"));
        }
    }
}
