//! `momentum`: De Luca's generalized-momentum observer (De Luca & Mattone, ICRA 2003;
//! Haddadin, De Luca, Albu-Schäffer, T-RO 2017, §IV), run at two bandwidths with a
//! mode switch between them (the idea of the mode-switching moving average of Cao et
//! al., RCIM 2021, paper 001 eqs. 11–12, applied to the observer's residual).
//!
//! # The observer
//!
//!   r(t) = K ( p(t) − p(0) − ∫₀ᵗ (τ − β + r) ds ),   β = g − Cᵀq̇ + τ_friction,
//!
//! so ṙ = K (τ_ext − r): the residual is a first-order low-pass of τ_ext, exact whatever
//! the motion (no joint acceleration needed). The integral uses the actual sample
//! spacing. Discretely, p_k − p_{k−1} (p from the backward-difference q̇ the drives
//! report) is the impulse of the torques over the previous period, so it is paired with
//! the previous sample's τ − β: the residual stays exact to the sample. A drive whose q̇ is
//! the value at the sample (`VelocityTiming::AtSample`, the UR's) gets the trapezoid of
//! the two samples' τ − β instead: Δp is then the impulse over [t_{k−1}, t_k], whatever
//! the spacing (on the sims the trapezoid would cost 0.04 N |F| on sinusoidal_wrench, on
//! the NTNU UR5's logs, which drop rows, the midpoint rule costs 1.2–1.9 N of the tune
//! files' moving |F| error).
//!
//! # Why it is not enough on its own
//!
//! The reported q̇ is a backward difference of an encoder with σ_q ≈ 1e-5 rad: at 1 kHz
//! σ_q̇ ≈ 0.014 rad/s of *blue* noise. Through p = M q̇ it reaches r as K·M·δq̇ — about
//! 1 N·m on a big joint at K = 50, which is what a textbook observer shows on these
//! files (2–4 N |F| RMSE). The noise enters as the second derivative of δq, so its
//! power grows like ω⁴ and only a filter that falls off fast above its cutoff removes
//! it: each stage here is the observer followed by a 2nd-order Butterworth low-pass of
//! the residual (bilinear, so it also has a double zero at Nyquist where the difference
//! noise peaks). Filtering the residual is the same as running the observer on a
//! low-passed p and a low-passed τ − β (the filter is linear and time-invariant, so it
//! commutes with d/dt): the residual's dynamics stay exact and the total response is
//! LPF·K/(s+K) of the true τ_ext — no model error from filtering q̇ alone. The noise of
//! such a stage grows like f_c^2.5: a 20 Hz stage is ≈ 30× quieter than an 80 Hz one.
//!
//! # Two bandwidths
//!
//! No single bandwidth meets both demands of a virtual F/T sensor: a quiet, accurate
//! wrench (≤ 20 Hz) and a collision seen within a few ms (the safety rule needs 35 N for
//! 10 ms, detection within 20 ms of the onset). So two stages run side by side on the
//! same inputs:
//!
//! - the *output* stage (K = `gain`, low-pass `momentum_cutoff_hz`): what is published;
//! - a *fast* stage (K = `fast_gain`, low-pass `fast_cutoff_hz`), ≈ 4× the bandwidth.
//!
//! Their difference d = fast − output is the fast stage's noise plus whatever real
//! change the output stage has not followed yet. Its scale σ_j per joint is learnt
//! online (robust running RMS over 1 s, [`NoiseScale`]), so the switch adapts to the
//! robot, the pose (M changes the noise) and the drive's torque noise with no
//! per-robot constant. When any joint's |d_j| exceeds `switch_sigma`·σ_j (6σ: for
//! Gaussian noise 2·10⁻⁹ per joint and sample) the estimator switches to *fast mode* for
//! `hold` (2.5 fast time constants): every joint publishes the fast stage and the output
//! stage's residual is re-seeded to it each sample (its filter, which runs ahead of the
//! observer, keeps its own history: see [`Stage`]). When the hold ends, the output stage
//! continues from where the fast one had got to, with its own low noise — no lingering
//! lag, no jump.
//! All joints switch together so the wrench keeps its direction through the change.
//! σ is not updated while in fast mode (the change is not noise). Fast mode is normal
//! operation: it does not clear `warmed_up` (a force controller that holds while its
//! estimator is not warmed up must not drop out at each switch — friction flipping at a
//! turning point is a real change of the residual and does switch).
//!
//! Start-up: both stages start from no contact, r(0) = 0, with their filters' history
//! at 0, and the first output lag (≈ 18 ms) runs in fast mode, so a load present at the
//! start shows at the fast stage's rate; σ is learnt from then on (no switch before 20
//! samples of it). Over the same 18 ms the momentum the observer measures from is
//! refined by a least-squares fit ([`StartReference`], backward-difference q̇ only):
//! Panda free_motion 0.259 → 0.233 N, sinusoidal 0.502 → 0.449 N, constant 0.600 →
//! 0.571 N, but sim-ur5 free_motion 0.202 → 0.238 N (`scripts/accuracy.sh momentum`).
//! The alternative, the quasi-static −(τ − β), is wrong by ṗ = M q̈ + Ṁ q̇ when the
//! stream starts mid-motion, and on a real arm at rest it reads the static
//! friction as external torque. Measured with an env-gated scratch build, |F| RMSE
//! (`scripts/accuracy.sh momentum`, `scripts/ur5_real.sh`), no contact vs quasi-static:
//! Panda free_motion 0.259 vs 0.298 N, payload (loaded from the start) 0.264 vs 0.128 N;
//! real UR5 movement_no8 (tune) 6.44 vs 7.27 N, movement_no9 (check) 12.03 vs 13.16 N
//! in motion.
//!
//! Lag (1 kHz defaults, K = 150, 20 Hz; fast K = 300, 80 Hz): the output stage's
//! low-frequency lag is 1/K + √2/(2π f_c) ≈ 6.7 + 11.3 = 18 ms (it follows slow
//! changes — a sinusoid, a press — with that lag); a step larger than ~6σ of the fast
//! stage is followed by the fast stage, 1/K_f + √2/(2π f_f) ≈ 3.3 + 2.8 = 6 ms, plus
//! the one sample any causal estimate of q̈ needs.
//!
//! With `switch_sigma` not finite (or ≤ 0) only the output stage runs; with
//! `momentum_cutoff_hz = None` as well it is the textbook observer.
//!
//! Allocation-free per step, deterministic (no clock, no randomness).

use super::{Estimator, EstimatorInput, EstimatorOutput, EstimatorParams};
use crate::filter::{LowPass2, NoiseScale};

/// Smallest noise scale the switch assumes, N·m: below any drive's torque resolution, it
/// only keeps noise-free (simulated) input from switching on rounding errors.
const SIGMA_FLOOR: f64 = 1e-3;

/// One observer with an optional low-pass, for every joint, in residual-rate form.
///
/// The textbook recursion r_k = K (p_k − p_0 − I_k) is the Euler step r_k = r_{k−1} +
/// K Δt_k (ė_k − r_{k−1}) of ṙ = K (τ_ext − r), with ė_k the torque the model does not
/// explain over the period just ended (Δp_k/Δt_k − (τ − β)). Here the step is
/// r_k = r_{k−1} + (1 − ρ^(Δt_k/T)) (ė_k − r_{k−1}) with ρ = 1 − K T at the nominal period
/// T: the Euler step exactly at T (so the design and its tests are unchanged), and on a
/// longer row the pole the Euler recursion would have after Δt/T steps of T, never
/// negative. The Euler step itself rings on a long row: the NTNU logs' 24 ms rows give
/// K Δt = 1.2 for the fast stage at 125 Hz, a factor 1 − K Δt of −0.2 (a false stop in
/// `movement_no1`). The low-pass is applied to ė, not to r:
/// the two are the same linear system (it commutes), but only this order can be
/// re-seeded cleanly. In the other order a seed must also set the filter's whole state
/// to the seed value, which freezes the fast stage's noise at that sample into the
/// output, to decay over the output stage's lag after every fast-mode exit (unit mass,
/// σ_q 1e-5 rad: 0.52 N·m RMS over the 40 ms after the exit, against 0.18 here and 0.03
/// in steady state). Here a seed only sets r; the filter keeps its own (smooth)
/// history of ė, so what is left is the fast stage's own noise at the exit.
///
/// On uneven rows (the NTNU UR5 logs alternate 8 and 24 ms) ė is formed as the ratio of
/// the low-passed impulse Δp − (τ − β)Δt to the low-passed Δt, a Δt-weighted mean: a
/// constant τ_ext stays exact, and a short row's Δp noise is not divided by its short Δt
/// before it is averaged with the long rows' (a choice from that argument, not measured
/// against the plain low-pass of ė on those logs). At a constant rate it is the plain
/// low-pass of ė.
struct Stage {
    gain: Vec<f64>,
    /// −ln ρ / T per joint (K itself where K T ≥ 1, which has no Euler pole to keep).
    rate_k: Vec<f64>,
    /// 1 − ρ^(Δt/T) per joint, for the Δt it was last formed at.
    alpha: Vec<f64>,
    alpha_dt: f64,
    p_prev: Vec<f64>,
    /// Impulse of this step (scratch), then its low-pass.
    imp: Vec<f64>,
    imp_lp: Vec<f64>,
    lp: Option<(LowPass2, LowPass2)>,
    y: Vec<f64>,
}

impl Stage {
    fn new(gain: Vec<f64>, cutoff_hz: Option<f64>, sample_hz: f64) -> Result<Self, String> {
        if let Some(g) = gain.iter().find(|g| !(g.is_finite() && **g > 0.0)) {
            return Err(format!("momentum observer gain must be positive, got {g}"));
        }
        let n = gain.len();
        let lp = match cutoff_hz {
            Some(fc) => Some((LowPass2::butterworth(n, fc, sample_hz)?, LowPass2::butterworth(1, fc, sample_hz)?)),
            None => None,
        };
        let z = vec![0.0; n];
        let period = 1.0 / sample_hz;
        let rate_k = gain.iter().map(|k| if k * period < 1.0 { -(-k * period).ln_1p() / period } else { *k }).collect();
        Ok(Stage { gain, rate_k, alpha: z.clone(), alpha_dt: f64::NAN, p_prev: z.clone(), imp: z.clone(), imp_lp: z.clone(), lp, y: z })
    }

    /// Low-frequency lag of the slowest joint, s.
    fn lag(&self) -> f64 {
        let k_min = self.gain.iter().cloned().fold(f64::INFINITY, f64::min);
        1.0 / k_min + self.lp.as_ref().map_or(0.0, |f| f.0.lag())
    }

    /// Starts from no contact (r = 0, the filters' history of ė at 0) with momentum `p`.
    fn start(&mut self, p: &[f64]) {
        self.p_prev.copy_from_slice(p);
        self.y.fill(0.0);
        if let Some((f, fdt)) = &mut self.lp {
            self.imp_lp.fill(0.0);
            f.reset_to(&self.imp_lp);
            // Primed by the first period's Δt (its steady state).
            fdt.clear();
        }
    }

    /// One step: momentum `p` now, `u` = τ − β of the period just ended, `dt` s (a
    /// period of zero is skipped: its impulse is counted with the next one), and the
    /// change of the start's reference momentum this step ([`StartReference`]).
    fn step(&mut self, p: &[f64], u: &[f64], dt: f64, ref_shift: &[f64]) {
        if !(dt > 0.0) {
            return;
        }
        for i in 0..self.imp.len() {
            self.imp[i] = p[i] - self.p_prev[i] - u[i] * dt - ref_shift[i];
        }
        self.p_prev.copy_from_slice(p);
        let span = match &mut self.lp {
            Some((f, fdt)) => {
                f.step(&self.imp, &mut self.imp_lp);
                let mut span = [dt];
                fdt.step(&[dt], &mut span);
                span[0]
            }
            None => {
                self.imp_lp.copy_from_slice(&self.imp);
                dt
            }
        };
        // Re-formed only when Δt really changes: a live stream's periods differ in their
        // last bits at every step, which would cost an exp per joint per step.
        if !((dt - self.alpha_dt).abs() <= 1e-9 * dt) {
            for (a, k) in self.alpha.iter_mut().zip(&self.rate_k) {
                *a = -(-k * dt).exp_m1();
            }
            self.alpha_dt = dt;
        }
        for i in 0..self.y.len() {
            self.y[i] += self.alpha[i] * (self.imp_lp[i] / span - self.y[i]);
        }
    }

    /// Re-seeds joint `i`'s residual at `v`; the filters keep their history of ė (setting
    /// it to the steady state at `v` too would freeze the fast stage's noise at the seed
    /// instead: Panda free_motion 0.298 → 0.325 N, payload 0.128 → 0.154 N, measured with
    /// the quasi-static start of the time).
    fn seed(&mut self, i: usize, v: f64) {
        self.y[i] = v;
    }
}

/// The momentum the observer starts from, refined over its first samples.
///
/// An observer measures momentum changes from p(0), so the noise of that one sample
/// stays in the residual as −K·δp(0), decaying over 1/K: with a backward-difference q̇
/// (σ_q̇ ≈ 0.014 rad/s at 1 kHz) that is 4 N·m on a 1 kg·m² joint at the fast stage's K
/// = 300, the largest error of a start. The model predicts p(t) − p(0) but for the
/// external torque, so over a short window x_j = p_j − Σ(τ − β)Δt = p(0) + ∫τ_ext + noise,
/// and the intercept of a least-squares line through the x_j is p(0) without a bias from
/// a constant load. The differenced noise telescopes in that fit: its σ falls like 1/k,
/// ≈ 6× below one sample's after 18. Each step's change of the intercept is handed to
/// the stages as a correction of the impulse, which is the same as having started from
/// the better reference (the stages are linear); after the window it is frozen.
struct StartReference {
    window_s: f64,
    active: bool,
    t: f64,
    s0: f64,
    st: f64,
    stt: f64,
    /// Σ(τ − β)Δt, Σx, Σt·x and the intercept so far, per joint.
    c: Vec<f64>,
    sx: Vec<f64>,
    stx: Vec<f64>,
    a: Vec<f64>,
    /// This step's change of the intercept (what the stages subtract).
    shift: Vec<f64>,
}

impl StartReference {
    fn new(n: usize, window_s: f64) -> Self {
        let z = vec![0.0; n];
        StartReference {
            window_s,
            active: false,
            t: 0.0,
            s0: 0.0,
            st: 0.0,
            stt: 0.0,
            c: z.clone(),
            sx: z.clone(),
            stx: z.clone(),
            a: z.clone(),
            shift: z,
        }
    }

    fn start(&mut self, p: &[f64]) {
        self.active = self.window_s > 0.0;
        (self.t, self.s0, self.st, self.stt) = (0.0, 1.0, 0.0, 0.0);
        self.c.fill(0.0);
        self.sx.copy_from_slice(p);
        self.stx.fill(0.0);
        self.a.copy_from_slice(p);
        self.shift.fill(0.0);
    }

    /// Adds the sample `p` a period `dt` after the last, `u` = τ − β of that period.
    fn step(&mut self, p: &[f64], u: &[f64], dt: f64) {
        self.shift.fill(0.0);
        if !(self.active && dt > 0.0) {
            return;
        }
        self.t += dt;
        let t = self.t;
        self.s0 += 1.0;
        self.st += t;
        self.stt += t * t;
        let det = self.s0 * self.stt - self.st * self.st;
        for i in 0..self.a.len() {
            self.c[i] += u[i] * dt;
            let x = p[i] - self.c[i];
            self.sx[i] += x;
            self.stx[i] += t * x;
            if det > 0.0 {
                let a = (self.sx[i] * self.stt - self.st * self.stx[i]) / det;
                self.shift[i] = a - self.a[i];
                self.a[i] = a;
            }
        }
        if self.t >= self.window_s {
            self.active = false;
        }
    }
}

pub struct MomentumObserver {
    n: usize,
    out_stage: Stage,
    /// `None`: single stage, no switching.
    fast: Option<Stage>,
    switch_sigma: f64,
    hold_s: f64,
    warmup_s: f64,
    scale: NoiseScale,
    start_ref: StartReference,
    /// τ − β of the previous sample.
    u_prev: Vec<f64>,
    u: Vec<f64>,
    prev_t: Option<f64>,
    t0: f64,
    /// Fast mode until this time.
    fast_until: f64,
    switches: u64,
    /// The drive's q̇ is its value at the sample (`VelocityTiming::AtSample`): trapezoid.
    at_sample: bool,
}

impl MomentumObserver {
    /// The textbook observer: one stage of gain K_i per joint, no filter, no switch.
    pub fn new(gain: Vec<f64>) -> Result<Self, String> {
        let n = gain.len();
        let p = EstimatorParams {
            sample_hz: 1000.0,
            gain,
            cutoff_hz: 10.0,
            momentum_cutoff_hz: None,
            fast_gain: f64::NAN,
            fast_cutoff_hz: f64::NAN,
            switch_sigma: f64::INFINITY,
            model: None,
            calibration: None,
            velocity_timing: Default::default(),
        };
        Self::with_params(n, &p)
    }

    /// The observer as the registry builds it from the shared parameters.
    pub fn with_params(n: usize, p: &EstimatorParams) -> Result<Self, String> {
        let gain = match p.gain.len() {
            1 => vec![p.gain[0]; n],
            l if l == n => p.gain.clone(),
            l => return Err(format!("{l} gains given for {n} joints")),
        };
        let out_stage = Stage::new(gain, p.momentum_cutoff_hz, p.sample_hz)?;
        let switching = p.switch_sigma.is_finite() && p.switch_sigma > 0.0;
        let fast = if switching {
            if !(p.fast_gain.is_finite() && p.fast_gain > 0.0) {
                return Err(format!("momentum fast gain must be positive, got {}", p.fast_gain));
            }
            Some(Stage::new(vec![p.fast_gain; n], Some(p.fast_cutoff_hz), p.sample_hz)?)
        } else {
            None
        };
        // Fast mode lasts until the fast stage has settled (2.5 of its lags); the start
        // runs in fast mode for one lag of the output stage.
        let hold_s = fast.as_ref().map_or(0.0, |f| 2.5 * f.lag());
        // Only for a backward-difference q̇: the fit's gain rests on its differenced noise
        // (a drive's at-sample q̇ has no such structure; on the NTNU UR5 the fit cost 1.2 N
        // of the `test` file's moving |F| error).
        let at_sample = p.velocity_timing == crate::model::VelocityTiming::AtSample;
        let start_window = if at_sample { 0.0 } else { out_stage.lag() };
        let warmup_s = if switching { out_stage.lag() } else { 0.0 };
        Ok(MomentumObserver {
            n,
            out_stage,
            fast,
            switch_sigma: p.switch_sigma,
            hold_s,
            warmup_s,
            scale: NoiseScale::new(n, 1.0, 3.0, 20),
            // Over the output stage's lag: the start's fast mode lasts as long.
            start_ref: StartReference::new(n, start_window),
            u_prev: vec![0.0; n],
            u: vec![0.0; n],
            prev_t: None,
            t0: 0.0,
            fast_until: f64::NEG_INFINITY,
            switches: 0,
            at_sample,
        })
    }

    /// Low-frequency lag of the published estimate, s (output stage).
    pub fn lag(&self) -> f64 {
        self.out_stage.lag()
    }

    /// Lag while in fast mode, s (`None` without switching).
    pub fn fast_lag(&self) -> Option<f64> {
        self.fast.as_ref().map(|f| f.lag())
    }

    /// Times fast mode was entered on a change (not counting the start-up).
    pub fn switches(&self) -> u64 {
        self.switches
    }

    /// In fast mode at the last step.
    pub fn in_fast_mode(&self) -> bool {
        self.prev_t.is_some_and(|t| t <= self.fast_until)
    }
}

impl Estimator for MomentumObserver {
    fn algorithm(&self) -> &'static str {
        "momentum"
    }
    fn n_joints(&self) -> usize {
        self.n
    }
    fn reset(&mut self) {
        self.prev_t = None;
        self.fast_until = f64::NEG_INFINITY;
        self.scale.reset();
    }
    fn step(&mut self, x: &EstimatorInput<'_>, out: &mut EstimatorOutput) {
        for i in 0..self.n {
            self.u[i] = x.tau[i] - x.beta[i];
        }
        let dt = match self.prev_t {
            None => {
                // Start from no contact, r(0) = 0 (module docs, "Start-up").
                self.t0 = x.t;
                self.u_prev.copy_from_slice(&self.u);
                self.out_stage.start(x.momentum);
                self.start_ref.start(x.momentum);
                if let Some(f) = &mut self.fast {
                    f.start(x.momentum);
                }
                self.fast_until = x.t + self.warmup_s;
                None
            }
            Some(prev) => Some((x.t - prev).max(0.0)),
        };
        if let Some(dt) = dt {
            if self.at_sample {
                // Δp over [t_{k−1}, t_k]: the trapezoid of the two samples' torques.
                for i in 0..self.n {
                    self.u_prev[i] = 0.5 * (self.u_prev[i] + self.u[i]);
                }
            }
            self.start_ref.step(x.momentum, &self.u_prev, dt);
            self.out_stage.step(x.momentum, &self.u_prev, dt, &self.start_ref.shift);
            if let Some(fast) = &mut self.fast {
                fast.step(x.momentum, &self.u_prev, dt, &self.start_ref.shift);
                let (slow, fast) = (&self.out_stage, &*fast);
                let change = (0..self.n).any(|i| {
                    self.scale.ready(i) && (fast.y[i] - slow.y[i]).abs() > self.switch_sigma * self.scale.sigma(i).max(SIGMA_FLOOR)
                });
                if change {
                    if x.t > self.fast_until {
                        self.switches += 1;
                    }
                    self.fast_until = self.fast_until.max(x.t + self.hold_s);
                }
                if x.t > self.fast_until {
                    for i in 0..self.n {
                        self.scale.update(i, fast.y[i] - slow.y[i], dt);
                    }
                }
            }
            self.u_prev.copy_from_slice(&self.u);
        }
        let fast_mode = x.t <= self.fast_until;
        match &self.fast {
            Some(fast) if fast_mode => {
                for i in 0..self.n {
                    self.out_stage.seed(i, fast.y[i]);
                }
            }
            _ => {}
        }
        self.prev_t = Some(x.t);
        out.tau_ext.copy_from_slice(&self.out_stage.y);
        // Settled: five output time constants after the start (fast mode later on is
        // normal operation, not a loss of convergence).
        out.warmed_up = x.t - self.t0 >= (5.0 * self.out_stage.lag()).max(self.warmup_s + self.hold_s);
        out.wrench = None;
        out.tau_ext_std = None;
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn input<'a>(t: f64, tau: &'a [f64], p: &'a [f64], zeros: &'a [f64], mass: &'a [f64], jac: &'a [f64]) -> EstimatorInput<'a> {
        EstimatorInput {
            t,
            q: zeros,
            qd: zeros,
            tau,
            tau_model: zeros,
            gravity: zeros,
            tau_friction: zeros,
            momentum: p,
            beta: zeros,
            mass,
            jacobian: jac,
            qdd_lag: 0.0,
            q_cmd: &[],
        }
    }

    /// A unit mass on one joint, pushed by a step of τ_ext at t = 0.5 s: p integrates
    /// τ + τ_ext (β = 0), sampled at 1 kHz.
    fn run(est: &mut MomentumObserver, step: f64, until: f64) -> Vec<(f64, f64)> {
        let (zeros, mass, jac) = ([0.0], [1.0], [0.0; 6]);
        let mut out = EstimatorOutput::new(1);
        let mut p = 0.0;
        let mut rows = Vec::new();
        let mut k = 0;
        loop {
            let t = k as f64 * 1e-3;
            if t > until {
                break;
            }
            let tau = [0.3];
            est.step(&input(t, &tau, &[p], &zeros, &mass, &jac), &mut out);
            rows.push((t, out.tau_ext[0]));
            let ext = if t >= 0.5 { step } else { 0.0 };
            p += (tau[0] + ext) * 1e-3;
            k += 1;
        }
        rows
    }

    #[test]
    fn textbook_observer_is_a_first_order_lag() {
        let mut est = MomentumObserver::new(vec![50.0]).unwrap();
        let rows = run(&mut est, 10.0, 1.0);
        // No contact at the start, and none until the step: exactly 0 (p integrates τ).
        assert!(rows.iter().filter(|r| r.0 < 0.5).all(|r| r.1.abs() < 1e-9));
        // The step first shows in p at 0.501 s; m samples later the discrete first-order
        // lag has reached 1 − (1 − K dt)^m (≈ 1 − e^(−K t)).
        let at = |t: f64| rows.iter().find(|r| r.0 >= t - 1e-9).unwrap().1;
        for m in [5, 20, 60] {
            let v = at(0.5 + m as f64 * 1e-3);
            let expect = 10.0 * (1.0 - (1.0 - 50.0 * 1e-3f64).powi(m));
            assert!((v - expect).abs() < 1e-6, "m {m}: {v} vs {expect}");
        }
        assert!((at(1.0) - 10.0).abs() < 1e-3);
    }

    #[test]
    fn default_switches_to_fast_mode_on_a_step_and_back() {
        let p = EstimatorParams::for_rate(1000.0);
        let mut est = MomentumObserver::with_params(1, &p).unwrap();
        let rows = run(&mut est, 10.0, 1.0);
        // Noise-free: σ learns ≈ 0, so the step switches at once and the output follows
        // the fast stage: 90 % 10 ms after the onset (9 ms after it shows in p), where the
        // output stage alone needs ≈ 40 ms.
        let first90 = rows.iter().find(|r| r.0 >= 0.5 && r.1 >= 9.0).unwrap().0 - 0.5;
        assert!(first90 < 0.011, "90 % after {first90} s");
        // One switch for the step, and at most one more right after its exit: noise-free,
        // σ sits at its 1e-3 N·m floor, so the 0.15 % the output stage still has to go
        // (its filter keeps the pre-step history) re-triggers once.
        assert!((1..=2).contains(&est.switches()), "{} switches", est.switches());
        assert!(!est.in_fast_mode());
        assert!((rows.last().unwrap().1 - 10.0).abs() < 1e-3);
        // Leaving fast mode costs no lingering lag: within 0.2 % of the step throughout.
        assert!(rows.iter().filter(|r| r.0 >= 0.52).all(|r| (r.1 - 10.0).abs() < 0.02));
        // No switching: the output stage alone is slower.
        let mut slow = MomentumObserver::with_params(1, &EstimatorParams { switch_sigma: f64::INFINITY, ..p }).unwrap();
        let rows = run(&mut slow, 10.0, 1.0);
        let slow90 = rows.iter().find(|r| r.0 >= 0.5 && r.1 >= 9.0).unwrap().0 - 0.5;
        assert!(slow90 > 0.025, "{slow90}");
    }

    /// A unit mass under τ = 2 + 3t (no external torque) whose q̇ is the exact velocity at
    /// each sample, on uneven rows (8 and 24 ms, as the NTNU logs): `AtSample` integrates by
    /// the trapezoid, exact for a linear τ, so the residual stays at zero; pairing with the
    /// previous sample's τ (right for a backward difference) reads a phantom ≈ 3·Δt/2.
    #[test]
    fn at_sample_velocity_is_integrated_by_the_trapezoid_on_uneven_rows() {
        let residual = |timing: crate::model::VelocityTiming| {
            let params = EstimatorParams { velocity_timing: timing, switch_sigma: f64::INFINITY, ..EstimatorParams::for_rate(125.0) };
            let mut est = MomentumObserver::with_params(1, &params).unwrap();
            let (zeros, mass, jac) = ([0.0], [1.0], [0.0; 6]);
            let mut out = EstimatorOutput::new(1);
            let (mut t, mut worst) = (0.0f64, 0.0f64);
            for k in 0..200 {
                let tau = [2.0 + 3.0 * t];
                let p = [2.0 * t + 1.5 * t * t]; // ∫τ dt: the momentum at t exactly
                est.step(&input(t, &tau, &p, &zeros, &mass, &jac), &mut out);
                if k > 0 {
                    worst = worst.max(out.tau_ext[0].abs());
                }
                t += if k % 2 == 0 { 0.024 } else { 0.008 };
            }
            worst
        };
        let trap = residual(crate::model::VelocityTiming::AtSample);
        let mid = residual(crate::model::VelocityTiming::BackwardDifference);
        assert!(trap < 1e-9, "trapezoid residual {trap}");
        assert!(mid > 0.01, "midpoint pairing should read a phantom here, got {mid}");
    }

    /// Deterministic N(0, 1) samples: Irwin–Hall, the sum of 12 xorshift uniforms.
    fn unit_normal(mut seed: u64) -> impl FnMut() -> f64 {
        move || {
            let mut s = -6.0;
            for _ in 0..12 {
                seed ^= seed << 13;
                seed ^= seed >> 7;
                seed ^= seed << 17;
                s += (seed >> 11) as f64 / (1u64 << 53) as f64;
            }
            s
        }
    }

    /// A unit mass at rest whose q̇ is the backward difference of an encoder with white
    /// noise (σ_q 1e-5 rad, 1 kHz, as the simulated recordings), no torque: leaving the
    /// start-up's fast mode must not freeze the fast stage's noise of that sample into the
    /// output's filter, so the 40 ms after the exit are no noisier
    /// than the fast stage's own noise allows.
    #[test]
    fn leaving_fast_mode_freezes_no_velocity_noise() {
        let params = EstimatorParams::for_rate(1000.0);
        let (mut exit_ss, mut steady_ss, mut fast_ss, mut n_exit, mut n_steady) = (0.0, 0.0, 0.0, 0, 0);
        let mut gauss = unit_normal(0x9e3779b97f4a7c15);
        for _run in 0..20 {
            let mut est = MomentumObserver::with_params(1, &params).unwrap();
            let exit = est.warmup_s;
            let (zeros, mass, jac, tau) = ([0.0], [1.0], [0.0; 6], [0.0]);
            let mut out = EstimatorOutput::new(1);
            let mut q_prev = 1e-5 * gauss();
            for k in 0..1000 {
                let t = k as f64 * 1e-3;
                let q = 1e-5 * gauss();
                let p = [(q - q_prev) / 1e-3];
                q_prev = q;
                est.step(&input(t, &tau, &p, &zeros, &mass, &jac), &mut out);
                let v = out.tau_ext[0];
                if t > exit && t <= exit + 0.04 {
                    exit_ss += v * v;
                    n_exit += 1;
                } else if t >= 0.5 {
                    steady_ss += v * v;
                    fast_ss += est.fast.as_ref().unwrap().y[0].powi(2);
                    n_steady += 1;
                }
            }
        }
        let rms = |ss: f64, n: usize| (ss / n as f64).sqrt();
        let (exit, steady, fast) = (rms(exit_ss, n_exit), rms(steady_ss, n_steady), rms(fast_ss, n_steady));
        // What is left is the fast stage's own noise at the exit, decaying over 1/K
        // (≈ 0.3 of its RMS over 40 ms); freezing it in the filter as well triples it.
        assert!(exit < 0.5 * fast, "after the exit {exit} N·m, fast stage {fast} N·m (output steady {steady})");
    }

    /// The start's reference momentum: exact under a constant load from the first sample
    /// (no bias from the load), and with a backward-difference q̇ of white encoder noise
    /// (unit mass, σ_q 1e-5 rad, 1 kHz) far closer to the true p(0) than the first sample.
    #[test]
    fn start_reference_is_unbiased_under_a_load_and_averages_the_velocity_noise() {
        let (u, load, p0) = (0.3, 5.0, 2.0);
        let mut r = StartReference::new(1, 0.018);
        r.start(&[p0]);
        let mut total_shift = 0.0;
        for k in 1..=30 {
            let t = k as f64 * 1e-3;
            r.step(&[p0 + (u + load) * t], &[u], 1e-3);
            total_shift += r.shift[0];
        }
        assert!(!r.active, "frozen after the window");
        assert!((r.a[0] - p0).abs() < 1e-9 && total_shift.abs() < 1e-9, "{} {total_shift}", r.a[0]);

        let mut gauss = unit_normal(0x2545f4914f6cdd1d);
        let (mut first_ss, mut fit_ss) = (0.0, 0.0);
        for _ in 0..200 {
            let mut q_prev = 1e-5 * gauss();
            let mut q = 1e-5 * gauss();
            let p_first = (q - q_prev) / 1e-3; // true p is 0
            r.start(&[p_first]);
            for _ in 1..=30 {
                q_prev = q;
                q = 1e-5 * gauss();
                r.step(&[(q - q_prev) / 1e-3], &[0.0], 1e-3);
            }
            first_ss += p_first * p_first;
            fit_ss += r.a[0] * r.a[0];
        }
        let (first, fit) = ((first_ss / 200.0).sqrt(), (fit_ss / 200.0).sqrt());
        assert!(fit < 0.3 * first, "reference σ {fit} against one sample's {first}");
    }

    #[test]
    fn rejects_bad_gains() {
        assert!(MomentumObserver::new(vec![0.0]).is_err());
        let p = EstimatorParams { gain: vec![1.0, 2.0], ..EstimatorParams::for_rate(1000.0) };
        assert!(MomentumObserver::with_params(3, &p).is_err());
    }
}
