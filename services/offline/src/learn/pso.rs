//! Particle swarm optimisation (papers/000 §2.3, eqs. 6–7):
//! v ← w v + c₁ r₁ (p_best − x) + c₂ r₂ (g_best − x),  x ← x + v,
//! r₁, r₂ ~ U(0, 1) drawn per particle and dimension.
//!
//! The paper gives the swarm (30 particles), the inertia w = 0.7 and the bounds, not the
//! acceleration coefficients: c₁ = c₂ = 1.5 here (with w = 0.7 inside the stable region
//! of Clerc & Kennedy's analysis, w > (c₁ + c₂)/2 − 1). Open choices made here: a particle
//! leaving the box is put back on its face and that velocity component zeroed; velocities
//! are clamped to 20 % of the box per step; with `log_scale` the swarm searches log10 of
//! each parameter, since C and γ are scale parameters spanning decades. Seeded, so the
//! same call gives the same optimum.

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PsoOptions {
    pub particles: usize,
    /// Velocity/position updates after the initial evaluation.
    pub iterations: usize,
    pub inertia: f64,
    pub c1: f64,
    pub c2: f64,
    pub seed: u64,
    pub log_scale: bool,
}

impl Default for PsoOptions {
    fn default() -> Self {
        PsoOptions { particles: 30, iterations: 10, inertia: 0.7, c1: 1.5, c2: 1.5, seed: 1, log_scale: true }
    }
}

#[derive(Debug, Clone, PartialEq)]
pub struct PsoResult {
    /// Best position, in the problem's own units.
    pub best: Vec<f64>,
    pub best_fitness: f64,
    pub evaluations: usize,
    /// Global best fitness after the initial evaluation and after each iteration.
    pub history: Vec<f64>,
}

/// Minimises `fitness` over the box [lower, upper]. A non-finite fitness counts as +∞.
pub fn minimize(lower: &[f64], upper: &[f64], o: &PsoOptions, mut fitness: impl FnMut(&[f64]) -> f64) -> Result<PsoResult, String> {
    let d = lower.len();
    if d == 0 || upper.len() != d {
        return Err(format!("pso: bounds of {} and {} values", lower.len(), upper.len()));
    }
    if o.particles == 0 {
        return Err("pso: no particles".to_string());
    }
    for k in 0..d {
        let (lo, hi) = (lower[k], upper[k]);
        if !(lo.is_finite() && hi.is_finite() && lo < hi) || (o.log_scale && lo <= 0.0) {
            return Err(format!(
                "pso: bound {k} is [{lo}, {hi}] (needs finite lo < hi{})",
                if o.log_scale { ", lo > 0 on a log scale" } else { "" }
            ));
        }
    }
    let to_search = |v: f64| if o.log_scale { v.log10() } else { v };
    let from_search = |v: f64| if o.log_scale { 10f64.powf(v) } else { v };
    let lo: Vec<f64> = lower.iter().map(|&v| to_search(v)).collect();
    let hi: Vec<f64> = upper.iter().map(|&v| to_search(v)).collect();
    let vmax: Vec<f64> = (0..d).map(|k| 0.2 * (hi[k] - lo[k])).collect();
    let mut rng = ChaCha8Rng::seed_from_u64(o.seed);
    let m = o.particles;
    let mut x: Vec<f64> = (0..m * d).map(|i| rng.gen_range(lo[i % d]..=hi[i % d])).collect();
    let mut v: Vec<f64> = (0..m * d).map(|i| rng.gen_range(-vmax[i % d]..=vmax[i % d])).collect();
    let mut point = vec![0.0; d];
    let mut eval = |x: &[f64], point: &mut [f64], evaluations: &mut usize| {
        for k in 0..d {
            point[k] = from_search(x[k]).clamp(lower[k], upper[k]);
        }
        *evaluations += 1;
        let f = fitness(point);
        if f.is_finite() {
            f
        } else {
            f64::INFINITY
        }
    };
    let mut evaluations = 0;
    let mut pbest = x.clone();
    let mut pbest_f: Vec<f64> = (0..m).map(|p| eval(&x[p * d..(p + 1) * d], &mut point, &mut evaluations)).collect();
    // Ties go to the lower index, so the result does not depend on float noise in order.
    let argmin = |f: &[f64]| (0..f.len()).fold(0, |b, i| if f[i] < f[b] { i } else { b });
    let mut g = argmin(&pbest_f);
    let mut gbest = pbest[g * d..(g + 1) * d].to_vec();
    let mut gbest_f = pbest_f[g];
    let mut history = vec![gbest_f];
    for _ in 0..o.iterations {
        for p in 0..m {
            for k in 0..d {
                let i = p * d + k;
                let (r1, r2): (f64, f64) = (rng.gen(), rng.gen());
                let nv = o.inertia * v[i] + o.c1 * r1 * (pbest[i] - x[i]) + o.c2 * r2 * (gbest[k] - x[i]);
                v[i] = nv.clamp(-vmax[k], vmax[k]);
                x[i] += v[i];
                if x[i] < lo[k] || x[i] > hi[k] {
                    x[i] = x[i].clamp(lo[k], hi[k]);
                    v[i] = 0.0;
                }
            }
            let f = eval(&x[p * d..(p + 1) * d], &mut point, &mut evaluations);
            if f < pbest_f[p] {
                pbest_f[p] = f;
                pbest[p * d..(p + 1) * d].copy_from_slice(&x[p * d..(p + 1) * d]);
            }
        }
        g = argmin(&pbest_f);
        if pbest_f[g] < gbest_f {
            gbest_f = pbest_f[g];
            gbest.copy_from_slice(&pbest[g * d..(g + 1) * d]);
        }
        history.push(gbest_f);
    }
    let best = (0..d).map(|k| from_search(gbest[k]).clamp(lower[k], upper[k])).collect();
    Ok(PsoResult { best, best_fitness: gbest_f, evaluations, history })
}
