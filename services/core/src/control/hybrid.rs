//! The hybrid position/force controller: one `step` per wrench sample, producing the
//! joint position target (and velocity feed-forward) of a cyclic-synchronous-position
//! drive.
//!
//! # Law
//!
//! The arm is position-controlled, so force is controlled *through* its position loop
//! (explicit force control / admittance style): on each force axis the PI law of
//! [`super::pi`] turns the force error into a velocity along that axis,
//!
//!   v_f = K_p e + K_i ∫e + Ḟ_r / k̂,   e = F_r − F_applied,
//!
//! which the IK integrates into the position target. Through the stiff contact the
//! force follows the commanded penetration, F ≈ k_s x (k_s: contact in series with the
//! position loop's own compliance), so the proportional term alone closes an *integral*
//! force loop with crossover ω_c = k_s K_p, and K_i adds a second integrator that removes
//! the error of a slowly drifting offset (the arm's gravity-model error and the friction
//! changing along the path), with its zero at ω_c/4 so it costs ~14° of phase. The only
//! feed-forward of the set-point that makes sense for a velocity output is that of its
//! rate: while the set-point ramps at Ḟ_r after contact, v = Ḟ_r/k̂ is the velocity that
//! would produce the ramp on a spring of the assumed stiffness.
//!
//! Bandwidth: the defaults give ω_c = 2 rad/s (0.3 Hz) on the UR5 of the built-in
//! contact, whose series stiffness is ≈ 1.5·10³ N/m — the drive's position loop
//! (J Kp⁻¹ Jᵀ ≈ 6.4·10⁻⁴ m/N along z) is far softer than the 2·10⁴ N/m plane, see
//! [`ControllerConfig::default`]. The loop's dominant lag is the momentum observer (its
//! published stage: K = 150/s plus a 20 Hz low-pass, ≈ 18 ms, ≈ 2° at ω_c); the arm-on-contact resonance (tens of rad/s,
//! damped by the drive) and the 1–2 ms sample delays are further out, leaving ≈ 70° of
//! phase margin. The margin survives a much stiffer plant: a rigid arm on the bare
//! 2·10⁴ N/m plane multiplies ω_c by 13 (26 rad/s, on the observer pole, ≈ 35° left);
//! the closed-loop test runs a 16× stiffer drive. The low bandwidth is deliberate: the
//! virtual sensor's artefacts (the friction sign change at the turning points, paper
//! 003 Fig. 16) are faster than ω_c and are not chased, while the path's disturbances
//! (a stroke lasts 2.3 s) are slow enough to be rejected.
//!
//! # Phases
//!
//! `Idle` → `Approach` (move along the set-point direction at the approach speed until
//! |F| on the force axes exceeds the contact threshold) → `Settle` (force loop on, the
//! set-point ramps from the contact force to F_d; position axes hold) → `Path` (the
//! position axes follow the back-and-forth line). A protective stop, a stale or invalid
//! wrench, or an estimator not yet warmed up holds (no new command) and resets the
//! integrators; motion resumes only with a new approach from the measured pose, once the
//! stop is reset.
//!
//! # Frames
//!
//! The task frame is the tool frame at the start of the approach, frozen for the whole
//! contact (orientation axes that are position-controlled keep that orientation, so the
//! frozen frame and the tool frame coincide). Force set-points are the wrench the tool
//! *applies* to the environment, in the task frame: 40 N along +tool-z presses along +z.
//! The estimated wrench on the wire is the external wrench acting *on* the arm, so
//! F_applied = −R_tᵀ F_ext.
//!
//! The position axes close a kinematic loop (CLIK) on the commanded pose FK(q_cmd), not
//! on the measured one: the measured pose is deflected by the very contact force being
//! controlled, and regulating it away would fight the force loop.

use nalgebra::{DMatrix, Matrix3, Vector3, Vector6};

use super::axes::{Axis, AxisSet};
use super::gate::SafetyGate;
use super::ik::{IkInfo, IkIntegrator, JointLimits};
use super::path::{LinePath, PathPoint};
use super::pi::{Pi, PiGains};
use crate::mapping::DampingConfig;
use crate::model::{frame_jacobian, frame_placement, Data, Model, Robot};
use crate::msg::{JointCommand, SafetyState, Wrench};
use crate::time::ClockCheck;

/// Everything the controller is configured with. See `Default` for the reasoning behind
/// each default.
#[derive(Debug, Clone, PartialEq)]
pub struct ControllerConfig {
    /// Force-controlled task axes (tool frame); the others are position-controlled.
    pub force_axes: AxisSet,
    /// Applied wrench set-point in the task frame (N, N·m); only force axes are used.
    pub setpoint: [f64; 6],
    /// PI on linear force axes, (m/s)/N.
    pub force_gains: PiGains,
    /// PI on moment axes, (rad/s)/(N·m).
    pub moment_gains: PiGains,
    /// Peak rate of the (smoothstep) set-point ramp after contact, N/s (N·m/s on moment axes).
    pub setpoint_rate: f64,
    /// Assumed series stiffness for the set-point-rate feed-forward, N/m (0: no
    /// feed-forward). Moment axes use no feed-forward.
    pub stiffness_estimate: f64,
    /// Speed along the set-point direction while approaching, m/s.
    pub approach_speed: f64,
    /// |F| on the force axes that ends the approach, N.
    pub contact_threshold: f64,
    /// The path starts once |e| ≤ this on every force axis for `settle_s`, N.
    pub settle_tolerance: f64,
    pub settle_s: f64,
    /// Tool-frame axis of the back-and-forth line (linear, not a force axis).
    pub path_axis: Axis,
    /// Stroke length, m (the line runs from the contact point to +stroke and back).
    pub stroke: f64,
    /// Cruise speed, m/s.
    pub speed: f64,
    /// Peak acceleration of the turning blends, m/s².
    pub path_accel: f64,
    /// CLIK gain on position-axis pose error, 1/s.
    pub clik_gain: f64,
    /// DLS damping of the IK.
    pub damping: DampingConfig,
    /// Fraction of each joint's velocity limit the target may use.
    pub velocity_fraction: f64,
    /// Distance kept from the joint position limits, rad.
    pub limit_margin: f64,
    /// Largest |q_cmd − q| per joint, rad: bounds what a wrong force estimate can make the
    /// position loop push with.
    pub max_deviation: f64,
    /// A wrench sample arriving more than this after the previous one is stale, s.
    pub stale_after: f64,
    /// Time step used for the first sample after a (re)start, s.
    pub period: f64,
}

impl Default for ControllerConfig {
    fn default() -> Self {
        // Series stiffness seen by the force loop on the UR5 at home with the shared
        // recordings' drive gains (Kp 800/800/800/200/200/50 N·m/rad): the position
        // loop's compliance J Kp⁻¹ Jᵀ along z is 6.4·10⁻⁴ m/N (1.6·10³ N/m), in series
        // with the 2·10⁴ N/m plane: ≈ 1.5·10³ N/m. The arm, not the surface, dominates.
        let k_series = 1.5e3;
        // 2 rad/s (0.3 Hz): the estimator's artefacts (friction sign change at the
        // turns) are faster than this and are not chased; the path disturbances (a
        // stroke takes 2.3 s) are slower and are rejected.
        let omega_c = 2.0;
        let kp = omega_c / k_series;
        ControllerConfig {
            force_axes: AxisSet::of(&[Axis::Z]),
            setpoint: [0.0, 0.0, 40.0, 0.0, 0.0, 0.0],
            force_gains: PiGains {
                kp,
                ki: kp * omega_c / 4.0,
                // 50 mm/s: fast enough to recover a lift-off, slow enough that a wrong
                // estimate cannot slam the tool into the surface.
                u_max: 0.05,
                i_max: 0.02,
                k_aw: omega_c,
            },
            // Moments: the same crossover on the wrist drives' ~50 N·m/rad.
            moment_gains: PiGains { kp: omega_c / 50.0, ki: omega_c / 50.0 * omega_c / 4.0, u_max: 0.2, i_max: 0.1, k_aw: omega_c },
            setpoint_rate: 40.0,
            stiffness_estimate: k_series,
            approach_speed: 0.01,
            contact_threshold: 5.0,
            settle_tolerance: 3.0,
            settle_s: 0.5,
            path_axis: Axis::X,
            stroke: 0.2,
            speed: 0.1,
            path_accel: 0.5,
            clik_gain: 20.0,
            damping: DampingConfig { epsilon: 0.04, lambda_max: 0.04 },
            velocity_fraction: 0.5,
            limit_margin: 0.02,
            max_deviation: 0.1,
            stale_after: 0.05,
            period: 1e-3,
        }
    }
}

impl ControllerConfig {
    /// Checks the configuration; errors name the field.
    pub fn validate(&self) -> Result<(), String> {
        if self.force_axes.is_empty() {
            return Err("force_axes is empty (no force-controlled axis)".into());
        }
        if !self.path_axis.is_linear() {
            return Err(format!("path axis {} must be a linear axis (x, y or z)", self.path_axis));
        }
        if self.force_axes.contains(self.path_axis) {
            return Err(format!("path axis {} is also a force axis", self.path_axis));
        }
        crate::msg::check_finite("setpoint", &self.setpoint)?;
        self.force_gains.validate("force_gains")?;
        self.moment_gains.validate("moment_gains")?;
        let pos = |name: &str, v: f64| {
            if v.is_finite() && v > 0.0 {
                Ok(())
            } else {
                Err(format!("{name} = {v} must be finite and > 0"))
            }
        };
        let nonneg = |name: &str, v: f64| {
            if v.is_finite() && v >= 0.0 {
                Ok(())
            } else {
                Err(format!("{name} = {v} must be finite and >= 0"))
            }
        };
        pos("setpoint_rate", self.setpoint_rate)?;
        nonneg("stiffness_estimate", self.stiffness_estimate)?;
        nonneg("approach_speed", self.approach_speed)?;
        pos("contact_threshold", self.contact_threshold)?;
        pos("settle_tolerance", self.settle_tolerance)?;
        nonneg("settle_s", self.settle_s)?;
        nonneg("clik_gain", self.clik_gain)?;
        pos("damping.epsilon", self.damping.epsilon)?;
        nonneg("damping.lambda_max", self.damping.lambda_max)?;
        pos("velocity_fraction", self.velocity_fraction)?;
        nonneg("limit_margin", self.limit_margin)?;
        pos("max_deviation", self.max_deviation)?;
        pos("stale_after", self.stale_after)?;
        pos("period", self.period)?;
        LinePath::new(self.stroke, self.speed, self.path_accel)?;
        Ok(())
    }
}

/// Where the controller is.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Phase {
    /// Waiting for a valid, warmed-up wrench with the safety state running.
    Idle,
    Approach,
    Settle,
    Path,
    /// Protective stop: holding until the stop is reset.
    Stopped,
}

impl Phase {
    pub fn name(self) -> &'static str {
        match self {
            Phase::Idle => "idle",
            Phase::Approach => "approach",
            Phase::Settle => "settle",
            Phase::Path => "path",
            Phase::Stopped => "stopped",
        }
    }
}

/// Why a step produced no command.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum HoldReason {
    /// Protective stop (or no running safety state).
    Stopped,
    /// The estimator has not converged yet.
    NotWarmedUp,
    /// The sample came too long after the previous one.
    Stale,
    /// The sample was malformed or non-finite.
    Invalid,
}

impl HoldReason {
    pub fn name(self) -> &'static str {
        match self {
            HoldReason::Stopped => "stopped",
            HoldReason::NotWarmedUp => "not_warmed_up",
            HoldReason::Stale => "stale",
            HoldReason::Invalid => "invalid",
        }
    }
}

/// Result of a step.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Outcome {
    /// A new target is in [`HybridController::command`].
    Command,
    /// Nothing new: the drive keeps (holds) its last target.
    Hold(HoldReason),
}

/// A rejected sample. The controller holds after any of them except `OutOfOrder`.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum StepError {
    #[error("{0}")]
    Invalid(String),
    #[error("sample at t = {t} s is not after the previous one at {prev} s")]
    OutOfOrder { t: f64, prev: f64 },
}

impl StepError {
    pub fn cause(&self) -> &'static str {
        match self {
            StepError::Invalid(_) => "invalid",
            StepError::OutOfOrder { .. } => "out_of_order",
        }
    }
}

/// One step's input: the estimated external wrench on the arm at the tool, base frame,
/// and the measured joint position it came with.
#[derive(Debug, Clone, Copy)]
pub struct ControlInput<'a> {
    /// Source time, s.
    pub t: f64,
    pub q: &'a [f64],
    /// [fx, fy, fz, mx, my, mz], length 6.
    pub wrench: &'a [f64],
    /// The estimator has converged.
    pub warmed_up: bool,
}

/// What the last step saw and did, for status and tests.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct ControlState {
    /// Wrench applied by the tool, task frame.
    pub applied: [f64; 6],
    /// Current (ramped) set-point, task frame.
    pub setpoint: [f64; 6],
    /// Force error on the force axes (0 on the others).
    pub error: [f64; 6],
    /// Commanded task twist, task frame.
    pub twist: [f64; 6],
    pub path: PathPoint,
    pub ik: IkInfo,
    /// Time in the current phase, s.
    pub phase_time: f64,
}

/// The controller. Built once; `step` does not allocate.
pub struct HybridController {
    cfg: ControllerConfig,
    model: Model,
    data: Data,
    jac: DMatrix<f64>,
    ik: IkIntegrator,
    path: LinePath,
    pi: [Pi; 6],
    phase: Phase,
    running: bool,
    q_cmd: Vec<f64>,
    qd_cmd: Vec<f64>,
    clock: crate::time::SourceClock,
    /// The source's run: a new one (a looping source's wrap) starts the controller over.
    epoch: crate::stage::EpochWatch,
    r_task: Matrix3<f64>,
    p_start: Vector3<f64>,
    path_t: f64,
    setpoint_now: [f64; 6],
    ramp_from: [f64; 6],
    ramp_elapsed: f64,
    ramp_duration: f64,
    settled_for: f64,
    state: ControlState,
    /// Unit approach direction over the force axes (task frame, linear part only).
    approach_dir: [f64; 6],
    gate: SafetyGate,
}

impl HybridController {
    /// Builds the controller for `robot`; errors name the offending field.
    pub fn new(robot: &Robot, cfg: ControllerConfig) -> Result<Self, String> {
        cfg.validate()?;
        let model = robot.model.clone();
        let n = model.nv;
        let path = LinePath::new(cfg.stroke, cfg.speed, cfg.path_accel)?;
        let ik = IkIntegrator {
            damping: cfg.damping,
            limits: JointLimits::from_robot(robot),
            velocity_fraction: cfg.velocity_fraction,
            limit_margin: cfg.limit_margin,
        };
        let pi = std::array::from_fn(|i| Pi::new(if i < 3 { cfg.force_gains } else { cfg.moment_gains }));
        // Approach along the linear part of the set-point on the force axes; with no
        // linear force set-point there is nothing to approach (contact is assumed).
        let mut approach_dir = [0.0; 6];
        let norm: f64 = (0..3).filter(|&i| cfg.force_axes.contains_index(i)).map(|i| cfg.setpoint[i] * cfg.setpoint[i]).sum::<f64>().sqrt();
        if norm > 0.0 {
            for i in (0..3).filter(|&i| cfg.force_axes.contains_index(i)) {
                approach_dir[i] = cfg.setpoint[i] / norm;
            }
        }
        Ok(HybridController {
            data: Data::new(&model),
            jac: DMatrix::zeros(6, n),
            q_cmd: vec![0.0; n],
            qd_cmd: vec![0.0; n],
            model,
            ik,
            path,
            pi,
            phase: Phase::Idle,
            running: true,
            clock: crate::time::SourceClock::default(),
            epoch: crate::stage::EpochWatch::default(),
            r_task: Matrix3::identity(),
            p_start: Vector3::zeros(),
            path_t: 0.0,
            setpoint_now: [0.0; 6],
            ramp_from: [0.0; 6],
            ramp_elapsed: 0.0,
            ramp_duration: 0.0,
            settled_for: 0.0,
            state: ControlState::default(),
            approach_dir,
            gate: SafetyGate::default(),
            cfg,
        })
    }

    pub fn config(&self) -> &ControllerConfig {
        &self.cfg
    }
    pub fn n_joints(&self) -> usize {
        self.model.nv
    }
    pub fn phase(&self) -> Phase {
        self.phase
    }
    pub fn path(&self) -> &LinePath {
        &self.path
    }
    pub fn state(&self) -> &ControlState {
        &self.state
    }
    /// The last target: joint position and velocity feed-forward.
    pub fn command(&self) -> (&[f64], &[f64]) {
        (&self.q_cmd, &self.qd_cmd)
    }
    /// Integrator of each task axis' PI (output units).
    pub fn integrators(&self) -> [f64; 6] {
        std::array::from_fn(|i| self.pi[i].integrator())
    }
    /// Task frame (tool frame frozen at the start of the approach).
    pub fn task_frame(&self) -> (Vector3<f64>, Matrix3<f64>) {
        (self.p_start, self.r_task)
    }

    /// The safety gate: `false` on a protective stop (or when no running state is
    /// known); the controller holds until it is `true` again, then re-approaches.
    pub fn set_running(&mut self, running: bool) {
        if !running && self.running {
            self.hold_and_reset(Phase::Stopped);
        }
        if running && !self.running && self.phase == Phase::Stopped {
            self.phase = Phase::Idle;
        }
        self.running = running;
    }
    pub fn running(&self) -> bool {
        self.running
    }

    /// Requires a RUNNING SafetyState younger than `timeout_s` to move (`None`: no
    /// monitor required). Until the first such state the controller holds.
    pub fn require_safety_state(&mut self, timeout_s: Option<f64>) {
        self.gate = SafetyGate::new(timeout_s);
        if timeout_s.is_some() {
            self.set_running(false);
        }
    }

    /// Applies a SafetyState received at `now_s` (monotonic, s): running only in
    /// SAFETY_MODE_RUNNING; a stop missed between two states still re-approaches.
    pub fn on_safety_state(&mut self, s: &SafetyState, now_s: f64) {
        let change = self.gate.on_state(s, now_s);
        if change.missed_stop {
            self.set_running(false);
        }
        self.set_running(change.running);
    }

    /// Holds when the gate's last RUNNING state has gone stale by `now_s`.
    pub fn check_safety_state(&mut self, now_s: f64) {
        if !self.gate.fresh(now_s) {
            self.set_running(false);
        }
    }

    /// Forgets everything except the configuration and the safety gate.
    pub fn reset(&mut self) {
        self.hold_and_reset(if self.running { Phase::Idle } else { Phase::Stopped });
        self.clock.reset();
    }

    fn hold_and_reset(&mut self, phase: Phase) {
        for p in &mut self.pi {
            p.reset();
        }
        self.qd_cmd.fill(0.0);
        self.phase = phase;
        self.state.phase_time = 0.0;
        self.settled_for = 0.0;
        self.path_t = 0.0;
    }

    fn enter(&mut self, phase: Phase) {
        self.phase = phase;
        self.state.phase_time = 0.0;
    }

    /// One control step. `Ok(Outcome::Command)`: a new target is in
    /// [`Self::command`]. Holds (`Ok(Outcome::Hold)`) while stopped, not warmed up or
    /// after a stale gap; a malformed sample is an error and also holds.
    pub fn step(&mut self, x: &ControlInput<'_>) -> Result<Outcome, StepError> {
        let n = self.model.nv;
        let invalid = |this: &mut Self, msg: String| {
            this.hold_and_reset(if this.running { Phase::Idle } else { Phase::Stopped });
            Err(StepError::Invalid(msg))
        };
        if let Err(e) = crate::msg::check_len("q", x.q, n).and_then(|_| crate::msg::check_finite("q", x.q)) {
            return invalid(self, e);
        }
        if let Err(e) = crate::msg::check_len("wrench", x.wrench, 6).and_then(|_| crate::msg::check_finite("wrench", x.wrench)) {
            return invalid(self, e);
        }
        if !x.t.is_finite() {
            return invalid(self, format!("time {} is not finite", x.t));
        }
        let dt = match self.clock.check(x.t) {
            Err(prev) => return Err(StepError::OutOfOrder { t: x.t, prev }),
            // A gap, or the time base moved back for good (a stray stamp ahead): nothing
            // the controller integrates may span it.
            Ok(ClockCheck::After(dt)) if dt > self.cfg.stale_after => {
                self.hold_and_reset(if self.running { Phase::Idle } else { Phase::Stopped });
                return Ok(Outcome::Hold(HoldReason::Stale));
            }
            Ok(ClockCheck::Resync { .. }) => {
                self.hold_and_reset(if self.running { Phase::Idle } else { Phase::Stopped });
                return Ok(Outcome::Hold(HoldReason::Stale));
            }
            Ok(ClockCheck::After(dt)) => dt,
            Ok(ClockCheck::First) => self.cfg.period,
        };
        if !self.running {
            if self.phase != Phase::Stopped {
                self.hold_and_reset(Phase::Stopped);
            }
            return Ok(Outcome::Hold(HoldReason::Stopped));
        }
        if !x.warmed_up {
            if self.phase != Phase::Idle {
                self.hold_and_reset(Phase::Idle);
            }
            return Ok(Outcome::Hold(HoldReason::NotWarmedUp));
        }
        if matches!(self.phase, Phase::Idle | Phase::Stopped) {
            self.start_approach(x.q);
        }
        self.state.phase_time += dt;

        // Commanded pose and Jacobian at q_cmd (frame_jacobian also runs FK).
        let tool = self.model.tool_frame;
        frame_jacobian(&self.model, &mut self.data, &self.q_cmd, tool, &mut self.jac);
        let (p_cmd, r_cmd) = frame_placement(&self.model, &self.data, tool);

        // Applied wrench in the task frame.
        let rt = self.r_task.transpose();
        let f = rt * -Vector3::new(x.wrench[0], x.wrench[1], x.wrench[2]);
        let m = rt * -Vector3::new(x.wrench[3], x.wrench[4], x.wrench[5]);
        let applied = [f[0], f[1], f[2], m[0], m[1], m[2]];
        self.state.applied = applied;

        let axes = self.cfg.force_axes;
        let mut twist = [0.0f64; 6];

        // Force axes.
        if self.phase == Phase::Approach {
            let contact: f64 = axes.iter().map(|a| applied[a.index()].powi(2)).sum::<f64>().sqrt();
            if contact > self.cfg.contact_threshold || self.approach_dir.iter().all(|d| *d == 0.0) {
                // Bumpless transfer: the force law starts at the approach velocity,
                // the set-point ramps from what is measured now.
                let mut span: f64 = 0.0;
                for a in axes.iter() {
                    let i = a.index();
                    let target = self.cfg.setpoint[i];
                    self.ramp_from[i] = applied[i].clamp(target.min(0.0), target.max(0.0));
                    self.setpoint_now[i] = self.ramp_from[i];
                    span = span.max((target - self.ramp_from[i]).abs());
                    let v0 = self.cfg.approach_speed * self.approach_dir[i];
                    self.pi[i].preset(v0, 0.0, 0.0);
                }
                // A smoothstep peaks at 1.5× its mean rate: size it so the peak is
                // the configured rate.
                self.ramp_duration = 1.5 * span / self.cfg.setpoint_rate;
                self.ramp_elapsed = 0.0;
                self.settled_for = 0.0;
                self.enter(Phase::Settle);
            } else {
                for a in axes.iter() {
                    twist[a.index()] = self.cfg.approach_speed * self.approach_dir[a.index()];
                }
            }
        }
        if matches!(self.phase, Phase::Settle | Phase::Path) {
            // Smoothstep ramp of the set-point: its rate (the feed-forward) starts and
            // ends at zero, so the velocity command has no step at either end.
            self.ramp_elapsed += dt;
            let (sstep, ds) = smoothstep(self.ramp_elapsed, self.ramp_duration);
            let ramp_done = self.ramp_elapsed >= self.ramp_duration;
            let mut settled = true;
            for a in axes.iter() {
                let i = a.index();
                let span = self.cfg.setpoint[i] - self.ramp_from[i];
                self.setpoint_now[i] = self.ramp_from[i] + span * sstep;
                let ff = if a.is_linear() && self.cfg.stiffness_estimate > 0.0 { span * ds / self.cfg.stiffness_estimate } else { 0.0 };
                let e = self.setpoint_now[i] - applied[i];
                self.state.error[i] = e;
                settled &= e.abs() <= self.cfg.settle_tolerance;
                twist[i] = self.pi[i].step(e, ff, dt);
            }
            if self.phase == Phase::Settle {
                self.settled_for = if ramp_done && settled { self.settled_for + dt } else { 0.0 };
                if self.settled_for >= self.cfg.settle_s {
                    self.path_t = 0.0;
                    self.enter(Phase::Path);
                }
            }
        }
        for i in 0..6 {
            if !axes.contains_index(i) {
                self.state.error[i] = 0.0;
            }
        }
        self.state.setpoint = self.setpoint_now;

        // Position axes: path feed-forward plus CLIK on the commanded pose.
        let pp = if self.phase == Phase::Path {
            self.path_t += dt;
            self.path.sample(self.path_t)
        } else {
            PathPoint::default()
        };
        self.state.path = pp;
        let k = self.cfg.path_axis.index();
        let mut offset = Vector3::zeros();
        offset[k] = pp.s;
        let p_ref = self.p_start + self.r_task * offset;
        let e_lin = rt * (p_ref - p_cmd);
        let e_ang = rt * rotation_error(&self.r_task, &r_cmd);
        for i in 0..6 {
            if axes.contains_index(i) {
                continue;
            }
            let e = if i < 3 { e_lin[i] } else { e_ang[i - 3] };
            let ff = if i == k { pp.v } else { 0.0 };
            twist[i] = ff + self.cfg.clik_gain * e;
        }
        self.state.twist = twist;

        // Task twist → base axes → joints.
        let vl = self.r_task * Vector3::new(twist[0], twist[1], twist[2]);
        let va = self.r_task * Vector3::new(twist[3], twist[4], twist[5]);
        let v = Vector6::new(vl[0], vl[1], vl[2], va[0], va[1], va[2]);
        self.state.ik = self.ik.step(&self.jac, &v, dt, &mut self.q_cmd, &mut self.qd_cmd);
        // However wrong the estimate, the position loop never pushes with more than a
        // bounded tracking error.
        for i in 0..n {
            let lo = x.q[i] - self.cfg.max_deviation;
            let hi = x.q[i] + self.cfg.max_deviation;
            if self.q_cmd[i] < lo || self.q_cmd[i] > hi {
                self.q_cmd[i] = self.q_cmd[i].clamp(lo, hi);
            }
        }
        Ok(Outcome::Command)
    }

    /// (Re)starts from the measured pose: the commanded pose becomes the measured one
    /// and the task frame is frozen there.
    fn start_approach(&mut self, q: &[f64]) {
        self.q_cmd.copy_from_slice(q);
        self.qd_cmd.fill(0.0);
        crate::model::forward_kinematics(&self.model, &mut self.data, &self.q_cmd);
        let (p, r) = frame_placement(&self.model, &self.data, self.model.tool_frame);
        self.p_start = p;
        self.r_task = r;
        for p in &mut self.pi {
            p.reset();
        }
        self.setpoint_now = [0.0; 6];
        self.settled_for = 0.0;
        self.path_t = 0.0;
        self.state = ControlState::default();
        self.enter(Phase::Approach);
    }

    /// One step on a Wrench sample (the service's and the in-process loop's entry).
    pub fn step_wrench(&mut self, w: &Wrench) -> Result<Outcome, StepError> {
        let Some(h) = w.header.as_ref() else {
            self.hold_and_reset(if self.running { Phase::Idle } else { Phase::Stopped });
            return Err(StepError::Invalid("Wrench without header".into()));
        };
        if self.epoch.changed(h.epoch) {
            self.reset();
        }
        self.step(&ControlInput { t: h.source_time, q: &w.q, wrench: &w.wrench, warmed_up: w.warmed_up })
    }

    /// The JointCommand of the last step, answering the sample with `header`.
    pub fn joint_command(&self, header: Option<crate::msg::Header>, source: &str) -> JointCommand {
        JointCommand { header, q: self.q_cmd.clone(), qd: self.qd_cmd.clone(), source: source.to_string() }
    }

    /// One-line summary for a status detail.
    pub fn summary(&self) -> String {
        let a = self.cfg.force_axes;
        let f: Vec<String> =
            a.iter().map(|x| format!("{}={:.1}/{:.1}", x, self.state.applied[x.index()], self.state.setpoint[x.index()])).collect();
        format!("phase={} F[{}] s={:.3}", self.phase.name(), f.join(" "), self.state.path.s)
    }
}

/// Smooth 0→1 step over `duration` and its time derivative (3x² − 2x³).
fn smoothstep(t: f64, duration: f64) -> (f64, f64) {
    if duration.is_nan() || duration <= 0.0 || t >= duration {
        return (1.0, 0.0);
    }
    let x = (t / duration).clamp(0.0, 1.0);
    (x * x * (3.0 - 2.0 * x), 6.0 * x * (1.0 - x) / duration)
}

/// Rotation vector (small-angle) taking `r_cmd` to `r_ref`, base axes:
/// vee of the skew part of R_ref R_cmdᵀ, exact to second order in the error.
fn rotation_error(r_ref: &Matrix3<f64>, r_cmd: &Matrix3<f64>) -> Vector3<f64> {
    let e = r_ref * r_cmd.transpose();
    Vector3::new(e[(2, 1)] - e[(1, 2)], e[(0, 2)] - e[(2, 0)], e[(1, 0)] - e[(0, 1)]) * 0.5
}

#[cfg(test)]
#[allow(clippy::approx_constant)] // the scenarios' home pose is written as ±1.5708
mod tests {
    use super::*;

    const HOME: [f64; 6] = [0.0, -1.5708, 1.5708, -1.5708, -1.5708, 0.0];

    fn controller() -> HybridController {
        HybridController::new(&Robot::load("ur5").unwrap(), ControllerConfig::default()).unwrap()
    }

    fn input<'a>(t: f64, q: &'a [f64], w: &'a [f64]) -> ControlInput<'a> {
        ControlInput { t, q, wrench: w, warmed_up: true }
    }

    #[test]
    fn approaches_along_the_setpoint_direction() {
        let mut c = controller();
        let w = [0.0; 6];
        assert_eq!(c.step(&input(0.0, &HOME, &w)).unwrap(), Outcome::Command);
        assert_eq!(c.phase(), Phase::Approach);
        let (_, r) = c.task_frame();
        let mut q = HOME.to_vec();
        for k in 1..100 {
            c.step(&input(k as f64 * 1e-3, &q, &w)).unwrap();
            q.copy_from_slice(c.command().0);
        }
        // The commanded tool moved ~1 mm along +tool-z (≈ 0.01 m/s for 0.1 s).
        let robot = Robot::load("ur5").unwrap();
        let mut d = Data::new(&robot.model);
        crate::model::forward_kinematics(&robot.model, &mut d, &HOME);
        let (p0, _) = frame_placement(&robot.model, &d, robot.model.tool_frame);
        crate::model::forward_kinematics(&robot.model, &mut d, &q);
        let (p1, _) = frame_placement(&robot.model, &d, robot.model.tool_frame);
        let dz = r.transpose() * (p1 - p0);
        assert!((dz[2] - 0.001).abs() < 5e-5, "moved {dz:?}");
        assert!(dz[0].abs() < 1e-5 && dz[1].abs() < 1e-5);
    }

    #[test]
    fn contact_switches_to_force_control_bumplessly() {
        let mut c = controller();
        let (_, r) = {
            c.step(&input(0.0, &HOME, &[0.0; 6])).unwrap();
            c.task_frame()
        };
        // External force on the arm opposing +tool-z, 6 N: above the 5 N threshold.
        let f = r * Vector3::new(0.0, 0.0, -6.0);
        let w = [f[0], f[1], f[2], 0.0, 0.0, 0.0];
        c.step(&input(1e-3, &HOME, &w)).unwrap();
        assert_eq!(c.phase(), Phase::Settle);
        assert!((c.state().applied[2] - 6.0).abs() < 1e-9);
        // Velocity continuous at the switch: still ≈ the approach speed.
        assert!((c.state().twist[2] - 0.01).abs() < 2e-3, "twist {:?}", c.state().twist);
    }

    #[test]
    fn holds_on_stop_resets_and_reapproaches_after_reset() {
        let mut c = controller();
        let (_, r) = {
            c.step(&input(0.0, &HOME, &[0.0; 6])).unwrap();
            c.task_frame()
        };
        let f = r * Vector3::new(0.0, 0.0, -20.0);
        let w = [f[0], f[1], f[2], 0.0, 0.0, 0.0];
        let mut t = 0.0;
        for _ in 0..200 {
            t += 1e-3;
            assert_eq!(c.step(&input(t, &HOME, &w)).unwrap(), Outcome::Command);
        }
        assert!(c.integrators()[2] != 0.0);
        let q_before = c.command().0.to_vec();
        c.set_running(false);
        assert_eq!(c.phase(), Phase::Stopped);
        assert_eq!(c.integrators(), [0.0; 6]);
        for _ in 0..50 {
            t += 1e-3;
            assert_eq!(c.step(&input(t, &HOME, &w)).unwrap(), Outcome::Hold(HoldReason::Stopped));
        }
        assert_eq!(c.command().0, &q_before[..], "no new target while stopped");
        c.set_running(true);
        let q_now = [0.01, -1.56, 1.57, -1.57, -1.57, 0.0];
        t += 1e-3;
        assert_eq!(c.step(&input(t, &q_now, &[0.0; 6])).unwrap(), Outcome::Command);
        assert_eq!(c.phase(), Phase::Approach);
        // Re-approach starts from the measured pose, not the pre-stop target.
        assert!(c.command().0.iter().zip(&q_now).all(|(a, b)| (a - b).abs() < 1e-3));
    }

    #[test]
    fn stale_and_invalid_samples_hold() {
        let mut c = controller();
        c.step(&input(0.0, &HOME, &[0.0; 6])).unwrap();
        c.step(&input(0.001, &HOME, &[0.0; 6])).unwrap();
        assert_eq!(c.step(&input(0.5, &HOME, &[0.0; 6])).unwrap(), Outcome::Hold(HoldReason::Stale));
        assert_eq!(c.phase(), Phase::Idle);
        let bad = [0.0, f64::NAN, 0.0, 0.0, 0.0, 0.0];
        assert!(matches!(c.step(&input(0.501, &HOME, &bad)), Err(StepError::Invalid(_))));
        assert!(matches!(c.step(&input(0.502, &HOME[..5], &[0.0; 6])), Err(StepError::Invalid(_))));
        assert!(matches!(c.step(&input(0.502, &HOME, &[0.0; 5])), Err(StepError::Invalid(_))));
        assert!(matches!(c.step(&input(0.4, &HOME, &[0.0; 6])), Err(StepError::OutOfOrder { .. })));
        let mut nw = input(0.503, &HOME, &[0.0; 6]);
        nw.warmed_up = false;
        assert_eq!(c.step(&nw).unwrap(), Outcome::Hold(HoldReason::NotWarmedUp));
        assert_eq!(c.step(&input(0.504, &HOME, &[0.0; 6])).unwrap(), Outcome::Command);
    }

    #[test]
    fn a_new_source_epoch_starts_over_instead_of_refusing_the_time() {
        let mut c = controller();
        let wrench = |t: f64, epoch: u32| Wrench {
            header: Some(crate::msg::Header::source("ur5", 1, 0, t).with_epoch(epoch)),
            q: HOME.to_vec(),
            wrench: vec![0.0; 6],
            warmed_up: true,
            ..Default::default()
        };
        c.step_wrench(&wrench(11.998, 0)).unwrap();
        c.step_wrench(&wrench(11.999, 0)).unwrap();
        assert!(matches!(c.step_wrench(&wrench(0.0, 0)), Err(StepError::OutOfOrder { .. })), "time back in one run");
        assert_eq!(c.step_wrench(&wrench(0.0, 1)).unwrap(), Outcome::Command, "the next run starts over");
        assert_eq!(c.phase(), Phase::Approach);
    }

    #[test]
    fn bad_configurations_are_errors() {
        let robot = Robot::load("ur5").unwrap();
        let bad = |f: &dyn Fn(&mut ControllerConfig)| {
            let mut c = ControllerConfig::default();
            f(&mut c);
            HybridController::new(&robot, c).is_err()
        };
        assert!(bad(&|c| c.path_axis = Axis::Z));
        assert!(bad(&|c| c.path_axis = Axis::Rx));
        assert!(bad(&|c| c.force_axes = AxisSet::empty()));
        assert!(bad(&|c| c.speed = 0.0));
        assert!(bad(&|c| c.setpoint[2] = f64::INFINITY));
        assert!(bad(&|c| c.force_gains.kp = -1.0));
    }
}
