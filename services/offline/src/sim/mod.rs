//! The built-in simulator: the `sim` backend of the drive bridge.
//!
//! A robot whose true dynamics deliberately differ from the preset the estimators use
//! (seeded link-mass errors, friction the preset lacks or has wrong, optional armature),
//! driven by a cyclic-synchronous-position drive (PD + nominal gravity compensation,
//! torque limits; see [`drive_loop`]), pushed by scripted external loads ([`loads`]) and
//! observed through noisy, quantised sensors. It knows the ground truth: the external
//! wrench at the tool and the external joint torque.
//!
//! Conventions (as the rest of wrenchflow): M q̈ + C q̇ + g + τ_f = τ_motor + τ_ext, with
//! τ_f the friction torque (sign of q̇) and τ_ext the torque external loads exert on the
//! arm. Sample k is the state at t_k = k·period and the torque / truth over
//! [t_k, t_k + period): the motor torque is held over the period (zero-order hold) and
//! the truth is its mean over the physics substeps.
//!
//! Sensors: `q` on an encoder grid (2²⁰ counts/rev by default); `qd` the backward
//! difference of that quantised `q` over one period (optionally low-passed), as a real
//! drive reports it; `tau` = τ_motor + Gaussian noise (or nominal gain × measured current
//! with `torque_signal = "motor_current"`); `current` = τ_motor / true gain + noise,
//! filled in both modes (a drive always measures it).
//!
//! Integration: semi-implicit (symplectic) Euler at `substep_s` (default 0.25 ms, 4 per
//! 1 ms period): q̇ += h q̈, q += h q̇. It is first-order but does not pump energy into
//! an undamped system the way explicit Euler does (see the energy test), and at 4 kHz
//! the stiffest part — a 2·10⁴ N/m contact plane on a few kg of effective mass,
//! ω ≈ 100 rad/s — is resolved with ω·h ≈ 0.03.

pub mod drive_loop;
pub mod loads;
pub mod scenario;

use crate::linalg::{cholesky_in_place, cholesky_solve};
use nalgebra::{DMatrix, Matrix6, Vector3, Vector6};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rand_distr::StandardNormal;

pub use scenario::{Axis, DriveSettings, Load, Mismatch, PerJoint, Scenario, Sensors, TorqueSignal, Trajectory};

use crate::drive::{DriveError, DriveSample, DriveSource, TruthSample};
use crate::model::{crba, forward_kinematics, frame_placement, nonlinear_effects, rnea, Data, Friction, Model, Payload, Robot};
use crate::msg::TorqueSource;
use drive_loop::PositionLoop;
use loads::{Kind, LoadEval, ResolvedLoad};

/// Who sets the drive's position target.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum TargetMode {
    /// The scenario's own trajectory (nobody has commanded yet).
    Trajectory,
    /// The last `command()`.
    Command,
}

/// The parameters the mismatch drew, for reports and tests.
#[derive(Debug, Clone, PartialEq)]
pub struct TrueParams {
    /// Factor applied to each moving body's mass and inertia.
    pub mass_factors: Vec<f64>,
    /// Factor applied to the preset's friction torque.
    pub friction_factors: Vec<f64>,
    pub extra_viscous: Vec<f64>,
    pub extra_coulomb: Vec<f64>,
    pub coulomb_velocity: f64,
    /// True torque constant, N·m/A (nominal × factor).
    pub drive_gain: Vec<f64>,
    pub armature: Vec<f64>,
}

/// The simulator. Everything is allocated in [`Simulator::new`]; stepping does not
/// allocate.
pub struct Simulator {
    scenario: Scenario,
    n: usize,
    period: f64,
    substep: f64,
    substeps: usize,
    n_samples: Option<u64>,

    nominal: Model,
    true_model: Model,
    /// `true_model` with each payload load attached, in load order.
    payload_models: Vec<Model>,
    data: Data,
    data_aux: Data,
    loads: Vec<ResolvedLoad>,
    eval: LoadEval,
    drive: PositionLoop,

    nominal_friction: Vec<Friction>,
    nominal_gain: Vec<f64>,
    params: TrueParams,
    tau_sigma: Vec<f64>,
    current_sigma: Vec<f64>,
    /// Encoder resolution per joint (0 = none).
    enc_res: Vec<f64>,
    /// First-order low-pass coefficient of the reported velocity (1 = no filter).
    vel_alpha: f64,

    home: Vec<f64>,
    amp: Vec<f64>,
    omega: Vec<f64>,
    phase: Vec<f64>,
    ramp_s: f64,
    initial_qd: Vec<f64>,

    // State.
    q: Vec<f64>,
    qd: Vec<f64>,
    /// Time of the next sample, s (negative during the pre-roll) = `step · period`,
    /// from an integer count so load windows fall on the same samples at any duration.
    t: f64,
    step: i64,
    /// Trajectory clock: runs with `t` except while holding.
    traj_t: f64,
    k: u64,
    mode: TargetMode,
    hold: bool,
    cmd_q: Vec<f64>,
    cmd_qd: Vec<f64>,
    target_q: Vec<f64>,
    target_qd: Vec<f64>,
    q_enc: Vec<f64>,
    q_enc_prev: Vec<f64>,
    qd_meas: Vec<f64>,
    tau_motor: Vec<f64>,
    saturated: bool,
    rng_noise: ChaCha8Rng,

    // Workspaces.
    fric: Vec<f64>,
    rhs: Vec<f64>,
    qdd: Vec<f64>,
    chol: DMatrix<f64>,
    truth_wrench: [f64; 6],
    truth_tau: Vec<f64>,
    truth_contact: bool,
    payload_tau: Vec<f64>,
}

fn input(msg: impl Into<String>) -> DriveError {
    DriveError::Input(msg.into())
}

/// Smooth 0→1 ramp with zero slope at both ends (so the trajectory starts at rest).
fn smoothstep(t: f64, ramp: f64) -> (f64, f64) {
    if ramp <= 0.0 {
        return (if t >= 0.0 { 1.0 } else { 0.0 }, 0.0);
    }
    let x = (t / ramp).clamp(0.0, 1.0);
    let ds = if t > 0.0 && t < ramp { 6.0 * x * (1.0 - x) / ramp } else { 0.0 };
    (x * x * (3.0 - 2.0 * x), ds)
}

impl Simulator {
    /// Loads the scenario's robot preset and builds the simulator.
    pub fn from_scenario(scenario: Scenario) -> Result<Simulator, DriveError> {
        let robot = Robot::load(&scenario.robot).map_err(|e| input(format!("scenario `{}`: {e}", scenario.name)))?;
        Simulator::new(&robot, scenario)
    }

    /// Builds the simulator for `robot` (the preset the estimators use; the simulated
    /// robot is this one with the scenario's mismatch). Errors name the scenario and field.
    pub fn new(robot: &Robot, scenario: Scenario) -> Result<Simulator, DriveError> {
        let name = scenario.name.clone();
        let err = |m: String| input(format!("scenario `{name}` on robot `{}`: {m}", robot.config.name));
        scenario.validate().map_err(err)?;
        let nominal = robot.model.clone();
        let n = nominal.nv;
        if robot.config.joints.len() != n {
            return Err(err(format!("robot config has {} joints, model {n}", robot.config.joints.len())));
        }
        let period = scenario.period_s;
        let substeps = (period / scenario.substep_s).round().max(1.0) as usize;
        let substep = period / substeps as f64;

        // Which joints are "big": the noise and friction defaults differ (0.05 / 0.02 N·m
        // as in the shared MuJoCo recordings).
        let limits: Vec<f64> = robot.config.joints.iter().map(|j| j.torque_limit.unwrap_or(f64::INFINITY)).collect();
        let max_lim = limits.iter().cloned().filter(|l| l.is_finite()).fold(0.0, f64::max);
        let big: Vec<bool> = limits.iter().map(|l| !l.is_finite() || max_lim == 0.0 || *l >= 0.5 * max_lim).collect();
        let by_class = |b: f64, w: f64| big.iter().map(|&x| if x { b } else { w }).collect::<Vec<f64>>();
        let resolve = |p: &Option<PerJoint>, field: &str, default: Vec<f64>| -> Result<Vec<f64>, String> {
            match p {
                Some(p) => p.resolve(field, n),
                None => Ok(default),
            }
        };
        let nonneg = |field: &str, v: &[f64]| -> Result<(), String> {
            match v.iter().position(|x| *x < 0.0) {
                Some(i) => Err(format!("{field}[{i}] = {} must be >= 0", v[i])),
                None => Ok(()),
            }
        };

        // Mismatch, from its own RNG stream so changing the noise keeps the same robot.
        let m = &scenario.mismatch;
        let mut rng_m = ChaCha8Rng::seed_from_u64(scenario.seed);
        rng_m.set_stream(1);
        let mut draw = |scale: f64| if m.enabled && scale > 0.0 { 1.0 + rng_m.gen_range(-scale..=scale) } else { 1.0 };
        let mass_factors: Vec<f64> = (0..n).map(|_| draw(m.mass_scale)).collect();
        let friction_factors: Vec<f64> = (0..n).map(|_| draw(m.friction_scale)).collect();
        let gain_factors: Vec<f64> = (0..n).map(|_| draw(m.drive_gain_scale)).collect();
        let (extra_viscous, extra_coulomb) = if m.enabled {
            (
                resolve(&m.extra_viscous, "mismatch.extra_viscous", by_class(0.3, 0.05)).map_err(err)?,
                resolve(&m.extra_coulomb, "mismatch.extra_coulomb", by_class(0.5, 0.1)).map_err(err)?,
            )
        } else {
            (vec![0.0; n], vec![0.0; n])
        };
        nonneg("mismatch.extra_viscous", &extra_viscous).map_err(err)?;
        nonneg("mismatch.extra_coulomb", &extra_coulomb).map_err(err)?;
        let armature = scenario.drive.armature.resolve("drive.armature", n).map_err(err)?;
        nonneg("drive.armature", &armature).map_err(err)?;
        let nominal_gain: Vec<f64> = robot.config.joints.iter().map(|j| j.drive_gain).collect();
        let params = TrueParams {
            drive_gain: nominal_gain.iter().zip(&gain_factors).map(|(g, f)| g * f).collect(),
            mass_factors,
            friction_factors,
            extra_viscous,
            extra_coulomb,
            coulomb_velocity: m.coulomb_velocity,
            armature,
        };

        let true_model = nominal
            .with_scaled_link_masses(&params.mass_factors)
            .and_then(|m| m.with_gravity(scenario.gravity))
            .map_err(|e| err(e.to_string()))?;
        let mut payload_models = Vec::new();
        for (i, load) in scenario.loads.iter().enumerate() {
            if let Load::Payload { mass, com, inertia, .. } = load {
                let p = Payload { mass: *mass, com: *com, inertia: *inertia };
                payload_models.push(true_model.with_payload(&p).map_err(|e| err(format!("loads[{i}]: {e}")))?);
            }
        }

        // Trajectory.
        let tr = &scenario.trajectory;
        let home = match &tr.home {
            Some(h) => PerJoint::Each(h.clone()).resolve("trajectory.home", n).map_err(err)?,
            // Mid-range where the limits are finite, else 0.
            None => (0..n)
                .map(|i| {
                    let (lo, hi) = (nominal.lower_limits[i], nominal.upper_limits[i]);
                    if lo.is_finite() && hi.is_finite() {
                        0.5 * (lo + hi)
                    } else {
                        0.0
                    }
                })
                .collect(),
        };
        let amp = tr.amplitude.resolve("trajectory.amplitude", n).map_err(err)?;
        let freq = tr.frequency_hz.resolve("trajectory.frequency_hz", n).map_err(err)?;
        nonneg("trajectory.frequency_hz", &freq).map_err(err)?;
        let omega: Vec<f64> = freq.iter().map(|f| 2.0 * std::f64::consts::PI * f).collect();
        let phase = tr.phase.resolve("trajectory.phase", n).map_err(err)?;
        let initial_qd = match &scenario.initial_qd {
            Some(p) => p.resolve("initial_qd", n).map_err(err)?,
            None => vec![0.0; n],
        };

        // Drive gains: stated in the scenario, else from the nominal inertia at home
        // (bandwidth 3 Hz, damping ratio 0.8, like the gains of the shared recordings).
        let mut data = Data::new(&nominal);
        let kp_default: Vec<f64>;
        let kd_default: Vec<f64>;
        {
            let mm = crba(&nominal, &mut data, &home);
            let w = 2.0 * std::f64::consts::PI * 3.0;
            let inert: Vec<f64> = (0..n).map(|i| (mm[(i, i)] + params.armature[i]).max(1e-3)).collect();
            kp_default = inert.iter().map(|i| i * w * w).collect();
            kd_default = inert.iter().map(|i| 2.0 * 0.8 * i * w).collect();
        }
        let d = &scenario.drive;
        let kp = resolve(&d.kp, "drive.kp", kp_default).map_err(err)?;
        let kd = resolve(&d.kd, "drive.kd", kd_default).map_err(err)?;
        nonneg("drive.kp", &kp).map_err(err)?;
        nonneg("drive.kd", &kd).map_err(err)?;
        let torque_limit = resolve(&d.torque_limit, "drive.torque_limit", limits.clone()).map_err(err)?;
        if let Some(i) = torque_limit.iter().position(|l| l.is_nan() || *l <= 0.0) {
            return Err(err(format!("drive.torque_limit[{i}] = {} must be > 0", torque_limit[i])));
        }
        let drive = PositionLoop::new(&nominal, kp, kd, torque_limit, d.gravity_compensation, d.enabled);

        // Sensors.
        let s = &scenario.sensors;
        let tau_sigma = resolve(&s.tau_noise, "sensors.tau_noise", by_class(0.05, 0.02)).map_err(err)?;
        nonneg("sensors.tau_noise", &tau_sigma).map_err(err)?;
        let current_sigma =
            resolve(&s.current_noise, "sensors.current_noise", tau_sigma.iter().zip(&nominal_gain).map(|(s, g)| s / g.abs()).collect())
                .map_err(err)?;
        nonneg("sensors.current_noise", &current_sigma).map_err(err)?;
        let enc_res: Vec<f64> = (0..n)
            .map(|i| {
                if s.encoder_counts == 0 {
                    0.0
                } else {
                    let rev = match nominal.joint_types[i] {
                        crate::model::JointType::Prismatic => 1.0,
                        _ => 2.0 * std::f64::consts::PI,
                    };
                    rev / s.encoder_counts as f64
                }
            })
            .collect();
        let vel_alpha = if s.velocity_filter_hz > 0.0 {
            let wc = 2.0 * std::f64::consts::PI * s.velocity_filter_hz * period;
            wc / (1.0 + wc)
        } else {
            1.0
        };

        // Loads, with planes placed relative to the tool at home.
        forward_kinematics(&true_model, &mut data, &home);
        let (home_tool, _) = frame_placement(&true_model, &data, true_model.tool_frame);
        let loads = loads::resolve(&true_model, &scenario.loads, home_tool).map_err(err)?;

        let nominal_friction = robot.config.joints.iter().map(|j| j.friction).collect();
        let mut sim = Simulator {
            n,
            period,
            substep,
            substeps,
            n_samples: scenario.n_samples(),
            data_aux: Data::new(&true_model),
            data,
            eval: LoadEval::new(n),
            loads,
            drive,
            nominal,
            true_model,
            payload_models,
            nominal_friction,
            nominal_gain,
            params,
            tau_sigma,
            current_sigma,
            enc_res,
            vel_alpha,
            ramp_s: tr.ramp_s,
            home,
            amp,
            omega,
            phase,
            initial_qd,
            q: vec![0.0; n],
            qd: vec![0.0; n],
            t: 0.0,
            step: 0,
            traj_t: 0.0,
            k: 0,
            mode: TargetMode::Trajectory,
            hold: false,
            cmd_q: vec![0.0; n],
            cmd_qd: vec![0.0; n],
            target_q: vec![0.0; n],
            target_qd: vec![0.0; n],
            q_enc: vec![0.0; n],
            q_enc_prev: vec![0.0; n],
            qd_meas: vec![0.0; n],
            tau_motor: vec![0.0; n],
            saturated: false,
            rng_noise: ChaCha8Rng::seed_from_u64(scenario.seed),
            fric: vec![0.0; n],
            rhs: vec![0.0; n],
            qdd: vec![0.0; n],
            chol: DMatrix::zeros(n, n),
            truth_wrench: [0.0; 6],
            truth_tau: vec![0.0; n],
            truth_contact: false,
            payload_tau: vec![0.0; n],
            scenario,
        };
        sim.reset()?;
        Ok(sim)
    }

    /// Back to the start: home pose, fresh noise stream, pre-roll run again. The drawn
    /// mismatch stays (it is a property of this simulated robot).
    fn reset(&mut self) -> Result<(), DriveError> {
        self.q.copy_from_slice(&self.home);
        self.qd.copy_from_slice(&self.initial_qd);
        self.rng_noise = ChaCha8Rng::seed_from_u64(self.scenario.seed);
        self.rng_noise.set_stream(2);
        self.mode = TargetMode::Trajectory;
        self.hold = false;
        self.k = 0;
        self.traj_t = 0.0;
        self.qd_meas.fill(0.0);
        let pre = (self.scenario.preroll_s / self.period).round() as i64;
        self.step = -pre;
        self.t = self.step as f64 * self.period;
        self.quantise();
        self.q_enc_prev.copy_from_slice(&self.q_enc);
        for _ in 0..pre {
            self.measure();
            self.advance()?;
        }
        Ok(())
    }

    pub fn scenario(&self) -> &Scenario {
        &self.scenario
    }
    /// The preset the estimators use (and the drive's gravity compensation).
    pub fn nominal_model(&self) -> &Model {
        &self.nominal
    }
    /// The simulated robot's true model (mismatched masses, scenario gravity, no payload).
    pub fn true_model(&self) -> &Model {
        &self.true_model
    }
    pub fn true_params(&self) -> &TrueParams {
        &self.params
    }
    /// True joint position and velocity now (at the time of the next sample).
    pub fn true_state(&self) -> (&[f64], &[f64]) {
        (&self.q, &self.qd)
    }
    /// Time of the next sample, s.
    pub fn time(&self) -> f64 {
        self.t
    }
    /// Motor torque applied over the last published period.
    pub fn motor_torque(&self) -> &[f64] {
        &self.tau_motor
    }
    /// Whether the drive saturated a joint in the last period.
    pub fn saturated(&self) -> bool {
        self.saturated
    }
    pub fn target_mode(&self) -> TargetMode {
        self.mode
    }
    pub fn holding(&self) -> bool {
        self.hold
    }
    /// Drive gains (kp, kd) and torque limits in use.
    pub fn drive_gains(&self) -> (&[f64], &[f64], &[f64]) {
        (&self.drive.kp, &self.drive.kd, &self.drive.torque_limit)
    }

    /// True tool origin (base frame) now.
    pub fn true_tool_position(&mut self) -> [f64; 3] {
        forward_kinematics(&self.true_model, &mut self.data, &self.q);
        let (p, _) = frame_placement(&self.true_model, &self.data, self.true_model.tool_frame);
        [p[0], p[1], p[2]]
    }

    /// Mechanical energy of the true robot now, J: ½ q̇ᵀ (M + armature) q̇ plus the
    /// potential −Σ mᵢ g·cᵢ of every body (payload included when attached).
    pub fn energy(&mut self) -> f64 {
        let model = self.active_model(self.t);
        let model = match model {
            Some(i) => &self.payload_models[i],
            None => &self.true_model,
        };
        let mm = crba(model, &mut self.data, &self.q);
        let mut ke = 0.0;
        for i in 0..self.n {
            for j in 0..self.n {
                ke += 0.5 * self.qd[i] * mm[(i, j)] * self.qd[j];
            }
            ke += 0.5 * self.params.armature[i] * self.qd[i] * self.qd[i];
        }
        forward_kinematics(model, &mut self.data, &self.q);
        let mut pe = 0.0;
        for (i, y) in model.inertias.iter().enumerate() {
            if y.mass > 0.0 {
                let c: Vector3<f64> = self.data.o_m_i[i].act_point(&y.com());
                pe -= y.mass * model.gravity.dot(&c);
            }
        }
        ke + pe
    }

    /// Index of the payload model active at `t`.
    fn active_model(&self, t: f64) -> Option<usize> {
        self.loads.iter().find_map(|l| match l.kind {
            Kind::Payload(i) if l.active(t) => Some(i),
            _ => None,
        })
    }

    fn quantise(&mut self) {
        for i in 0..self.n {
            let r = self.enc_res[i];
            self.q_enc[i] = if r > 0.0 { (self.q[i] / r).round() * r } else { self.q[i] };
        }
    }

    /// Encoder reading and reported velocity at the current time.
    fn measure(&mut self) {
        self.quantise();
        for i in 0..self.n {
            let fd = (self.q_enc[i] - self.q_enc_prev[i]) / self.period;
            self.qd_meas[i] += self.vel_alpha * (fd - self.qd_meas[i]);
        }
        self.q_enc_prev.copy_from_slice(&self.q_enc);
    }

    /// The drive's target at the current time.
    fn update_target(&mut self) {
        if self.hold {
            // Held position already in target_q; no feed-forward motion.
            self.target_qd.fill(0.0);
            return;
        }
        match self.mode {
            TargetMode::Command => {
                self.target_q.copy_from_slice(&self.cmd_q);
                self.target_qd.copy_from_slice(&self.cmd_qd);
            }
            TargetMode::Trajectory => {
                let t = self.traj_t.max(0.0);
                let (s, ds) = smoothstep(t, self.ramp_s);
                for i in 0..self.n {
                    let arg = self.omega[i] * t + self.phase[i];
                    let (sn, cs) = arg.sin_cos();
                    self.target_q[i] = self.home[i] + s * self.amp[i] * sn;
                    self.target_qd[i] = self.amp[i] * (ds * sn + s * self.omega[i] * cs);
                }
            }
        }
    }

    /// One control period: drive torque (held), then the physics substeps; accumulates
    /// the truth over the period.
    fn advance(&mut self) -> Result<(), DriveError> {
        self.update_target();
        self.saturated = self.drive.torque(&self.nominal, &self.q_enc, &self.qd, &self.target_q, &self.target_qd, &mut self.tau_motor);
        self.truth_wrench = [0.0; 6];
        self.truth_tau.fill(0.0);
        self.truth_contact = false;
        for s in 0..self.substeps {
            let ts = self.t + s as f64 * self.substep;
            self.substep_at(ts)?;
        }
        let inv = 1.0 / self.substeps as f64;
        self.truth_wrench.iter_mut().for_each(|w| *w *= inv);
        self.truth_tau.iter_mut().for_each(|w| *w *= inv);
        self.step += 1;
        self.t = self.step as f64 * self.period;
        if !self.hold {
            self.traj_t += self.period;
        }
        Ok(())
    }

    fn substep_at(&mut self, ts: f64) -> Result<(), DriveError> {
        let n = self.n;
        let payload = self.active_model(ts);
        // Loads are kinematic: the true model's kinematics equal the payload models'.
        self.eval.evaluate(&self.true_model, &mut self.data, &self.loads, ts, &self.q, &self.qd);
        let model = match payload {
            Some(i) => &self.payload_models[i],
            None => &self.true_model,
        };
        // True friction: the preset's, scaled, plus what the preset lacks.
        let p = &self.params;
        if self.scenario.frictionless {
            self.fric.fill(0.0);
        } else {
            for i in 0..n {
                let v = self.qd[i];
                self.fric[i] = p.friction_factors[i] * self.nominal_friction[i].torque(v)
                    + p.extra_viscous[i] * v
                    + p.extra_coulomb[i] * (v / p.coulomb_velocity).tanh();
            }
        }
        let nle = nonlinear_effects(model, &mut self.data, &self.q, &self.qd);
        for i in 0..n {
            self.rhs[i] = self.tau_motor[i] + self.eval.tau_ext[i] - self.fric[i] - nle[i];
        }
        let mm = crba(model, &mut self.data, &self.q);
        self.chol.copy_from(mm);
        for i in 0..n {
            self.chol[(i, i)] += p.armature[i];
        }
        if !cholesky_in_place(&mut self.chol, n) {
            return Err(input(format!("simulation failed at t = {ts:.6} s: mass matrix not positive definite")));
        }
        self.qdd.copy_from_slice(&self.rhs);
        cholesky_solve(&self.chol, &mut self.qdd);
        if self.qdd.iter().any(|a| !a.is_finite()) {
            return Err(input(format!("simulation diverged at t = {ts:.6} s (non-finite acceleration)")));
        }

        for k in 0..6 {
            self.truth_wrench[k] += self.eval.wrench[k];
        }
        for i in 0..n {
            self.truth_tau[i] += self.eval.tau_ext[i];
        }
        self.truth_contact |= self.eval.contact;
        if let Some(i) = payload {
            self.payload_truth(i);
        }

        let h = self.substep;
        for i in 0..n {
            self.qd[i] += h * self.qdd[i];
            self.q[i] += h * self.qd[i];
        }
        Ok(())
    }

    /// A payload's external torque and wrench at this substep. The payload is part of
    /// the true model, so its effect is the difference of inverse dynamics with and
    /// without it at the actual acceleration: Δτ = J_toolᵀ W_arm→payload, and the load on
    /// the arm is τ_ext = −Δτ. The wrench solves J Jᵀ W = J τ_ext (exact while J has full
    /// row rank, i.e. away from singularities).
    fn payload_truth(&mut self, i: usize) {
        let n = self.n;
        let with = rnea(&self.payload_models[i], &mut self.data, &self.q, &self.qd, &self.qdd);
        self.payload_tau.copy_from_slice(with.as_slice());
        let without = rnea(&self.true_model, &mut self.data_aux, &self.q, &self.qd, &self.qdd);
        for j in 0..n {
            self.payload_tau[j] = without[j] - self.payload_tau[j];
            self.truth_tau[j] += self.payload_tau[j];
        }
        // J_tool was computed by the load evaluation this substep (a payload is an
        // active load).
        let jt = self.eval.j_tool();
        let mut a = Matrix6::<f64>::zeros();
        let mut b = Vector6::<f64>::zeros();
        for r in 0..6 {
            for c in 0..6 {
                a[(r, c)] = (0..n).map(|j| jt[(r, j)] * jt[(c, j)]).sum();
            }
            b[r] = (0..n).map(|j| jt[(r, j)] * self.payload_tau[j]).sum();
        }
        // Tiny Tikhonov term keeps the solve finite at a singular pose.
        for r in 0..6 {
            a[(r, r)] += 1e-12;
        }
        if let Some(ch) = a.cholesky() {
            let w = ch.solve(&b);
            for k in 0..6 {
                self.truth_wrench[k] += w[k];
            }
        }
    }

    /// Fills `out` from the current measurement and the period just simulated.
    fn fill(&mut self, out: &mut DriveSample, t: f64) {
        let n = self.n;
        out.t = t;
        for v in [&mut out.q, &mut out.qd, &mut out.tau, &mut out.current, &mut out.q_cmd, &mut out.qd_cmd] {
            v.resize(n, 0.0);
        }
        out.q.copy_from_slice(&self.q_enc);
        out.qd.copy_from_slice(&self.qd_meas);
        for i in 0..n {
            let e_tau: f64 = self.rng_noise.sample(StandardNormal);
            let e_cur: f64 = self.rng_noise.sample(StandardNormal);
            // The motor makes τ_motor with its TRUE torque constant; the current reading
            // is converted back with the NOMINAL one.
            let current = self.tau_motor[i] / self.params.drive_gain[i] + self.current_sigma[i] * e_cur;
            out.current[i] = current;
            out.tau[i] = match self.scenario.torque_signal {
                TorqueSignal::JointTorque => self.tau_motor[i] + self.tau_sigma[i] * e_tau,
                TorqueSignal::MotorCurrent => self.nominal_gain[i] * current,
            };
        }
        out.q_cmd.copy_from_slice(&self.target_q);
        out.qd_cmd.copy_from_slice(&self.target_qd);
        out.torque_source = match self.scenario.torque_signal {
            TorqueSignal::JointTorque => TorqueSource::JointTorque,
            TorqueSignal::MotorCurrent => TorqueSource::MotorCurrent,
        };
        let truth = out.truth.get_or_insert_with(TruthSample::default);
        let w = truth.wrench.get_or_insert([0.0; 6]);
        *w = self.truth_wrench;
        let tau = truth.tau_ext.get_or_insert_with(Vec::new);
        tau.resize(n, 0.0);
        tau.copy_from_slice(&self.truth_tau);
        truth.contact = self.truth_contact;
    }
}

impl DriveSource for Simulator {
    fn kind(&self) -> &'static str {
        "sim"
    }
    fn n_joints(&self) -> usize {
        self.n
    }
    fn period(&self) -> f64 {
        self.period
    }
    fn has_truth(&self) -> bool {
        true
    }

    /// A position target (and velocity feed-forward; empty = none). Rejected when a
    /// length is wrong or a value is not finite; ignored (but still checked) while
    /// holding.
    fn command(&mut self, q: &[f64], qd: &[f64]) -> Result<(), DriveError> {
        let n = self.n;
        crate::msg::check_len("q", q, n).map_err(DriveError::Command)?;
        crate::msg::check_finite("q", q).map_err(DriveError::Command)?;
        if !qd.is_empty() {
            crate::msg::check_len("qd", qd, n).map_err(DriveError::Command)?;
            crate::msg::check_finite("qd", qd).map_err(DriveError::Command)?;
        }
        if self.hold {
            return Ok(());
        }
        self.cmd_q.copy_from_slice(q);
        if qd.is_empty() {
            self.cmd_qd.fill(0.0);
        } else {
            self.cmd_qd.copy_from_slice(qd);
        }
        self.mode = TargetMode::Command;
        Ok(())
    }

    /// Holding freezes the target at the current (encoder) position. On release the
    /// target stays there until the next command; an uncommanded scenario resumes its
    /// trajectory from where its clock stopped.
    fn set_hold(&mut self, hold: bool) {
        if hold && !self.hold {
            self.quantise();
            self.target_q.copy_from_slice(&self.q_enc);
            self.target_qd.fill(0.0);
        }
        if !hold && self.hold && self.mode == TargetMode::Command {
            // Do not jump back to a command given before the stop.
            self.cmd_q.copy_from_slice(&self.target_q);
            self.cmd_qd.fill(0.0);
        }
        self.hold = hold;
    }

    fn next_sample(&mut self, out: &mut DriveSample) -> Result<bool, DriveError> {
        if let Some(n) = self.n_samples {
            if self.k >= n {
                return Ok(false);
            }
        }
        let t = self.t;
        self.measure();
        self.advance()?;
        self.fill(out, t);
        self.k += 1;
        Ok(true)
    }

    fn rewind(&mut self) -> Result<(), DriveError> {
        self.reset()
    }
}
