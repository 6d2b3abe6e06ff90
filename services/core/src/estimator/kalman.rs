//! `ckf` / `akf`: the Kalman filters of paper 001 (Cao, Docherty, Ni, Chen, RCIM 72 (2021)
//! 102210) on the generalized-momentum model with the external wrench in the state.
//!
//! # Model (eqs. 4–6, in this project's sign convention)
//!
//!   ṗ = τ − β + Jᵀ f + e_p,   ḟ = S f + e_f (S = 0: a random walk),   y = p + z,
//!
//! so x = [p; f] ∈ ℝⁿ⁺⁶, A = [[0, Jᵀ], [0, S]], B = [I; 0], C = [I 0], u = τ − β
//! (β = g − Cᵀq̇ + τ_friction from the dynamics stage; the paper's τ_inp is −u with its
//! opposite sign of τ_dri). The paper's input u = τ_inp is the torque of the drives; here
//! it is the measured joint torque τ (drive gain × current on a current-controlled arm).
//!
//! # Discretisation, every step (eqs. 8 and 10)
//!
//! A changes with J(q), so the matrices are discretised at each sample with its actual
//! spacing t_s: [A_d B_d] from exp([[A, B], [0, 0]] t_s) (eq. 8) and Q_d by Van Loan's
//! exponential (eq. 10). With S = 0 the block matrix is nilpotent (A² = 0, AB = 0), so both
//! exponentials are exact finite sums, evaluated in closed form (and checked against a
//! Padé matrix exponential in the tests):
//!
//!   A_d = [[I, t_s Jᵀ], [0, I]],  B_d = [t_s I; 0],
//!   Q_d = [[q_p t_s + t_s³/3 Jᵀ Q_f J, t_s²/2 Jᵀ Q_f], [t_s²/2 Q_f J, Q_f t_s]],
//!
//! with q_p = σ²_Dyn t_s (a per-sample torque error of variance σ²_Dyn held over the
//! sample) and Q_f = diag(σ²_f) the wrench random walk's spectral density.
//!
//! The discrete pairing is that of `momentum.rs`: p_k − p_{k−1} is the impulse of the
//! torques over the period just ended, so the prediction to k uses u_{k−1} and J_{k−1}.
//!
//! # Measurement noise (eq. 25)
//!
//! R_k = M σ²_q̇ M at the current M. Our choice: R is the per-sample variance measured by
//! the calibration and is used as is (the paper's eq. 9 divides a spectral density by
//! t_s; the calibration here measures the per-sample variance directly).
//!
//! The paper's y = p + z assumes white z. When the drive's q̇ is a backward difference
//! of the encoder (`VelocityTiming::BackwardDifference`, the simulators' and most drives'),
//! z = M (δq_k − δq_{k−1})/Δt is *blue*: a filter that takes it for white weights the
//! low frequencies, where z has almost no power, as noisy as the high ones, and its wrench
//! noise stays flat (≈ M ω² σ_q) up to Nyquist. There (our choice, beyond the paper) the
//! filter measures the momentum's integral instead, Y_k = Σ Δt_i p̃_i = Σ M_i (q_i − q_{i−1}),
//! whose noise telescopes to M δq_k: white, R_Y = M σ²_q M with σ²_q = σ²_q̇ Δt²/2. The
//! state gains s (n entries after [p; f]) with s_k = s_{k−1} + Δt p_k, which is exactly
//! what Y sums; the paper's model for p and f is unchanged. Seen along one wrench axis
//! the filter is then a third-order chain (s, p, f) instead of a second-order one, so the
//! bandwidth rule becomes q_f = ω⁶ r_Y (× [`RESPONSE_MATCH`], so that a wrench step is
//! followed as fast as by the paper form at the same bandwidth). Public simulated
//! recordings (`scripts/kalman_accuracy.sh`, |F| RMSE N, paper form → integrated, ckf):
//! Panda free motion 0.265 → 0.222, payload 0.102 → 0.043, constant wrench 0.798 →
//! 0.861 (the first 50 ms after the step a little slower, 2–3× quieter from 100 ms on),
//! UR5 free motion 0.379 → 0.292. A drive that reports q̇ at the sample (the UR's)
//! keeps the paper's measurement: its noise does not telescope.
//!
//! # CKF and AKF (§2.3–2.4)
//!
//! - `ckf`: u = τ − β from the raw measured torque, σ²_Dyn of the raw torque.
//! - `akf`: τ first goes through the mode-switching moving average with variable time
//!   period (`moving_average.rs`, eqs. 11–12), and σ²_Dyn follows the period the MSMA is
//!   at, from the calibrated curve (the paper's Fig. 6: WMA while the period grows after
//!   a restart, HMA at the maximum period). This is what makes it adaptive: a restart
//!   raises σ²_Dyn to that of the few samples averaged, the fixed period lowers it.
//!
//! The update is the paper's eqs. 13–16, computed as P = P⁻ − Gᵀ G with G = L⁻¹ C P⁻
//! (S = L Lᵀ the innovation covariance), which keeps P symmetric.
//!
//! # Outputs
//!
//! `wrench = f` (the mapper passes it through), `tau_ext = Jᵀ f`, `tau_ext_std` =
//! √diag(Jᵀ P_ff J), `warmed_up` once every diagonal entry of P_ff changes by less than
//! 0.1 % per sample (latched: a pose change later is normal operation).
//!
//! # Start
//!
//! x₀ = [p₀; f₀] with f₀ the quasi-static wrench Jᵀ f₀ = −(τ − β) (right for an arm at
//! rest under a load, as the momentum observer's start), P₀ = diag(R₀, σ²_f/ω): the
//! wrench covariance its random walk builds over one time constant 1/ω of the filter
//! (the paper's P₀ = I is for unit-free states; this is its analogue in the states' units).
//! Integrated: s₀ = Y₀ = 0 with the reference's own noise R_Y as its variance, shared with
//! p̃₀'s (cov R_Y/Δt, R₀ = 2 R_Y/Δt²).
//!
//! # Defaults without a calibration (documented, derived from the rate)
//!
//! σ_q̇ = √2 · 1e-5 rad · fs (backward difference of an encoder with σ_q = 1e-5 rad),
//! σ_Dyn = 0.1 N·m (white, so the AKF's curve is σ²·Σw² of each average), MSMA maximum
//! period 0.2 s · fs, δ = 4 σ_Dyn, and σ²_f for a bandwidth of min(0.04 fs, 10 Hz)
//! (`kalman_calibration::default_bandwidth_hz`) set on the first sample's pose by the
//! same rule `wrenchflow calibrate` uses.
//!
//! Allocation-free per step (all matrices preallocated for n + 6, or 2n + 6 integrated).

use nalgebra::DMatrix;

use super::kalman_calibration::{default_bandwidth_hz, KalmanCalibration};
use super::moving_average::{hma_white_variance, wma_white_variance, MaMode, Msma};
use super::{Estimator, EstimatorInput, EstimatorOutput, EstimatorParams};

/// Which filter.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum KalmanVariant {
    /// Classical Kalman filter on the raw torque.
    Classical,
    /// Adaptive: MSMA-filtered torque, σ²_Dyn following the period.
    Adaptive,
}

/// Integrated measurement: σ²_f is this many times the third-order rule's ω⁶ r_Y, so that
/// the filter follows a wrench step as fast as the paper form does at the same bandwidth
/// (a noise-free step on the arm at rest, test `the_integrated_filter_responds_as_fast_as_the_paper_form`).
const RESPONSE_MATCH: f64 = 7.0;

/// Encoder noise the default σ_q̇ assumes, rad.
const DEFAULT_Q_STD: f64 = 1e-5;
/// Default σ_Dyn without a calibration, N·m.
const DEFAULT_DYN_STD: f64 = 0.1;

/// σ²_Dyn per joint as a function of the MSMA state.
#[derive(Debug, Clone)]
enum DynNoise {
    Calibrated(Box<KalmanCalibration>),
    /// White torque noise of this variance per joint.
    White(Vec<f64>),
}

pub struct KalmanFilter {
    n: usize,
    variant: KalmanVariant,
    sample_hz: f64,
    dyn_noise: DynNoise,
    /// CKF's σ²_Dyn per joint.
    dyn_var_raw: Vec<f64>,
    /// HMA σ²_Dyn at the maximum period, per joint (AKF).
    hma_var: Vec<f64>,
    qd_var: Vec<f64>,
    /// Q_f diagonal (spectral density); `None` until set from the first pose.
    qf: Option<[f64; 6]>,
    bandwidth_hz: f64,
    msma: Option<Msma>,
    // State and workspace, N = n + 6.
    x: Vec<f64>,
    xp: Vec<f64>,
    p: DMatrix<f64>,
    pm: DMatrix<f64>,
    a: DMatrix<f64>,
    tmp: DMatrix<f64>,
    q: DMatrix<f64>,
    /// Innovation covariance, then its Cholesky factor L (lower).
    s: DMatrix<f64>,
    /// G = L⁻¹ C P⁻, n × N.
    g: DMatrix<f64>,
    nu: Vec<f64>,
    tau_f: Vec<f64>,
    u: Vec<f64>,
    u_prev: Vec<f64>,
    jac_prev: Vec<f64>,
    dyn_var: Vec<f64>,
    dyn_var_prev: Vec<f64>,
    pff_prev: [f64; 6],
    prev_t: Option<f64>,
    steps: u64,
    warmed: bool,
    /// Measure the momentum's integral Y = Σ Δt p̃ instead of p̃ (module docs,
    /// "Measurement noise"); its states s sit after [p; f].
    integrate: bool,
    y_int: Vec<f64>,
    /// Integrated: the factor on σ²_f that gives the paper form's response time
    /// ([`RESPONSE_MATCH`]).
    response_match: f64,
}

impl KalmanFilter {
    /// The filter as the registry builds it: from `p.calibration` when given, else the
    /// documented defaults at `p.sample_hz`.
    pub fn with_params(variant: KalmanVariant, n: usize, p: &EstimatorParams) -> Result<Self, String> {
        let cal = match &p.calibration {
            Some(path) => Some(KalmanCalibration::load(path)?),
            None => None,
        };
        // Only a backward difference's noise telescopes in the integral.
        let integrate = p.velocity_timing == crate::model::VelocityTiming::BackwardDifference;
        Self::new(variant, n, p.sample_hz, cal, integrate)
    }

    pub fn new(variant: KalmanVariant, n: usize, sample_hz: f64, cal: Option<KalmanCalibration>, integrate: bool) -> Result<Self, String> {
        if n == 0 {
            return Err("Kalman filter needs at least one joint".into());
        }
        if !(sample_hz.is_finite() && sample_hz > 0.0) {
            return Err(format!("Kalman filter: sample rate {sample_hz} Hz must be positive"));
        }
        let (dyn_noise, dyn_var_raw, hma_var, qd_var, qf, bandwidth_hz, msma) = match cal {
            Some(c) => {
                c.validate("calibration")?;
                if c.joints != n {
                    return Err(format!("calibration is for {} joints, the robot has {n}", c.joints));
                }
                if (c.sample_hz / sample_hz - 1.0).abs() > 0.05 {
                    return Err(format!(
                        "calibration was made at {} Hz, the stream runs at {sample_hz} Hz (its periods are in samples); calibrate at this rate",
                        c.sample_hz
                    ));
                }
                let dyn_var: Vec<f64> = c.dyn_std.iter().map(|s| s * s).collect();
                let qd_var = c.qd_noise_std.iter().map(|s| s * s).collect();
                let qf = c.wrench_rate_std.map(|s| s * s);
                let msma = match variant {
                    KalmanVariant::Adaptive => Some(Msma::new(&c.akf.period, &c.akf.delta)?),
                    KalmanVariant::Classical => None,
                };
                let hma = c.akf.hma_var.clone();
                // The integrated filter derives its σ²_f from the bandwidth (a file without
                // one: the default's).
                let bw = if c.bandwidth_hz > 0.0 && c.bandwidth_hz.is_finite() { c.bandwidth_hz } else { default_bandwidth_hz(sample_hz) };
                // Integrated, the file's σ²_f (for the paper's measurement) is not used: the
                // filter takes its own for `bw` at the first pose.
                (DynNoise::Calibrated(Box::new(c)), dyn_var, hma, qd_var, (!integrate).then_some(qf), bw, msma)
            }
            None => {
                let dyn_var = vec![DEFAULT_DYN_STD * DEFAULT_DYN_STD; n];
                let qd_std = std::f64::consts::SQRT_2 * DEFAULT_Q_STD * sample_hz;
                let period = ((0.2 * sample_hz).round() as usize).max(2);
                let hma = dyn_var.iter().map(|v| v * hma_white_variance(period)).collect();
                let msma = match variant {
                    KalmanVariant::Adaptive => Some(Msma::new(&vec![period; n], &vec![4.0 * DEFAULT_DYN_STD; n])?),
                    KalmanVariant::Classical => None,
                };
                (DynNoise::White(dyn_var.clone()), dyn_var, hma, vec![qd_std * qd_std; n], None, default_bandwidth_hz(sample_hz), msma)
            }
        };
        let nn = n + 6 + if integrate { n } else { 0 };
        Ok(KalmanFilter {
            n,
            variant,
            sample_hz,
            dyn_noise,
            dyn_var_raw,
            hma_var,
            qd_var,
            qf,
            bandwidth_hz,
            msma,
            x: vec![0.0; nn],
            xp: vec![0.0; nn],
            p: DMatrix::zeros(nn, nn),
            pm: DMatrix::zeros(nn, nn),
            a: DMatrix::identity(nn, nn),
            tmp: DMatrix::zeros(nn, nn),
            q: DMatrix::zeros(nn, nn),
            s: DMatrix::zeros(n, n),
            g: DMatrix::zeros(n, nn),
            nu: vec![0.0; n],
            tau_f: vec![0.0; n],
            u: vec![0.0; n],
            u_prev: vec![0.0; n],
            jac_prev: vec![0.0; 6 * n],
            dyn_var: vec![0.0; n],
            dyn_var_prev: vec![0.0; n],
            pff_prev: [0.0; 6],
            prev_t: None,
            steps: 0,
            warmed: false,
            integrate,
            y_int: vec![0.0; n],
            response_match: RESPONSE_MATCH,
        })
    }

    /// Offset of the measured states in x: p, or s when integrating.
    fn meas_offset(&self) -> usize {
        if self.integrate {
            self.n + 6
        } else {
            0
        }
    }

    pub fn variant(&self) -> KalmanVariant {
        self.variant
    }
    /// The MSMA of the AKF (`None` for the CKF).
    pub fn msma(&self) -> Option<&Msma> {
        self.msma.as_ref()
    }
    /// Current state [p; f] (then s when integrating).
    pub fn state(&self) -> &[f64] {
        &self.x
    }
    /// Current covariance.
    pub fn covariance(&self) -> &DMatrix<f64> {
        &self.p
    }
    /// σ²_f per axis in use (after the first sample when not calibrated).
    pub fn wrench_rate_var(&self) -> Option<[f64; 6]> {
        self.qf
    }

    /// σ²_Dyn per joint for the MSMA state just stepped.
    fn update_dyn_var(&mut self) {
        let Some(m) = &self.msma else {
            self.dyn_var.copy_from_slice(&self.dyn_var_raw);
            return;
        };
        for (j, ch) in m.channels().iter().enumerate() {
            self.dyn_var[j] = match ch.mode() {
                MaMode::Hull => self.hma_var[j],
                MaMode::Weighted => match &self.dyn_noise {
                    DynNoise::Calibrated(c) => c.wma_var_at(j, ch.period()),
                    DynNoise::White(v) => v[j] * wma_white_variance(ch.period()),
                },
            };
        }
    }

    /// σ²_f from the target bandwidth at this pose (rule of `kalman_calibration`).
    fn default_qf(&self, mass: &[f64], jac: &[f64]) -> [f64; 6] {
        let n = self.n;
        let dt = 1.0 / self.sample_hz;
        let w = 2.0 * std::f64::consts::PI * self.bandwidth_hz;
        let mut qf = [0.0; 6];
        for (a, q) in qf.iter_mut().enumerate() {
            let row = &jac[a * n..(a + 1) * n];
            let norm2: f64 = row.iter().map(|v| v * v).sum::<f64>().max(1e-6);
            let (mut ra, mut qa) = (0.0, 0.0);
            for j in 0..n {
                let rjj: f64 = (0..n).map(|i| mass[j * n + i].powi(2) * self.qd_var[i]).sum();
                ra += row[j] * row[j] * rjj * dt;
                qa += row[j] * row[j] * self.dyn_var_raw[j] * dt;
            }
            // Integrated: the momentum noise is a difference, its density at ω is
            // ω² Δt²/2 of the white one's (σ_q² = σ_q̇² Δt²/2).
            let ra = if self.integrate { ra * w * w * dt * dt / 2.0 * self.response_match } else { ra };
            *q = (w.powi(4) * ra + w * w * qa) / (norm2 * norm2);
        }
        qf
    }

    /// R = M diag(σ²_q̇) M into the n×n block of `s` (integrated: M diag(σ²_q) M, with
    /// σ_q² = σ_q̇² Δt²/2 of a backward difference at the nominal period).
    fn measurement_noise_into_s(&mut self, mass: &[f64]) {
        let n = self.n;
        let scale = if self.integrate { 0.5 / (self.sample_hz * self.sample_hz) } else { 1.0 };
        for r in 0..n {
            for c in r..n {
                let v: f64 = (0..n).map(|k| mass[r * n + k] * self.qd_var[k] * mass[k * n + c]).sum::<f64>() * scale;
                self.s[(r, c)] = v;
                self.s[(c, r)] = v;
            }
        }
    }

    fn start(&mut self, x: &EstimatorInput<'_>) {
        let n = self.n;
        // Without a calibration σ²_f is set on the first pose; integrated, on every start's
        // (the calibration's is for the paper's measurement, see `new`).
        if self.qf.is_none() || self.integrate {
            self.qf = Some(self.default_qf(x.mass, x.jacobian));
        }
        for i in 0..n {
            self.nu[i] = -self.u[i];
        }
        let f0 = crate::mapping::wrench_from_tau(x.jacobian, &self.nu, &crate::mapping::DampingConfig::default()).wrench;
        self.x[..n].copy_from_slice(x.momentum);
        self.x[n..n + 6].copy_from_slice(&f0);
        self.p.fill(0.0);
        self.measurement_noise_into_s(x.mass);
        if self.integrate {
            // s and Y start at 0; the reference's own noise M δq₀ is s's uncertainty, and
            // p̃₀ = p₀ + M (δq₀ − δq₋₁)/Δt shares it: cov = R_Y / Δt, R_p = 2 R_Y / Δt².
            self.x[n + 6..].fill(0.0);
            self.y_int.fill(0.0);
            let dt = 1.0 / self.sample_hz;
            for r in 0..n {
                for c in 0..n {
                    let ry = self.s[(r, c)];
                    self.p[(r, c)] = 2.0 * ry / (dt * dt);
                    self.p[(n + 6 + r, n + 6 + c)] = ry;
                    self.p[(r, n + 6 + c)] = ry / dt;
                    self.p[(n + 6 + c, r)] = ry / dt;
                }
            }
        } else {
            for r in 0..n {
                for c in 0..n {
                    self.p[(r, c)] = self.s[(r, c)];
                }
            }
        }
        // P₀,ff = σ²_f / ω: what the random walk builds up over one time constant of the
        // filter. A looser prior (100 N) made the first updates a near-differentiator of
        // the noisy p: 3.3 N |F| RMS over the first 0.5 s of the public Panda free motion.
        let qf = self.qf.unwrap_or([0.0; 6]);
        let w = 2.0 * std::f64::consts::PI * self.bandwidth_hz;
        for a in 0..6 {
            self.p[(n + a, n + a)] = (qf[a] / w).max(1e-12);
            self.pff_prev[a] = self.p[(n + a, n + a)];
        }
        self.steps = 0;
        self.warmed = false;
    }

    /// Eqs. 8, 10 and 13: discretise with J_{k−1} over `dt`, predict x and P.
    fn predict(&mut self, dt: f64) {
        let n = self.n;
        let qf = self.qf.unwrap_or([0.0; 6]);
        // A_d = I + dt [[0, Jᵀ], [0, 0]]
        self.a.fill_with_identity();
        for j in 0..n {
            for a in 0..6 {
                self.a[(j, n + a)] = dt * self.jac_prev[a * n + j];
            }
        }
        // Q_d (closed-form Van Loan, module docs).
        self.q.fill(0.0);
        let (dt2, dt3) = (dt * dt, dt * dt * dt);
        for r in 0..n {
            for c in r..n {
                let mut v: f64 = (0..6).map(|a| self.jac_prev[a * n + r] * qf[a] * self.jac_prev[a * n + c]).sum::<f64>() * dt3 / 3.0;
                if r == c {
                    v += self.dyn_var_prev[r] * dt * dt;
                }
                self.q[(r, c)] = v;
                self.q[(c, r)] = v;
            }
            for a in 0..6 {
                let v = self.jac_prev[a * n + r] * qf[a] * dt2 / 2.0;
                self.q[(r, n + a)] = v;
                self.q[(n + a, r)] = v;
            }
        }
        for a in 0..6 {
            self.q[(n + a, n + a)] = qf[a] * dt;
        }
        // x⁻ = A_d x + B_d u_{k−1}
        for j in 0..n {
            let jf: f64 = (0..6).map(|a| self.jac_prev[a * n + j] * self.x[n + a]).sum();
            self.xp[j] = self.x[j] + dt * (self.u_prev[j] + jf);
        }
        for a in 0..6 {
            self.xp[n + a] = self.x[n + a];
        }
        if self.integrate {
            // s_k = s_{k−1} + Δt p_k (the measured increment Δt p̃_k = M (q_k − q_{k−1}) is
            // the end-of-period momentum): A's s rows are Δt × its p rows plus I, and the
            // noise maps through T = [I; Δt (I 0)]: Q_ss = Δt² Q_pp, Q_s· = Δt Q_p·.
            let o = n + 6;
            for r in 0..n {
                for c in 0..o {
                    self.a[(o + r, c)] = dt * self.a[(r, c)];
                }
                self.a[(o + r, o + r)] = 1.0;
                self.xp[o + r] = self.x[o + r] + dt * self.xp[r];
            }
            for r in 0..n {
                for c in 0..o {
                    let v = dt * self.q[(r, c)];
                    self.q[(o + r, c)] = v;
                    self.q[(c, o + r)] = v;
                }
                for c in 0..n {
                    self.q[(o + r, o + c)] = dt * dt * self.q[(r, c)];
                }
            }
        }
        // P⁻ = A P Aᵀ + Q: tmp = P Aᵀ, then A tmp. Plain loops: nalgebra's dynamic gemm
        // hands matrices this size to matrixmultiply, which allocates packing buffers.
        let nn = self.x.len();
        for r in 0..nn {
            for c in 0..nn {
                let mut v = 0.0;
                for k in 0..nn {
                    v += self.p[(r, k)] * self.a[(c, k)];
                }
                self.tmp[(r, c)] = v;
            }
        }
        for r in 0..nn {
            for c in r..nn {
                let mut v = self.q[(r, c)];
                for k in 0..nn {
                    v += self.a[(r, k)] * self.tmp[(k, c)];
                }
                self.pm[(r, c)] = v;
                self.pm[(c, r)] = v;
            }
        }
    }

    /// Eqs. 14–15 with y = p_k and R_k = M σ²_q̇ M (integrated: y = Y_k, R_Y). `false` if the innovation covariance
    /// is not positive definite (cannot happen with σ_q̇ > 0 short of a broken input).
    fn update(&mut self, x: &EstimatorInput<'_>) -> bool {
        let n = self.n;
        let nn = self.x.len();
        let o = self.meas_offset();
        self.measurement_noise_into_s(x.mass);
        for r in 0..n {
            for c in 0..n {
                self.s[(r, c)] += self.pm[(o + r, o + c)];
            }
        }
        // In-place Cholesky S = L Lᵀ (lower triangle of `s`).
        for j in 0..n {
            let mut d = self.s[(j, j)];
            for k in 0..j {
                d -= self.s[(j, k)] * self.s[(j, k)];
            }
            if !(d > 0.0 && d.is_finite()) {
                return false;
            }
            let d = d.sqrt();
            self.s[(j, j)] = d;
            for i in j + 1..n {
                let mut v = self.s[(i, j)];
                for k in 0..j {
                    v -= self.s[(i, k)] * self.s[(j, k)];
                }
                self.s[(i, j)] = v / d;
            }
        }
        // G = L⁻¹ (C P⁻), ν' = L⁻¹ (y − C x⁻), by forward substitution.
        for c in 0..nn {
            for i in 0..n {
                let mut v = self.pm[(o + i, c)];
                for k in 0..i {
                    v -= self.s[(i, k)] * self.g[(k, c)];
                }
                self.g[(i, c)] = v / self.s[(i, i)];
            }
        }
        for i in 0..n {
            let y = if self.integrate { self.y_int[i] } else { x.momentum[i] };
            let mut v = y - self.xp[o + i];
            for k in 0..i {
                v -= self.s[(i, k)] * self.nu[k];
            }
            self.nu[i] = v / self.s[(i, i)];
        }
        // x = x⁻ + Gᵀ ν',  P = P⁻ − Gᵀ G
        for r in 0..nn {
            let mut v = self.xp[r];
            for k in 0..n {
                v += self.g[(k, r)] * self.nu[k];
            }
            self.x[r] = v;
        }
        for r in 0..nn {
            for c in r..nn {
                let mut v = self.pm[(r, c)];
                for k in 0..n {
                    v -= self.g[(k, r)] * self.g[(k, c)];
                }
                self.p[(r, c)] = v;
                self.p[(c, r)] = v;
            }
        }
        true
    }

    fn publish(&mut self, x: &EstimatorInput<'_>, out: &mut EstimatorOutput) {
        let n = self.n;
        let mut f = [0.0; 6];
        f.copy_from_slice(&self.x[n..n + 6]);
        for j in 0..n {
            out.tau_ext[j] = (0..6).map(|a| x.jacobian[a * n + j] * f[a]).sum();
        }
        let std = out.tau_ext_std.get_or_insert_with(|| vec![0.0; n]);
        if std.len() == n {
            for j in 0..n {
                let mut v = 0.0;
                for a in 0..6 {
                    for b in 0..6 {
                        v += x.jacobian[a * n + j] * self.p[(n + a, n + b)] * x.jacobian[b * n + j];
                    }
                }
                std[j] = v.max(0.0).sqrt();
            }
        }
        out.wrench = Some(f);
        if !self.warmed && self.steps >= 10 {
            self.warmed = (0..6).all(|a| {
                let v = self.p[(n + a, n + a)];
                (v - self.pff_prev[a]).abs() <= 1e-3 * v
            });
        }
        for a in 0..6 {
            self.pff_prev[a] = self.p[(n + a, n + a)];
        }
        out.warmed_up = self.warmed;
    }
}

impl Estimator for KalmanFilter {
    fn algorithm(&self) -> &'static str {
        match self.variant {
            KalmanVariant::Classical => "ckf",
            KalmanVariant::Adaptive => "akf",
        }
    }
    fn n_joints(&self) -> usize {
        self.n
    }
    fn reset(&mut self) {
        self.prev_t = None;
        self.warmed = false;
        if let Some(m) = &mut self.msma {
            m.reset();
        }
    }
    fn step(&mut self, x: &EstimatorInput<'_>, out: &mut EstimatorOutput) {
        let n = self.n;
        // Step 2: the (filtered) measured torque → u = τ − β.
        match &mut self.msma {
            Some(m) => m.step(x.tau, &mut self.tau_f),
            None => self.tau_f.copy_from_slice(x.tau),
        }
        for i in 0..n {
            self.u[i] = self.tau_f[i] - x.beta[i];
        }
        self.update_dyn_var();
        match self.prev_t {
            None => self.start(x),
            Some(prev) => {
                let dt = x.t - prev;
                if dt > 0.0 && dt.is_finite() {
                    if self.integrate {
                        for i in 0..n {
                            self.y_int[i] += dt * x.momentum[i];
                        }
                    }
                    self.predict(dt);
                } else {
                    // A repeated time stamp: no time passed, only the measurement update.
                    self.pm.copy_from(&self.p);
                    self.xp.copy_from_slice(&self.x);
                }
                if !self.update(x) {
                    // Never publish a plausible number from a broken filter: NaN makes the
                    // caller report the sample and reset.
                    out.tau_ext.fill(f64::NAN);
                    out.wrench = None;
                    out.warmed_up = false;
                    return;
                }
            }
        }
        self.steps += 1;
        self.u_prev.copy_from_slice(&self.u);
        self.jac_prev.copy_from_slice(x.jacobian);
        self.dyn_var_prev.copy_from_slice(&self.dyn_var);
        self.prev_t = Some(x.t);
        self.publish(x, out);
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The closed-form A_d and Q_d are eqs. 8 and 10 exactly: compare with a Padé matrix
    /// exponential of the block matrices.
    #[test]
    fn discretisation_is_the_matrix_exponential_of_eqs_8_and_10() {
        let n = 3;
        let nn = n + 6;
        let mut f = KalmanFilter::new(KalmanVariant::Classical, n, 125.0, None, false).unwrap();
        for k in 0..6 * n {
            f.jac_prev[k] = ((k * 5 % 7) as f64 - 3.0) * 0.2;
        }
        f.dyn_var_prev.copy_from_slice(&[0.3, 0.02, 0.5]);
        let qf = [4.0, 9.0, 1.0, 0.1, 0.2, 0.3];
        f.qf = Some(qf);
        let dt = 0.008;
        f.predict(dt);
        // Continuous A, B and the spectral densities.
        let mut a = DMatrix::<f64>::zeros(nn, nn);
        for j in 0..n {
            for ax in 0..6 {
                a[(j, n + ax)] = f.jac_prev[ax * n + j];
            }
        }
        // Eq. 8: exp([[A, B], [0, 0]] t_s) = [[A_d, B_d], [0, I]].
        let mut blk = DMatrix::<f64>::zeros(nn + n, nn + n);
        blk.view_mut((0, 0), (nn, nn)).copy_from(&a);
        for j in 0..n {
            blk[(j, nn + j)] = 1.0;
        }
        let e = (blk * dt).exp();
        let ad = e.view((0, 0), (nn, nn)).into_owned();
        assert!((&ad - &f.a).amax() < 1e-12, "A_d");
        for j in 0..n {
            for c in 0..n {
                let want = if j == c { dt } else { 0.0 };
                assert!((e[(j, nn + c)] - want).abs() < 1e-12, "B_d");
            }
        }
        // Eq. 10 (Van Loan): exp([[−A, Q_c], [0, Aᵀ]] t_s) = [[·, M12], [0, M22]], Q = M22ᵀ M12.
        let mut qc = DMatrix::<f64>::zeros(nn, nn);
        for j in 0..n {
            qc[(j, j)] = f.dyn_var_prev[j] * dt;
        }
        for ax in 0..6 {
            qc[(n + ax, n + ax)] = qf[ax];
        }
        let mut vl = DMatrix::<f64>::zeros(2 * nn, 2 * nn);
        vl.view_mut((0, 0), (nn, nn)).copy_from(&(-&a));
        vl.view_mut((0, nn), (nn, nn)).copy_from(&qc);
        vl.view_mut((nn, nn), (nn, nn)).copy_from(&a.transpose());
        let e = (vl * dt).exp();
        let m12 = e.view((0, nn), (nn, nn)).into_owned();
        let m22 = e.view((nn, nn), (nn, nn)).into_owned();
        let qd = m22.transpose() * m12;
        let scale = qd.amax();
        assert!((&qd - &f.q).amax() < 1e-10 * scale, "Q_d: {} vs scale {scale}", (&qd - &f.q).amax());
    }

    /// Noise-free response of `f` to a wrench step on an arm held still at `q`: the drive
    /// takes the load (τ = g − Jᵀf, p = 0). Samples until |f̂_force| first reaches 90 %.
    fn step_response_samples(robot: &str, q: &[f64], mut f: KalmanFilter) -> usize {
        let robot = crate::model::Robot::load(robot).unwrap();
        let n = robot.model.nv;
        let mut stage = crate::dynamics::ModelStage::new(
            Box::new(crate::dynamics::RigidBodyDynamics::new(&robot)),
            crate::dynamics::ModelStageConfig::for_rate(1000.0),
        )
        .unwrap();
        let zero = vec![0.0; n];
        let terms = stage.step(0.0, q, &zero).unwrap().clone();
        let g: Vec<f64> = terms.gravity.iter().cloned().collect();
        let mass: Vec<f64> = (0..n * n).map(|k| terms.mass[(k / n, k % n)]).collect();
        let jac: Vec<f64> = (0..6 * n).map(|k| terms.jacobian[(k / n, k % n)]).collect();
        let wrench = [10.0, -5.0, -20.0, 0.5, 0.0, 1.0];
        let target = (wrench[..3].iter().map(|v| v * v).sum::<f64>()).sqrt();
        let mut out = EstimatorOutput::new(n);
        for k in 0..3000 {
            let on = k >= 1000;
            let tau: Vec<f64> =
                (0..n).map(|j| g[j] - if on { (0..6).map(|a| jac[a * n + j] * wrench[a]).sum::<f64>() } else { 0.0 }).collect();
            let x = EstimatorInput {
                t: k as f64 * 1e-3,
                q,
                qd: &zero,
                tau: &tau,
                tau_model: &g,
                gravity: &g,
                tau_friction: &zero,
                momentum: &zero,
                beta: &g,
                mass: &mass,
                jacobian: &jac,
                qdd_lag: 0.0,
                q_cmd: &[],
            };
            f.step(&x, &mut out);
            let w = out.wrench.unwrap();
            if on && (w[..3].iter().map(|v| v * v).sum::<f64>()).sqrt() >= 0.9 * target {
                return k - 1000;
            }
        }
        panic!("no 90 % response in 1.9 s");
    }

    /// The integrated measurement is quieter, not slower: at the same bandwidth its σ²_f
    /// factor gives the paper form's response time to a wrench step, on both arms.
    #[test]
    #[allow(clippy::approx_constant)] // the UR5's home pose is written as ±1.5708
    fn the_integrated_filter_responds_as_fast_as_the_paper_form() {
        for (robot, q) in
            [("ur5", vec![0.0, -1.5708, 1.5708, -1.5708, -1.5708, 0.0]), ("panda", vec![0.0, -0.785, 0.0, -2.356, 0.0, 1.571, 0.785])]
        {
            let n = q.len();
            let paper = step_response_samples(robot, &q, KalmanFilter::new(KalmanVariant::Classical, n, 1000.0, None, false).unwrap());
            let integ = step_response_samples(robot, &q, KalmanFilter::new(KalmanVariant::Classical, n, 1000.0, None, true).unwrap());
            // The third-order rule alone (factor 1) is a quarter slower.
            let mut plain = KalmanFilter::new(KalmanVariant::Classical, n, 1000.0, None, true).unwrap();
            plain.response_match = 1.0;
            let slow = step_response_samples(robot, &q, plain);
            eprintln!("{robot}: 90 % after {paper} ms (paper form), {integ} ms (integrated), {slow} ms (factor 1)");
            assert!(integ.abs_diff(paper) <= 2, "{robot}: {integ} vs {paper} ms");
            assert!(slow > paper + 5, "{robot}: {slow} vs {paper} ms");
        }
    }

    #[test]
    fn rejects_bad_construction() {
        assert!(KalmanFilter::new(KalmanVariant::Classical, 0, 1000.0, None, false).is_err());
        assert!(KalmanFilter::new(KalmanVariant::Adaptive, 6, f64::NAN, None, false).is_err());
    }
}
