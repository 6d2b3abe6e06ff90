//! Joint friction models.
//!
//! Sign convention: the returned torque is what the drive must supply to overcome
//! friction, i.e. it has the sign of `q̇`; the measured / commanded joint torque is
//! `τ = M q̈ + C q̇ + g + τ_f + …`.
//!
//! `τ_f(q̇) = c(q̇) · tanh(q̇ / velocity_scale) + d(q̇) · q̇ + sigmoid(q̇)` with
//! `c = coulomb_pos` and `d = viscous_pos` for `q̇ ≥ 0`, `coulomb_neg` / `viscous_neg` for
//! `q̇ < 0` (magnitudes, all ≥ 0). The tanh replaces `sign(q̇)` so the model is continuous
//! at standstill (an estimator fed with a noisy `q̇ ≈ 0` must not flip by 2·coulomb).
//! The optional sigmoid term is the model of Gaz et al., RA-L 2019 (Franka Panda):
//! `φ1 / (1 + e^{−φ2 (q̇ + φ3)}) − φ1 / (1 + e^{−φ2 φ3})`, zero at `q̇ = 0`.
use serde::{Deserialize, Serialize};

/// Default transition velocity of the smoothed Coulomb term, rad/s (or m/s): at
/// |q̇| = 3·scale the Coulomb term reaches 99.5 % of its value.
pub const DEFAULT_VELOCITY_SCALE: f64 = 0.01;

fn default_velocity_scale() -> f64 {
    DEFAULT_VELOCITY_SCALE
}

/// Friction parameters of one joint. All zero = no friction.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Friction {
    /// Coulomb torque for positive velocity, N·m (≥ 0).
    #[serde(default)]
    pub coulomb_pos: f64,
    /// Coulomb torque magnitude for negative velocity, N·m (≥ 0; the torque is −coulomb_neg).
    #[serde(default)]
    pub coulomb_neg: f64,
    /// Viscous coefficient for positive velocity, N·m·s/rad (≥ 0).
    #[serde(default)]
    pub viscous_pos: f64,
    /// Viscous coefficient for negative velocity, N·m·s/rad (≥ 0).
    #[serde(default)]
    pub viscous_neg: f64,
    /// Velocity scale of the tanh Coulomb transition, rad/s (> 0).
    #[serde(default = "default_velocity_scale")]
    pub velocity_scale: f64,
    /// Optional sigmoid (Gaz et al. 2019) term; `stribeck` is accepted as an alias.
    #[serde(default, alias = "stribeck")]
    pub sigmoid: Option<Sigmoid>,
    /// How far a joint moves after leaving rest before its friction is the sliding model's,
    /// rad (or m); 0: at once. Not part of the torque model: the stiction dead-zone keeps
    /// part of its band over this distance (`estimator::stiction`).
    #[serde(default, skip_serializing_if = "is_zero")]
    pub breakaway_distance: f64,
}

fn is_zero(v: &f64) -> bool {
    *v == 0.0
}

impl Default for Friction {
    fn default() -> Self {
        Friction {
            coulomb_pos: 0.0,
            coulomb_neg: 0.0,
            viscous_pos: 0.0,
            viscous_neg: 0.0,
            velocity_scale: DEFAULT_VELOCITY_SCALE,
            sigmoid: None,
            breakaway_distance: 0.0,
        }
    }
}

/// `φ1 / (1 + exp(−φ2 (q̇ + φ3))) − φ1 / (1 + exp(−φ2 φ3))`.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Sigmoid {
    /// Amplitude, N·m.
    pub phi1: f64,
    /// Steepness, s/rad.
    pub phi2: f64,
    /// Velocity offset, rad/s.
    pub phi3: f64,
}

impl Sigmoid {
    #[inline]
    pub fn eval(&self, qd: f64) -> f64 {
        let s = |x: f64| self.phi1 / (1.0 + (-self.phi2 * x).exp());
        s(qd + self.phi3) - s(self.phi3)
    }
}

impl Friction {
    /// Check every parameter; the message names the offending field.
    pub fn validate(&self) -> Result<(), String> {
        let nonneg = [
            ("coulomb_pos", self.coulomb_pos),
            ("coulomb_neg", self.coulomb_neg),
            ("viscous_pos", self.viscous_pos),
            ("viscous_neg", self.viscous_neg),
        ];
        for (name, v) in nonneg {
            if !v.is_finite() || v < 0.0 {
                return Err(format!("{name} = {v}: must be finite and >= 0"));
            }
        }
        if !(self.breakaway_distance.is_finite() && self.breakaway_distance >= 0.0) {
            return Err(format!("breakaway_distance = {}: must be finite and >= 0", self.breakaway_distance));
        }
        if !self.velocity_scale.is_finite() || self.velocity_scale <= 0.0 {
            return Err(format!("velocity_scale = {}: must be finite and > 0", self.velocity_scale));
        }
        if let Some(s) = &self.sigmoid {
            for (name, v) in [("phi1", s.phi1), ("phi2", s.phi2), ("phi3", s.phi3)] {
                if !v.is_finite() {
                    return Err(format!("sigmoid.{name} = {v}: must be finite"));
                }
            }
        }
        Ok(())
    }

    /// Friction torque at joint velocity `qd` (see the module doc).
    #[inline]
    pub fn torque(&self, qd: f64) -> f64 {
        let (c, d) = if qd >= 0.0 { (self.coulomb_pos, self.viscous_pos) } else { (self.coulomb_neg, self.viscous_neg) };
        let mut t = c * (qd / self.velocity_scale).tanh() + d * qd;
        if let Some(s) = &self.sigmoid {
            t += s.eval(qd);
        }
        t
    }
}

/// Friction torque of one joint at velocity `qd`.
#[inline]
pub fn friction_torque(friction: &Friction, qd: f64) -> f64 {
    friction.torque(qd)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn continuous_and_asymmetric() {
        let f = Friction { coulomb_pos: 2.0, coulomb_neg: 1.0, viscous_pos: 0.5, viscous_neg: 0.25, ..Default::default() };
        assert_eq!(f.torque(0.0), 0.0);
        assert!((f.torque(1e-9) - f.torque(-1e-9)).abs() < 1e-6);
        assert!((f.torque(1.0) - 2.5).abs() < 1e-9);
        assert!((f.torque(-1.0) + 1.25).abs() < 1e-9);
    }

    #[test]
    fn gaz_sigmoid_is_zero_at_rest_and_saturates() {
        // Panda joint 1 (Gaz et al. 2019).
        let s = Sigmoid { phi1: 0.54615, phi2: 5.1181, phi3: 0.039533 };
        assert!(s.eval(0.0).abs() < 1e-15);
        let c0 = 0.54615 / (1.0 + (-5.1181f64 * 0.039533).exp());
        assert!((s.eval(100.0) - (0.54615 - c0)).abs() < 1e-9);
        assert!((s.eval(-100.0) + c0).abs() < 1e-9);
    }
}
