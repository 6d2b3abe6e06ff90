//! Linear least-squares identification of drive gains, friction, payload and (optionally)
//! the links' inertial parameters from free-motion recordings.
//!
//! Per sample and joint j the joint-torque equation
//!
//! `K_j i_j = [Y(q, q̇, q̈) θ]_j + F_j(q̇_j) β_j + [Y_p(q, q̇, q̈) φ]_j (+ a_j q̈_j)`
//!
//! is linear in every unknown: the drive gain `K_j`, the friction `β_j` (Coulomb and viscous
//! per direction, the model of [`crate::model::friction`]), the payload's `φ = (m, m·c)` in
//! the tool frame, the bodies' inertial parameters `θ` (10 per body: m, m·c, I about the
//! joint origin), and a reflected rotor inertia `a_j`. `Y` is the standard regressor,
//! obtained exactly from the RNEA, which is linear in each body's (m, h, I_o): its column
//! for one parameter is the RNEA of a model in which only that parameter is 1.
//!
//! Written as `K_j i_j − Y δθ − … = Y θ_prior` the right side is the prior model, so gains
//! are identifiable from gravity alone when θ is fixed. When θ is fitted too it is
//! regularised towards the prior (the URDF): a Gaussian prior per parameter, which leaves the
//! unidentifiable combinations (non-base parameters) at the prior instead of at noise, and
//! settles the scale ambiguity between gains and inertias.
//!
//! Robustness: signals are zero-phase filtered (the same filter on currents and
//! kinematics), joint j's equation is dropped where |q̇_j| < `min_speed` (stick–slip: the
//! friction there is anything within ±Coulomb), rows are weighted per joint by the inverse
//! residual RMS of the previous pass (the wrist joints' few N·m count as much as the
//! shoulder's tens), negative friction coefficients are clamped to zero (active set), and
//! the normal equations are solved by a truncated SVD after column scaling.
//!
//! Drive gains are fitted within bounds around the robot's (`gain_bound`, a bounded least
//! squares in the current form, [`bounded`]). A gain the recordings cannot pin down — its
//! fit ends on a bound, or its uncertainty (noise, or the spread of the same fit over the
//! recordings) is above `gain_max_rel_std` — is held at the robot's nominal value while
//! the rest is refitted, and said so in the report ([`GainFallback`]): a first
//! identification with the defaults succeeds.

pub mod bounded;
pub mod consistent;
pub mod data;

use std::borrow::Cow;
use std::fmt;
use std::path::PathBuf;

use nalgebra::{DMatrix, DVector};

pub use crate::model::params::{self, apply, BodyIdent, JointIdent, Params};
use crate::model::{self, Data, Inertia, Model, Payload, Robot};
pub use data::{prepare, Prepared, Recording};

/// Default of [`IdentifyOptions::gain_max_rel_std`].
pub const GAIN_MAX_REL_STD: f64 = 0.05;

/// Standard deviations of the Gaussian prior on each body's inertial parameters (around
/// the robot's URDF values), used when `fit_bodies` is on.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct BodyPrior {
    /// kg
    pub mass: f64,
    /// First moment m·c, kg·m
    pub h: f64,
    /// Rotational inertia about the joint origin, kg·m²
    pub inertia: f64,
}

/// What to fit and how.
#[derive(Clone, Debug, PartialEq)]
pub struct IdentifyOptions {
    /// Zero-phase low-pass applied to q, q̇ and current before differentiation, Hz.
    pub filter_hz: f64,
    /// Filter transient dropped at both ends of every continuous piece, s.
    pub trim_s: f64,
    /// Keep every k-th sample (the filtered signals are band-limited far below Nyquist).
    pub decimate: usize,
    /// Joint j's equation is used only where |q̇_j| ≥ this, rad/s.
    pub min_speed: f64,
    /// Joints (0-based) whose drive gain is kept at the robot's value.
    pub fixed_gains: Vec<usize>,
    /// A fitted drive gain stays within [K₀ / b, K₀ · b] of the robot's K₀ (b > 1).
    pub gain_bound: f64,
    /// A fitted gain whose relative 1-σ is above this is not identifiable from the
    /// recordings: it is held at the robot's value instead (as one ending on a bound is).
    /// The σ is the larger of the noise's (counted on the independent samples, ≈
    /// 2·filter_hz per second, not every correlated one) and the spread of the same fit
    /// over the recordings (over quarters of the data when fewer than three).
    pub gain_max_rel_std: f64,
    /// Gaussian prior on the fitted gains: std as a fraction of the robot's gain.
    pub gain_prior_rel: Option<f64>,
    pub fit_friction: bool,
    pub fit_payload: bool,
    /// Fit the bodies' inertial parameters (regularised towards the URDF's).
    pub fit_bodies: bool,
    pub body_prior: BodyPrior,
    /// Fit a reflected rotor inertia per joint (≥ 0; written to the params, the model adds
    /// it to M's diagonal).
    pub fit_armature: bool,
    /// tanh transition of the Coulomb term written into the params, rad/s.
    pub velocity_scale: f64,
    /// Friction's breakaway distance written into the params, rad (the stiction
    /// dead-zone's memory after a start; not fitted, 0: none).
    pub breakaway_distance: f64,
    /// Reweighting passes.
    pub iterations: usize,
    /// How late the torque (current) is against the positions, s: the recordings are
    /// aligned by it before the fit (`drive::align`), and it is written into the params so
    /// every replay of the robot is aligned the same way. `None`: the robot's own.
    pub torque_lag_s: Option<f64>,
    /// What the recordings' q̇ is, written into the params for the estimators (the fit
    /// itself low-passes at `filter_hz` and is indifferent to it). `None`: the robot's.
    pub velocity_timing: Option<crate::model::VelocityTiming>,
}

impl Default for IdentifyOptions {
    fn default() -> Self {
        IdentifyOptions {
            filter_hz: 4.0,
            trim_s: 0.5,
            decimate: 2,
            min_speed: 0.03,
            fixed_gains: Vec::new(),
            gain_bound: 2.0,
            gain_max_rel_std: GAIN_MAX_REL_STD,
            gain_prior_rel: None,
            fit_friction: true,
            fit_payload: true,
            fit_bodies: false,
            body_prior: BodyPrior { mass: 0.5, h: 0.05, inertia: 0.01 },
            fit_armature: false,
            velocity_scale: model::friction::DEFAULT_VELOCITY_SCALE,
            breakaway_distance: 0.0,
            iterations: 3,
            torque_lag_s: None,
            velocity_timing: None,
        }
    }
}

impl IdentifyOptions {
    /// The torque lag the recordings are aligned by: the option, else the robot's.
    pub fn lag(&self, robot: &Robot) -> f64 {
        self.torque_lag_s.unwrap_or(robot.config.torque_lag_s)
    }

    fn check(&self, n: usize) -> Result<(), String> {
        let pos = |name: &str, v: f64| if v.is_finite() && v > 0.0 { Ok(()) } else { Err(format!("{name} = {v}: must be > 0")) };
        pos("filter_hz", self.filter_hz)?;
        pos("velocity_scale", self.velocity_scale)?;
        if !(self.breakaway_distance.is_finite() && self.breakaway_distance >= 0.0) {
            return Err(format!("breakaway_distance = {}: must be finite and >= 0", self.breakaway_distance));
        }
        let non_negative = |v: f64| v.is_finite() && v >= 0.0;
        if !non_negative(self.min_speed) || !non_negative(self.trim_s) {
            return Err("min_speed and trim_s must be finite and >= 0".into());
        }
        if let Some(j) = self.fixed_gains.iter().find(|&&j| j >= n) {
            return Err(format!("fixed gain of joint {} but the robot has {n}", j + 1));
        }
        if let Some(r) = self.gain_prior_rel {
            pos("gain_prior_rel", r)?;
        }
        if !(self.gain_bound.is_finite() && self.gain_bound > 1.0) {
            return Err(format!("gain_bound = {}: must be finite and > 1", self.gain_bound));
        }
        if self.gain_max_rel_std.is_nan() || self.gain_max_rel_std <= 0.0 {
            return Err(format!("gain_max_rel_std = {}: must be > 0", self.gain_max_rel_std));
        }
        if let Some(lag) = self.torque_lag_s {
            crate::drive::align::check_lag(lag)?;
        }
        let p = &self.body_prior;
        for (name, v) in [("body_prior.mass", p.mass), ("body_prior.h", p.h), ("body_prior.inertia", p.inertia)] {
            pos(name, v)?;
        }
        Ok(())
    }
}

/// Fit quality of one joint.
#[derive(Clone, Debug, PartialEq)]
pub struct JointResidual {
    /// Samples whose equation was used (|q̇_j| ≥ min_speed).
    pub n: usize,
    /// RMS of measured − predicted torque on those samples, N·m.
    pub rms: f64,
    /// 1 − SS_res / SS_tot of the measured torque on those samples.
    pub r2: f64,
    /// RMS over every sample, standstill included (what an estimator sees), N·m.
    pub rms_all: f64,
    /// Samples with this joint at rest (|q̇_j| below the friction's velocity scale), and
    /// the RMS residual on them, N·m (static friction's spread).
    pub n_rest: usize,
    pub rms_rest: f64,
}

/// Per-joint RMS residual of one recording (all samples).
#[derive(Clone, Debug, PartialEq)]
pub struct FileResidual {
    pub name: String,
    pub samples: usize,
    pub rms: Vec<f64>,
}

#[derive(Clone, Debug)]
pub struct IdentifyReport {
    pub params: Params,
    pub joint_names: Vec<String>,
    /// Residuals of the params applied onto the robot (the model the estimators use).
    pub joints: Vec<JointResidual>,
    pub files: Vec<FileResidual>,
    /// The same for the prior (the robot as given), for comparison.
    pub prior: Vec<JointResidual>,
    /// 1-σ of each fitted gain (from the normal equations, white-noise assumption:
    /// optimistic, the residuals are correlated).
    pub gain_std: Vec<Option<f64>>,
    /// Condition number of the column-scaled normal matrix, and the number of directions
    /// the truncated SVD dropped.
    pub condition: f64,
    pub dropped_directions: usize,
    /// Friction coefficients the fit wanted negative (clamped to zero).
    pub clamped: Vec<String>,
    /// With `fit_bodies`: per-joint RMS residual (moving rows, N·m) of the unconstrained
    /// linear fit, before the physically consistent refit.
    pub unconstrained_rms: Option<Vec<f64>>,
    /// Gains the recordings could not identify, held at the robot's value (each also a
    /// line of `warnings`).
    pub gain_fallbacks: Vec<GainFallback>,
    pub warnings: Vec<String>,
}

/// Why a fitted drive gain was not used.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum GainFallbackReason {
    /// The bounded fit ended on a bound of [K₀ / b, K₀ · b].
    AtBound { lo: f64, hi: f64 },
    /// Its relative 1-σ is above the limit: poorly excited (the noise's σ on the
    /// independent samples), or the fits of `blocks` parts of the data (recordings, or
    /// quarters of fewer) disagree (their spread's σ of the mean).
    Uncertain { rel_std: f64, limit: f64, blocks: Option<usize> },
}

/// A drive gain held at the robot's value because the recordings do not identify it.
#[derive(Clone, Debug, PartialEq)]
pub struct GainFallback {
    /// 0-based
    pub joint: usize,
    pub joint_name: String,
    /// What the current form gives without bounds (what the data alone say), N·m/A.
    pub unconstrained: f64,
    /// The bounded fit's gain, N·m/A.
    pub bounded: f64,
    pub reason: GainFallbackReason,
    /// The gain used instead (the robot's; 1 where the recordings carry torque), N·m/A.
    pub used: f64,
    /// The recordings carry joint torque (`tau_*`), not current.
    pub torque: bool,
}

impl fmt::Display for GainFallback {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(
            f,
            "drive gain of joint {} ({}) not identifiable from these recordings: came out {:.4} N·m/A",
            self.joint + 1,
            self.joint_name,
            self.unconstrained
        )?;
        match self.reason {
            GainFallbackReason::AtBound { lo, hi } => {
                write!(f, " (bounded fit at its bound {:.4}, bounds [{lo:.4}, {hi:.4}])", self.bounded)?
            }
            GainFallbackReason::Uncertain { rel_std, limit, blocks } => {
                let why = match blocks {
                    Some(b) => format!("the fits of {b} parts of the data disagree"),
                    None => "poorly excited".to_string(),
                };
                write!(f, " (bounded fit {:.4} ± {:.1} %, above the {:.1} % limit: {why})", self.bounded, 100.0 * rel_std, 100.0 * limit)?
            }
        }
        let what = if self.torque { "the recordings' torque as it is:" } else { "the robot's nominal" };
        write!(f, "; used {what} {} N·m/A instead, held fixed while the rest was refitted", self.used)
    }
}

// ---- parameter layout ---------------------------------------------------------------

#[derive(Clone, Copy, Debug, PartialEq)]
enum Kind {
    Gain(usize),
    /// joint, 0..4 = coulomb_pos, coulomb_neg, viscous_pos, viscous_neg
    Fric(usize, usize),
    /// 0 = m, 1..4 = m·c
    Payload(usize),
    /// body, 0 = m, 1..4 = h, 4..10 = Ixx, Ixy, Ixz, Iyy, Iyz, Izz
    Body(usize, usize),
    Armature(usize),
}

struct Layout {
    kinds: Vec<Kind>,
    /// Value used when not free (and the prior mean when it has a prior).
    value: Vec<f64>,
    free: Vec<bool>,
    /// Prior std (None: no prior).
    prior_std: Vec<Option<f64>>,
}

const SYM: [(usize, usize); 6] = [(0, 0), (0, 1), (0, 2), (1, 1), (1, 2), (2, 2)];

fn body_param(y: &Inertia, p: usize) -> f64 {
    match p {
        0 => y.mass,
        1..=3 => y.h[p - 1],
        _ => {
            let (r, c) = SYM[p - 4];
            y.i_o[(r, c)]
        }
    }
}

fn unit_inertia(p: usize) -> Inertia {
    let mut y = Inertia::zero();
    match p {
        0 => y.mass = 1.0,
        1..=3 => y.h[p - 1] = 1.0,
        _ => {
            let (r, c) = SYM[p - 4];
            y.i_o[(r, c)] = 1.0;
            y.i_o[(c, r)] = 1.0;
        }
    }
    y
}

fn zero_model(m: &Model) -> Model {
    let mut z = m.clone();
    z.inertias.iter_mut().for_each(|y| *y = Inertia::zero());
    z.armature.iter_mut().for_each(|a| *a = 0.0);
    z
}

/// The regressor's pieces for one robot: the prior model and the unit-parameter models.
struct Regressor {
    prior: Model,
    /// (kind, model in which only that parameter is 1)
    units: Vec<(Kind, Model)>,
    data: Data,
    tau: Vec<f64>,
}

impl Regressor {
    fn new(prior: &Model, with_payload: bool, with_bodies: bool) -> Result<Regressor, String> {
        let n = prior.nv;
        let mut units = Vec::new();
        if with_payload {
            let frame = &prior.frames[prior.tool_frame];
            let body = frame.parent_joint.ok_or("tool frame is fixed to the base: no payload can be identified")?;
            for p in 0..4 {
                let mut z = zero_model(prior);
                z.inertias[body] = frame.placement.act_inertia(&unit_inertia(p));
                units.push((Kind::Payload(p), z));
            }
        }
        if with_bodies {
            for k in 0..n {
                for p in 0..10 {
                    let mut z = zero_model(prior);
                    z.inertias[k] = unit_inertia(p);
                    units.push((Kind::Body(k, p), z));
                }
            }
        }
        Ok(Regressor { data: Data::new(prior), prior: prior.clone(), units, tau: vec![0.0; n] })
    }
}

/// Per-joint accumulated normal equations over the free parameters.
struct Normal {
    g: Vec<DMatrix<f64>>,
    rhs: Vec<DVector<f64>>,
    bb: Vec<f64>,
    count: Vec<usize>,
}

fn accumulate(reg: &mut Regressor, layout: &Layout, prep: &Prepared, opts: &IdentifyOptions) -> Normal {
    let n = prep.n;
    let free: Vec<usize> = (0..layout.kinds.len()).filter(|&c| layout.free[c]).collect();
    let nf = free.len();
    let mut pos_of = vec![usize::MAX; layout.kinds.len()];
    for (f, &c) in free.iter().enumerate() {
        pos_of[c] = f;
    }
    let mut nm = Normal { g: vec![DMatrix::zeros(nf, nf); n], rhs: vec![DVector::zeros(nf); n], bb: vec![0.0; n], count: vec![0; n] };
    let unit_index: Vec<Option<usize>> = layout.kinds.iter().map(|k| reg.units.iter().position(|(u, _)| u == k)).collect();
    let mut cols = DMatrix::zeros(reg.units.len(), n);
    let mut row = vec![0.0; layout.kinds.len()];
    let mut a = DVector::zeros(nf);
    for k in 0..prep.len() {
        let (q, qd, qdd, cur) = prep.sample(k);
        let fcols = &prep.friction[k * n * 4..(k + 1) * n * 4];
        if !(0..n).any(|j| qd[j].abs() >= opts.min_speed) {
            continue;
        }
        model::rnea(&reg.prior, &mut reg.data, q, qd, qdd);
        reg.tau.copy_from_slice(reg.data.tau.as_slice());
        for (u, (_, m)) in reg.units.iter().enumerate() {
            model::rnea(m, &mut reg.data, q, qd, qdd);
            for j in 0..n {
                cols[(u, j)] = reg.data.tau[j];
            }
        }
        for j in 0..n {
            if qd[j].abs() < opts.min_speed {
                continue;
            }
            for (c, kind) in layout.kinds.iter().enumerate() {
                row[c] = match *kind {
                    Kind::Gain(i) if i == j => cur[j],
                    Kind::Fric(i, p) if i == j => -fcols[j * 4 + p],
                    Kind::Armature(i) if i == j => -qdd[j],
                    Kind::Payload(_) | Kind::Body(..) => unit_index[c].map_or(0.0, |u| -cols[(u, j)]),
                    _ => 0.0,
                };
            }
            // Bodies are fitted as deviations from the prior model (which is the RHS).
            let mut b = reg.tau[j];
            for (c, kind) in layout.kinds.iter().enumerate() {
                if !layout.free[c] && !matches!(kind, Kind::Body(..)) {
                    b -= row[c] * layout.value[c];
                }
            }
            for (f, &c) in free.iter().enumerate() {
                a[f] = row[c];
            }
            nm.g[j].ger(1.0, &a, &a, 1.0);
            nm.rhs[j].axpy(b, &a, 1.0);
            nm.bb[j] += b * b;
            nm.count[j] += 1;
        }
    }
    nm
}

/// The torque-form fit: reweighting passes, and an active set that clamps negative
/// friction coefficients to zero.
fn fit_torque_form(
    reg: &mut Regressor,
    layout: &mut Layout,
    prep: &Prepared,
    opts: &IdentifyOptions,
    data_weight: f64,
    mut nm: Normal,
    clamped: &mut Vec<String>,
) -> (Solution, Vec<usize>, Vec<f64>) {
    let n = prep.n;
    loop {
        let free: Vec<usize> = (0..layout.kinds.len()).filter(|&c| layout.free[c]).collect();
        let mut w = vec![1.0; n];
        let mut sol = solve(&nm, layout, &free, &w, data_weight);
        for _ in 0..opts.iterations {
            for (j, wj) in w.iter_mut().enumerate() {
                let s = residual_rms(&nm, j, &sol.x);
                *wj = if s.is_finite() && s > 1e-9 { 1.0 / s } else { 1.0 };
            }
            sol = solve(&nm, layout, &free, &w, data_weight);
        }
        let mut neg: Vec<usize> = free
            .iter()
            .enumerate()
            .filter(|(f, &c)| matches!(layout.kinds[c], Kind::Fric(..) | Kind::Armature(_)) && sol.x[*f] < 0.0)
            .map(|(_, &c)| c)
            .collect();
        // A payload of negative mass is none: dropped (mass and first moment), and the rest
        // refitted without it, so the params are the fit that was evaluated.
        if let Some((f, _)) = free.iter().enumerate().find(|(f, &c)| layout.kinds[c] == Kind::Payload(0) && sol.x[*f] < 0.0) {
            clamped.push(format!("payload (its mass came out {:.2e} kg)", sol.x[f]));
            neg.extend((0..layout.kinds.len()).filter(|&c| matches!(layout.kinds[c], Kind::Payload(_)) && layout.free[c]));
        }
        if neg.is_empty() {
            return (sol, free, w);
        }
        for c in neg {
            match layout.kinds[c] {
                Kind::Fric(j, p) => {
                    clamped.push(format!("joint {} {}", j + 1, ["coulomb_pos", "coulomb_neg", "viscous_pos", "viscous_neg"][p]))
                }
                Kind::Armature(j) => clamped.push(format!("joint {} armature", j + 1)),
                _ => {}
            }
            layout.free[c] = false;
            layout.value[c] = 0.0;
        }
        nm = accumulate(reg, layout, prep, opts);
    }
}

/// Every parameter's value after a fit (bodies absolute, not deviations).
fn values(layout: &Layout, sol: &Solution, free: &[usize]) -> Vec<f64> {
    let mut value = layout.value.clone();
    for (f, &c) in free.iter().enumerate() {
        value[c] = if matches!(layout.kinds[c], Kind::Body(..)) { layout.value[c] + sol.x[f] } else { sol.x[f] };
    }
    value
}

/// One joint's gain from the current form.
#[derive(Clone, Copy, Debug)]
struct GainFit {
    /// The bounded fit's gain, N·m/A.
    k: f64,
    /// Its 1-σ (white-noise assumption), `None` when it sits on a bound.
    sd: Option<f64>,
    at_bound: bool,
    /// The unconstrained fit's gain (a diagnostic).
    unconstrained: f64,
    /// Relative 1-σ of the gain from the spread of the same fit on each block of the data
    /// (each recording, or quarters of fewer than three), and the number of blocks; `None`
    /// with fewer than three blocks that move the joint.
    spread: Option<(f64, usize)>,
}

/// Samples per block of the spread: enough for the six-column fit.
const MIN_BLOCK_ROWS: usize = 50;

/// Bounded current-form fit of one joint from its normal equations (see [`refine_gains`]).
fn gain_fit_one(
    g: &nalgebra::SMatrix<f64, 6, 6>,
    r: &nalgebra::SVector<f64, 6>,
    lo: &[f64; 6],
    hi: &[f64; 6],
) -> Result<(bounded::BoxSolution, DMatrix<f64>, DVector<f64>), String> {
    let h = DMatrix::from_fn(6, 6, |a, b| g[(a, b)]);
    let rj = DVector::from_fn(6, |a, _| r[a]);
    let sol = bounded::solve_box(&h, &rj, lo, hi)?;
    Ok((sol, h, rj))
}

/// Current form per joint: `i_j = T_j / K_j + F_j β'_j (+ a'_j q̈_j)` with `T_j` the rigid
/// body + payload torque at the current values, solved as a bounded least squares:
/// `1 / K_j` within `[1 / (K₀ b), b / K₀]` (`nominal` = K₀, `bound` = b), friction and
/// armature ≥ 0. A clamp of the unconstrained solution would leave the friction fitted for
/// the wrong gain; the bounded solve refits it.
fn refine_gains(
    reg: &mut Regressor,
    layout: &Layout,
    value: &[f64],
    prep: &Prepared,
    opts: &IdentifyOptions,
    nominal: &[f64],
) -> Result<Vec<GainFit>, String> {
    let n = prep.n;
    // Blocks for the spread: the recordings, or quarters of the samples when fewer.
    let files = prep.file.iter().copied().max().map_or(0, |m| m + 1);
    let (blocks, block_of): (usize, Box<dyn Fn(usize) -> usize>) =
        if files >= 3 { (files, Box::new(|k| prep.file[k])) } else { (4, Box::new(|k| (4 * k / prep.len().max(1)).min(3))) };
    let zero_g = nalgebra::SMatrix::<f64, 6, 6>::zeros();
    let zero_r = nalgebra::SVector::<f64, 6>::zeros();
    // Per block and joint (block-major); the totals are their sums.
    let mut g = vec![zero_g; blocks * n];
    let mut r = vec![zero_r; blocks * n];
    let mut yy = vec![0.0; n];
    let mut cnt = vec![0usize; blocks * n];
    // Coefficient of each unit model's torque in T: payload absolute, bodies as deviation.
    let coef: Vec<f64> = reg
        .units
        .iter()
        .map(|(kind, _)| {
            let c = layout.kinds.iter().position(|k| k == kind).expect("unit model has a layout entry");
            match kind {
                Kind::Body(..) => value[c] - layout.value[c],
                _ => value[c],
            }
        })
        .collect();
    for k in 0..prep.len() {
        let (q, qd, qdd, cur) = prep.sample(k);
        if !(0..n).any(|j| qd[j].abs() >= opts.min_speed) {
            continue;
        }
        model::rnea(&reg.prior, &mut reg.data, q, qd, qdd);
        reg.tau.copy_from_slice(reg.data.tau.as_slice());
        for (u, (_, m)) in reg.units.iter().enumerate() {
            if coef[u] != 0.0 {
                model::rnea(m, &mut reg.data, q, qd, qdd);
                for j in 0..n {
                    reg.tau[j] += coef[u] * reg.data.tau[j];
                }
            }
        }
        let b = block_of(k) * n;
        for j in 0..n {
            if qd[j].abs() < opts.min_speed {
                continue;
            }
            let f = prep.friction_columns(k, j);
            let a = nalgebra::SVector::<f64, 6>::from([reg.tau[j], f[0], f[1], f[2], f[3], if opts.fit_armature { qdd[j] } else { 0.0 }]);
            g[b + j] += a * a.transpose();
            r[b + j] += a * cur[j];
            yy[j] += cur[j] * cur[j];
            cnt[b + j] += 1;
        }
    }
    let inf = f64::INFINITY;
    // Unused armature column: held at 0.
    let arm_hi = if opts.fit_armature { inf } else { 0.0 };
    (0..n)
        .map(|j| {
            let (a_lo, a_hi) = (1.0 / (nominal[j] * opts.gain_bound), opts.gain_bound / nominal[j]);
            let lo = [a_lo, 0.0, 0.0, 0.0, 0.0, 0.0];
            let hi = [a_hi, inf, inf, inf, inf, arm_hi];
            let gj: nalgebra::SMatrix<f64, 6, 6> = (0..blocks).map(|b| g[b * n + j]).sum();
            let rj: nalgebra::SVector<f64, 6> = (0..blocks).map(|b| r[b * n + j]).sum();
            let count: usize = (0..blocks).map(|b| cnt[b * n + j]).sum();
            let (free_fit, _, _) = gain_fit_one(&gj, &rj, &[-inf, -inf, -inf, -inf, -inf, 0.0], &[inf, inf, inf, inf, inf, arm_hi])?;
            let (sol, h, rv) = gain_fit_one(&gj, &rj, &lo, &hi)?;
            let x = &sol.x;
            let a = x[0];
            let at_bound = sol.state[0] != bounded::Bound::Free;
            // 1-σ of 1/K over the free variables (the bound ones are not estimated).
            let free = sol.free();
            let sd = (!at_bound)
                .then(|| {
                    let hf = DMatrix::from_fn(free.len(), free.len(), |p, q| h[(free[p], free[q])]);
                    let hi = hf.try_inverse()?;
                    let ssr = (yy[j] - 2.0 * x.dot(&rv) + x.dot(&(&h * x))).max(0.0);
                    let s2 = ssr / count.saturating_sub(free.len()).max(1) as f64;
                    let sd_a = (s2 * hi[(0, 0)]).max(0.0).sqrt();
                    Some(sd_a / (a * a))
                })
                .flatten();
            // The same fit per block: residuals correlated over seconds (a rigid-body model
            // that is not this arm's) show as gains that differ from block to block.
            let mut ks = Vec::new();
            for b in (0..blocks).filter(|&b| cnt[b * n + j] >= MIN_BLOCK_ROWS) {
                ks.push(1.0 / gain_fit_one(&g[b * n + j], &r[b * n + j], &lo, &hi)?.0.x[0]);
            }
            let spread = (ks.len() >= 3).then(|| {
                let m = ks.iter().sum::<f64>() / ks.len() as f64;
                let var = ks.iter().map(|k| (k - m) * (k - m)).sum::<f64>() / (ks.len() - 1) as f64;
                // Of the mean over the blocks, relative to the pooled fit.
                ((var / ks.len() as f64).sqrt() / (1.0 / a), ks.len())
            });
            Ok(GainFit { k: 1.0 / a, sd, at_bound, unconstrained: 1.0 / free_fit.x[0], spread })
        })
        .collect()
}

struct Solution {
    x: DVector<f64>,
    condition: f64,
    dropped: usize,
}

/// The weighted, regularised normal equations `H x = r` over the free columns (`free`
/// lists them): the fit minimises `xᵀ H x − 2 rᵀ x` (+ a constant). The prior of a Body
/// parameter is on its deviation (mean 0), of a gain on its value.
fn normal_system(nm: &Normal, layout: &Layout, free: &[usize], w: &[f64], data_weight: f64) -> (DMatrix<f64>, DVector<f64>) {
    let nf = free.len();
    let mut h = DMatrix::zeros(nf, nf);
    let mut r = DVector::zeros(nf);
    for j in 0..w.len() {
        h += &nm.g[j] * (w[j] * w[j] * data_weight);
        r += &nm.rhs[j] * (w[j] * w[j] * data_weight);
    }
    for (f, &c) in free.iter().enumerate() {
        if let Some(s) = layout.prior_std[c] {
            let mean = if matches!(layout.kinds[c], Kind::Body(..)) { 0.0 } else { layout.value[c] };
            h[(f, f)] += 1.0 / (s * s);
            r[f] += mean / (s * s);
        }
    }
    (h, r)
}

/// Solves the weighted, regularised normal equations of [`normal_system`].
fn solve(nm: &Normal, layout: &Layout, free: &[usize], w: &[f64], data_weight: f64) -> Solution {
    let nf = free.len();
    let (h, r) = normal_system(nm, layout, free, w, data_weight);
    // Column scaling so the SVD tolerance is relative per parameter, not per unit.
    let d: Vec<f64> = (0..nf).map(|f| if h[(f, f)] > 0.0 { 1.0 / h[(f, f)].sqrt() } else { 1.0 }).collect();
    let mut hs = h.clone();
    for i in 0..nf {
        for k in 0..nf {
            hs[(i, k)] *= d[i] * d[k];
        }
    }
    let rs = DVector::from_iterator(nf, (0..nf).map(|i| r[i] * d[i]));
    let svd = hs.svd(true, true);
    let smax = svd.singular_values.iter().cloned().fold(0.0, f64::max);
    let tol = smax * 1e-10;
    let mut dropped = 0;
    let mut smin = f64::INFINITY;
    let (u, vt) = (svd.u.as_ref().expect("u computed"), svd.v_t.as_ref().expect("v_t computed"));
    let mut y = DVector::<f64>::zeros(nf);
    for (i, &s) in svd.singular_values.iter().enumerate() {
        if s > tol {
            smin = smin.min(s);
            let coef = u.column(i).dot(&rs) / s;
            y += vt.row(i).transpose() * coef;
        } else {
            dropped += 1;
        }
    }
    let x = DVector::from_iterator(nf, (0..nf).map(|i| y[i] * d[i]));
    Solution { x, condition: if smin.is_finite() { smax / smin } else { f64::INFINITY }, dropped }
}

fn residual_rms(nm: &Normal, j: usize, x: &DVector<f64>) -> f64 {
    if nm.count[j] == 0 {
        return f64::NAN;
    }
    let ss = x.dot(&(&nm.g[j] * x)) - 2.0 * x.dot(&nm.rhs[j]) + nm.bb[j];
    (ss.max(0.0) / nm.count[j] as f64).sqrt()
}

/// Reads and preprocesses every input.
pub fn load_inputs(robot: &Robot, inputs: &[PathBuf], opts: &IdentifyOptions) -> Result<(Prepared, Vec<String>), String> {
    let n = robot.n();
    let mut prep = Prepared { n, ..Default::default() };
    let mut names = Vec::new();
    for (f, path) in inputs.iter().enumerate() {
        let mut rec = Recording::from_csv(path, n)?;
        rec.align_torque(opts.lag(robot));
        prepare(&rec, f, opts.filter_hz, opts.trim_s, opts.decimate, opts.velocity_scale, &mut prep)?;
        names.push(rec.name);
    }
    Ok((prep, names))
}

/// Identifies the parameters of `robot` from the free-motion recordings `inputs`.
pub fn identify(robot: &Robot, inputs: &[PathBuf], opts: &IdentifyOptions) -> Result<IdentifyReport, String> {
    if inputs.is_empty() {
        return Err("identify: no input recordings".into());
    }
    opts.check(robot.n())?;
    let (prep, names) = load_inputs(robot, inputs, opts)?;
    identify_prepared(robot, &prep, &names, opts)
}

/// [`identify`] on recordings already in memory.
pub fn identify_recordings(robot: &Robot, recs: &[Recording], opts: &IdentifyOptions) -> Result<IdentifyReport, String> {
    opts.check(robot.n())?;
    let mut prep = Prepared { n: robot.n(), ..Default::default() };
    for (f, rec) in recs.iter().enumerate() {
        if rec.n != robot.n() {
            return Err(format!("{}: {} joints, robot `{}` has {}", rec.name, rec.n, robot.source, robot.n()));
        }
        rec.check()?;
        // Aligned on a copy only when there is a lag to align by.
        let lag = opts.lag(robot);
        let rec = if lag > 0.0 {
            let mut r = rec.clone();
            r.align_torque(lag);
            Cow::Owned(r)
        } else {
            Cow::Borrowed(rec)
        };
        prepare(&rec, f, opts.filter_hz, opts.trim_s, opts.decimate, opts.velocity_scale, &mut prep)?;
    }
    let names: Vec<String> = recs.iter().map(|r| r.name.clone()).collect();
    identify_prepared(robot, &prep, &names, opts)
}

pub fn identify_prepared(robot: &Robot, prep: &Prepared, names: &[String], opts: &IdentifyOptions) -> Result<IdentifyReport, String> {
    let n = robot.n();
    opts.check(n)?;
    let mut warnings = Vec::new();
    // The prior model: the robot without its payload when the payload is fitted.
    let mut bare = robot.clone();
    if opts.fit_payload {
        bare.config.payload = None;
        bare.rebuild_model().map_err(|e| e.to_string())?;
    }
    let mut prior_model = bare.model.clone();
    if opts.fit_armature {
        // Fitted as absolute values (≥ 0), not as a deviation from the robot's.
        prior_model.armature.iter_mut().for_each(|a| *a = 0.0);
        bare.model.armature.iter_mut().for_each(|a| *a = 0.0);
    }

    let mut layout = Layout { kinds: Vec::new(), value: Vec::new(), free: Vec::new(), prior_std: Vec::new() };
    let mut push = |k: Kind, v: f64, free: bool, s: Option<f64>| {
        layout.kinds.push(k);
        layout.value.push(v);
        layout.free.push(free);
        layout.prior_std.push(s);
    };
    for (j, jp) in robot.config.joints.iter().enumerate() {
        let free = !opts.fixed_gains.contains(&j);
        push(Kind::Gain(j), jp.drive_gain, free, opts.gain_prior_rel.map(|r| r * jp.drive_gain.abs()));
        let f = &jp.friction;
        for (p, v) in [f.coulomb_pos, f.coulomb_neg, f.viscous_pos, f.viscous_neg].into_iter().enumerate() {
            push(Kind::Fric(j, p), v, opts.fit_friction, None);
        }
        if opts.fit_armature {
            push(Kind::Armature(j), 0.0, true, None);
        }
    }
    if opts.fit_payload {
        for p in 0..4 {
            push(Kind::Payload(p), 0.0, true, None);
        }
    }
    if opts.fit_bodies {
        let bp = opts.body_prior;
        for k in 0..n {
            for p in 0..10 {
                let s = match p {
                    0 => bp.mass,
                    1..=3 => bp.h,
                    _ => bp.inertia,
                };
                push(Kind::Body(k, p), body_param(&prior_model.inertias[k], p), true, Some(s));
            }
        }
    }

    let mut reg = Regressor::new(&prior_model, opts.fit_payload, opts.fit_bodies)?;
    if prep.is_empty() {
        return Err("identify: no samples left after preprocessing (recordings too short?)".into());
    }
    let nm_full = accumulate(&mut reg, &layout, prep, opts);
    for j in 0..n {
        if nm_full.count[j] < 50 {
            return Err(format!(
                "identify: joint {} moves (|qd| >= {} rad/s) in only {} samples: not enough to fit it",
                j + 1,
                opts.min_speed,
                nm_full.count[j]
            ));
        }
    }
    // Samples are correlated through the filter: about 2·f_c independent ones per second,
    // so the prior is weighed against the information the data really has.
    let data_weight = if prep.sample_hz > 0.0 { (2.0 * opts.filter_hz / prep.sample_hz).min(1.0) } else { 1.0 };

    // The gain a fit falls back to: the robot's, or 1 where the recordings carry torque.
    let torque = prep.torque.iter().any(|&t| t);
    if torque && !prep.torque.iter().all(|&t| t) {
        return Err("identify: some recordings carry joint torques (tau_*), others motor currents (i_*): one drive gain per joint cannot fit both; identify them apart".into());
    }
    let nominal: Vec<f64> = robot.config.joints.iter().map(|jp| if torque { 1.0 } else { jp.drive_gain }).collect();
    let gain_col = |j: usize| layout.kinds.iter().position(|k| *k == Kind::Gain(j)).expect("every joint has a gain column");
    let gain_cols: Vec<usize> = (0..n).map(gain_col).collect();
    // The friction, armature and payload columns as they start: a refit with other gains
    // starts from them again, the clamps of a pass with other gains do not bind it (a joint
    // whose gain the first pass got negative would otherwise keep no friction at all).
    let start: Vec<(usize, bool, f64)> = (0..layout.kinds.len())
        .filter(|&c| matches!(layout.kinds[c], Kind::Fric(..) | Kind::Armature(_) | Kind::Payload(_)))
        .map(|c| (c, layout.free[c], layout.value[c]))
        .collect();
    let unclamp = |layout: &mut Layout, clamped: &mut Vec<String>| {
        for &(c, f, v) in &start {
            layout.free[c] = f;
            layout.value[c] = v;
        }
        clamped.clear();
    };
    let mut clamped = Vec::new();
    let (mut sol, mut free, mut w) = fit_torque_form(&mut reg, &mut layout, prep, opts, data_weight, nm_full, &mut clamped);
    // This pass only seeds the payload (and bodies) for the current form below; a gain it
    // puts outside its bounds would skew that seed, so such a gain is held at the robot's
    // for the seed (the current form then decides it like every other).
    let wild: Vec<(usize, usize)> = free
        .iter()
        .enumerate()
        .filter_map(|(f, &c)| match layout.kinds[c] {
            Kind::Gain(j) if !(sol.x[f] >= nominal[j] / opts.gain_bound && sol.x[f] <= nominal[j] * opts.gain_bound) => Some((c, j)),
            _ => None,
        })
        .collect();
    if !wild.is_empty() {
        for &(c, j) in &wild {
            layout.free[c] = false;
            layout.value[c] = nominal[j];
        }
        unclamp(&mut layout, &mut clamped);
        let nm = accumulate(&mut reg, &layout, prep, opts);
        (sol, free, w) = fit_torque_form(&mut reg, &mut layout, prep, opts, data_weight, nm, &mut clamped);
    }
    let mut value = values(&layout, &sol, &free);
    // Gains: in the torque form the noisy current is a regressor, which biases a gain
    // towards zero wherever the friction columns explain most of the current (errors in
    // variables; 10 % on a simulated wrist 3). The current form i = (τ_model + τ_f) / K
    // has the noise on the measured side: alternate it with the torque form.
    let mut gain_joints: Vec<usize> = (0..n).filter(|j| !opts.fixed_gains.contains(j)).collect();
    let mut gain_std_cf = vec![None; n];
    let mut gain_fallbacks: Vec<GainFallback> = Vec::new();
    for _ in 0..3 {
        if gain_joints.is_empty() {
            break;
        }
        let refined = refine_gains(&mut reg, &layout, &value, prep, opts, &nominal).map_err(|e| format!("identify: drive gains: {e}"))?;
        let mut kept = Vec::new();
        for &j in &gain_joints {
            let (c, fit) = (gain_cols[j], refined[j]);
            // The white-noise σ counts every correlated sample; scale it to the independent
            // ones. The spread between blocks also counts the model's error; the larger says.
            let noise = fit.sd.map_or(f64::INFINITY, |sd| sd / fit.k / data_weight.sqrt());
            let (rel_std, blocks) = match fit.spread {
                Some((s, b)) if s > noise => (s, Some(b)),
                _ => (noise, None),
            };
            let reason = if fit.at_bound || !(fit.k.is_finite() && fit.k > 0.0) {
                Some(GainFallbackReason::AtBound { lo: nominal[j] / opts.gain_bound, hi: nominal[j] * opts.gain_bound })
            } else if !(rel_std <= opts.gain_max_rel_std) {
                Some(GainFallbackReason::Uncertain { rel_std, limit: opts.gain_max_rel_std, blocks })
            } else {
                None
            };
            layout.free[c] = false;
            match reason {
                None => {
                    layout.value[c] = fit.k;
                    gain_std_cf[j] = fit.sd;
                    kept.push(j);
                }
                Some(reason) => {
                    layout.value[c] = nominal[j];
                    gain_std_cf[j] = None;
                    gain_fallbacks.push(GainFallback {
                        joint: j,
                        joint_name: robot.model.joint_names.get(j).cloned().unwrap_or_default(),
                        unconstrained: fit.unconstrained,
                        bounded: fit.k,
                        reason,
                        used: nominal[j],
                        torque,
                    });
                }
            }
        }
        gain_joints = kept;
        unclamp(&mut layout, &mut clamped);
        let nm = accumulate(&mut reg, &layout, prep, opts);
        (sol, free, w) = fit_torque_form(&mut reg, &mut layout, prep, opts, data_weight, nm, &mut clamped);
        value = values(&layout, &sol, &free);
    }
    gain_fallbacks.sort_by_key(|g| g.joint);
    warnings.extend(gain_fallbacks.iter().map(|g| g.to_string()));
    clamped.sort();
    clamped.dedup();
    // Physical consistency: the linear fit may give bodies no mass distribution can have
    // (and an indefinite M somewhere). Refit the same objective within the consistent set.
    let mut unconstrained = None;
    if opts.fit_bodies {
        let nm = accumulate(&mut reg, &layout, prep, opts);
        let (h, r) = normal_system(&nm, &layout, &free, &w, data_weight);
        let mut vars = Vec::with_capacity(free.len());
        let mut priors = Vec::new();
        for (f, &c) in free.iter().enumerate() {
            vars.push(match layout.kinds[c] {
                Kind::Body(k, p) => {
                    if p == 0 {
                        priors.push((f, prior_model.inertias[k]));
                    }
                    consistent::Var::Body
                }
                Kind::Fric(..) | Kind::Armature(_) => consistent::Var::NonNeg,
                _ => consistent::Var::Free,
            });
        }
        let before: Vec<f64> = (0..n).map(|j| residual_rms(&nm, j, &sol.x)).collect();
        let (x, _) = consistent::constrained_fit(&h, &r, &sol.x, &vars, &priors)
            .map_err(|e| format!("identify: the physically consistent refit failed: {e}"))?;
        sol.x = x;
        value = values(&layout, &sol, &free);
        unconstrained = Some(before);
    }

    let mut params = Params::from_robot(&bare);
    params.robot = Some(robot.config.name.clone());
    let lag = opts.lag(robot);
    params.torque_lag_s = (lag > 0.0).then_some(lag);
    if opts.velocity_timing.is_some() {
        params.velocity_timing = opts.velocity_timing;
    }
    let mut gain_std = vec![None; n];
    let mut payload = [0.0; 4];
    let mut bodies: Vec<Inertia> = prior_model.inertias.clone();
    for (c, kind) in layout.kinds.iter().enumerate() {
        let v = value[c];
        match *kind {
            Kind::Gain(j) => {
                if !(v.is_finite() && v > 0.0) {
                    return Err(format!(
                        "identify: drive gain of joint {} came out {v}: not identifiable from these recordings; fix it (fixed_gains)",
                        j + 1
                    ));
                }
                params.joints[j].drive_gain = v;
                gain_std[j] = gain_std_cf[j];
            }
            Kind::Fric(j, p) => {
                let f = &mut params.joints[j].friction;
                *[&mut f.coulomb_pos, &mut f.coulomb_neg, &mut f.viscous_pos, &mut f.viscous_neg][p] = v.max(0.0);
                f.velocity_scale = opts.velocity_scale;
                f.breakaway_distance = opts.breakaway_distance;
            }
            Kind::Armature(j) => params.joints[j].armature = Some(v),
            Kind::Payload(p) => payload[p] = v,
            Kind::Body(k, p) => {
                let y = &mut bodies[k];
                match p {
                    0 => y.mass = v,
                    1..=3 => y.h[p - 1] = v,
                    _ => {
                        let (r, cc) = SYM[p - 4];
                        y.i_o[(r, cc)] = v;
                        y.i_o[(cc, r)] = v;
                    }
                }
            }
        }
    }
    if opts.fit_payload {
        let m = payload[0];
        if let Some(c) = clamped.iter().find(|c| c.starts_with("payload")) {
            warnings.push(format!("{c}: no payload, the rest refitted without one (the model's last bodies are heavier than this arm's?)"));
        }
        let com = if m > 1e-3 { [payload[1] / m, payload[2] / m, payload[3] / m] } else { [0.0; 3] };
        params.payload = Some(Payload { mass: m.max(0.0), com, inertia: [[0.0; 3]; 3] });
    }
    if opts.fit_bodies {
        params.bodies = bodies.iter().map(BodyIdent::from_inertia).collect();
        // The refit guarantees it; refuse anything else rather than ship an indefinite M.
        for (k, y) in bodies.iter().enumerate() {
            consistent::check_body(k, y).map_err(|e| format!("identify: {e}"))?;
        }
    }

    let mut fitted = robot.clone();
    apply(&mut fitted, &params)?;
    let (joints, files) = evaluate(&fitted, prep, names, opts.min_speed);
    let (prior, _) = evaluate(robot, prep, names, opts.min_speed);
    // The model's torque uncertainty per joint, for the MAP wrench mapping.
    for (jp, r) in params.joints.iter_mut().zip(&joints) {
        jp.residual_sigma = (r.n > 0 && r.rms.is_finite() && r.rms > 0.0).then_some(r.rms);
        // Too few rest samples say nothing about the spread (≥ 1 s at 125 Hz after decimation by 2).
        jp.rest_sigma = (r.n_rest >= 60 && r.rms_rest.is_finite() && r.rms_rest > 0.0).then_some(r.rms_rest);
    }
    Ok(IdentifyReport {
        params,
        joint_names: robot.model.joint_names.clone(),
        joints,
        files,
        prior,
        gain_std,
        condition: sol.condition,
        dropped_directions: sol.dropped,
        clamped,
        unconstrained_rms: unconstrained,
        gain_fallbacks,
        warnings,
    })
}

/// Residuals of `robot` (gain × current vs rigid body with armature + friction) on
/// preprocessed samples: per joint on the moving samples and on all, and per file.
pub fn evaluate(robot: &Robot, prep: &Prepared, names: &[String], min_speed: f64) -> (Vec<JointResidual>, Vec<FileResidual>) {
    let n = robot.n();
    let mut data = Data::new(&robot.model);
    let mut fric = vec![0.0; n];
    let mut meas = vec![0.0; n];
    let (mut cnt, mut sr, mut sm, mut smm, mut ra) = (vec![0usize; n], vec![0.0; n], vec![0.0; n], vec![0.0; n], vec![0.0; n]);
    let (mut cnt_rest, mut s_rest) = (vec![0usize; n], vec![0.0; n]);
    let mut per_file: Vec<(usize, Vec<f64>)> = vec![(0, vec![0.0; n]); names.len()];
    for k in 0..prep.len() {
        let (q, qd, qdd, cur) = prep.sample(k);
        model::rnea(&robot.model, &mut data, q, qd, qdd);
        robot.friction_torques(qd, &mut fric);
        robot.current_to_torque(cur, &mut meas);
        let pf = &mut per_file[prep.file[k]];
        pf.0 += 1;
        for j in 0..n {
            let e = meas[j] - data.tau[j] - fric[j];
            ra[j] += e * e;
            pf.1[j] += e * e;
            if qd[j].abs() < robot.config.joints[j].friction.velocity_scale {
                cnt_rest[j] += 1;
                s_rest[j] += e * e;
            }
            if qd[j].abs() >= min_speed {
                cnt[j] += 1;
                sr[j] += e * e;
                sm[j] += meas[j];
                smm[j] += meas[j] * meas[j];
            }
        }
    }
    let m = prep.len().max(1) as f64;
    let joints = (0..n)
        .map(|j| {
            let c = cnt[j].max(1) as f64;
            let sst = smm[j] - sm[j] * sm[j] / c;
            JointResidual {
                n: cnt[j],
                rms: (sr[j] / c).sqrt(),
                r2: if sst > 0.0 { 1.0 - sr[j] / sst } else { f64::NAN },
                rms_all: (ra[j] / m).sqrt(),
                n_rest: cnt_rest[j],
                rms_rest: if cnt_rest[j] > 0 { (s_rest[j] / cnt_rest[j] as f64).sqrt() } else { f64::NAN },
            }
        })
        .collect();
    let files = per_file
        .into_iter()
        .zip(names)
        .map(|((c, s), name)| FileResidual {
            name: name.clone(),
            samples: c,
            rms: s.iter().map(|v| (v / c.max(1) as f64).sqrt()).collect(),
        })
        .collect();
    (joints, files)
}

impl fmt::Display for IdentifyReport {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        writeln!(
            f,
            "identified parameters (residual = gain·current − model torque, N·m; fit rows: |qd_j| above the stick-slip threshold)"
        )?;
        writeln!(
            f,
            "  {:<3} {:<20} {:>9} {:>8} {:>8} {:>8} {:>8} {:>8} {:>7} {:>8} {:>7} {:>9} {:>9}",
            "j", "name", "gain", "±", "Fc+", "Fc-", "Fv+", "Fv-", "rows", "RMS", "R²", "RMS all", "prior RMS"
        )?;
        for (j, (p, r)) in self.params.joints.iter().zip(&self.joints).enumerate() {
            let fr = &p.friction;
            let sd = if self.gain_fallbacks.iter().any(|g| g.joint == j) {
                "nominal".to_string()
            } else {
                self.gain_std[j].map_or("fixed".to_string(), |s| format!("{s:.4}"))
            };
            writeln!(
                f,
                "  {:<3} {:<20} {:>9.4} {:>8} {:>8.3} {:>8.3} {:>8.3} {:>8.3} {:>7} {:>8.3} {:>7.4} {:>9.3} {:>9.3}",
                j + 1,
                self.joint_names.get(j).map(String::as_str).unwrap_or("?"),
                p.drive_gain,
                sd,
                fr.coulomb_pos,
                fr.coulomb_neg,
                fr.viscous_pos,
                fr.viscous_neg,
                r.n,
                r.rms,
                r.r2,
                r.rms_all,
                self.prior.get(j).map_or(f64::NAN, |p| p.rms)
            )?;
        }
        if let Some(p) = &self.params.payload {
            writeln!(f, "  payload: mass {:.3} kg, com [{:.4}, {:.4}, {:.4}] m (tool frame)", p.mass, p.com[0], p.com[1], p.com[2])?;
        }
        if self.params.joints.iter().any(|j| j.armature.is_some()) {
            let a: Vec<String> = self.params.joints.iter().map(|j| format!("{:.4}", j.armature.unwrap_or(0.0))).collect();
            writeln!(f, "  armature (kg·m², reflected rotor inertia, added to M's diagonal): [{}]", a.join(", "))?;
        }
        if !self.params.bodies.is_empty() {
            let m: Vec<String> = self.params.bodies.iter().map(|b| format!("{:.3}", b.mass)).collect();
            writeln!(f, "  body masses (kg): [{}]", m.join(", "))?;
        }
        if let Some(u) = &self.unconstrained_rms {
            let v: Vec<String> = u.iter().map(|x| format!("{x:.3}")).collect();
            writeln!(f, "  bodies physically consistent (pseudo-inertia PD); unconstrained fit's RMS (N·m): [{}]", v.join(", "))?;
        }
        writeln!(f, "  normal matrix: condition {:.3e}, {} direction(s) dropped", self.condition, self.dropped_directions)?;
        if !self.clamped.is_empty() {
            writeln!(f, "  clamped to 0 (fit wanted < 0): {}", self.clamped.join(", "))?;
        }
        writeln!(f, "per-recording RMS residual over all samples (N·m):")?;
        for r in &self.files {
            let v: Vec<String> = r.rms.iter().map(|x| format!("{x:7.3}")).collect();
            writeln!(f, "  {:>6}  {}  {}", r.samples, v.join(" "), r.name)?;
        }
        for w in &self.warnings {
            writeln!(f, "  warning: {w}")?;
        }
        Ok(())
    }
}
