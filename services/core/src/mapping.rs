//! τ_ext → wrench at the tool: the damped least-squares solution of Jᵀ f = τ_ext,
//!
//!   f = (J Jᵀ + λ² I)⁻¹ J τ_ext,
//!
//! with λ raised smoothly only near a singularity (Nakamura & Hanafusa 1986; Chiaverini
//! 1997): λ² = (1 − (σ_min/ε)²) λ_max² when σ_min < ε, else 0. Working on the 6×6 matrix
//! J Jᵀ keeps it fixed-size and allocation-free for any joint count.
//!
//! With a [`WrenchPrior`] the mapping is instead the MAP / weighted least-squares wrench
//! under τ_ext = Jᵀ f + e, e ~ N(0, Σ_τ), f ~ N(0, Σ_f):
//!
//!   f = (J Σ_τ⁻¹ Jᵀ + Σ_f⁻¹)⁻¹ J Σ_τ⁻¹ τ_ext.
//!
//! It shrinks only the wrench directions whose joint-torque signature is small against
//! the joints' own uncertainty (a nearly straight elbow, a wrist singularity), where the
//! DLS would amplify a model error of a few N·m into tens of N; elsewhere, and as Σ_τ → 0,
//! it is the plain least-squares solution. The matrix J Σ_τ⁻¹ Jᵀ + Σ_f⁻¹ is positive
//! definite by construction, so no singularity damping is added on top. In
//! [`wrench_sample_with`] Σ_τ is the prior's per-joint σ (the identification's residual)
//! combined with the estimator's own `tau_ext_std` when it publishes one (the stiction
//! dead-zone does: the friction's σ at rest).

use nalgebra::{Matrix6, SymmetricEigen, Vector6};

/// Damping policy.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct DampingConfig {
    /// Singular value of J below which damping starts.
    pub epsilon: f64,
    /// Damping at a full singularity.
    pub lambda_max: f64,
}

impl Default for DampingConfig {
    fn default() -> Self {
        // J's singular values are O(0.1–1) for 0.5–1 m arms; ε = 0.04 keeps damping off in
        // the usual workspace and bounds |f| near wrist/elbow singularities.
        DampingConfig { epsilon: 0.04, lambda_max: 0.04 }
    }
}

/// Result of one mapping.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct MappedWrench {
    pub wrench: [f64; 6],
    /// σ_max / σ_min of J (∞ at a singularity).
    pub condition_number: f64,
    /// λ used.
    pub damping: f64,
    pub sigma_min: f64,
}

/// Gaussian prior of the MAP mapping: the per-joint 1-σ of τ_ext and of the wrench.
#[derive(Debug, Clone, PartialEq)]
pub struct WrenchPrior {
    /// Per joint, N·m (> 0): how far τ_ext may be off when no external force acts.
    pub tau_sigma: Vec<f64>,
    /// Of each force component, N (> 0).
    pub force_sigma: f64,
    /// Of each moment component, N·m (> 0).
    pub moment_sigma: f64,
}

impl WrenchPrior {
    pub fn new(tau_sigma: Vec<f64>, force_sigma: f64, moment_sigma: f64) -> Result<Self, String> {
        for (j, s) in tau_sigma.iter().enumerate() {
            if !(s.is_finite() && *s > 0.0) {
                return Err(format!("wrench prior: joint {} torque sigma = {s}: must be finite and > 0", j + 1));
            }
        }
        for (what, s) in [("force", force_sigma), ("moment", moment_sigma)] {
            if !(s.is_finite() && s > 0.0) {
                return Err(format!("wrench prior: {what} sigma = {s}: must be finite and > 0"));
            }
        }
        Ok(WrenchPrior { tau_sigma, force_sigma, moment_sigma })
    }
}

/// Maps τ_ext (n) to the tool wrench with J given 6×n row-major.
pub fn wrench_from_tau(jacobian: &[f64], tau_ext: &[f64], config: &DampingConfig) -> MappedWrench {
    wrench_from_tau_with(jacobian, tau_ext, config, None)
}

/// As [`wrench_from_tau`], by the MAP mapping of the module doc when `prior` is given (its
/// `tau_sigma` must have one entry per joint; the diagnostics are J's all the same).
pub fn wrench_from_tau_with(jacobian: &[f64], tau_ext: &[f64], config: &DampingConfig, prior: Option<&WrenchPrior>) -> MappedWrench {
    map_tau(jacobian, tau_ext, config, prior, &[])
}

/// The mapping itself; with a prior, Σ_τ per joint is `prior.tau_sigma² + extra_std²`
/// (`extra_std` empty: none), formed in place so the per-sample path does not allocate.
fn map_tau(jacobian: &[f64], tau_ext: &[f64], config: &DampingConfig, prior: Option<&WrenchPrior>, extra_std: &[f64]) -> MappedWrench {
    let n = tau_ext.len();
    debug_assert_eq!(jacobian.len(), 6 * n);
    let mut jjt = Matrix6::<f64>::zeros();
    let mut jt = Vector6::<f64>::zeros();
    for r in 0..6 {
        let row_r = &jacobian[r * n..(r + 1) * n];
        jt[r] = row_r.iter().zip(tau_ext).map(|(a, b)| a * b).sum();
        for c in r..6 {
            let row_c = &jacobian[c * n..(c + 1) * n];
            let v: f64 = row_r.iter().zip(row_c).map(|(a, b)| a * b).sum();
            jjt[(r, c)] = v;
            jjt[(c, r)] = v;
        }
    }
    let eig = SymmetricEigen::new(jjt);
    let mut s2_min = f64::INFINITY;
    let mut s2_max: f64 = 0.0;
    for &e in eig.eigenvalues.iter() {
        let e = e.max(0.0);
        s2_min = s2_min.min(e);
        s2_max = s2_max.max(e);
    }
    let sigma_min = s2_min.sqrt();
    let sigma_max = s2_max.sqrt();
    if let Some(p) = prior {
        debug_assert_eq!(p.tau_sigma.len(), n);
        // A = J Σ_τ⁻¹ Jᵀ + Σ_f⁻¹, b = J Σ_τ⁻¹ τ: one joint (one column of J) at a time, so
        // each joint's 1/σ² is formed once.
        let mut a = Matrix6::<f64>::zeros();
        let mut b = Vector6::<f64>::zeros();
        for j in 0..n {
            let w = 1.0 / (p.tau_sigma[j] * p.tau_sigma[j] + extra_std.get(j).map_or(0.0, |e| e * e));
            for r in 0..6 {
                let jr = jacobian[r * n + j] * w;
                b[r] += jr * tau_ext[j];
                for c in r..6 {
                    a[(r, c)] += jr * jacobian[c * n + j];
                }
            }
        }
        for r in 0..6 {
            for c in r + 1..6 {
                a[(c, r)] = a[(r, c)];
            }
            let s = if r < 3 { p.force_sigma } else { p.moment_sigma };
            a[(r, r)] += 1.0 / (s * s);
        }
        // PD by construction (Σ_f⁻¹ > 0): Cholesky fails only on non-finite input, which
        // then gives a non-finite wrench as the DLS does, never a plausible zero.
        let f = a.cholesky().map(|c| c.solve(&b)).unwrap_or_else(|| Vector6::repeat(f64::NAN));
        return MappedWrench {
            wrench: [f[0], f[1], f[2], f[3], f[4], f[5]],
            condition_number: if sigma_min > 0.0 { sigma_max / sigma_min } else { f64::INFINITY },
            damping: 0.0,
            sigma_min,
        };
    }
    let lambda2 =
        if sigma_min < config.epsilon { (1.0 - (sigma_min / config.epsilon).powi(2)) * config.lambda_max * config.lambda_max } else { 0.0 };
    // f = U diag(1/(σ²+λ²)) Uᵀ (J τ)
    let ut_b = eig.eigenvectors.transpose() * jt;
    let mut scaled = Vector6::zeros();
    for i in 0..6 {
        let d = eig.eigenvalues[i].max(0.0) + lambda2;
        scaled[i] = if d > 1e-300 { ut_b[i] / d } else { 0.0 };
    }
    let f = eig.eigenvectors * scaled;
    MappedWrench {
        wrench: [f[0], f[1], f[2], f[3], f[4], f[5]],
        condition_number: if sigma_min > 0.0 { sigma_max / sigma_min } else { f64::INFINITY },
        damping: lambda2.sqrt(),
        sigma_min,
    }
}

/// τ = Jᵀ f (J 6×n row-major).
pub fn tau_from_wrench(jacobian: &[f64], wrench: &[f64; 6], tau: &mut [f64]) {
    let n = tau.len();
    for (j, t) in tau.iter_mut().enumerate() {
        *t = (0..6).map(|r| jacobian[r * n + j] * wrench[r]).sum();
    }
}

/// Builds the Wrench sample of an ExternalTorque: the mapped wrench, or the estimator's
/// own when it estimates one directly (then τ_ext = Jᵀf is kept as the estimator gave it).
/// Shared by the wrench-mapper service and the offline pipeline.
pub fn wrench_sample(ext: &crate::msg::ExternalTorque, active: bool, config: &DampingConfig) -> Result<crate::msg::Wrench, String> {
    wrench_sample_with(ext, active, config, None)
}

/// As [`wrench_sample`], mapped with `prior` (see [`wrench_from_tau_with`]) when given.
pub fn wrench_sample_with(
    ext: &crate::msg::ExternalTorque,
    active: bool,
    config: &DampingConfig,
    prior: Option<&WrenchPrior>,
) -> Result<crate::msg::Wrench, String> {
    let n = ext.tau_ext.len();
    if n == 0 {
        return Err("ExternalTorque without tau_ext".into());
    }
    if let Some(p) = prior {
        if p.tau_sigma.len() != n {
            return Err(format!("wrench prior has {} torque sigmas, ExternalTorque {n} joints", p.tau_sigma.len()));
        }
    }
    crate::msg::check_len("jacobian", &ext.jacobian, 6 * n)?;
    crate::msg::check_finite("jacobian", &ext.jacobian)?;
    crate::msg::check_finite("tau_ext", &ext.tau_ext)?;
    // Σ_τ: the model's σ and, where the estimator states one, its own (independent) σ.
    let extra_std: &[f64] = if prior.is_some() && ext.tau_ext_std.len() == n {
        crate::msg::check_finite("tau_ext_std", &ext.tau_ext_std)?;
        &ext.tau_ext_std
    } else {
        &[]
    };
    let mapped = map_tau(&ext.jacobian, &ext.tau_ext, config, prior, extra_std);
    let wrench = if ext.has_wrench {
        crate::msg::check_len("wrench", &ext.wrench, 6)?;
        crate::msg::check_finite("wrench", &ext.wrench)?;
        ext.wrench.clone()
    } else {
        mapped.wrench.to_vec()
    };
    Ok(crate::msg::Wrench {
        header: ext.header.clone(),
        estimator_id: ext.estimator_id.clone(),
        algorithm: ext.algorithm.clone(),
        active,
        wrench,
        tau_ext: ext.tau_ext.clone(),
        condition_number: mapped.condition_number,
        damping: mapped.damping,
        q: ext.q.clone(),
        jacobian: ext.jacobian.clone(),
        tool_pose: ext.tool_pose.clone(),
        warmed_up: ext.warmed_up,
    })
}

/// The wrench prior a robot with identified torque σ (`residual_sigma` in its params) is
/// mapped with unless told otherwise: 30 N of force, 3 N·m of moment (tens of newtons at a
/// 0.1 m lever). Chosen, not fitted: on free-motion files any smaller prior scores better,
/// so those cannot tune it (docs/accuracy.md, real UR5).
pub const DEFAULT_WRENCH_PRIOR: [f64; 2] = [30.0, 3.0];

/// `--wrench-prior F,M|off` with the per-joint torque σ `sigma` (`from`: where they came
/// from, for the error): absent is the default above when there are σ and the damped
/// pseudo-inverse otherwise; `off` is the pseudo-inverse; `F,M` needs the σ.
pub fn wrench_prior_from(sigma: Option<Vec<f64>>, spec: Option<&str>, from: &str) -> Result<Option<WrenchPrior>, String> {
    let [force, moment] = match spec.map(str::trim) {
        None => match &sigma {
            Some(_) => DEFAULT_WRENCH_PRIOR,
            None => return Ok(None),
        },
        Some("off") => return Ok(None),
        Some(spec) => {
            let v: Vec<f64> = spec
                .split(',')
                .map(|x| x.trim().parse::<f64>().map_err(|e| format!("--wrench-prior `{spec}`: `{x}`: {e}")))
                .collect::<Result<_, _>>()?;
            let [f, m] = v[..] else { return Err(format!("--wrench-prior `{spec}`: want F,M (force N, moment N·m) or off")) };
            [f, m]
        }
    };
    let Some(sigma) = sigma else {
        return Err(format!(
            "--wrench-prior: {from} has no per-joint torque sigma (use --params from `wrenchflow identify`, which stores residual_sigma)"
        ));
    };
    WrenchPrior::new(sigma, force, moment).map(Some).map_err(|e| format!("--wrench-prior: {e}"))
}

/// [`wrench_prior_from`] with the σ `robot` carries.
pub fn wrench_prior_for(robot: &crate::model::Robot, spec: Option<&str>) -> Result<Option<WrenchPrior>, String> {
    let sigma: Option<Vec<f64>> = robot.config.joints.iter().map(|j| j.torque_sigma).collect();
    wrench_prior_from(sigma, spec, &format!("robot `{}`", robot.source))
}

#[cfg(test)]
mod tests {
    use super::*;

    fn jac(n: usize, seed: u64) -> Vec<f64> {
        // Deterministic well-conditioned pseudo-random Jacobian.
        let mut x = seed;
        (0..6 * n)
            .map(|_| {
                x = x.wrapping_mul(6364136223846793005).wrapping_add(1442695040888963407);
                ((x >> 11) as f64 / (1u64 << 53) as f64) - 0.5
            })
            .collect()
    }

    #[test]
    fn recovers_a_wrench_exactly_away_from_singularities() {
        for n in [6usize, 7] {
            let j = jac(n, n as u64);
            let f = [10.0, -5.0, 20.0, 1.0, -0.5, 0.2];
            let mut tau = vec![0.0; n];
            tau_from_wrench(&j, &f, &mut tau);
            let m = wrench_from_tau(&j, &tau, &DampingConfig { epsilon: 1e-6, lambda_max: 0.01 });
            for i in 0..6 {
                assert!((m.wrench[i] - f[i]).abs() < 1e-9, "n={n} axis {i}: {} vs {}", m.wrench[i], f[i]);
            }
            assert_eq!(m.damping, 0.0);
        }
    }

    #[test]
    fn damping_bounds_the_wrench_at_a_singularity() {
        let n = 6;
        let mut j = jac(n, 3);
        // Make the last row a copy of the fourth: J loses rank.
        for c in 0..n {
            j[5 * n + c] = j[3 * n + c];
        }
        let tau = vec![1.0; n];
        let m = wrench_from_tau(&j, &tau, &DampingConfig::default());
        assert!(m.damping > 0.0);
        assert!(m.condition_number > 1e6);
        assert!(m.wrench.iter().all(|v| v.is_finite() && v.abs() < 1e4));
    }

    #[test]
    fn map_mapping_is_least_squares_for_small_torque_sigma_and_shrinks_unseen_directions() {
        let n = 6;
        let j = jac(n, 6);
        let f = [10.0, -5.0, 20.0, 1.0, -0.5, 0.2];
        let mut tau = vec![0.0; n];
        tau_from_wrench(&j, &f, &mut tau);
        let cfg = DampingConfig { epsilon: 1e-6, lambda_max: 0.01 };
        // Σ_τ tiny against Σ_f: the exact solution.
        let p = WrenchPrior::new(vec![1e-4; n], 50.0, 5.0).unwrap();
        let m = wrench_from_tau_with(&j, &tau, &cfg, Some(&p));
        for i in 0..6 {
            assert!((m.wrench[i] - f[i]).abs() < 1e-4, "axis {i}: {} vs {}", m.wrench[i], f[i]);
        }
        // Near-singular J (row 6 ≈ row 4): a 1 N·m torque error the DLS maps to a huge
        // wrench along the unseen direction; the MAP wrench stays within a few prior σ.
        let mut js = j.clone();
        for c in 0..n {
            js[5 * n + c] = js[3 * n + c] + 1e-6 * (c as f64 + 1.0);
        }
        let e = vec![1.0; n];
        let plain = wrench_from_tau(&js, &e, &cfg);
        let p = WrenchPrior::new(vec![1.0; n], 30.0, 3.0).unwrap();
        let map = wrench_from_tau_with(&js, &e, &cfg, Some(&p));
        let norm = |w: &[f64; 6]| w.iter().map(|v| v * v).sum::<f64>().sqrt();
        assert!(norm(&plain.wrench) > 1e4, "{:?}", plain.wrench);
        assert!(norm(&map.wrench) < 3.0 * 30.0, "{:?}", map.wrench);
        assert!(WrenchPrior::new(vec![0.0], 1.0, 1.0).is_err());
        assert!(WrenchPrior::new(vec![1.0], f64::NAN, 1.0).is_err());
    }
}
