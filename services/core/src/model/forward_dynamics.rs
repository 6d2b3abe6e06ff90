//! Forward dynamics `q̈ = M⁻¹ (τ − C q̇ − g)`.
//!
//! Done as CRBA + in-place Cholesky rather than ABA: for n ≤ 7 the O(n³/6) factorisation
//! is a few hundred flops, it reuses the two algorithms the oracle checks, and it needs no
//! 6×6 articulated-inertia workspace.
use nalgebra::DVector;

use super::crba::crba;
use super::rnea::nonlinear_effects;
use super::{check_len, Data, Model};

/// Joint accelerations for total joint torque `tau` (motor + external: the caller adds
/// `Jᵀ f` or any other external joint torque) into `data.ddq`. Also fills `data.m`,
/// `data.nle` and `data.chol` (lower Cholesky factor of `M`). If `M` is not positive
/// definite (a degenerate model, e.g. a massless last body), `ddq` is all NaN so the
/// failure cannot pass silently.
pub fn forward_dynamics<'a>(model: &Model, data: &'a mut Data, q: &[f64], qd: &[f64], tau: &[f64]) -> &'a DVector<f64> {
    check_len("tau", tau, model.nv);
    for (t, v) in data.tmp.iter_mut().zip(tau) {
        *t = *v;
    }
    solve_from_tmp(model, data, q, qd)
}

/// [`forward_dynamics`] with `tau + tau_ext` as the total torque.
pub fn forward_dynamics_with_external<'a>(
    model: &Model,
    data: &'a mut Data,
    q: &[f64],
    qd: &[f64],
    tau: &[f64],
    tau_ext: &[f64],
) -> &'a DVector<f64> {
    check_len("tau", tau, model.nv);
    check_len("tau_ext", tau_ext, model.nv);
    for ((t, a), b) in data.tmp.iter_mut().zip(tau).zip(tau_ext) {
        *t = a + b;
    }
    solve_from_tmp(model, data, q, qd)
}

fn solve_from_tmp<'a>(model: &Model, data: &'a mut Data, q: &[f64], qd: &[f64]) -> &'a DVector<f64> {
    let n = model.nv;
    nonlinear_effects(model, data, q, qd);
    crba(model, data, q);
    data.chol.copy_from(&data.m);
    if !crate::linalg::cholesky_in_place(&mut data.chol, n) {
        data.ddq.fill(f64::NAN);
        return &data.ddq;
    }
    // rhs = τ − h, then L y = rhs, Lᵀ x = y.
    let l = &data.chol;
    let x = &mut data.ddq;
    for i in 0..n {
        let mut s = data.tmp[i] - data.nle[i];
        for k in 0..i {
            s -= l[(i, k)] * x[k];
        }
        x[i] = s / l[(i, i)];
    }
    for i in (0..n).rev() {
        let mut s = x[i];
        for k in i + 1..n {
            s -= l[(k, i)] * x[k];
        }
        x[i] = s / l[(i, i)];
    }
    &data.ddq
}
