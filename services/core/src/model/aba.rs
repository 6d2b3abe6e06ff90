//! Articulated-body algorithm (Featherstone): forward dynamics `q̈ = M⁻¹ (τ − C q̇ − g)` in
//! O(n), without forming `M`. The same result as [`super::forward_dynamics`] (CRBA +
//! Cholesky), which stays the one the stages use; this is here to be compared (with
//! Pinocchio's `aba` in `scripts/pinocchio_bench.sh`) and as a check of the other.
//!
//! Local frames, `[linear; angular]` 6-vectors; joint armature adds to `D_i = Sᵀ I^A S`
//! as it adds to `M_ii`.
use nalgebra::{DVector, Matrix3, Matrix6};

use super::spatial::{skew, Motion, SE3};
use super::{check_len, motion_subspace, parent_placement, Data, Model};

/// Joint accelerations for joint torque `tau` into `data.ddq` (also fills `li_m_i`, `o_m_i`,
/// `v`, `a`).
pub fn aba<'a>(model: &Model, data: &'a mut Data, q: &[f64], qd: &[f64], tau: &[f64]) -> &'a DVector<f64> {
    let n = model.nv;
    check_len("q", q, n);
    check_len("qd", qd, n);
    check_len("tau", tau, n);
    // Pass 1, root to tip: velocities, velocity-product accelerations, the bodies' own
    // inertias and bias forces.
    for i in 0..n {
        let (li, s) = (parent_placement(model, i, q[i]), motion_subspace(model, i));
        data.li_m_i[i] = li;
        let v_parent = match model.parents[i] {
            Some(p) => {
                data.o_m_i[i] = data.o_m_i[p].compose(&li);
                data.v[p]
            }
            None => {
                data.o_m_i[i] = li;
                Motion::zero()
            }
        };
        let vj = s.scale(qd[i]);
        let v = li.act_inv_motion(&v_parent).add(&vj);
        data.v[i] = v;
        data.ca[i] = v.cross_motion(&vj);
        let y = &model.inertias[i];
        data.ia[i] = y.to_matrix6();
        data.pa[i] = v.cross_force(&y.mul_motion(&v)).to_vector6();
    }
    // Pass 2, tip to root: each body's articulated inertia and bias force, handed to its
    // parent through the joint.
    for i in (0..n).rev() {
        let s = motion_subspace(model, i).to_vector6();
        let u_col = data.ia[i] * s;
        let d = s.dot(&u_col) + model.armature[i];
        let u = tau[i] - s.dot(&data.pa[i]);
        data.ua[i] = u_col;
        data.da[i] = d;
        data.uu[i] = u;
        if let Some(p) = model.parents[i] {
            let ia = data.ia[i] - u_col * (u_col.transpose() / d);
            let pa = data.pa[i] + ia * data.ca[i].to_vector6() + u_col * (u / d);
            let xf = force_transform(&data.li_m_i[i]);
            data.ia[p] += xf * ia * xf.transpose();
            data.pa[p] += xf * pa;
        }
    }
    // Pass 3, root to tip: accelerations. Gravity enters as an upward acceleration of the base.
    for i in 0..n {
        let a_parent = match model.parents[i] {
            Some(p) => data.a[p],
            None => Motion::new(-model.gravity, nalgebra::Vector3::zeros()),
        };
        let a = data.li_m_i[i].act_inv_motion(&a_parent).add(&data.ca[i]);
        let qdd = (data.uu[i] - data.ua[i].dot(&a.to_vector6())) / data.da[i];
        data.ddq[i] = qdd;
        data.a[i] = a.add(&motion_subspace(model, i).scale(qdd));
    }
    &data.ddq
}

/// The 6×6 matrix of `x.act_force` on `[f; n]`: `[[R, 0], [[t]× R, R]]`.
fn force_transform(x: &SE3) -> Matrix6<f64> {
    let r: &Matrix3<f64> = &x.rot;
    let mut m = Matrix6::zeros();
    m.fixed_view_mut::<3, 3>(0, 0).copy_from(r);
    m.fixed_view_mut::<3, 3>(3, 3).copy_from(r);
    m.fixed_view_mut::<3, 3>(3, 0).copy_from(&(skew(&x.trans) * r));
    m
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::model::{forward_dynamics, Robot};
    use rand::{Rng, SeedableRng};
    use rand_chacha::ChaCha8Rng;

    /// ABA and CRBA + Cholesky are two routes to one q̈: they agree to rounding on random
    /// states of both presets, with armature, and ABA's q̈ put back through RNEA gives τ.
    #[test]
    fn aba_agrees_with_crba_cholesky_and_inverts_rnea() {
        let mut rng = ChaCha8Rng::seed_from_u64(7);
        for name in ["ur5", "panda"] {
            let mut model = Robot::load(name).expect("preset").model;
            for (j, a) in model.armature.iter_mut().enumerate() {
                *a = 0.05 * j as f64;
            }
            let mut data = Data::new(&model);
            let n = model.nv;
            for _ in 0..50 {
                let q: Vec<f64> = (0..n).map(|_| rng.gen_range(-3.0..3.0)).collect();
                let qd: Vec<f64> = (0..n).map(|_| rng.gen_range(-2.0..2.0)).collect();
                let tau: Vec<f64> = (0..n).map(|_| rng.gen_range(-20.0..20.0)).collect();
                let by_aba = aba(&model, &mut data, &q, &qd, &tau).clone();
                let by_crba = forward_dynamics(&model, &mut data, &q, &qd, &tau).clone();
                let scale = by_crba.amax().max(1.0);
                assert!((&by_aba - &by_crba).amax() < 1e-9 * scale, "{name}: aba {by_aba} crba {by_crba}");
                let back = crate::model::rnea(&model, &mut data, &q, &qd, by_aba.as_slice()).clone();
                let t = DVector::from_vec(tau.clone());
                assert!((&back - &t).amax() < 1e-8 * t.amax().max(1.0), "{name}: rnea(aba) {back} τ {t}");
            }
        }
    }
}
