//! The simulated drive's joint position loop (cyclic synchronous position mode).
//!
//! τ_motor = sat( Kp (q_target − q_enc) + Kd (q̇_target − q̇) + ĝ(q_enc) )
//!
//! * `q_enc` is the drive's own (quantised) encoder position; `q̇` is the drive's
//!   velocity estimate, modelled as the true joint velocity (a real drive runs a
//!   high-rate observer on its motor encoder, far better than the 1 kHz difference it
//!   reports upstream).
//! * ĝ is gravity from the NOMINAL model (the catalogue model a drive vendor ships), not
//!   the simulated robot's true one, so the mass mismatch shows in the tracking error
//!   and in the torque, as on a real arm.
//! * The loop runs once per control period and its torque is held over the period
//!   (zero-order hold): the torque a sample reports is exactly the torque that acted
//!   over `[t_k, t_k + period)`, so an estimator's error is model mismatch and noise,
//!   not a reporting lag.

use crate::model::{gravity, Data, Model};

pub struct PositionLoop {
    pub kp: Vec<f64>,
    pub kd: Vec<f64>,
    pub torque_limit: Vec<f64>,
    pub gravity_compensation: bool,
    pub enabled: bool,
    nominal_data: Data,
}

impl PositionLoop {
    pub fn new(nominal: &Model, kp: Vec<f64>, kd: Vec<f64>, torque_limit: Vec<f64>, gravity_compensation: bool, enabled: bool) -> Self {
        PositionLoop { kp, kd, torque_limit, gravity_compensation, enabled, nominal_data: Data::new(nominal) }
    }

    /// Writes the motor torque into `out`. Returns whether any joint saturated.
    pub fn torque(&mut self, nominal: &Model, q_enc: &[f64], qd: &[f64], q_target: &[f64], qd_target: &[f64], out: &mut [f64]) -> bool {
        if !self.enabled {
            out.fill(0.0);
            return false;
        }
        if self.gravity_compensation {
            let g = gravity(nominal, &mut self.nominal_data, q_enc);
            out.copy_from_slice(g.as_slice());
        } else {
            out.fill(0.0);
        }
        let mut saturated = false;
        for i in 0..out.len() {
            let t = out[i] + self.kp[i] * (q_target[i] - q_enc[i]) + self.kd[i] * (qd_target[i] - qd[i]);
            let lim = self.torque_limit[i];
            let c = t.clamp(-lim, lim);
            saturated |= c != t;
            out[i] = c;
        }
        saturated
    }
}
