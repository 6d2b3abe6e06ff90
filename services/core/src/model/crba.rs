//! Composite rigid-body algorithm: joint-space inertia matrix (with the joints' armature).
//!
//! In the world frame (Pinocchio's `Convention::WORLD`): a sub-tree's composite inertia is a
//! plain sum of its bodies' world inertias, and `M[j, i] = S_jᵀ (Y_i S_i)` with world joint
//! axes, a 6-term dot product per entry. The local-frame form carries each column's force up
//! the chain with one spatial transform per entry instead, O(n²) transforms where this does
//! O(n) (one inertia and one axis to the world per body).
use nalgebra::{DMatrix, Vector3};

use super::spatial::Motion;
use super::{motion_subspace, update_placements, Data, JointType, Model};

/// Full symmetric `M(q)` into `data.m` (also fills `li_m_i`, `o_m_i`).
pub fn crba<'a>(model: &Model, data: &'a mut Data, q: &[f64]) -> &'a DMatrix<f64> {
    let n = model.nv;
    update_placements(model, data, q);
    for i in 0..n {
        // S_i is a pure rotation or a pure translation: half of `act_motion` multiplies zeros.
        let o = &data.o_m_i[i];
        let s = motion_subspace(model, i);
        data.o_s[i] = match model.joint_types[i] {
            JointType::Prismatic => Motion::new(o.rot * s.lin, Vector3::zeros()),
            JointType::Revolute | JointType::Continuous => {
                let w = o.rot * s.ang;
                Motion::new(o.trans.cross(&w), w)
            }
        };
        data.ycrb[i] = data.o_m_i[i].act_inertia(&model.inertias[i]);
    }
    for i in (0..n).rev() {
        // The composite inertia of the sub-tree at i is complete here (children added below).
        let f = data.ycrb[i].mul_motion(&data.o_s[i]);
        data.m[(i, i)] = data.o_s[i].dot(&f) + model.armature[i];
        let mut j = i;
        while let Some(p) = model.parents[j] {
            let mji = data.o_s[p].dot(&f);
            data.m[(p, i)] = mji;
            data.m[(i, p)] = mji;
            j = p;
        }
        if let Some(p) = model.parents[i] {
            let yc = data.ycrb[i];
            data.ycrb[p] = data.ycrb[p].add(&yc);
        }
    }
    &data.m
}
