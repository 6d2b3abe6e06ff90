//! Coriolis matrix `C(q, q̇)`, the Christoffel-consistent factorisation (as Pinocchio's
//! `computeCoriolisMatrix`): `C q̇` equals the RNEA velocity terms and `Ṁ − 2C` is
//! skew-symmetric, which momentum observers rely on (`β = g − Cᵀ q̇`).
//!
//! With world-frame body inertias `Y_b`, twists `v_b`, joint columns `S_j` and their
//! derivatives `Ṡ_j = v_j × S_j`:
//! `C = Σ_b J_bᵀ (Y_b J̇_b + B_b J_b)`, `B_b = ½ (v_b×* Y_b − Y_b v_b× + (Y_b v_b)×̄*)`
//! (Echeandia & Wensing, 2021). The `×̄*` term is skew, so `Ṁ − 2C` is skew. Summed over
//! the sub-tree (composite `Y`, `B`) this is O(n²) on a serial chain.
use nalgebra::{DMatrix, DVector, DVectorView, Matrix6, Vector6};

use super::spatial::{force_cross_bar_matrix, force_cross_matrix, motion_cross_matrix, Force, Motion};
use super::{check_len, motion_subspace, parent_placement, Data, Model};

/// `C(q, q̇)` into `data.c` (also fills `li_m_i`, `o_m_i`, `v`).
pub fn coriolis_matrix<'a>(model: &Model, data: &'a mut Data, q: &[f64], qd: &[f64]) -> &'a DMatrix<f64> {
    let n = model.nv;
    check_len("q", q, n);
    check_len("qd", qd, n);
    for i in 0..n {
        let (li, s) = (parent_placement(model, i, q[i]), motion_subspace(model, i));
        data.li_m_i[i] = li;
        let (o, v_parent) = match model.parents[i] {
            Some(p) => (data.o_m_i[p].compose(&li), data.v[p]),
            None => (li, Motion::zero()),
        };
        data.o_m_i[i] = o;
        let v = li.act_inv_motion(&v_parent).add(&s.scale(qd[i]));
        data.v[i] = v;
        let ov = o.act_motion(&v);
        let os = o.act_motion(&s);
        data.o_s[i] = os;
        data.o_ds[i] = ov.cross_motion(&os);
        let oy = o.act_inertia(&model.inertias[i]);
        let y6 = oy.to_matrix6();
        let h: Force = oy.mul_motion(&ov);
        let b = (force_cross_matrix(&ov) * y6 - y6 * motion_cross_matrix(&ov) + force_cross_bar_matrix(&h)) * 0.5;
        data.o_ycrb[i] = y6;
        data.o_bcrb[i] = b;
    }
    for i in (0..n).rev() {
        let y: Matrix6<f64> = data.o_ycrb[i];
        let b: Matrix6<f64> = data.o_bcrb[i];
        let s: Vector6<f64> = data.o_s[i].to_vector6();
        let ds: Vector6<f64> = data.o_ds[i].to_vector6();
        // Column i, rows k ≤ i: S_kᵀ (Y_i Ṡ_i + B_i S_i).
        let f = y * ds + b * s;
        data.c[(i, i)] = s.dot(&f);
        // Row i, columns j < i: (Y_i S_i)ᵀ Ṡ_j + (B_iᵀ S_i)ᵀ S_j.
        let ys = y * s;
        let bts = b.tr_mul(&s);
        let mut k = i;
        while let Some(p) = model.parents[k] {
            let sp = data.o_s[p].to_vector6();
            data.c[(p, i)] = sp.dot(&f);
            data.c[(i, p)] = ys.dot(&data.o_ds[p].to_vector6()) + bts.dot(&sp);
            k = p;
        }
        if let Some(p) = model.parents[i] {
            data.o_ycrb[p] += y;
            data.o_bcrb[p] += b;
        }
    }
    &data.c
}

/// `C(q, q̇)ᵀ q̇` into `data.ctqd` (computes `data.c` first).
pub fn coriolis_transpose_times_qd<'a>(model: &Model, data: &'a mut Data, q: &[f64], qd: &[f64]) -> &'a DVector<f64> {
    coriolis_matrix(model, data, q, qd);
    let qdv = DVectorView::from_slice(qd, model.nv);
    data.ctqd.gemv_tr(1.0, &data.c, &qdv, 0.0);
    &data.ctqd
}
