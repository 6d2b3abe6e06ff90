//! The collision rules: a limit that must be exceeded *continuously* for a persistence
//! time, measured in the samples' source time (paper 003: |F| > 35 N for 10 ms). Using
//! source time, not arrival time, makes the verdict the same live, on replay at any
//! speed and in the offline `estimate` command.

/// Slack on the persistence comparison. Source times like 5.010 − 5.000 are not exact in
/// binary floating point (0.00999999999999979); one nanosecond is far below any sample
/// period, so "exactly at the boundary" holds as the rule intends.
const TIME_EPS: f64 = 1e-9;

/// Most joints a torque detector tracks without allocating.
pub const MAX_JOINTS: usize = 32;

/// How long a condition has held, in source time.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct PersistenceTimer {
    /// Source time of the first sample of the current run of exceeding samples.
    since: Option<f64>,
    last_t: f64,
}

impl PersistenceTimer {
    /// Feeds one sample: `over` says whether it exceeds the limit. Returns how long the
    /// limit has been exceeded continuously (0 for the first exceeding sample), or None
    /// when this sample does not exceed it.
    pub fn update(&mut self, t: f64, over: bool) -> Option<f64> {
        // A non-finite time cannot advance the clock: keep the last one.
        let t = if t.is_finite() { t } else { self.last_t };
        if !over {
            self.since = None;
            self.last_t = t;
            return None;
        }
        let since = match self.since {
            None => t,
            // Source time went backwards (a looping replay, a restarted source): keep the
            // duration already accumulated instead of losing or inflating it.
            Some(s) if t < self.last_t => t - (self.last_t - s),
            Some(s) => s,
        };
        self.since = Some(since);
        self.last_t = t;
        Some(t - since)
    }

    pub fn reset(&mut self) {
        *self = PersistenceTimer::default();
    }

    /// Duration of the current run of exceeding samples (0 when none).
    pub fn elapsed(&self) -> f64 {
        self.since.map_or(0.0, |s| self.last_t - s)
    }
}

/// |F|: the norm of the force part [fx, fy, fz] of a wrench. A wrench shorter than three
/// values has no force to judge and gives NaN, which every rule treats as exceeding.
pub fn force_norm(wrench: &[f64]) -> f64 {
    if wrench.len() < 3 {
        return f64::NAN;
    }
    (wrench[0] * wrench[0] + wrench[1] * wrench[1] + wrench[2] * wrench[2]).sqrt()
}

/// |F| > limit for at least `persistence_s` of source time.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct CollisionRule {
    pub force_limit_n: f64,
    pub persistence_s: f64,
}

impl Default for CollisionRule {
    /// Paper 003: the front of the neck (35 N), 10 ms.
    fn default() -> Self {
        CollisionRule { force_limit_n: 35.0, persistence_s: 0.010 }
    }
}

impl CollisionRule {
    pub fn validate(&self) -> Result<(), String> {
        if !(self.force_limit_n.is_finite() && self.force_limit_n > 0.0) {
            return Err(format!("force limit must be a positive number of N, got {}", self.force_limit_n));
        }
        if !(self.persistence_s.is_finite() && self.persistence_s >= 0.0) {
            return Err(format!("persistence must be a non-negative number of s, got {}", self.persistence_s));
        }
        Ok(())
    }
}

/// The stateful collision flag: true while the rule holds, not latched (latching is the
/// safety monitor's business). Also the `collision` column of `wrenchflow estimate`.
#[derive(Debug, Clone, PartialEq)]
pub struct CollisionDetector {
    rule: CollisionRule,
    timer: PersistenceTimer,
    last_norm: f64,
    holding: bool,
}

impl CollisionDetector {
    pub fn new(rule: CollisionRule) -> Self {
        CollisionDetector { rule, timer: PersistenceTimer::default(), last_norm: 0.0, holding: false }
    }

    pub fn rule(&self) -> CollisionRule {
        self.rule
    }

    /// One wrench sample [fx, fy, fz, mx, my, mz] at source time `t`, s.
    pub fn update(&mut self, t: f64, wrench: &[f64]) -> bool {
        self.update_norm(t, force_norm(wrench))
    }

    /// The same with |F| already computed. A non-finite |F| counts as exceeding: an
    /// estimate we cannot read must not look like "no contact".
    pub fn update_norm(&mut self, t: f64, norm: f64) -> bool {
        self.last_norm = norm;
        let over = norm.is_nan() || norm > self.rule.force_limit_n;
        self.holding = match self.timer.update(t, over) {
            Some(elapsed) => elapsed + TIME_EPS >= self.rule.persistence_s,
            None => false,
        };
        self.holding
    }

    /// The rule holds at the last sample.
    pub fn holding(&self) -> bool {
        self.holding
    }
    /// |F| of the last sample.
    pub fn last_norm(&self) -> f64 {
        self.last_norm
    }
    /// How long |F| has been above the limit, s of source time.
    pub fn elapsed(&self) -> f64 {
        self.timer.elapsed()
    }
    pub fn reset(&mut self) {
        self.timer.reset();
        self.holding = false;
        self.last_norm = 0.0;
    }
}

/// |τ_ext,j| > limit_j for at least `persistence_s`, per joint.
#[derive(Debug, Clone, PartialEq)]
pub struct JointTorqueRule {
    /// N·m per joint; a single value applies to every joint; empty disables the rule.
    pub limits: Vec<f64>,
    pub persistence_s: f64,
}

impl JointTorqueRule {
    pub fn disabled() -> Self {
        JointTorqueRule { limits: Vec::new(), persistence_s: 0.010 }
    }

    /// A fraction of the robot's joint torque limits.
    pub fn from_torque_limits(torque_limits: &[f64], fraction: f64, persistence_s: f64) -> Self {
        JointTorqueRule { limits: torque_limits.iter().map(|l| l * fraction).collect(), persistence_s }
    }

    pub fn enabled(&self) -> bool {
        !self.limits.is_empty()
    }

    /// The limit of joint `j`, or None when the rule has no value for it.
    pub fn limit(&self, j: usize) -> Option<f64> {
        match self.limits.len() {
            0 => None,
            1 => Some(self.limits[0]),
            _ => self.limits.get(j).copied(),
        }
    }

    /// Checks a sample's joint count against the limits (a flat limit fits any count).
    pub fn check_len(&self, n: usize) -> Result<(), String> {
        if n > MAX_JOINTS {
            return Err(format!("{n} joint torques, at most {MAX_JOINTS} supported"));
        }
        if self.limits.len() > 1 && n != self.limits.len() {
            return Err(format!("{n} joint torques, the limits are for {} joints", self.limits.len()));
        }
        Ok(())
    }

    pub fn validate(&self) -> Result<(), String> {
        if self.limits.len() > MAX_JOINTS {
            return Err(format!("{} joint torque limits, at most {MAX_JOINTS} supported", self.limits.len()));
        }
        if let Some(l) = self.limits.iter().find(|l| !l.is_finite() || **l <= 0.0) {
            return Err(format!("joint torque limits must be positive numbers of N·m, got {l}"));
        }
        if !(self.persistence_s.is_finite() && self.persistence_s >= 0.0) {
            return Err(format!("persistence must be a non-negative number of s, got {}", self.persistence_s));
        }
        Ok(())
    }
}

/// Which joint broke its limit and by how much.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct JointExcess {
    pub joint: usize,
    pub tau: f64,
    pub limit: f64,
    /// How long it has been above, s.
    pub elapsed: f64,
}

/// Per-joint persistence timers, preallocated (no allocation per sample).
#[derive(Debug, Clone, PartialEq)]
pub struct JointTorqueDetector {
    rule: JointTorqueRule,
    timers: [PersistenceTimer; MAX_JOINTS],
    /// The joint furthest over its limit at the last sample (whether or not it persisted).
    over: Option<JointExcess>,
}

impl JointTorqueDetector {
    pub fn new(rule: JointTorqueRule) -> Self {
        JointTorqueDetector { rule, timers: [PersistenceTimer::default(); MAX_JOINTS], over: None }
    }

    pub fn rule(&self) -> &JointTorqueRule {
        &self.rule
    }

    /// One sample of τ_ext at source time `t`. Returns the joint for which the rule
    /// holds (the one furthest over its limit), or None. Joints beyond MAX_JOINTS or
    /// without a limit are not judged here: the caller rejects such samples first
    /// with `JointTorqueRule::check_len`. A non-finite τ counts as exceeding.
    pub fn update(&mut self, t: f64, tau: &[f64]) -> Option<JointExcess> {
        if !self.rule.enabled() {
            return None;
        }
        let mut worst: Option<(f64, JointExcess)> = None;
        let mut over_worst: Option<(f64, JointExcess)> = None;
        for (j, &tj) in tau.iter().enumerate().take(MAX_JOINTS) {
            let Some(limit) = self.rule.limit(j) else { break };
            let over = tj.is_nan() || tj.abs() > limit;
            let elapsed = self.timers[j].update(t, over);
            let ratio = if tj.is_finite() { tj.abs() / limit } else { f64::INFINITY };
            if let Some(e) = elapsed {
                let x = JointExcess { joint: j, tau: tj, limit, elapsed: e };
                if over_worst.is_none_or(|(r, _)| ratio > r) {
                    over_worst = Some((ratio, x));
                }
                if e + TIME_EPS >= self.rule.persistence_s && worst.is_none_or(|(r, _)| ratio > r) {
                    worst = Some((ratio, x));
                }
            }
        }
        // Joints the sample no longer carries cannot keep a run of excess going.
        for timer in self.timers.iter_mut().skip(tau.len()) {
            timer.reset();
        }
        self.over = over_worst.map(|(_, x)| x);
        worst.map(|(_, x)| x)
    }

    /// The joint furthest over its limit at the last sample, persisted or not.
    pub fn over(&self) -> Option<JointExcess> {
        self.over
    }

    pub fn reset(&mut self) {
        for t in self.timers.iter_mut() {
            t.reset();
        }
        self.over = None;
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn run(det: &mut CollisionDetector, t0: f64, dt: f64, n: usize, f: f64) -> Vec<bool> {
        (0..n).map(|i| det.update(t0 + i as f64 * dt, &[f, 0.0, 0.0, 0.0, 0.0, 0.0])).collect()
    }

    #[test]
    fn exactly_at_the_boundary_holds() {
        let mut d = CollisionDetector::new(CollisionRule::default());
        // Over at 5.000 … 5.010: 10 ms continuously at the 11th sample.
        let flags = run(&mut d, 5.0, 0.001, 11, 36.0);
        assert!(flags[..10].iter().all(|f| !f), "{flags:?}");
        assert!(flags[10]);
    }

    #[test]
    fn not_latched_and_resets_below_the_limit() {
        let mut d = CollisionDetector::new(CollisionRule::default());
        assert!(run(&mut d, 0.0, 0.001, 20, 50.0)[19]);
        assert!(!d.update(0.020, &[1.0, 0.0, 0.0, 0.0, 0.0, 0.0]));
        // A fresh run of excess starts from zero.
        assert!(!run(&mut d, 0.021, 0.001, 5, 50.0).iter().any(|f| *f));
    }

    #[test]
    fn exactly_the_limit_is_not_over() {
        let mut d = CollisionDetector::new(CollisionRule::default());
        assert!(!run(&mut d, 0.0, 0.001, 50, 35.0).iter().any(|f| *f));
    }

    #[test]
    fn non_finite_counts_as_over_and_time_backwards_keeps_duration() {
        let mut d = CollisionDetector::new(CollisionRule { force_limit_n: 35.0, persistence_s: 0.0 });
        assert!(d.update(0.0, &[f64::NAN, 0.0, 0.0]));
        assert!(d.update(0.0, &[]));
        let mut d = CollisionDetector::new(CollisionRule::default());
        run(&mut d, 1.0, 0.001, 6, 40.0); // 5 ms accumulated
        assert!(!d.update(0.0, &[40.0, 0.0, 0.0])); // time jumped back: still 5 ms
        assert!((d.elapsed() - 0.005).abs() < 1e-12);
        assert!(d.update(0.005, &[40.0, 0.0, 0.0]));
    }

    #[test]
    fn joint_rule_per_joint_with_flat_limit() {
        let mut d = JointTorqueDetector::new(JointTorqueRule { limits: vec![10.0], persistence_s: 0.010 });
        for i in 0..10 {
            // Joint 1 over for 9 ms, joint 0 over every other sample: no persistence.
            let j0 = if i % 2 == 0 { 20.0 } else { 0.0 };
            assert_eq!(d.update(i as f64 * 0.001, &[j0, -11.0, 0.0]), None);
        }
        let x = d.update(0.010, &[0.0, -11.0, 0.0]).unwrap();
        assert_eq!(x.joint, 1);
        assert_eq!(x.tau, -11.0);
        assert!((x.elapsed - 0.010).abs() < 1e-9);
    }
}
