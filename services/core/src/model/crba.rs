//! Composite rigid-body algorithm: joint-space inertia matrix (with the joints' armature).
use nalgebra::DMatrix;

use super::spatial::Force;
use super::{motion_subspace, update_placements, Data, Model};

/// Full symmetric `M(q)` into `data.m` (also fills `li_m_i`, `o_m_i`).
pub fn crba<'a>(model: &Model, data: &'a mut Data, q: &[f64]) -> &'a DMatrix<f64> {
    let n = model.nv;
    update_placements(model, data, q);
    data.ycrb.copy_from_slice(&model.inertias);
    for i in (0..n).rev() {
        // Composite inertia of the sub-tree at i is complete here (children added below).
        let s = motion_subspace(model, i);
        let mut f: Force = data.ycrb[i].mul_motion(&s);
        data.m[(i, i)] = s.dot(&f) + model.armature[i];
        // Carry the force S_i-column up the chain: M[j, i] = S_jᵀ X_j^i* F.
        let mut j = i;
        while let Some(p) = model.parents[j] {
            f = data.li_m_i[j].act_force(&f);
            let mji = motion_subspace(model, p).dot(&f);
            data.m[(p, i)] = mji;
            data.m[(i, p)] = mji;
            j = p;
        }
        if let Some(p) = model.parents[i] {
            let yc = data.li_m_i[i].act_inertia(&data.ycrb[i]);
            data.ycrb[p] = data.ycrb[p].add(&yc);
        }
    }
    &data.m
}
