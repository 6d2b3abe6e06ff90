//! Agreement metrics of an estimate against a reference, as the SVR-PSO paper reports
//! them (papers/000: R eq. 12, RMSE eq. 13, MAE, MSE, and the agreement line
//! estimate = α·truth + β), plus the error variance the adaptive-Kalman paper tabulates
//! before and after a change (papers/001, Tables 1–6).

use serde::Serialize;

/// Metrics of one channel. `n` counts the pairs used; pairs where either side is not
/// finite are skipped and counted in `skipped`, never folded into the numbers.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct Metrics {
    pub n: usize,
    pub skipped: usize,
    pub rmse: f64,
    pub mae: f64,
    pub mse: f64,
    pub max_abs: f64,
    /// Mean of estimate − truth.
    pub bias: f64,
    /// Pearson correlation; `None` when either side is constant (undefined, not 0 or 1).
    pub r: Option<f64>,
    /// Least-squares fit estimate = slope·truth + intercept; `None` when the truth is
    /// constant (no slope to fit).
    pub slope: Option<f64>,
    pub intercept: Option<f64>,
}

impl Metrics {
    /// No pairs: every number NaN (serialises as null).
    pub fn empty(skipped: usize) -> Metrics {
        Metrics {
            n: 0,
            skipped,
            rmse: f64::NAN,
            mae: f64::NAN,
            mse: f64::NAN,
            max_abs: f64::NAN,
            bias: f64::NAN,
            r: None,
            slope: None,
            intercept: None,
        }
    }
}

/// Metrics of `estimate` against `truth`, pairwise (the shorter length is used).
pub fn compute(truth: &[f64], estimate: &[f64]) -> Metrics {
    compute_iter(truth.iter().copied().zip(estimate.iter().copied()))
}

/// Metrics over (truth, estimate) pairs. Two passes (means, then centred sums) so a large
/// offset, e.g. an untared sensor, does not cost precision.
pub fn compute_iter(pairs: impl Iterator<Item = (f64, f64)> + Clone) -> Metrics {
    let (mut n, mut skipped) = (0usize, 0usize);
    let (mut st, mut se) = (0.0, 0.0);
    for (t, e) in pairs.clone() {
        if t.is_finite() && e.is_finite() {
            n += 1;
            st += t;
            se += e;
        } else {
            skipped += 1;
        }
    }
    if n == 0 {
        return Metrics::empty(skipped);
    }
    let nf = n as f64;
    let (mt, me) = (st / nf, se / nf);
    let (mut sse, mut sae, mut max_abs, mut serr) = (0.0, 0.0, 0.0f64, 0.0);
    let (mut stt, mut see, mut ste) = (0.0, 0.0, 0.0);
    for (t, e) in pairs.filter(|(t, e)| t.is_finite() && e.is_finite()) {
        let err = e - t;
        sse += err * err;
        sae += err.abs();
        serr += err;
        max_abs = max_abs.max(err.abs());
        let (dt, de) = (t - mt, e - me);
        stt += dt * dt;
        see += de * de;
        ste += dt * de;
    }
    let mse = sse / nf;
    // A variance below this relative floor is rounding noise of a constant series.
    let constant = |s: f64, m: f64| s <= (1e-24 * nf * (1.0 + m * m)).max(f64::MIN_POSITIVE);
    let (t_const, e_const) = (constant(stt, mt), constant(see, me));
    let r = (!t_const && !e_const).then(|| (ste / (stt * see).sqrt()).clamp(-1.0, 1.0));
    let slope = (!t_const).then(|| if e_const { 0.0 } else { ste / stt });
    let intercept = slope.map(|a| me - a * mt);
    Metrics { n, skipped, rmse: mse.sqrt(), mae: sae / nf, mse, max_abs, bias: serr / nf, r, slope, intercept }
}

/// Population variance of the finite values (NaN if there are none), and their count.
pub fn variance(values: impl Iterator<Item = f64> + Clone) -> (f64, usize) {
    let (mut n, mut s) = (0usize, 0.0);
    for v in values.clone().filter(|v| v.is_finite()) {
        n += 1;
        s += v;
    }
    if n == 0 {
        return (f64::NAN, 0);
    }
    let m = s / n as f64;
    let ss: f64 = values.filter(|v| v.is_finite()).map(|v| (v - m) * (v - m)).sum();
    (ss / n as f64, n)
}

/// Mean of the finite values among the first `n` (NaN if none): the tare offset.
pub fn tare_offset(values: &[f64], n: usize) -> f64 {
    let (mut k, mut s) = (0usize, 0.0);
    for v in values.iter().take(n).filter(|v| v.is_finite()) {
        k += 1;
        s += v;
    }
    if k == 0 {
        f64::NAN
    } else {
        s / k as f64
    }
}

/// |F| per row of three force components, each first tared by the mean of its first
/// `tare_n` samples (`tare_n` = 0: no tare). This is how the data README compares a
/// sensor in its own frame to an estimate in the base frame: the frames differ by a
/// rotation, which leaves the norm unchanged, and the offsets (sensor bias, the
/// undocumented payload) are removed before the norm, where they can still be subtracted.
pub fn tared_norm(fx: &[f64], fy: &[f64], fz: &[f64], tare_n: usize) -> Vec<f64> {
    let off = |c: &[f64]| if tare_n == 0 { 0.0 } else { tare_offset(c, tare_n) };
    let (ox, oy, oz) = (off(fx), off(fy), off(fz));
    fx.iter().zip(fy).zip(fz).map(|((x, y), z)| ((x - ox).powi(2) + (y - oy).powi(2) + (z - oz).powi(2)).sqrt()).collect()
}

/// Euclidean norm per row of three columns (untared).
pub fn norm3(x: &[f64], y: &[f64], z: &[f64]) -> Vec<f64> {
    tared_norm(x, y, z, 0)
}
