//! Box-constrained least squares on normal equations: minimise `½ xᵀ H x − rᵀ x` subject
//! to `lo ≤ x ≤ hi` (`H` positive semidefinite, bounds may be infinite or equal).
//!
//! A primal active-set method (the bounded-variable least squares of Stark & Parker,
//! written on the normal equations): solve the unconstrained problem over the free
//! variables with the others at their bounds, step back to the box when that leaves it
//! (the blocking variable joins its bound), and release a bound variable whose multiplier
//! says the objective falls by moving it inwards. Every step keeps x feasible and does not
//! raise the objective, so the answer is the constrained optimum, not a clamped
//! unconstrained one.

use nalgebra::{DMatrix, DVector};

/// Where a variable ended.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Bound {
    Free,
    Lower,
    Upper,
}

#[derive(Clone, Debug)]
pub struct BoxSolution {
    pub x: DVector<f64>,
    pub state: Vec<Bound>,
}

impl BoxSolution {
    pub fn free(&self) -> Vec<usize> {
        (0..self.x.len()).filter(|&i| self.state[i] == Bound::Free).collect()
    }
}

/// Minimiser of `xᵀ H x − 2 rᵀ x` over the variables `f`, the others held at `x`. A
/// column-scaled pseudo-inverse, so a direction the data does not see stays where it is
/// (minimum-norm step) instead of going to infinity.
fn sub_solve(h: &DMatrix<f64>, r: &DVector<f64>, x: &DVector<f64>, f: &[usize]) -> DVector<f64> {
    let n = x.len();
    let nf = f.len();
    let mut z = x.clone();
    if nf == 0 {
        return z;
    }
    let is_free: Vec<bool> = (0..n).map(|i| f.contains(&i)).collect();
    let d: Vec<f64> = f.iter().map(|&i| if h[(i, i)] > 0.0 { 1.0 / h[(i, i)].sqrt() } else { 1.0 }).collect();
    let mut hs = DMatrix::zeros(nf, nf);
    let mut rs = DVector::zeros(nf);
    let mut x0 = DVector::zeros(nf);
    for (a, &i) in f.iter().enumerate() {
        let mut b = r[i];
        for k in (0..n).filter(|&k| !is_free[k]) {
            b -= h[(i, k)] * x[k];
        }
        rs[a] = b * d[a];
        x0[a] = x[i] / d[a];
        for (c, &k) in f.iter().enumerate() {
            hs[(a, c)] = h[(i, k)] * d[a] * d[c];
        }
    }
    // Solve for the step from the current point: unseen directions keep their value.
    let rhs = &rs - &hs * &x0;
    let svd = hs.svd(true, true);
    let smax = svd.singular_values.iter().cloned().fold(0.0, f64::max);
    let step = svd.solve(&rhs, smax * 1e-12).unwrap_or_else(|_| DVector::zeros(nf));
    for (a, &i) in f.iter().enumerate() {
        z[i] = (x0[a] + step[a]) * d[a];
    }
    z
}

/// The box-constrained minimiser of `½ xᵀ H x − rᵀ x`. `Err` when the bounds are empty or
/// not a number, or the iteration does not settle (it cannot for a convex problem, short of
/// rounding; the bound keeps a bug from hanging the fit).
pub fn solve_box(h: &DMatrix<f64>, r: &DVector<f64>, lo: &[f64], hi: &[f64]) -> Result<BoxSolution, String> {
    let n = r.len();
    assert!(h.nrows() == n && h.ncols() == n && lo.len() == n && hi.len() == n, "solve_box: dimensions");
    for i in 0..n {
        if lo[i].is_nan() || hi[i].is_nan() || lo[i] > hi[i] {
            return Err(format!("bounded solve: variable {i} has bounds [{}, {}]", lo[i], hi[i]));
        }
    }
    // Feasible start: 0 projected onto the box; equal bounds are fixed for good.
    let mut x = DVector::from_iterator(n, (0..n).map(|i| 0f64.clamp(lo[i], hi[i])));
    let fixed: Vec<bool> = (0..n).map(|i| lo[i] == hi[i]).collect();
    let mut state: Vec<Bound> = (0..n).map(|i| if fixed[i] { Bound::Lower } else { Bound::Free }).collect();
    // Unit-free multipliers: the gradient per unit of each variable's own curvature.
    let scale: Vec<f64> = (0..n).map(|i| if h[(i, i)] > 0.0 { 1.0 / h[(i, i)].sqrt() } else { 1.0 }).collect();
    let tol = 1e-10 * (0..n).map(|i| (r[i] * scale[i]).abs()).fold(1e-300, f64::max);
    for _ in 0..(20 * n + 50) {
        let f: Vec<usize> = (0..n).filter(|&i| state[i] == Bound::Free).collect();
        let z = sub_solve(h, r, &x, &f);
        // The largest step towards z that stays in the box, and who blocks it.
        let mut alpha = 1.0;
        let mut block = None;
        for &i in &f {
            let dz = z[i] - x[i];
            let a = if z[i] < lo[i] && dz < 0.0 {
                (lo[i] - x[i]) / dz
            } else if z[i] > hi[i] && dz > 0.0 {
                (hi[i] - x[i]) / dz
            } else {
                continue;
            };
            if a < alpha {
                alpha = a.max(0.0);
                block = Some(i);
            }
        }
        if let Some(b) = block {
            for &i in &f {
                x[i] += alpha * (z[i] - x[i]);
            }
            let side = if z[b] < lo[b] { Bound::Lower } else { Bound::Upper };
            x[b] = if side == Bound::Lower { lo[b] } else { hi[b] };
            state[b] = side;
            continue;
        }
        for &i in &f {
            x[i] = z[i].clamp(lo[i], hi[i]);
        }
        // Optimal over this face; release the bound variable that most wants to move in.
        let g = h * &x - r;
        let mut worst = (tol, None);
        for i in (0..n).filter(|&i| !fixed[i]) {
            let pull = match state[i] {
                Bound::Lower => -g[i] * scale[i],
                Bound::Upper => g[i] * scale[i],
                Bound::Free => continue,
            };
            if pull > worst.0 {
                worst = (pull, Some(i));
            }
        }
        match worst.1 {
            Some(i) => state[i] = Bound::Free,
            None => return Ok(BoxSolution { x, state }),
        }
    }
    Err("bounded solve: the active set did not settle".into())
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::{Rng, SeedableRng};

    fn objective(h: &DMatrix<f64>, r: &DVector<f64>, x: &DVector<f64>) -> f64 {
        0.5 * x.dot(&(h * x)) - r.dot(x)
    }

    /// Every face of the box: the face's unconstrained minimiser where it is feasible; the
    /// best of them is the constrained optimum (convex problem).
    fn brute_force(h: &DMatrix<f64>, r: &DVector<f64>, lo: &[f64], hi: &[f64]) -> f64 {
        let n = r.len();
        let mut best = f64::INFINITY;
        for code in 0..3usize.pow(n as u32) {
            let mut x = DVector::zeros(n);
            let mut f = Vec::new();
            let mut c = code;
            for i in 0..n {
                match c % 3 {
                    0 => f.push(i),
                    1 => x[i] = lo[i],
                    _ => x[i] = hi[i],
                }
                c /= 3;
            }
            if x.iter().any(|v: &f64| !v.is_finite()) {
                continue;
            }
            let z = sub_solve(h, r, &x, &f);
            if (0..n).all(|i| z[i] >= lo[i] - 1e-12 && z[i] <= hi[i] + 1e-12) {
                best = best.min(objective(h, r, &z));
            }
        }
        best
    }

    #[test]
    fn matches_the_best_face_of_the_box_on_random_problems() {
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(7);
        let mut constrained = 0;
        for _ in 0..300 {
            let n = rng.gen_range(1..=5);
            let a = DMatrix::from_fn(n + 3, n, |_, _| rng.gen::<f64>() * 2.0 - 1.0);
            let h = a.transpose() * &a;
            let r = DVector::from_fn(n, |_, _| rng.gen::<f64>() * 4.0 - 2.0);
            let lo: Vec<f64> = (0..n).map(|_| if rng.gen_bool(0.2) { f64::NEG_INFINITY } else { rng.gen::<f64>() - 0.8 }).collect();
            let hi: Vec<f64> = lo.iter().map(|&l| if rng.gen_bool(0.2) { f64::INFINITY } else { l.max(-1.0) + rng.gen::<f64>() }).collect();
            let sol = solve_box(&h, &r, &lo, &hi).unwrap();
            for i in 0..n {
                assert!(sol.x[i] >= lo[i] && sol.x[i] <= hi[i], "x {} outside [{}, {}]", sol.x[i], lo[i], hi[i]);
            }
            let got = objective(&h, &r, &sol.x);
            let want = brute_force(&h, &r, &lo, &hi);
            assert!(got <= want + 1e-9 * (1.0 + want.abs()), "objective {got} vs the best face's {want}");
            constrained += usize::from(sol.state.iter().any(|s| *s != Bound::Free));
        }
        // The bounds bind in most problems, so the comparison is not the unconstrained one.
        assert!(constrained > 150, "only {constrained} problems had an active bound");
    }

    #[test]
    fn a_released_bound_is_not_a_clamp() {
        // Unconstrained optimum (−1, 2); with x₀ ≥ 0 the optimum is not the clamp (0, 2):
        // the coupling moves x₁ once x₀ sits on its bound.
        let h = DMatrix::from_row_slice(2, 2, &[2.0, 1.0, 1.0, 2.0]);
        let r = &h * DVector::from_row_slice(&[-1.0, 2.0]);
        let sol = solve_box(&h, &r, &[0.0, f64::NEG_INFINITY], &[f64::INFINITY, f64::INFINITY]).unwrap();
        assert_eq!(sol.state, vec![Bound::Lower, Bound::Free]);
        assert!((sol.x[0]).abs() < 1e-12 && (sol.x[1] - 1.5).abs() < 1e-12, "{}", sol.x);
    }
}
