//! Static friction at rest: a dead-zone on any estimator's τ_ext where a joint stands still.
//!
//! # Why
//!
//! Every current- or torque-based estimate subtracts a friction model, and at q̇ = 0 there is
//! none that is right: a joint that sticks holds *any* friction torque within its breakaway
//! band, so at rest the external torque is only known to lie in an interval,
//!
//!   τ_ext = M q̈ + C q̇ + g + τ_f,true − τ = r + (τ_f,true − τ_f,model),
//!   τ_f,true ∈ [−F_c⁻, F_c⁺]  ⇒  τ_ext ∈ [r − F_c⁻, r + F_c⁺]   (r: the estimator's residual).
//!
//! On the NTNU UR5 this is what dominates the error at standstill: joint 2's position loop
//! hunts against stiction (its current ramps by ±0.8 A ≈ ±8 N·m with no load, a ~1 s
//! sawtooth), joint 1 winds up −4 N·m after a push, joint 4 keeps −1 N·m — each of them a
//! phantom force of 5–20 N at the tool. The residual at rest in the free-motion recordings
//! has an RMS of 4–8 N·m on the big joints, i.e. the ±F_c/√3 of a friction spread uniformly
//! over ±F_c: the identified Coulomb level *is* the size of what cannot be known at rest.
//!
//! # What this does
//!
//! The estimate published is the point of the interval nearest to zero (the minimum-norm
//! external torque consistent with the measurement), shrunk to a band of `fraction`·F_c:
//!
//!   τ̂ = r − b⁻ if r > b⁻;  r + b⁺ if r < −b⁺;  0 otherwise,   b^± = fraction · F_c^± · w(q̇),
//!
//! with w(q̇) = 1 − |tanh(q̇ / v_s)| (v_s the friction model's own tanh scale), so the band is
//! full at rest and vanishes once the joint slides and the model's friction sign is right:
//! a moving joint's estimate is untouched (once past its breakaway distance, below). The
//! band is the friction *uncertainty*; the default fraction 1/√3 makes it its 1-σ
//! (friction uniform over ±F_c), a choice, not a fit:
//! a push smaller than ~F_c/√3 on a joint at rest is not distinguishable from the friction
//! it holds, and is reported as zero there; larger pushes are reported less that margin.
//! A joint without friction (F_c = 0, e.g. the simulated arms) passes through unchanged.
//!
//! It also publishes the friction's uncertainty as `tau_ext_std`: √(σ_inner² + σ_s²),
//! σ_s = (F_c⁺ + F_c⁻)/2 / √3 · w(q̇) (uniform over the band, whatever `fraction` is), so the
//! MAP wrench mapping (`mapping::WrenchPrior`) trusts a joint at rest less than a sliding one.
//!
//! # After breakaway
//!
//! A joint that starts to move does not switch to its sliding friction at once: on the NTNU
//! UR5 the residual of a joint leaving rest stays off by up to ~F_c for a few hundredths of
//! a radian (joint 2 of `movement_no1` at t 8.3 s: +12 N·m while it speeds up to
//! 0.3 rad/s), which made phantom forces of 40–80 N at every motion onset of the fast
//! files. So the band also has a memory of where the joint last stood still: with
//! `breakaway_distance` d > 0, w = max(1 − |tanh(q̇ / v_s)|, exp(−|q − q_rest| / d)), q_rest
//! the position of the joint's last sample with |q̇| < v_s (none before the first: a stream
//! that starts mid-motion has no memory). A push in the first few d after a start is
//! reported less the band, as at rest; one further along the path is untouched.
//!
//! The dead-zone acts on the published τ_ext only (the wrapped observer's state is not
//! touched, so it stays exact); a wrapped estimator's direct wrench, if any, is dropped so
//! the mapper maps the dead-zoned τ_ext. Allocation-free per step.

use super::{Estimator, EstimatorInput, EstimatorOutput};
use crate::model::Friction;

/// The default band as a fraction of the Coulomb friction: the standard deviation of a
/// friction torque uniform over ±F_c.
pub const DEFAULT_FRACTION: f64 = 0.577_350_269_189_625_8;

pub struct StictionDeadband {
    inner: Box<dyn Estimator>,
    /// fraction · F_c⁺ (band below zero: r < −b⁺ is shifted up by b⁺).
    band_pos: Vec<f64>,
    /// fraction · F_c⁻.
    band_neg: Vec<f64>,
    velocity_scale: Vec<f64>,
    /// Friction's breakaway distance per joint (0: no memory).
    breakaway: Vec<f64>,
    /// Position of each joint's last sample at rest (NaN: not seen at rest yet).
    q_rest: Vec<f64>,
    /// (F_c⁺ + F_c⁻)/2 / √3: the 1-σ of a friction uniform over the band, at rest.
    rest_std: Vec<f64>,
    /// Whether the inner estimator published its own tau_ext_std on the last step.
    inner_has_std: bool,
    spare: Vec<f64>,
}

impl StictionDeadband {
    /// Sets each joint's σ at rest (published as tau_ext_std) to max(F_c/√3, the measured
    /// spread at rest `rest_sigma[j]`, when given): the band itself is not widened.
    pub fn with_rest_sigma(mut self, rest_sigma: &[Option<f64>]) -> Result<Self, String> {
        if rest_sigma.len() != self.rest_std.len() {
            return Err(format!("stiction dead-zone: {} rest sigmas for {} joints", rest_sigma.len(), self.rest_std.len()));
        }
        for (j, (s, r)) in self.rest_std.iter_mut().zip(rest_sigma).enumerate() {
            if let Some(r) = *r {
                if !(r.is_finite() && r >= 0.0) {
                    return Err(format!("stiction dead-zone: joint {} rest sigma {r}: must be finite and >= 0", j + 1));
                }
                *s = s.max(r);
            }
        }
        Ok(self)
    }

    /// Wraps `inner` with the band of `friction` (one per joint) times `fraction`.
    pub fn new(inner: Box<dyn Estimator>, friction: &[Friction], fraction: f64) -> Result<Self, String> {
        let n = inner.n_joints();
        if friction.len() != n {
            return Err(format!("stiction dead-zone: {} friction models for {n} joints", friction.len()));
        }
        if !(fraction.is_finite() && fraction >= 0.0) {
            return Err(format!("stiction band fraction must be finite and >= 0, got {fraction}"));
        }
        for (j, f) in friction.iter().enumerate() {
            f.validate().map_err(|e| format!("joint {} friction: {e}", j + 1))?;
        }
        Ok(StictionDeadband {
            inner,
            band_pos: friction.iter().map(|f| fraction * f.coulomb_pos).collect(),
            band_neg: friction.iter().map(|f| fraction * f.coulomb_neg).collect(),
            velocity_scale: friction.iter().map(|f| f.velocity_scale).collect(),
            breakaway: friction.iter().map(|f| f.breakaway_distance).collect(),
            q_rest: vec![f64::NAN; n],
            rest_std: friction.iter().map(|f| 0.5 * (f.coulomb_pos + f.coulomb_neg) * DEFAULT_FRACTION).collect(),
            inner_has_std: false,
            spare: Vec::with_capacity(n),
        })
    }

    /// `inner` wrapped when any joint has a band, else `inner` itself.
    pub fn wrap(inner: Box<dyn Estimator>, friction: &[Friction], fraction: f64) -> Result<Box<dyn Estimator>, String> {
        Self::wrap_with(inner, friction, &vec![None; friction.len()], fraction)
    }

    /// As [`Self::wrap`], with the measured σ at rest of [`Self::with_rest_sigma`].
    pub fn wrap_with(
        inner: Box<dyn Estimator>,
        friction: &[Friction],
        rest_sigma: &[Option<f64>],
        fraction: f64,
    ) -> Result<Box<dyn Estimator>, String> {
        let any = fraction > 0.0 && friction.iter().any(|f| f.coulomb_pos > 0.0 || f.coulomb_neg > 0.0);
        if !any {
            if !(fraction.is_finite() && fraction >= 0.0) {
                return Err(format!("stiction band fraction must be finite and >= 0, got {fraction}"));
            }
            return Ok(inner);
        }
        Ok(Box::new(Self::new(inner, friction, fraction)?.with_rest_sigma(rest_sigma)?))
    }

    /// [`Self::wrap_with`] with `robot`'s friction and measured σ at rest.
    pub fn wrap_for(inner: Box<dyn Estimator>, robot: &crate::model::Robot, fraction: f64) -> Result<Box<dyn Estimator>, String> {
        let friction: Vec<_> = robot.config.joints.iter().map(|j| j.friction).collect();
        let rest: Vec<_> = robot.config.joints.iter().map(|j| j.rest_torque_sigma).collect();
        Self::wrap_with(inner, &friction, &rest, fraction)
    }

    /// The weight of joint `j`'s band (1 at rest, 0 sliding) at position `q`, velocity
    /// `qd`, updating its memory of where it last stood still.
    #[inline]
    fn weight(&mut self, j: usize, q: f64, qd: f64) -> f64 {
        let vs = self.velocity_scale[j];
        if qd.abs() < vs {
            self.q_rest[j] = q;
        }
        let w = 1.0 - (qd / vs).tanh().abs();
        let d = self.breakaway[j];
        if d > 0.0 && self.q_rest[j].is_finite() {
            w.max((-(q - self.q_rest[j]).abs() / d).exp())
        } else {
            w
        }
    }
}

/// The point of [r − hi, r + lo] nearest zero: the dead-zone of the module doc, where the
/// true external torque lies in [r − hi, r + lo].
#[inline]
pub fn dead_zone(r: f64, lo: f64, hi: f64) -> f64 {
    if r > hi {
        r - hi
    } else if r < -lo {
        r + lo
    } else {
        0.0
    }
}

impl Estimator for StictionDeadband {
    fn algorithm(&self) -> &'static str {
        self.inner.algorithm()
    }
    fn n_joints(&self) -> usize {
        self.inner.n_joints()
    }
    fn reset(&mut self) {
        self.inner.reset();
        self.q_rest.fill(f64::NAN);
    }
    // A wrapper must not hide the inner estimator's input checks.
    fn check_input(&self, input: &EstimatorInput<'_>) -> Result<(), String> {
        self.inner.check_input(input)
    }
    fn step(&mut self, input: &EstimatorInput<'_>, out: &mut EstimatorOutput) {
        // When the inner estimator publishes no std, the buffer is ours: keep it across its
        // step (it would drop it) so the step stays allocation-free and starts from zero.
        if !self.inner_has_std {
            if let Some(v) = out.tau_ext_std.take() {
                self.spare = v;
            }
        }
        self.inner.step(input, out);
        let n = out.tau_ext.len();
        self.inner_has_std = out.tau_ext_std.as_ref().is_some_and(|v| v.len() == n);
        if !self.inner_has_std {
            let mut v = std::mem::take(&mut self.spare);
            v.clear();
            v.resize(n, 0.0);
            out.tau_ext_std = Some(v);
        }
        let std = out.tau_ext_std.as_mut().expect("set above");
        for j in 0..n {
            // τ_ext ∈ [r − F_c⁻, r + F_c⁺] at rest: below zero by up to b⁺, above by up to b⁻.
            let w = self.weight(j, input.q[j], input.qd[j]);
            out.tau_ext[j] = dead_zone(out.tau_ext[j], self.band_pos[j] * w, self.band_neg[j] * w);
            let s = self.rest_std[j] * w;
            std[j] = (std[j] * std[j] + s * s).sqrt();
        }
        out.wrench = None;
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::estimator::Direct;

    /// An estimator that publishes τ as τ_ext.
    struct Echo(usize);
    impl Estimator for Echo {
        fn algorithm(&self) -> &'static str {
            "echo"
        }
        fn n_joints(&self) -> usize {
            self.0
        }
        fn reset(&mut self) {}
        fn step(&mut self, x: &EstimatorInput<'_>, out: &mut EstimatorOutput) {
            out.tau_ext.copy_from_slice(x.tau);
        }
    }

    fn input<'a>(tau: &'a [f64], qd: &'a [f64], z: &'a [f64], m: &'a [f64], j: &'a [f64]) -> EstimatorInput<'a> {
        EstimatorInput {
            t: 0.0,
            q: z,
            qd,
            tau,
            tau_model: z,
            gravity: z,
            tau_friction: z,
            momentum: z,
            beta: z,
            mass: m,
            jacobian: j,
            qdd_lag: 0.0,
            q_cmd: &[],
        }
    }

    #[test]
    fn dead_zone_is_the_interval_point_nearest_zero() {
        // True τ_ext ∈ [r − hi, r + lo].
        assert_eq!(dead_zone(5.0, 1.0, 2.0), 3.0);
        assert_eq!(dead_zone(-5.0, 1.0, 2.0), -4.0);
        assert_eq!(dead_zone(1.5, 1.0, 2.0), 0.0);
        assert_eq!(dead_zone(-0.9, 1.0, 2.0), 0.0);
    }

    #[test]
    fn band_at_rest_vanishes_in_motion_and_without_friction() {
        let f = Friction { coulomb_pos: 3.0, coulomb_neg: 6.0, velocity_scale: 0.01, ..Default::default() };
        let mut est = StictionDeadband::new(Box::new(Echo(2)), &[f, Friction::default()], 0.5).unwrap();
        let (z, m, jac) = ([0.0; 2], [0.0; 4], [0.0; 12]);
        let mut out = EstimatorOutput::new(2);
        // Bands at rest: b⁺ = 0.5·3 = 1.5, b⁻ = 0.5·6 = 3; τ_ext ∈ [r − 3, r + 1.5].
        // r = 2: the interval holds 0 → 0; joint 2 (no friction) unchanged.
        est.step(&input(&[2.0, 2.0], &[0.0, 0.0], &z, &m, &jac), &mut out);
        assert_eq!(out.tau_ext, vec![0.0, 2.0]);
        // r = −4: [−7, −2.5] → −2.5.
        est.step(&input(&[-4.0, -4.0], &[0.0, 0.0], &z, &m, &jac), &mut out);
        assert_eq!(out.tau_ext, vec![-2.5, -4.0]);
        // r = +4: [1, 5.5] → 1.
        est.step(&input(&[4.0, 0.0], &[0.0, 0.0], &z, &m, &jac), &mut out);
        assert!((out.tau_ext[0] - 1.0).abs() < 1e-12);
        // Friction's 1-σ at rest, whatever the fraction: (3 + 6)/2/√3; none on joint 2.
        let std = out.tau_ext_std.clone().unwrap();
        assert!((std[0] - 4.5 * DEFAULT_FRACTION).abs() < 1e-12 && std[1] == 0.0, "{std:?}");
        // Sliding at 10·v_s: the band is (1 − tanh 10) ≈ 4e-9 of itself.
        est.step(&input(&[4.0, 0.0], &[0.1, 0.0], &z, &m, &jac), &mut out);
        assert!((out.tau_ext[0] - 4.0).abs() < 1e-7);
        assert!(out.tau_ext_std.as_ref().unwrap()[0] < 1e-7);
        // A measured spread at rest larger than F_c/√3 replaces it; a smaller one does not.
        let mut est = StictionDeadband::new(Box::new(Echo(2)), &[f, f], 0.5).unwrap().with_rest_sigma(&[Some(4.0), Some(0.1)]).unwrap();
        est.step(&input(&[0.0, 0.0], &[0.0, 0.0], &z, &m, &jac), &mut out);
        let std = out.tau_ext_std.clone().unwrap();
        assert!((std[0] - 4.0).abs() < 1e-12 && (std[1] - 4.5 * DEFAULT_FRACTION).abs() < 1e-12, "{std:?}");
    }

    #[test]
    fn band_fades_over_the_breakaway_distance_after_a_start() {
        // F_c = 3 both ways, band 0.5·3 = 1.5, v_s 0.01, breakaway 0.02 rad; r = 4 throughout.
        let f = Friction { coulomb_pos: 3.0, coulomb_neg: 3.0, velocity_scale: 0.01, breakaway_distance: 0.02, ..Default::default() };
        let mut est = StictionDeadband::new(Box::new(Echo(1)), &[f], 0.5).unwrap();
        let (z, m, jac) = ([0.0], [0.0], [0.0; 6]);
        let mut out = EstimatorOutput::new(1);
        // Steps once at (q, q̇); returns the published τ_ext (σ left in `out`).
        let at = |est: &mut StictionDeadband, out: &mut EstimatorOutput, q: f64, qd: f64| {
            est.step(&EstimatorInput { q: &[q], ..input(&[4.0], &[qd], &z, &m, &jac) }, out);
            out.tau_ext[0]
        };
        // Mid-motion from the first sample: no memory, the sliding joint is untouched.
        assert!((at(&mut est, &mut out, 0.3, 0.1) - 4.0).abs() < 1e-7);
        // At rest at q = 0.5, then sliding at 10·v_s: the band is e^(−Δq/d) of itself.
        assert_eq!(at(&mut est, &mut out, 0.5, 0.0), 2.5);
        for dq in [0.005, 0.02, 0.1] {
            let want = 4.0 - 1.5 * (-dq / 0.02f64).exp();
            let got = at(&mut est, &mut out, 0.5 + dq, 0.1);
            assert!((got - want).abs() < 1e-7, "Δq {dq}: {got} vs {want}");
        }
        // σ follows the same weight: (3 + 3)/2/√3 · e^(−5) after 0.1 rad.
        let std = out.tau_ext_std.as_ref().unwrap()[0];
        assert!((std - 3.0 * DEFAULT_FRACTION * (-5.0f64).exp()).abs() < 1e-7, "{std}");
        // Either direction counts, and a reset forgets where the joint stood.
        assert!((at(&mut est, &mut out, 0.5 - 0.02, -0.1) - (4.0 - 1.5 * (-1.0f64).exp())).abs() < 1e-7);
        est.reset();
        assert!((at(&mut est, &mut out, 0.5, 0.1) - 4.0).abs() < 1e-7);
        // Without a breakaway distance the band is gone once the joint slides.
        let g = Friction { breakaway_distance: 0.0, ..f };
        let mut est = StictionDeadband::new(Box::new(Echo(1)), &[g], 0.5).unwrap();
        at(&mut est, &mut out, 0.5, 0.0);
        assert!((at(&mut est, &mut out, 0.505, 0.1) - 4.0).abs() < 1e-7);
        assert!(Friction { breakaway_distance: -1.0, ..f }.validate().unwrap_err().contains("breakaway_distance"));
    }

    #[test]
    fn no_friction_is_a_pass_through_and_bad_input_is_an_error() {
        let direct = Box::new(Direct::new(1, 10.0, 1000.0).unwrap());
        let w = StictionDeadband::wrap(direct, &[Friction::default()], DEFAULT_FRACTION).unwrap();
        assert_eq!(w.algorithm(), "direct");
        let direct = Box::new(Direct::new(1, 10.0, 1000.0).unwrap());
        assert!(StictionDeadband::wrap(direct, &[Friction::default()], f64::NAN).is_err());
        let f = Friction { coulomb_pos: 1.0, ..Default::default() };
        assert!(StictionDeadband::new(Box::new(Echo(2)), &[f], 0.5).is_err());
        assert!(StictionDeadband::new(Box::new(Echo(1)), &[f], -1.0).is_err());
    }
}
