//! Physical consistency of identified inertial parameters.
//!
//! A body's (m, h = m·c, I_o) can come from a real mass distribution iff its pseudo-inertia
//!
//! `J = [[Σ, h], [hᵀ, m]]`, `Σ = ∫ r rᵀ dm = ½ tr(I_o)·1 − I_o`
//!
//! is positive semidefinite (Wensing, Kim & Slotine 2017): that is m ≥ 0, I_com ⪰ 0 *and* the
//! triangle inequalities together. An unconstrained least-squares fit does not respect it
//! (it fits base-parameter combinations; one body's share can be anything), and a body with
//! an inconsistent inertia can make M(q) indefinite at some pose. So the fit is redone in a
//! parameterisation that cannot leave the consistent set: `J = L Lᵀ` with L lower triangular
//! and a positive diagonal `exp(·)` (the log-Cholesky map of Rucker & Wensing 2022, a smooth
//! bijection onto the positive-definite matrices), and the other bounded parameters
//! (friction, armature ≥ 0) by projection. The objective is the same quadratic as the linear
//! fit (weighted data + prior), minimised by projected Levenberg–Marquardt.

use nalgebra::{DMatrix, DVector, Matrix3, Matrix4, Vector3};

use crate::model::Inertia;

/// `J = [[Σ, h], [hᵀ, m]]` of a body (about its joint frame origin).
pub fn pseudo_inertia(y: &Inertia) -> Matrix4<f64> {
    let sigma = Matrix3::identity() * (0.5 * y.i_o.trace()) - y.i_o;
    let mut j = Matrix4::zeros();
    j.fixed_view_mut::<3, 3>(0, 0).copy_from(&sigma);
    j.fixed_view_mut::<3, 1>(0, 3).copy_from(&y.h);
    j.fixed_view_mut::<1, 3>(3, 0).copy_from(&y.h.transpose());
    j[(3, 3)] = y.mass;
    j
}

/// The inverse of [`pseudo_inertia`].
pub fn from_pseudo_inertia(j: &Matrix4<f64>) -> Inertia {
    let sigma: Matrix3<f64> = j.fixed_view::<3, 3>(0, 0).into_owned();
    let sigma = (sigma + sigma.transpose()) * 0.5;
    Inertia { mass: j[(3, 3)], h: Vector3::new(j[(0, 3)], j[(1, 3)], j[(2, 3)]), i_o: Matrix3::identity() * sigma.trace() - sigma }
}

/// Smallest eigenvalue of the pseudo-inertia, kg·m² (≥ 0: physically consistent;
/// 0: on the boundary, e.g. all mass on a line).
pub fn consistency_margin(y: &Inertia) -> f64 {
    pseudo_inertia(y).symmetric_eigenvalues().min()
}

/// `Err` naming the body and what is wrong when `y` is not physically consistent.
pub fn check_body(k: usize, y: &Inertia) -> Result<(), String> {
    let flat = y.h.iter().chain(y.i_o.iter());
    if !y.mass.is_finite() || flat.clone().any(|v| !v.is_finite()) {
        return Err(format!("body {}: non-finite inertial parameters", k + 1));
    }
    let margin = consistency_margin(y);
    // Rounding: a fit on the boundary (a body flat in one direction) lands at −1e-16.
    let tol = 1e-9 * pseudo_inertia(y).trace().abs().max(1.0);
    if y.mass <= 0.0 || margin < -tol {
        let ic = y.inertia_about_com().symmetric_eigenvalues();
        return Err(format!(
            "body {}: not physically consistent (mass {:.4} kg, pseudo-inertia min eigenvalue {margin:.3e} kg·m², I_com eigenvalues [{:.4}, {:.4}, {:.4}] kg·m²)",
            k + 1,
            y.mass,
            ic[0],
            ic[1],
            ic[2]
        ));
    }
    Ok(())
}

/// Lower-triangular entries of L (row-major), diagonal stored as its log: 10 numbers.
const TRI: [(usize, usize); 10] = [(0, 0), (1, 0), (1, 1), (2, 0), (2, 1), (2, 2), (3, 0), (3, 1), (3, 2), (3, 3)];

fn body_from_z(z: &[f64]) -> Inertia {
    let mut l = Matrix4::zeros();
    for (t, &(r, c)) in TRI.iter().enumerate() {
        l[(r, c)] = if r == c { z[t].exp() } else { z[t] };
    }
    from_pseudo_inertia(&(l * l.transpose()))
}

/// z of the consistent body nearest `y` (pseudo-inertia eigenvalues raised to ≥ `floor`).
fn z_from_body(y: &Inertia, floor: f64) -> [f64; 10] {
    let eig = pseudo_inertia(y).symmetric_eigen();
    let d = eig.eigenvalues.map(|v| v.max(floor));
    let j = eig.eigenvectors * Matrix4::from_diagonal(&d) * eig.eigenvectors.transpose();
    let j = (j + j.transpose()) * 0.5;
    let l = j.cholesky().map(|c| c.l()).unwrap_or_else(|| Matrix4::identity() * floor.sqrt());
    let mut z = [0.0; 10];
    for (t, &(r, c)) in TRI.iter().enumerate() {
        z[t] = if r == c { l[(r, c)].max(1e-12).ln() } else { l[(r, c)] };
    }
    z
}

/// Parameter order of one body in the fit's layout: m, h (3), Ixx, Ixy, Ixz, Iyy, Iyz, Izz.
pub fn body_vector(y: &Inertia) -> [f64; 10] {
    let i = &y.i_o;
    [y.mass, y.h[0], y.h[1], y.h[2], i[(0, 0)], i[(0, 1)], i[(0, 2)], i[(1, 1)], i[(1, 2)], i[(2, 2)]]
}

pub fn body_from_vector(v: &[f64]) -> Inertia {
    Inertia { mass: v[0], h: Vector3::new(v[1], v[2], v[3]), i_o: Matrix3::new(v[4], v[5], v[6], v[5], v[7], v[8], v[6], v[8], v[9]) }
}

/// One free variable of the constrained problem.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum Var {
    /// Unbounded, enters x directly.
    Free,
    /// ≥ 0, enters x directly.
    NonNeg,
    /// A body parameter (10 consecutive entries, deviations from the body's prior: the
    /// layout's convention); the bodies themselves are listed in `priors`.
    Body,
}

/// Minimises `xᵀ H x − 2 rᵀ x` with every body (10 consecutive entries, deviation from its
/// prior) physically consistent and the `NonNeg` entries ≥ 0, starting from the
/// unconstrained minimiser `x0`. `priors` lists (first x index, prior) of body 1, 2, ….
/// Returns the constrained x and the objective's increase over the unconstrained optimum.
pub fn constrained_fit(
    h: &DMatrix<f64>,
    r: &DVector<f64>,
    x0: &DVector<f64>,
    vars: &[Var],
    priors: &[(usize, Inertia)],
) -> Result<(DVector<f64>, f64), String> {
    let nx = x0.len();
    if vars.len() != nx || h.nrows() != nx || r.len() != nx {
        return Err(format!("constrained_fit: sizes differ (x {nx}, vars {}, H {}, r {})", vars.len(), h.nrows(), r.len()));
    }
    let obj = |x: &DVector<f64>| x.dot(&(h * x)) - 2.0 * r.dot(x);
    let f_free = obj(x0);
    // u: the optimisation variables, same length as x (a body's 10 x entries ↔ its 10 z).
    let body_at = |i: usize| priors.iter().position(|(s, _)| *s == i);
    let to_x = |u: &DVector<f64>| -> DVector<f64> {
        let mut x = u.clone();
        for (s, prior) in priors {
            let y = body_from_z(&u.as_slice()[*s..*s + 10]);
            let (v, p) = (body_vector(&y), body_vector(prior));
            for t in 0..10 {
                x[s + t] = v[t] - p[t];
            }
        }
        x
    };
    // Two starts: the unconstrained fit made consistent (eigenvalues floored), and the
    // prior itself (the URDF's bodies, consistent by construction); keep the better.
    let mut starts = Vec::new();
    for use_prior in [false, true] {
        let mut u = x0.clone();
        for (i, v) in vars.iter().enumerate() {
            if *v == Var::NonNeg {
                u[i] = u[i].max(0.0);
            }
        }
        for (s, prior) in priors {
            let mut v = body_vector(prior);
            if !use_prior {
                for t in 0..10 {
                    v[t] += x0[s + t];
                }
            }
            let y = body_from_vector(&v);
            let floor = 1e-6 * pseudo_inertia(&y).trace().abs().max(1e-3);
            u.as_mut_slice()[*s..*s + 10].copy_from_slice(&z_from_body(&y, floor));
        }
        starts.push(u);
    }
    let mut best: Option<(DVector<f64>, f64)> = None;
    for u in starts {
        let (u, f) = levenberg_marquardt(h, r, u, vars, &to_x, &body_at, &obj);
        if best.as_ref().is_none_or(|(_, bf)| f < *bf) {
            best = Some((u, f));
        }
    }
    let (u, f) = best.expect("two starts");
    let x = to_x(&u);
    for (b, (s, prior)) in priors.iter().enumerate() {
        let mut v = body_vector(prior);
        for t in 0..10 {
            v[t] += x[s + t];
        }
        check_body(b, &body_from_vector(&v))?;
    }
    Ok((x, f - f_free))
}

fn levenberg_marquardt(
    h: &DMatrix<f64>,
    r: &DVector<f64>,
    mut u: DVector<f64>,
    vars: &[Var],
    to_x: &dyn Fn(&DVector<f64>) -> DVector<f64>,
    body_at: &dyn Fn(usize) -> Option<usize>,
    obj: &dyn Fn(&DVector<f64>) -> f64,
) -> (DVector<f64>, f64) {
    let nx = u.len();
    let mut x = to_x(&u);
    let mut f = obj(&x);
    let mut lambda = 1e-3;
    for _ in 0..2000 {
        // Jacobian dx/du: identity except the bodies' 10×10 blocks (central differences of
        // a smooth closed-form map).
        let mut jac = DMatrix::<f64>::identity(nx, nx);
        for i in 0..nx {
            if body_at(i).is_some() {
                debug_assert!(vars[i] == Var::Body);
                for t in 0..10 {
                    let e = 1e-6 * u[i + t].abs().max(1.0);
                    let (mut up, mut dn) = (u.clone(), u.clone());
                    up[i + t] += e;
                    dn[i + t] -= e;
                    let (xp, xm) = (to_x(&up), to_x(&dn));
                    for k in 0..10 {
                        jac[(i + k, i + t)] = (xp[i + k] - xm[i + k]) / (2.0 * e);
                    }
                }
            }
        }
        let grad_x = (h * &x - r) * 2.0;
        let mut g = jac.transpose() * &grad_x;
        let mut b = jac.transpose() * (h * 2.0) * &jac;
        // Active bounds: a NonNeg at 0 whose gradient pushes it below stays put.
        let active: Vec<bool> = (0..nx).map(|i| vars[i] == Var::NonNeg && u[i] <= 0.0 && g[i] > 0.0).collect();
        for i in 0..nx {
            if active[i] {
                g[i] = 0.0;
                for k in 0..nx {
                    b[(i, k)] = 0.0;
                    b[(k, i)] = 0.0;
                }
                b[(i, i)] = 1.0;
            }
        }
        let mut improved = false;
        for _ in 0..30 {
            let mut a = b.clone();
            for i in 0..nx {
                a[(i, i)] += lambda * b[(i, i)].abs().max(1e-12);
            }
            let step = match a.clone().cholesky() {
                Some(c) => c.solve(&(-&g)),
                None => {
                    lambda *= 10.0;
                    continue;
                }
            };
            let mut un = &u + step;
            for i in 0..nx {
                if vars[i] == Var::NonNeg {
                    un[i] = un[i].max(0.0);
                }
            }
            let xn = to_x(&un);
            let fnew = obj(&xn);
            if fnew.is_finite() && fnew < f {
                let gain = f - fnew;
                u = un;
                x = xn;
                f = fnew;
                lambda = (lambda / 3.0).max(1e-12);
                improved = gain > 1e-12 * f.abs().max(1e-12);
                break;
            }
            lambda *= 4.0;
        }
        if !improved {
            break;
        }
    }
    (u, f)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn pseudo_inertia_round_trips_and_flags_a_triangle_violation() {
        // A 2 kg solid box 0.2 × 0.1 × 0.3 m, centred at (0.1, 0, 0.2).
        let (m, a, b, c) = (2.0, 0.2, 0.1, 0.3);
        let ic = Matrix3::from_diagonal(&Vector3::new(b * b + c * c, a * a + c * c, a * a + b * b)) * (m / 12.0);
        let com = Vector3::new(0.1, 0.0, 0.2);
        let sc = crate::model::spatial::skew(&com);
        let y = Inertia { mass: m, h: com * m, i_o: ic - sc * sc * m };
        let back = from_pseudo_inertia(&pseudo_inertia(&y));
        assert!((back.i_o - y.i_o).norm() < 1e-12 && (back.h - y.h).norm() < 1e-12);
        assert!(check_body(0, &y).is_ok());
        // Izz > Ixx + Iyy about the COM: positive eigenvalues, still impossible.
        let bad = Inertia { mass: 1.0, h: Vector3::zeros(), i_o: Matrix3::from_diagonal(&Vector3::new(0.01, 0.01, 0.7)) };
        assert!(bad.inertia_about_com().symmetric_eigenvalues().min() > 0.0);
        let e = check_body(2, &bad).unwrap_err();
        assert!(e.contains("body 3") && e.contains("not physically consistent"), "{e}");
        // The log-Cholesky map lands on consistent bodies for any z.
        for s in 0..50 {
            let z: Vec<f64> = (0..10).map(|t| ((s * 31 + t * 17) % 13) as f64 / 3.0 - 2.0).collect();
            assert!(consistency_margin(&body_from_z(&z)) > -1e-12);
        }
    }

    #[test]
    fn constrained_fit_returns_the_free_optimum_when_it_is_consistent_and_fixes_it_otherwise() {
        let prior = Inertia { mass: 1.0, h: Vector3::new(0.0, 0.0, 0.1), i_o: Matrix3::from_diagonal(&Vector3::new(0.03, 0.03, 0.02)) };
        let vars: Vec<Var> = (0..10).map(|_| Var::Body).chain([Var::NonNeg]).collect();
        let h = DMatrix::<f64>::identity(11, 11);
        // Target: a consistent deviation and a positive bound variable → reached exactly.
        let mut target = DVector::zeros(11);
        target[0] = 0.2;
        target[10] = 0.5;
        let (x, df) = constrained_fit(&h, &target, &target, &vars, &[(0, prior)]).unwrap();
        assert!((&x - &target).norm() < 1e-5 && df < 1e-9, "{x} {df}");
        // Target: Izz raised by 0.7 (triangle violated) and the bound variable negative.
        let mut bad = DVector::zeros(11);
        bad[9] = 0.7;
        bad[10] = -1.0;
        let (x, df) = constrained_fit(&h, &bad, &bad, &vars, &[(0, prior)]).unwrap();
        let mut v = body_vector(&prior);
        for t in 0..10 {
            v[t] += x[t];
        }
        // On the boundary of the consistent set (margin ≈ 0 up to rounding), bound active.
        let y = body_from_vector(&v);
        assert!(check_body(0, &y).is_ok() && x[10] == 0.0 && df > 0.0, "margin {} x10 {} df {df}", consistency_margin(&y), x[10]);
        assert!(y.i_o[(2, 2)] > prior.i_o[(2, 2)], "Izz should still move towards the target: {}", y.i_o[(2, 2)]);
    }
}
