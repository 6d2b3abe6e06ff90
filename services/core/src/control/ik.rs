//! Damped-least-squares differential IK (Wampler 1986; Nakamura & Hanafusa 1986):
//!
//!   q̇ = Jᵀ (J Jᵀ + λ² I)⁻¹ v,
//!
//! with J the LOCAL_WORLD_ALIGNED tool Jacobian (linear rows first) and v = [v; ω] the
//! tool twist in base axes. λ is raised smoothly only near a singularity, the same
//! policy as the wrench mapping (`crate::mapping::DampingConfig`): λ² = (1 − (σ_min/ε)²)
//! λ_max² when σ_min < ε, else 0, so away from singularities the tracking is exact.
//! The 6×6 system is solved through the eigen-decomposition of J Jᵀ (fixed size, no
//! allocation, any joint count; on a redundant arm this is the minimum-norm q̇).
//!
//! [`IkIntegrator`] integrates q̇ into a joint position target at the drive rate with the
//! joint velocity limits (uniform scaling, so the tool keeps its direction) and the
//! position limits (clamped with a margin) respected.

use nalgebra::{DMatrix, Matrix6, SymmetricEigen, Vector6};

use crate::mapping::DampingConfig;
use crate::model::{Model, Robot};

/// What one solve did.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct IkInfo {
    pub sigma_min: f64,
    /// λ used.
    pub damping: f64,
    /// Factor ≤ 1 the joint velocity was scaled by to respect the velocity limits.
    pub velocity_scale: f64,
    /// A joint position limit clamped the target this step.
    pub at_position_limit: bool,
}

/// q̇ = Jᵀ (J Jᵀ + λ² I)⁻¹ v for J 6×n; writes `qd` (length n). Returns (σ_min, λ).
pub fn dls_solve(j: &DMatrix<f64>, v: &Vector6<f64>, damping: &DampingConfig, qd: &mut [f64]) -> (f64, f64) {
    let n = qd.len();
    let mut jjt = Matrix6::<f64>::zeros();
    for r in 0..6 {
        for c in r..6 {
            let mut s = 0.0;
            for k in 0..n {
                s += j[(r, k)] * j[(c, k)];
            }
            jjt[(r, c)] = s;
            jjt[(c, r)] = s;
        }
    }
    let eig = SymmetricEigen::new(jjt);
    let s2_min = eig.eigenvalues.iter().fold(f64::INFINITY, |m, &e| m.min(e.max(0.0)));
    let sigma_min = s2_min.sqrt();
    let lambda2 = if sigma_min < damping.epsilon {
        (1.0 - (sigma_min / damping.epsilon).powi(2)) * damping.lambda_max * damping.lambda_max
    } else {
        0.0
    };
    let ut_v = eig.eigenvectors.transpose() * v;
    let mut y = Vector6::zeros();
    for i in 0..6 {
        let d = eig.eigenvalues[i].max(0.0) + lambda2;
        y[i] = if d > 1e-300 { ut_v[i] / d } else { 0.0 };
    }
    let y = eig.eigenvectors * y;
    for (k, out) in qd.iter_mut().enumerate() {
        let mut s = 0.0;
        for r in 0..6 {
            s += j[(r, k)] * y[r];
        }
        *out = if s.is_finite() { s } else { 0.0 };
    }
    (sigma_min, lambda2.sqrt())
}

/// Joint limits the integrator respects.
#[derive(Debug, Clone, PartialEq)]
pub struct JointLimits {
    pub lower: Vec<f64>,
    pub upper: Vec<f64>,
    /// rad/s (∞: none).
    pub velocity: Vec<f64>,
}

impl JointLimits {
    /// From the robot configuration (which the loader fills from the URDF where it gave
    /// none); a missing or zero velocity limit means none.
    pub fn from_robot(robot: &Robot) -> Self {
        let m: &Model = &robot.model;
        let n = m.nv;
        let cfg = |i: usize| robot.config.joints.get(i);
        let lower = (0..n).map(|i| cfg(i).and_then(|j| j.position_min).unwrap_or(m.lower_limits[i])).collect();
        let upper = (0..n).map(|i| cfg(i).and_then(|j| j.position_max).unwrap_or(m.upper_limits[i])).collect();
        let velocity = (0..n)
            .map(|i| {
                let v = cfg(i).and_then(|j| j.velocity_limit).unwrap_or(m.velocity_limits[i]);
                if v.is_finite() && v > 0.0 {
                    v
                } else {
                    f64::INFINITY
                }
            })
            .collect();
        JointLimits { lower, upper, velocity }
    }
}

/// Integrates DLS joint velocities into a position target.
#[derive(Debug, Clone)]
pub struct IkIntegrator {
    pub damping: DampingConfig,
    pub limits: JointLimits,
    /// Fraction of each joint's velocity limit the target may use.
    pub velocity_fraction: f64,
    /// Distance kept from each position limit, rad (or m).
    pub limit_margin: f64,
}

impl IkIntegrator {
    /// q̇ for task twist `v` at Jacobian `j`, scaled into the velocity limits, then
    /// `q_cmd += q̇ dt` clamped into the position limits; `qd` receives the q̇ actually
    /// applied (zero on a joint held at its limit).
    pub fn step(&self, j: &DMatrix<f64>, v: &Vector6<f64>, dt: f64, q_cmd: &mut [f64], qd: &mut [f64]) -> IkInfo {
        let (sigma_min, damping) = dls_solve(j, v, &self.damping, qd);
        let mut scale: f64 = 1.0;
        for (i, &w) in qd.iter().enumerate() {
            let lim = self.limits.velocity[i] * self.velocity_fraction;
            if w.abs() > lim {
                scale = scale.min(lim / w.abs());
            }
        }
        let mut at_limit = false;
        for i in 0..qd.len() {
            qd[i] *= scale;
            let lo = self.limits.lower[i] + self.limit_margin;
            let hi = self.limits.upper[i] - self.limit_margin;
            let next = q_cmd[i] + qd[i] * dt;
            let clamped = if lo <= hi { next.clamp(lo, hi) } else { next };
            if clamped != next {
                at_limit = true;
                qd[i] = 0.0;
            }
            q_cmd[i] = clamped;
        }
        IkInfo { sigma_min, damping, velocity_scale: scale, at_position_limit: at_limit }
    }
}

#[cfg(test)]
#[allow(clippy::approx_constant)] // the scenarios' home pose is written as ±1.5708
mod tests {
    use super::*;
    use crate::model::{forward_kinematics, frame_placement, tool_jacobian, Data};
    use nalgebra::{Matrix3, Vector3};

    fn rotvec(r: &Matrix3<f64>) -> Vector3<f64> {
        // Small-angle: vee of the skew part.
        Vector3::new(r[(2, 1)] - r[(1, 2)], r[(0, 2)] - r[(2, 0)], r[(1, 0)] - r[(0, 1)]) * 0.5
    }

    fn check_tracks(robot: &str, q0: &[f64]) {
        let robot = Robot::load(robot).unwrap();
        let m = &robot.model;
        let mut data = Data::new(m);
        let mut j = DMatrix::zeros(6, m.nv);
        let ik = IkIntegrator {
            damping: DampingConfig::default(),
            limits: JointLimits::from_robot(&robot),
            velocity_fraction: 1.0,
            limit_margin: 0.0,
        };
        // 20 mm/s along a skew direction plus a slow rotation, for 100 ms at 1 kHz.
        let v = Vector6::new(0.012, -0.008, 0.014, 0.02, -0.03, 0.01);
        let dt = 1e-3;
        let mut q = q0.to_vec();
        let mut qd = vec![0.0; m.nv];
        forward_kinematics(m, &mut data, &q);
        let (p0, r0) = frame_placement(m, &data, m.tool_frame);
        for _ in 0..100 {
            tool_jacobian(m, &mut data, &q, &mut j);
            let info = ik.step(&j, &v, dt, &mut q, &mut qd);
            assert_eq!(info.damping, 0.0, "no damping expected away from singularities");
            assert_eq!(info.velocity_scale, 1.0);
            // J q̇ reproduces the twist exactly away from singularities.
            let jq = &j * nalgebra::DVector::from_column_slice(&qd);
            for r in 0..6 {
                assert!((jq[r] - v[r]).abs() < 1e-9, "row {r}: {} vs {}", jq[r], v[r]);
            }
        }
        // Finite-difference check on the pose: integrated motion ≈ v · 0.1 s.
        forward_kinematics(m, &mut data, &q);
        let (p1, r1) = frame_placement(m, &data, m.tool_frame);
        let dp = p1 - p0;
        let dth = rotvec(&(r1 * r0.transpose()));
        for k in 0..3 {
            assert!((dp[k] - v[k] * 0.1).abs() < 2e-5, "{}: dp[{k}] = {} vs {}", m.name, dp[k], v[k] * 0.1);
            assert!((dth[k] - v[k + 3] * 0.1).abs() < 2e-5, "{}: dθ[{k}] = {} vs {}", m.name, dth[k], v[k + 3] * 0.1);
        }
    }

    #[test]
    fn ik_tracks_a_small_task_velocity_on_ur5() {
        check_tracks("ur5", &[0.0, -1.5708, 1.5708, -1.5708, -1.5708, 0.0]);
        check_tracks("ur5", &[0.3, -1.2, 1.4, -1.9, -1.4, 0.5]);
    }

    #[test]
    fn ik_tracks_a_small_task_velocity_on_panda() {
        check_tracks("panda", &[0.0, -0.7854, 0.0, -2.3562, 0.0, 1.5708, 0.7854]);
        check_tracks("panda", &[0.2, -0.5, 0.3, -2.0, 0.1, 1.8, 0.5]);
    }

    #[test]
    fn velocity_and_position_limits_are_respected() {
        let robot = Robot::load("ur5").unwrap();
        let m = &robot.model;
        let mut data = Data::new(m);
        let mut j = DMatrix::zeros(6, m.nv);
        let mut ik = IkIntegrator {
            damping: DampingConfig::default(),
            limits: JointLimits::from_robot(&robot),
            velocity_fraction: 0.1,
            limit_margin: 0.0,
        };
        let mut q = vec![0.0, -1.5708, 1.5708, -1.5708, -1.5708, 0.0];
        let mut qd = vec![0.0; 6];
        tool_jacobian(m, &mut data, &q, &mut j);
        // 5 m/s: far beyond 10 % of π rad/s.
        let v = Vector6::new(5.0, 0.0, 0.0, 0.0, 0.0, 0.0);
        let info = ik.step(&j, &v, 1e-3, &mut q, &mut qd);
        assert!(info.velocity_scale < 1.0);
        assert!(qd.iter().all(|w| w.abs() <= 0.1 * std::f64::consts::PI + 1e-12));
        // A joint pinned at its upper limit stays there.
        ik.limits.upper[0] = 0.0;
        ik.velocity_fraction = 1.0;
        let mut q = vec![0.0, -1.5708, 1.5708, -1.5708, -1.5708, 0.0];
        let v = Vector6::new(0.0, 0.0, 0.0, 0.0, 0.0, 1.0);
        for _ in 0..10 {
            tool_jacobian(m, &mut data, &q, &mut j);
            ik.step(&j, &v, 1e-3, &mut q, &mut qd);
        }
        assert!(q[0] <= 0.0);
    }

    #[test]
    fn damping_bounds_joint_velocity_at_a_singularity() {
        let robot = Robot::load("ur5").unwrap();
        let m = &robot.model;
        let mut data = Data::new(m);
        let mut j = DMatrix::zeros(6, m.nv);
        // Wrist singularity: q5 = 0 aligns the axes of joints 4 and 6.
        let q = [0.0, -1.5708, 1.5708, -1.5708, 0.0, 0.0];
        tool_jacobian(m, &mut data, &q, &mut j);
        let mut qd = vec![0.0; 6];
        let (sigma, lambda) = dls_solve(&j, &Vector6::new(0.0, 0.01, 0.0, 0.1, 0.1, 0.1), &DampingConfig::default(), &mut qd);
        assert!(sigma < 1e-6 && lambda > 0.0);
        assert!(qd.iter().all(|w| w.is_finite() && w.abs() < 1e3));
    }
}
