//! Recursive Newton–Euler inverse dynamics and the terms derived from it.
//!
//! `τ = M(q) q̈ + C(q, q̇) q̇ + g(q)`; rigid-body terms plus the joints' reflected rotor
//! inertia (`model.armature`, part of M), no friction (added from the robot configuration,
//! see [`super::friction`]).
use nalgebra::{DVector, Vector3};

use super::spatial::{Force, Motion};
use super::{check_len, motion_subspace, parent_placement, Data, Model};

/// One RNEA pass into `data.tau`. `None` velocities / accelerations are zero; without
/// gravity the result is `M q̈ + C q̇`. Written as one function so `g` and `C q̇` cost a
/// single pass each instead of a difference of two.
fn rnea_pass(model: &Model, data: &mut Data, q: &[f64], qd: Option<&[f64]>, qdd: Option<&[f64]>, with_gravity: bool) {
    let n = model.nv;
    check_len("q", q, n);
    if let Some(v) = qd {
        check_len("qd", v, n);
    }
    if let Some(v) = qdd {
        check_len("qdd", v, n);
    }
    // Gravity enters as a fictitious upward acceleration of the base.
    let a0 = Motion::new(if with_gravity { -model.gravity } else { Vector3::zeros() }, Vector3::zeros());
    for i in 0..n {
        let (li, s) = (parent_placement(model, i, q[i]), motion_subspace(model, i));
        data.li_m_i[i] = li;
        data.o_m_i[i] = match model.parents[i] {
            Some(p) => data.o_m_i[p].compose(&li),
            None => li,
        };
        let (v_parent, a_parent) = match model.parents[i] {
            Some(p) => (data.v[p], data.a[p]),
            None => (Motion::zero(), a0),
        };
        let vj = s.scale(qd.map_or(0.0, |v| v[i]));
        let v = li.act_inv_motion(&v_parent).add(&vj);
        let a = li.act_inv_motion(&a_parent).add(&s.scale(qdd.map_or(0.0, |v| v[i]))).add(&v.cross_motion(&vj));
        let y = &model.inertias[i];
        data.f[i] = y.mul_motion(&a).add(&v.cross_force(&y.mul_motion(&v)));
        data.v[i] = v;
        data.a[i] = a;
    }
    for i in (0..n).rev() {
        let s = motion_subspace(model, i);
        data.tau[i] = s.dot(&data.f[i]) + qdd.map_or(0.0, |v| model.armature[i] * v[i]);
        if let Some(p) = model.parents[i] {
            let fp: Force = data.li_m_i[i].act_force(&data.f[i]);
            data.f[p] = data.f[p].add(&fp);
        }
    }
}

/// Inverse dynamics `τ = M q̈ + C q̇ + g` into `data.tau` (also fills `li_m_i`, `o_m_i`,
/// `v`, `a`, `f`).
pub fn rnea<'a>(model: &Model, data: &'a mut Data, q: &[f64], qd: &[f64], qdd: &[f64]) -> &'a DVector<f64> {
    rnea_pass(model, data, q, Some(qd), Some(qdd), true);
    &data.tau
}

/// Motor torque needed for `q̈` while the environment applies `tau_ext` at the joints:
/// `τ = rnea(q, q̇, q̈) − τ_ext` into `data.tau`.
pub fn rnea_with_external<'a>(model: &Model, data: &'a mut Data, q: &[f64], qd: &[f64], qdd: &[f64], tau_ext: &[f64]) -> &'a DVector<f64> {
    check_len("tau_ext", tau_ext, model.nv);
    rnea_pass(model, data, q, Some(qd), Some(qdd), true);
    for (t, e) in data.tau.iter_mut().zip(tau_ext) {
        *t -= e;
    }
    &data.tau
}

/// Generalized gravity `g(q) = rnea(q, 0, 0)` into `data.g`.
pub fn gravity<'a>(model: &Model, data: &'a mut Data, q: &[f64]) -> &'a DVector<f64> {
    rnea_pass(model, data, q, None, None, true);
    data.g.copy_from(&data.tau);
    &data.g
}

/// `C(q, q̇) q̇ + g(q) = rnea(q, q̇, 0)` into `data.nle`.
pub fn nonlinear_effects<'a>(model: &Model, data: &'a mut Data, q: &[f64], qd: &[f64]) -> &'a DVector<f64> {
    rnea_pass(model, data, q, Some(qd), None, true);
    data.nle.copy_from(&data.tau);
    &data.nle
}

/// `C(q, q̇) q̇ = rnea(q, q̇, 0) − g(q)` into `data.cqd` (one pass, gravity switched off).
pub fn coriolis_times_qd<'a>(model: &Model, data: &'a mut Data, q: &[f64], qd: &[f64]) -> &'a DVector<f64> {
    rnea_pass(model, data, q, Some(qd), None, false);
    data.cqd.copy_from(&data.tau);
    &data.cqd
}
