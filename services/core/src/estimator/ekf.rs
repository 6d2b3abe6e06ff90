//! `ekf`: the extended Kalman filter of Roveda, Bussolan, Braghin & Piga, *6D Virtual
//! Sensor for Wrench Estimation in Robotized Interaction Tasks Exploiting Extended Kalman
//! Filter*, Machines 8(4):67, 2020 (paper 004): the robot's rigid-body dynamics with the
//! 6-D tool wrench in the state as a random walk, driven by the measured joint torques and
//! corrected by the measured joint positions. It produces the wrench directly.
//!
//! # Model
//!
//! State x = [q; q̇; h] (2n + 6), h = [f; μ] the wrench at the tool origin, base axes.
//! The dynamics M(q) q̈ + C q̇ + g + τ_f = τ + Jᵀ h are written in their Lagrangian
//! momentum form d/dt (M q̇) = τ + Jᵀ h − β, β = g − Cᵀ q̇ + τ_f, which needs neither
//! C nor Ṁ — exactly the terms a ModelSample carries (M, J, β, τ). Discretised over
//! the period [t_{k−1}, t_k] with the torque held (the drives' zero-order hold) and
//! semi-implicit Euler for the position (the integrator of the simulators, first order
//! like any one-step scheme):
//!
//!   M_k q̇_k = M_{k−1} q̇_{k−1} + Δt (τ_{k−1} − β_{k−1} + J_{k−1}ᵀ h_{k−1})
//!   q_k     = q_{k−1} + Δt q̇_k
//!   h_k     = h_{k−1} + w_h                                  (random walk)
//!   y_k     = q_k + e,   e ~ N(0, σ_q² I)                    (encoders)
//!
//! The measured torque enters as an input, so its noise ε_τ ~ N(0, Σ_τ) is process noise
//! on the velocity, Δt M_k⁻¹ ε_τ (and Δt² M_k⁻¹ ε_τ on the position). The measured
//! velocity is not a measurement here — it is a finite difference of the same encoders,
//! so it adds no information and its noise is strongly correlated; it only seeds the
//! state at start-up.
//!
//! # Linearisation (the "extended" part)
//!
//! F_k = ∂f/∂x at the estimate:
//!
//!   ∂q̇_k/∂q̇_{k−1} = A = M_k⁻¹ M_{k−1},  ∂q̇_k/∂h = B = Δt M_k⁻¹ J_{k−1}ᵀ,
//!   ∂q_k/∂(·) = Δt ∂q̇_k/∂(·) + I on q,   ∂h_k/∂h = I.
//!
//! The model terms are evaluated at the measured (q, q̇), as the dynamics stage computes
//! them. Paper 004 leaves open which model derivatives enter F; this implementation drops
//! ∂q̇_k/∂q (∂M/∂q, ∂g/∂q, ∂J/∂q) and ∂β/∂q̇ (the Coriolis and viscous terms): q is
//! measured to σ_q ≈ 1e-5 rad, so δq · ∂q̈/∂q (gravity stiffness / inertia, ~10²/s²) is
//! ~10⁻³ rad/s² per sample, three orders below the process noise Σ_τ puts on q̈
//! (0.05 N·m / M ~ 0.05–5 rad/s²); likewise δq̇ · ∂β/∂q̇ sits far below σ_τ. Those
//! derivatives would need the model itself (a ModelSample carries its terms, not their
//! gradients) for no measurable change of the estimate.
//!
//! # Noise covariances (no per-file tuning)
//!
//! - R = σ_q² I: the encoders' noise (default 1e-5 rad, as the simulated sets state).
//! - Σ_τ = diag(σ_τ²): the torque signal's noise per sample, plus the model error a
//!   calibration folds in (default 0.05 N·m per joint, the simulated sets' big joints).
//! - Q_h: the random walk's covariance per step. One design choice sets it: the wrench
//!   bandwidth f_h (ω_h = 2π f_h). One sample's torque residual measures h with
//!   covariance Σ_h = (J R⁻¹ Jᵀ)⁻¹, R = Σ_τ + σ_q² ω_h⁴ M² the torque-equivalent noise
//!   in the band the filter is designed for (the torque signal's, plus the encoders'
//!   noise differentiated twice at ω_h through the inertia — the larger on heavy joints,
//!   the smaller on the wrist); a scalar random walk observed with variance r tracks with
//!   bandwidth ω ≈ √(q/r)/Δt, so Q_h = (ω_h Δt)² Σ_h gives every wrench direction about
//!   the same bandwidth whatever the pose, noise and rate. Shaping Q_h by Σ_τ alone made
//!   the directions seen through the heavy joints several times slower than the rest, and
//!   a step along one of them overshot into the others (90 % of a 15 N step in 55 ms, a
//!   47 % overshoot on fx and 2.6 N on the unloaded fy at f_h = 10 Hz, Panda). f_h
//!   defaults to min(0.04 f_s, 20 Hz), the output bandwidth of the momentum observer at
//!   the same rate.
//!
//! Start: q from the first sample, q̇ diffuse (σ 1 rad/s: a stream's first reported q̇ is
//! often no difference of two readings), ĥ the weighted least-squares wrench of the first
//! sample's residual τ_model − τ with a prior σ of 5 N / 0.5 N·m.
//!
//! A calibration file (`--calibration PATH`, see [`EkfNoise::from_toml_str`]) may state
//! all three for a robot; without one, the defaults above.
//!
//! # Outputs
//!
//! `wrench` = ĥ, `tau_ext` = J_kᵀ ĥ, `tau_ext_std` = √diag(J_kᵀ P_hh J_k), `warmed_up`
//! (latched) once every diagonal entry of P_hh changes by less than its own random-walk
//! increment per step — the covariance has reached its (pose-dependent) steady state.
//!
//! Allocation-free per step (every buffer is sized in `new`), deterministic. A gap in
//! time (Δt ≤ 0, not finite, or over 10 nominal periods) restarts q and q̇ from the
//! measurement and keeps ĥ. A mass matrix or innovation covariance that is not positive
//! definite makes the step output NaN, which `step_model_sample` reports and resets.

use nalgebra::DMatrix;
use serde::Deserialize;

use super::{Estimator, EstimatorInput, EstimatorOutput, EstimatorParams};
use crate::linalg::cholesky_solve;

/// Cholesky of a whole square matrix (the shared solver factors a leading block).
fn cholesky_in_place(a: &mut DMatrix<f64>) -> bool {
    let n = a.nrows();
    crate::linalg::cholesky_in_place(a, n)
}

/// Default σ of the joint-position measurement, rad.
pub const DEFAULT_Q_SIGMA: f64 = 1e-5;
/// Default σ of the joint-torque signal per sample, N·m.
pub const DEFAULT_TAU_SIGMA: f64 = 0.05;
/// Prior σ of the wrench at start-up, N and N·m. A wide prior is not free: in the first
/// samples, before the velocity is known, q's noise double-differentiated reads as tens
/// of N (≈ 40 N peaks with 50 N); with a few N a load present at the start is still
/// reached at the filter's own bandwidth, as any later change.
const INITIAL_FORCE_SIGMA: f64 = 5.0;
const INITIAL_MOMENT_SIGMA: f64 = 0.5;
/// Prior σ of the velocity at start-up, rad/s (the reported q̇ seeds it).
const INITIAL_QD_SIGMA: f64 = 1.0;
/// Regularises J Σ_τ⁻¹ Jᵀ at a singular pose: caps Σ_h at (1000 N)².
const INFO_FLOOR: f64 = 1e-6;

/// Default wrench bandwidth at `sample_hz`, Hz.
pub fn default_bandwidth_hz(sample_hz: f64) -> f64 {
    (0.04 * sample_hz).min(20.0)
}

/// The filter's noise model.
#[derive(Debug, Clone, PartialEq)]
pub struct EkfNoise {
    /// σ of each joint's position measurement, rad.
    pub q_sigma: Vec<f64>,
    /// σ of each joint's torque signal per sample (noise + model error), N·m.
    pub tau_sigma: Vec<f64>,
    /// Bandwidth the wrench random walk is set for, Hz.
    pub wrench_bandwidth_hz: f64,
}

/// One value for every joint or one per joint.
#[derive(Debug, Clone, Deserialize)]
#[serde(untagged)]
enum PerJoint {
    All(f64),
    Each(Vec<f64>),
}

/// The `[ekf]` section of a calibration file.
#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct EkfSection {
    q_noise: Option<PerJoint>,
    tau_noise: Option<PerJoint>,
    wrench_bandwidth_hz: Option<f64>,
}

fn resolve(v: &PerJoint, key: &str, n: usize) -> Result<Vec<f64>, String> {
    let v = match v {
        PerJoint::All(x) => vec![*x; n],
        PerJoint::Each(v) if v.len() == n => v.clone(),
        PerJoint::Each(v) => return Err(format!("[ekf] {key} has {} values for {n} joints", v.len())),
    };
    if let Some((i, x)) = v.iter().enumerate().find(|(_, x)| !(x.is_finite() && **x > 0.0)) {
        return Err(format!("[ekf] {key}[{i}] must be positive and finite, got {x}"));
    }
    Ok(v)
}

impl EkfNoise {
    /// The defaults for `n` joints at `sample_hz`.
    pub fn defaults(n: usize, sample_hz: f64) -> Self {
        EkfNoise {
            q_sigma: vec![DEFAULT_Q_SIGMA; n],
            tau_sigma: vec![DEFAULT_TAU_SIGMA; n],
            wrench_bandwidth_hz: default_bandwidth_hz(sample_hz),
        }
    }

    /// Reads the `[ekf]` section of a calibration TOML (other sections, e.g. another
    /// filter's, are ignored; a file without one gives the defaults):
    ///
    /// ```toml
    /// [ekf]
    /// q_noise = 1e-5              # rad, σ of the encoders (one value or one per joint)
    /// tau_noise = [0.05, 0.05, 0.05, 0.05, 0.02, 0.02, 0.02]
    ///                             # N·m, σ of the torque signal per sample, model error included
    /// wrench_bandwidth_hz = 20.0  # the random walk's bandwidth
    /// ```
    ///
    /// Missing keys take their defaults. Errors name `origin` and the key.
    pub fn from_toml_str(text: &str, origin: &str, n: usize, sample_hz: f64) -> Result<Self, String> {
        let mut noise = EkfNoise::defaults(n, sample_hz);
        let doc: toml::Table = toml::from_str(text).map_err(|e| format!("{origin}: {e}"))?;
        let Some(section) = doc.get("ekf") else {
            return Ok(noise);
        };
        let s: EkfSection = section.clone().try_into().map_err(|e| format!("{origin}: [ekf]: {e}"))?;
        let ctx = |e: String| format!("{origin}: {e}");
        if let Some(v) = &s.q_noise {
            noise.q_sigma = resolve(v, "q_noise", n).map_err(ctx)?;
        }
        if let Some(v) = &s.tau_noise {
            noise.tau_sigma = resolve(v, "tau_noise", n).map_err(ctx)?;
        }
        if let Some(f) = s.wrench_bandwidth_hz {
            if !(f.is_finite() && f > 0.0 && f < 0.5 * sample_hz) {
                return Err(format!(
                    "{origin}: [ekf] wrench_bandwidth_hz must be in (0, {} Hz) at {sample_hz} Hz, got {f}",
                    0.5 * sample_hz
                ));
            }
            noise.wrench_bandwidth_hz = f;
        }
        Ok(noise)
    }

    /// [`EkfNoise::from_toml_str`] on a file.
    pub fn load(path: &std::path::Path, n: usize, sample_hz: f64) -> Result<Self, String> {
        let text = std::fs::read_to_string(path).map_err(|e| format!("calibration {}: {e}", path.display()))?;
        Self::from_toml_str(&text, &path.display().to_string(), n, sample_hz)
    }
}

/// The filter. Matrices are nalgebra column-major storage, sized once.
pub struct Ekf {
    n: usize,
    /// State dimension 2n + 6.
    m: usize,
    noise: EkfNoise,
    max_dt: f64,
    /// x = [q; q̇; h].
    x: Vec<f64>,
    p: DMatrix<f64>,
    fp: DMatrix<f64>,
    started: bool,
    prev_t: f64,
    prev_mass: DMatrix<f64>,
    /// J of the previous sample, 6×n.
    prev_jac: DMatrix<f64>,
    /// τ − β of the previous sample.
    prev_u: Vec<f64>,
    mass: DMatrix<f64>,
    chol: DMatrix<f64>,
    minv: DMatrix<f64>,
    a: DMatrix<f64>,
    b: DMatrix<f64>,
    qvv: DMatrix<f64>,
    info: DMatrix<f64>,
    qhh: DMatrix<f64>,
    s: DMatrix<f64>,
    /// S⁻¹ P[q, :], n×m.
    kt: DMatrix<f64>,
    col: Vec<f64>,
    vtmp: Vec<f64>,
    /// Jᵀ P_hh, n×6.
    jtp: DMatrix<f64>,
    var_h_prev: [f64; 6],
    warmed_up: bool,
    restarts: u64,
}

impl Ekf {
    pub fn new(n: usize, noise: EkfNoise, sample_hz: f64) -> Result<Self, String> {
        if n == 0 {
            return Err("ekf needs at least one joint".into());
        }
        if !(sample_hz.is_finite() && sample_hz > 0.0) {
            return Err(format!("ekf sample rate must be positive, got {sample_hz}"));
        }
        for (name, v) in [("q_sigma", &noise.q_sigma), ("tau_sigma", &noise.tau_sigma)] {
            if v.len() != n {
                return Err(format!("ekf {name} has {} values for {n} joints", v.len()));
            }
            if let Some(x) = v.iter().find(|x| !(x.is_finite() && **x > 0.0)) {
                return Err(format!("ekf {name} must be positive and finite, got {x}"));
            }
        }
        let fh = noise.wrench_bandwidth_hz;
        if !(fh.is_finite() && fh > 0.0 && fh < 0.5 * sample_hz) {
            return Err(format!("ekf wrench bandwidth must be in (0, {} Hz), got {fh}", 0.5 * sample_hz));
        }
        let m = 2 * n + 6;
        let z = |r, c| DMatrix::zeros(r, c);
        Ok(Ekf {
            n,
            m,
            noise,
            max_dt: 10.0 / sample_hz,
            x: vec![0.0; m],
            p: z(m, m),
            fp: z(m, m),
            started: false,
            prev_t: 0.0,
            prev_mass: z(n, n),
            prev_jac: z(6, n),
            prev_u: vec![0.0; n],
            mass: z(n, n),
            chol: z(n, n),
            minv: z(n, n),
            a: z(n, n),
            b: z(n, 6),
            qvv: z(n, n),
            info: z(6, 6),
            qhh: z(6, 6),
            s: z(n, n),
            kt: z(n, m),
            col: vec![0.0; m.max(6)],
            vtmp: vec![0.0; n],
            jtp: z(n, 6),
            var_h_prev: [f64::INFINITY; 6],
            warmed_up: false,
            restarts: 0,
        })
    }

    /// The filter as the registry builds it: the calibration's `[ekf]` section, or the
    /// defaults at the rate.
    pub fn with_params(n: usize, p: &EstimatorParams) -> Result<Self, String> {
        let noise = match &p.calibration {
            Some(path) => EkfNoise::load(path, n, p.sample_hz)?,
            None => EkfNoise::defaults(n, p.sample_hz),
        };
        Ekf::new(n, noise, p.sample_hz)
    }

    pub fn noise(&self) -> &EkfNoise {
        &self.noise
    }

    /// The state estimate [q; q̇; h].
    pub fn state(&self) -> &[f64] {
        &self.x
    }

    /// 1-σ of each wrench component.
    pub fn wrench_std(&self) -> [f64; 6] {
        let o = 2 * self.n;
        std::array::from_fn(|i| self.p[(o + i, o + i)].max(0.0).sqrt())
    }

    /// Times the joint state was restarted on a time gap.
    pub fn restarts(&self) -> u64 {
        self.restarts
    }

    /// Starts (or restarts) q and q̇ from the measurement; the wrench keeps its estimate
    /// and covariance unless `fresh`.
    fn start(&mut self, x: &EstimatorInput<'_>, fresh: bool) {
        let n = self.n;
        let o = 2 * n;
        if fresh {
            self.p.fill(0.0);
            // Prior mean: the weighted least-squares wrench of this sample's model
            // residual τ_model − τ (right for a load present from the start; off by
            // whatever the dynamics stage's q̈ misses at a start mid-motion).
            for r in 0..6 {
                for c in 0..6 {
                    let mut s = if r == c { INFO_FLOOR } else { 0.0 };
                    for l in 0..n {
                        let sl = self.noise.tau_sigma[l];
                        s += x.jacobian[r * n + l] * x.jacobian[c * n + l] / (sl * sl);
                    }
                    self.info[(r, c)] = s;
                }
                let mut s = 0.0;
                for l in 0..n {
                    let sl = self.noise.tau_sigma[l];
                    s += x.jacobian[r * n + l] * (x.tau_model[l] - x.tau[l]) / (sl * sl);
                }
                self.col[r] = s;
            }
            let ok = cholesky_in_place(&mut self.info);
            if ok {
                cholesky_solve(&self.info, &mut self.col[..6]);
            }
            for i in 0..6 {
                self.x[o + i] = if ok && self.col[i].is_finite() { self.col[i] } else { 0.0 };
                let s = if i < 3 { INITIAL_FORCE_SIGMA } else { INITIAL_MOMENT_SIGMA };
                self.p[(o + i, o + i)] = s * s;
            }
            self.var_h_prev = [f64::INFINITY; 6];
            self.warmed_up = false;
        } else {
            // Keep P_hh, drop every correlation with the joint state.
            for i in 0..o {
                for j in 0..self.m {
                    self.p[(i, j)] = 0.0;
                    self.p[(j, i)] = 0.0;
                }
            }
        }
        for i in 0..n {
            self.x[i] = x.q[i];
            self.x[n + i] = x.qd[i];
            let sq = self.noise.q_sigma[i];
            self.p[(i, i)] = sq * sq;
            // Diffuse: a stream's first reported q̇ is often not a difference of two
            // readings at all; the next positions pin the velocity down within samples.
            self.p[(n + i, n + i)] = INITIAL_QD_SIGMA * INITIAL_QD_SIGMA;
        }
        self.started = true;
    }

    fn remember(&mut self, x: &EstimatorInput<'_>) {
        let n = self.n;
        self.prev_t = x.t;
        copy_row_major(x.mass, &mut self.prev_mass);
        // As in the prediction, so A = M_k⁻¹ M_{k−1} compares like with like.
        let _ = make_positive_definite(&mut self.prev_mass, &mut self.s);
        copy_row_major(x.jacobian, &mut self.prev_jac);
        for i in 0..n {
            self.prev_u[i] = x.tau[i] - x.beta[i];
        }
    }

    /// Predict over `dt` with the previous sample's terms and this sample's M, then
    /// correct with this sample's q. `false` when a matrix is not positive definite.
    fn predict_update(&mut self, x: &EstimatorInput<'_>, dt: f64) -> bool {
        let n = self.n;
        let m = self.m;
        let o = 2 * n;
        copy_row_major(x.mass, &mut self.mass);
        if !make_positive_definite(&mut self.mass, &mut self.chol) {
            return false;
        }
        // M_k⁻¹.
        self.minv.fill(0.0);
        for j in 0..n {
            self.minv[(j, j)] = 1.0;
            cholesky_solve(&self.chol, &mut self.minv.as_mut_slice()[j * n..(j + 1) * n]);
        }
        // A = M_k⁻¹ M_{k−1}, B = Δt M_k⁻¹ J_{k−1}ᵀ.
        mul_into(&mut self.a, &self.minv, &self.prev_mass);
        mul_abt_into(&mut self.b, &self.minv, &self.prev_jac);
        self.b.scale_mut(dt);

        // State: q̇⁺ = A q̇ + B h + Δt M⁻¹ u;  q⁺ = q + Δt q̇⁺.
        for i in 0..n {
            let mut v = 0.0;
            for j in 0..n {
                v += self.a[(i, j)] * self.x[n + j] + dt * self.minv[(i, j)] * self.prev_u[j];
            }
            for j in 0..6 {
                v += self.b[(i, j)] * self.x[o + j];
            }
            self.vtmp[i] = v;
        }
        for i in 0..n {
            self.x[n + i] = self.vtmp[i];
            self.x[i] += dt * self.vtmp[i];
        }

        // P = F P Fᵀ + Q with F = [[I, Δt A, Δt B], [0, A, B], [0, 0, I]], by blocks.
        propagate_covariance(&mut self.p, &mut self.fp, &self.a, &self.b, n, dt);

        // Q_q̇q̇ = Δt² M⁻¹ Σ_τ M⁻¹; the position gets Δt times the velocity's noise.
        for i in 0..n {
            for j in 0..n {
                let mut s = 0.0;
                for l in 0..n {
                    let sl = self.noise.tau_sigma[l];
                    s += self.minv[(i, l)] * sl * sl * self.minv[(j, l)];
                }
                self.qvv[(i, j)] = dt * dt * s;
            }
        }
        for i in 0..n {
            for j in 0..n {
                let v = self.qvv[(i, j)];
                self.p[(n + i, n + j)] += v;
                self.p[(i, n + j)] += dt * v;
                self.p[(n + i, j)] += dt * v;
                self.p[(i, j)] += dt * dt * v;
            }
        }
        // Q_hh = (ω_h Δt)² (J R⁻¹ Jᵀ)⁻¹ at the previous sample's J, with
        // R = Σ_τ + σ_q² ω_h⁴ M_k²: the torque-equivalent noise of one sample in the band
        // the filter is designed for (the torque signal's, plus the encoders' noise
        // differentiated twice at ω_h and scaled by the inertia).
        let wh = 2.0 * std::f64::consts::PI * self.noise.wrench_bandwidth_hz;
        mul_into(&mut self.qvv, &self.mass, &self.mass);
        for i in 0..n {
            for j in 0..n {
                self.qvv[(i, j)] *= self.noise.q_sigma[i] * self.noise.q_sigma[j] * wh.powi(4);
            }
            let st = self.noise.tau_sigma[i];
            self.qvv[(i, i)] += st * st;
        }
        if !cholesky_in_place(&mut self.qvv) {
            return false;
        }
        // info = J R⁻¹ Jᵀ: b (n×6) = R⁻¹ Jᵀ, column by column.
        for c in 0..6 {
            let col = &mut self.col[..n];
            for l in 0..n {
                col[l] = self.prev_jac[(c, l)];
            }
            cholesky_solve(&self.qvv, col);
            for l in 0..n {
                self.b[(l, c)] = col[l];
            }
        }
        for r in 0..6 {
            for c in 0..6 {
                let mut s = 0.0;
                for l in 0..n {
                    s += self.prev_jac[(r, l)] * self.b[(l, c)];
                }
                self.info[(r, c)] = s + if r == c { INFO_FLOOR } else { 0.0 };
            }
        }
        if !cholesky_in_place(&mut self.info) {
            return false;
        }
        let w = wh * dt;
        self.qhh.fill(0.0);
        for j in 0..6 {
            self.qhh[(j, j)] = 1.0;
            cholesky_solve(&self.info, &mut self.qhh.as_mut_slice()[j * 6..(j + 1) * 6]);
        }
        self.qhh.scale_mut(w * w);
        for r in 0..6 {
            for c in 0..6 {
                self.p[(o + r, o + c)] += self.qhh[(r, c)];
            }
        }

        // Update with y = q: S = P_qq + R, Kᵀ = S⁻¹ P[q, :].
        for i in 0..n {
            for j in 0..n {
                self.s[(i, j)] = self.p[(i, j)];
            }
            let sq = self.noise.q_sigma[i];
            self.s[(i, i)] += sq * sq;
        }
        if !cholesky_in_place(&mut self.s) {
            return false;
        }
        for c in 0..m {
            let col = &mut self.col[..n];
            for i in 0..n {
                col[i] = self.p[(i, c)];
            }
            cholesky_solve(&self.s, col);
            for i in 0..n {
                self.kt[(i, c)] = col[i];
            }
        }
        // x += Kᵀᵀ (y − q̂)  (K = P[:, q] S⁻¹ = (S⁻¹ P[q, :])ᵀ).
        for i in 0..n {
            self.vtmp[i] = x.q[i] - self.x[i];
        }
        for c in 0..m {
            let mut d = 0.0;
            for i in 0..n {
                d += self.kt[(i, c)] * self.vtmp[i];
            }
            self.x[c] += d;
        }
        // P −= P[:, q] Kᵀ, then symmetrise against round-off.
        for c in 0..m {
            for r in 0..m {
                let mut d = 0.0;
                for i in 0..n {
                    d += self.p[(r, i)] * self.kt[(i, c)];
                }
                self.fp[(r, c)] = d;
            }
        }
        for c in 0..m {
            for r in 0..=c {
                let v = 0.5 * (self.p[(r, c)] - self.fp[(r, c)] + self.p[(c, r)] - self.fp[(c, r)]);
                self.p[(r, c)] = v;
                self.p[(c, r)] = v;
            }
        }
        self.x.iter().all(|v| v.is_finite())
    }

    fn publish(&mut self, x: &EstimatorInput<'_>, out: &mut EstimatorOutput) {
        let n = self.n;
        let o = 2 * n;
        let mut h = [0.0; 6];
        h.copy_from_slice(&self.x[o..o + 6]);
        // τ_ext = Jᵀ h;  σ_τext = √diag(Jᵀ P_hh J).
        for i in 0..n {
            let mut t = 0.0;
            for r in 0..6 {
                t += x.jacobian[r * n + i] * h[r];
            }
            out.tau_ext[i] = t;
            for c in 0..6 {
                let mut s = 0.0;
                for r in 0..6 {
                    s += x.jacobian[r * n + i] * self.p[(o + r, o + c)];
                }
                self.jtp[(i, c)] = s;
            }
        }
        let std = out.tau_ext_std.get_or_insert_with(Vec::new);
        if std.len() != n {
            // Only on the first step with a fresh output (the caller's buffer).
            std.resize(n, 0.0);
        }
        for i in 0..n {
            let mut v = 0.0;
            for c in 0..6 {
                v += self.jtp[(i, c)] * x.jacobian[c * n + i];
            }
            std[i] = v.max(0.0).sqrt();
        }
        out.wrench = Some(h);
        // Converged: no diagonal entry of P_hh moved by more than its own random-walk
        // increment this step.
        if !self.warmed_up {
            let mut settled = true;
            for i in 0..6 {
                let v = self.p[(o + i, o + i)];
                if (v - self.var_h_prev[i]).abs() > self.qhh[(i, i)] {
                    settled = false;
                }
                self.var_h_prev[i] = v;
            }
            self.warmed_up = settled;
        }
        out.warmed_up = self.warmed_up;
    }

    fn fail(&mut self, out: &mut EstimatorOutput) {
        out.tau_ext.fill(f64::NAN);
        out.wrench = None;
        out.warmed_up = false;
    }
}

impl Estimator for Ekf {
    fn algorithm(&self) -> &'static str {
        "ekf"
    }
    fn n_joints(&self) -> usize {
        self.n
    }
    fn reset(&mut self) {
        self.started = false;
        self.warmed_up = false;
        self.x.fill(0.0);
        self.p.fill(0.0);
        self.var_h_prev = [f64::INFINITY; 6];
    }
    fn step(&mut self, x: &EstimatorInput<'_>, out: &mut EstimatorOutput) {
        let n = self.n;
        let lens_ok = x.q.len() == n
            && x.qd.len() == n
            && x.tau.len() == n
            && x.beta.len() == n
            && x.tau_model.len() == n
            && x.mass.len() == n * n
            && x.jacobian.len() == 6 * n
            && out.tau_ext.len() == n;
        let finite =
            x.t.is_finite() && [x.q, x.qd, x.tau, x.tau_model, x.beta, x.mass, x.jacobian].iter().all(|v| v.iter().all(|x| x.is_finite()));
        if !lens_ok || !finite {
            // `EstimatorInput::from_model_sample` names the field; a direct caller gets NaN.
            if out.tau_ext.len() == n {
                self.fail(out);
            }
            return;
        }
        if !self.started {
            self.start(x, true);
        } else {
            let dt = x.t - self.prev_t;
            if !(dt > 0.0 && dt <= self.max_dt) {
                self.restarts += 1;
                self.start(x, false);
            } else if !self.predict_update(x, dt) {
                self.fail(out);
                return;
            }
        }
        self.remember(x);
        self.publish(x, out);
    }
}

/// Copies a row-major r×c slice into a (column-major) matrix of that shape.
fn copy_row_major(src: &[f64], dst: &mut DMatrix<f64>) {
    let (r, c) = dst.shape();
    for i in 0..r {
        for j in 0..c {
            dst[(i, j)] = src[i * c + j];
        }
    }
}

/// c = a b (column-major, no allocation).
fn mul_into(c: &mut DMatrix<f64>, a: &DMatrix<f64>, b: &DMatrix<f64>) {
    let (r, k) = a.shape();
    debug_assert_eq!(b.nrows(), k);
    let cols = b.ncols();
    let (a, b, cs) = (a.as_slice(), b.as_slice(), c.as_mut_slice());
    cs.fill(0.0);
    for j in 0..cols {
        let cj = &mut cs[j * r..(j + 1) * r];
        for l in 0..k {
            let blj = b[j * k + l];
            if blj != 0.0 {
                let al = &a[l * r..(l + 1) * r];
                for i in 0..r {
                    cj[i] += al[i] * blj;
                }
            }
        }
    }
}

/// c = a bᵀ (column-major, no allocation).
fn mul_abt_into(c: &mut DMatrix<f64>, a: &DMatrix<f64>, b: &DMatrix<f64>) {
    let (r, k) = a.shape();
    debug_assert_eq!(b.ncols(), k);
    let cols = b.nrows();
    let (a, b, cs) = (a.as_slice(), b.as_slice(), c.as_mut_slice());
    cs.fill(0.0);
    for l in 0..k {
        let al = &a[l * r..(l + 1) * r];
        let bl = &b[l * cols..(l + 1) * cols];
        for j in 0..cols {
            let bjl = bl[j];
            if bjl != 0.0 {
                let cj = &mut cs[j * r..(j + 1) * r];
                for i in 0..r {
                    cj[i] += al[i] * bjl;
                }
            }
        }
    }
}

/// P ← F P Fᵀ for F = [[I, Δt A, Δt B], [0, A, B], [0, 0, I]] (blocks q, q̇, h of sizes
/// n, n, 6), without forming F: only the velocity rows G = [A B] are a real product, the
/// position rows are P's plus Δt times the velocity rows, the wrench rows are P's. Costs
/// 2·m·n·(n + 6) multiply-adds against the dense 2·m³ (m = 2n + 6: 3640 vs 16000 for
/// n = 7). `fp` is m×m scratch.
fn propagate_covariance(p: &mut DMatrix<f64>, fp: &mut DMatrix<f64>, a: &DMatrix<f64>, b: &DMatrix<f64>, n: usize, dt: f64) {
    let m = p.nrows();
    let o = 2 * n;
    // fp = F P, column by column.
    for c in 0..m {
        for i in 0..n {
            let mut v = 0.0;
            for j in 0..n {
                v += a[(i, j)] * p[(n + j, c)];
            }
            for k in 0..6 {
                v += b[(i, k)] * p[(o + k, c)];
            }
            fp[(n + i, c)] = v;
            fp[(i, c)] = p[(i, c)] + dt * v;
        }
        for k in 0..6 {
            fp[(o + k, c)] = p[(o + k, c)];
        }
    }
    // p = fp Fᵀ, by columns of the result: column s of fp Fᵀ is fp times row s of F.
    for i in 0..n {
        for r in 0..m {
            let mut v = 0.0;
            for j in 0..n {
                v += fp[(r, n + j)] * a[(i, j)];
            }
            for k in 0..6 {
                v += fp[(r, o + k)] * b[(i, k)];
            }
            p[(r, n + i)] = v;
            p[(r, i)] = fp[(r, i)] + dt * v;
        }
    }
    for k in 0..6 {
        for r in 0..m {
            p[(r, o + k)] = fp[(r, o + k)];
        }
    }
}

/// Leaves `m` positive definite and `chol` its Cholesky factor. An identified model can
/// be non-physical (the NTNU UR5 parameters give M an eigenvalue of ≈ −0.005 kg·m² at
/// some poses): then the smallest diagonal shift, growing ×4 from 1e-6·tr(M)/n, that
/// makes it positive definite is added — the filter needs M⁻¹, the other estimators
/// never invert M. `false` only for a matrix no shift fixes (not finite).
fn make_positive_definite(m: &mut DMatrix<f64>, chol: &mut DMatrix<f64>) -> bool {
    chol.copy_from(m);
    if cholesky_in_place(chol) {
        return true;
    }
    let n = m.nrows();
    let mut shift = 1e-6 * (m.trace().abs() / n as f64).max(1e-9);
    for _ in 0..40 {
        chol.copy_from(m);
        for i in 0..n {
            chol[(i, i)] += shift;
        }
        if cholesky_in_place(chol) {
            for i in 0..n {
                m[(i, i)] += shift;
            }
            return true;
        }
        shift *= 4.0;
    }
    false
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn cholesky_solves_an_spd_system() {
        let a = DMatrix::from_row_slice(3, 3, &[4.0, 1.0, 0.5, 1.0, 3.0, 0.2, 0.5, 0.2, 2.0]);
        let mut l = a.clone();
        assert!(cholesky_in_place(&mut l));
        let mut x = [1.0, 2.0, 3.0];
        cholesky_solve(&l, &mut x);
        let ax = &a * nalgebra::DVector::from_row_slice(&x);
        for (i, v) in [1.0, 2.0, 3.0].iter().enumerate() {
            assert!((ax[i] - v).abs() < 1e-12);
        }
        let mut not_pd = DMatrix::from_row_slice(2, 2, &[1.0, 2.0, 2.0, 1.0]);
        assert!(!cholesky_in_place(&mut not_pd));
    }

    #[test]
    fn block_covariance_propagation_matches_the_dense_product() {
        let (n, dt) = (3usize, 1e-3);
        let m = 2 * n + 6;
        let a = DMatrix::from_fn(n, n, |i, j| if i == j { 1.0 } else { 0.01 * (i as f64 - 2.0 * j as f64) });
        let b = DMatrix::from_fn(n, 6, |i, j| 1e-3 * (i as f64 + 0.5 * j as f64 - 1.0));
        let l = DMatrix::from_fn(m, m, |i, j| ((i * 7 + j * 3) % 11) as f64 * 0.1 - 0.4);
        let p0 = &l * l.transpose() + DMatrix::identity(m, m);
        let mut f = DMatrix::zeros(m, m);
        for i in 0..n {
            f[(i, i)] = 1.0;
            for j in 0..n {
                f[(i, n + j)] = dt * a[(i, j)];
                f[(n + i, n + j)] = a[(i, j)];
            }
            for j in 0..6 {
                f[(i, 2 * n + j)] = dt * b[(i, j)];
                f[(n + i, 2 * n + j)] = b[(i, j)];
            }
        }
        for i in 0..6 {
            f[(2 * n + i, 2 * n + i)] = 1.0;
        }
        let dense = &f * &p0 * f.transpose();
        let (mut p, mut fp) = (p0.clone(), DMatrix::zeros(m, m));
        propagate_covariance(&mut p, &mut fp, &a, &b, n, dt);
        assert!((&p - &dense).abs().max() < 1e-12 * dense.abs().max(), "{}", (&p - &dense).abs().max());
    }

    #[test]
    fn products_match_nalgebra() {
        let a = DMatrix::from_fn(4, 3, |i, j| (i * 3 + j) as f64 - 2.5);
        let b = DMatrix::from_fn(3, 5, |i, j| (i + 2 * j) as f64 * 0.3);
        let bt = DMatrix::from_fn(5, 3, |i, j| b[(j, i)]);
        let mut c = DMatrix::zeros(4, 5);
        mul_into(&mut c, &a, &b);
        assert!((&c - &a * &b).abs().max() < 1e-12);
        mul_abt_into(&mut c, &a, &bt);
        assert!((&c - &a * &b).abs().max() < 1e-12);
    }

    #[test]
    fn calibration_section_is_read_and_checked() {
        let n = 3;
        let c = EkfNoise::from_toml_str(
            "[other]\nx = 1\n[ekf]\nq_noise = 2e-5\ntau_noise = [0.1, 0.2, 0.3]\nwrench_bandwidth_hz = 8.0\n",
            "cal.toml",
            n,
            1000.0,
        )
        .unwrap();
        assert_eq!(c.q_sigma, vec![2e-5; 3]);
        assert_eq!(c.tau_sigma, vec![0.1, 0.2, 0.3]);
        assert_eq!(c.wrench_bandwidth_hz, 8.0);
        assert_eq!(EkfNoise::from_toml_str("[ckf]\nr = 1\n", "c.toml", n, 1000.0).unwrap(), EkfNoise::defaults(n, 1000.0));
        let e = EkfNoise::from_toml_str("[ekf]\ntau_noise = [0.1, 0.2]\n", "c.toml", n, 1000.0).unwrap_err();
        assert!(e.contains("c.toml") && e.contains("tau_noise") && e.contains("2 values"), "{e}");
        let e = EkfNoise::from_toml_str("[ekf]\nq_noise = -1.0\n", "c.toml", n, 1000.0).unwrap_err();
        assert!(e.contains("q_noise[0]"), "{e}");
        let e = EkfNoise::from_toml_str("[ekf]\nbogus = 1\n", "c.toml", n, 1000.0).unwrap_err();
        assert!(e.contains("bogus"), "{e}");
        let e = EkfNoise::from_toml_str("[ekf]\nwrench_bandwidth_hz = 600.0\n", "c.toml", n, 1000.0).unwrap_err();
        assert!(e.contains("wrench_bandwidth_hz"), "{e}");
        let e = EkfNoise::from_toml_str("[ekf\n", "c.toml", n, 1000.0).unwrap_err();
        assert!(e.starts_with("c.toml"), "{e}");
    }
}
