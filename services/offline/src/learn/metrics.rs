//! The SVR paper's table (papers/000, Table 4 and §2.4): R, α, β, MAE, RMSE, MSE of a
//! prediction against the truth, and the share of points inside the Williams-plot bounds
//! (leverage h < h* = 3(p+1)/n and |standardised residual| < 3, eqs. 8–11).
//!
//! Leverage: h = xᵀ(XᵀX)⁻¹x with X the training design matrix [1, x₁..x_p] (the p
//! standardised inputs plus an intercept column — the paper's X, whose mean leverage is
//! (p+1)/n, which is what makes h* three times the average). Test points are scored
//! against the training X. The standardised residual divides by the residual σ of the
//! set being scored (eq. 11).

use nalgebra::DMatrix;
use serde::Serialize;

use crate::eval::metrics;

/// One row of the table.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct FitRow {
    pub n: usize,
    pub r: Option<f64>,
    /// prediction = α·truth + β
    pub alpha: Option<f64>,
    pub beta: Option<f64>,
    pub mae: f64,
    pub rmse: f64,
    pub mse: f64,
    /// Share of points with h < h* and |standardised residual| < 3.
    pub williams_inside: f64,
    /// The threshold h* used.
    pub h_star: f64,
    /// Standard deviation of the truth, N·m: how much load the joint carries in this set.
    pub truth_sd: f64,
}

/// (XᵀX)⁻¹ of the design matrix [1, x] over the training inputs (row-major `n × p`).
pub fn leverage_basis(x: &[f64], p: usize) -> Result<DMatrix<f64>, String> {
    let n = x.len() / p.max(1);
    if n == 0 || x.len() != n * p {
        return Err(format!("leverage: {} values for dimension {p}", x.len()));
    }
    let mut xtx = DMatrix::<f64>::zeros(p + 1, p + 1);
    let mut row = vec![0.0; p + 1];
    for r in 0..n {
        row[0] = 1.0;
        row[1..].copy_from_slice(&x[r * p..(r + 1) * p]);
        for i in 0..=p {
            for j in 0..=p {
                xtx[(i, j)] += row[i] * row[j];
            }
        }
    }
    // Nearly collinear inputs (the two position errors are 1 ms apart) leave XᵀX
    // ill-conditioned but not singular; the SVD pseudo-inverse covers the exact case.
    match xtx.clone().try_inverse() {
        Some(inv) if inv.iter().all(|v| v.is_finite()) => Ok(inv),
        _ => xtx.pseudo_inverse(1e-12).map_err(|e| format!("leverage: {e}")),
    }
}

/// Leverage of one input row against `basis` = (XᵀX)⁻¹.
pub fn leverage(basis: &DMatrix<f64>, x: &[f64]) -> f64 {
    let p1 = basis.nrows();
    let v = |i: usize| if i == 0 { 1.0 } else { x[i - 1] };
    let mut h = 0.0;
    for i in 0..p1 {
        let vi = v(i);
        for j in 0..p1 {
            h += vi * basis[(i, j)] * v(j);
        }
    }
    h
}

/// The row for a set: truth, prediction, its inputs (row-major `len × p`, standardised
/// as the model sees them), the training basis and the training count `n_train`.
pub fn fit_row(truth: &[f64], pred: &[f64], x: &[f64], p: usize, basis: &DMatrix<f64>, n_train: usize) -> FitRow {
    let m = metrics::compute(truth, pred);
    let h_star = 3.0 * (p as f64 + 1.0) / n_train.max(1) as f64;
    let res: Vec<f64> = truth.iter().zip(pred).map(|(t, e)| t - e).collect();
    // Population σ (0 for an empty set: `max` drops variance's NaN).
    let sd_of = |v: &[f64]| metrics::variance(v.iter().copied()).0.max(0.0).sqrt();
    let sd = sd_of(&res);
    let mut inside = 0usize;
    for (k, r) in res.iter().enumerate() {
        let z = if sd > 0.0 { r / sd } else { 0.0 };
        let h = leverage(basis, &x[k * p..(k + 1) * p]);
        if h < h_star && z.abs() < 3.0 {
            inside += 1;
        }
    }
    FitRow {
        n: m.n,
        r: m.r,
        alpha: m.slope,
        beta: m.intercept,
        mae: m.mae,
        rmse: m.rmse,
        mse: m.mse,
        williams_inside: inside as f64 / res.len().max(1) as f64,
        h_star,
        truth_sd: sd_of(truth),
    }
}

fn opt(v: Option<f64>, w: usize, prec: usize) -> String {
    match v {
        Some(x) => format!("{x:>w$.prec$}"),
        None => format!("{:>w$}", "-"),
    }
}

/// The table header of `format_row`.
pub fn header() -> String {
    format!(
        "{:<6} {:<6} {:>7} {:>7} {:>8} {:>8} {:>8} {:>8} {:>9} {:>6}",
        "joint", "phase", "R", "alpha", "beta", "MAE", "RMSE", "MSE", "Williams", "n"
    )
}

pub fn format_row(joint: &str, phase: &str, r: &FitRow) -> String {
    format!(
        "{:<6} {:<6} {} {} {} {:>8.4} {:>8.4} {:>8.4} {:>8.1}% {:>6}",
        joint,
        phase,
        opt(r.r, 7, 4),
        opt(r.alpha, 7, 4),
        opt(r.beta, 8, 4),
        r.mae,
        r.rmse,
        r.mse,
        100.0 * r.williams_inside,
        r.n
    )
}
