//! Simulator scenarios: a TOML file saying which robot, for how long, how wrong the
//! simulated robot is compared with the estimators' preset, how noisy its sensors are,
//! what it does on its own and which external loads act when.
//!
//! The shipped scenarios (`services/offline/scenarios/*.toml`) are embedded so a binary can
//! run them by name; any other path is read from disk. Unknown fields are errors (a typo
//! must not silently fall back to a default), and every error names the file.

use serde::{Deserialize, Serialize};

use crate::drive::DriveError;

/// Scenarios shipped with the crate, by name.
pub const BUILTIN: &[(&str, &str)] = &[
    ("free_motion", include_str!("../../scenarios/free_motion.toml")),
    ("sinusoid", include_str!("../../scenarios/sinusoid.toml")),
    ("collision", include_str!("../../scenarios/collision.toml")),
    ("contact", include_str!("../../scenarios/contact.toml")),
    ("constant_wrench", include_str!("../../scenarios/constant_wrench.toml")),
    ("payload", include_str!("../../scenarios/payload.toml")),
    ("link_push", include_str!("../../scenarios/link_push.toml")),
    ("panda_free_motion", include_str!("../../scenarios/panda_free_motion.toml")),
    ("panda_collision", include_str!("../../scenarios/panda_collision.toml")),
    ("panda_link_push", include_str!("../../scenarios/panda_link_push.toml")),
    ("demo", include_str!("../../scenarios/demo.toml")),
];

/// A per-joint setting: one value for every joint, or one per joint.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(untagged)]
pub enum PerJoint {
    All(f64),
    Each(Vec<f64>),
}

impl PerJoint {
    /// The per-joint values for an `n`-joint robot; the error names the field.
    pub fn resolve(&self, field: &str, n: usize) -> Result<Vec<f64>, String> {
        let v = match self {
            PerJoint::All(x) => vec![*x; n],
            PerJoint::Each(v) if v.len() == n => v.clone(),
            PerJoint::Each(v) => return Err(format!("{field} has {} values, the robot has {n} joints", v.len())),
        };
        crate::msg::check_finite(field, &v)?;
        Ok(v)
    }
}

/// Which torque signal the simulated drive reports in `DriveSample::tau`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum TorqueSignal {
    /// The drive reports joint torque (τ_motor + noise).
    #[default]
    JointTorque,
    /// The drive reports motor current; `tau` = nominal drive gain × measured current.
    MotorCurrent,
}

/// How the simulated robot differs from the preset the estimators use. On by default so
/// an estimate is never flattered by sharing the simulator's model.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct Mismatch {
    pub enabled: bool,
    /// Each moving body's mass and inertia × (1 + u), u uniform in ±`mass_scale`.
    pub mass_scale: f64,
    /// The preset's friction torque × (1 + u), u uniform in ±`friction_scale`.
    pub friction_scale: f64,
    /// Extra viscous friction, N·m·s/rad; default 0.3 on the big joints, 0.05 on the wrist.
    pub extra_viscous: Option<PerJoint>,
    /// Extra Coulomb friction `c·tanh(q̇ / coulomb_velocity)`, N·m; default 0.5 big / 0.1
    /// wrist.
    pub extra_coulomb: Option<PerJoint>,
    /// Velocity scale of the smooth Coulomb term, rad/s.
    pub coulomb_velocity: f64,
    /// True torque constant = nominal drive gain × (1 + u), u uniform in ±`drive_gain_scale`
    /// (only visible with `torque_signal = "motor_current"`).
    pub drive_gain_scale: f64,
}

impl Default for Mismatch {
    fn default() -> Self {
        Mismatch {
            enabled: true,
            mass_scale: 0.05,
            friction_scale: 0.2,
            extra_viscous: None,
            extra_coulomb: None,
            coulomb_velocity: 0.02,
            drive_gain_scale: 0.0,
        }
    }
}

/// The simulated drive's position loop (cyclic synchronous position).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct DriveSettings {
    /// `false`: no motor torque at all (an unactuated arm, for energy checks).
    pub enabled: bool,
    /// Position gain, N·m/rad. Default: from the nominal mass matrix at home
    /// (K = M_ii (2π·3 Hz)², floored at the drive's inertia floor).
    pub kp: Option<PerJoint>,
    /// Velocity gain, N·m·s/rad. Default: damping ratio 0.8 on the same inertia.
    pub kd: Option<PerJoint>,
    /// Add the drive's own gravity estimate (from the NOMINAL model, as a real drive
    /// only knows the catalogue model) to the PD torque.
    pub gravity_compensation: bool,
    /// Torque limits, N·m; default the preset's (URDF effort) limits.
    pub torque_limit: Option<PerJoint>,
    /// Reflected rotor inertia added to the true mass matrix diagonal, kg·m². The
    /// estimators' preset has none, so a non-zero value is one more unmodelled term.
    pub armature: PerJoint,
}

impl Default for DriveSettings {
    fn default() -> Self {
        DriveSettings { enabled: true, kp: None, kd: None, gravity_compensation: true, torque_limit: None, armature: PerJoint::All(0.0) }
    }
}

/// Sensor models.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct Sensors {
    /// σ of the Gaussian joint-torque noise, N·m; default 0.05 big joints / 0.02 wrist.
    pub tau_noise: Option<PerJoint>,
    /// σ of the Gaussian current noise, A; default `tau_noise / drive_gain` (the same
    /// torque-equivalent noise as the torque signal).
    pub current_noise: Option<PerJoint>,
    /// Encoder counts per revolution (per metre for a prismatic joint); 0 = no
    /// quantisation.
    pub encoder_counts: u64,
    /// Reported velocity: the backward difference of the quantised position over one
    /// control period, as a real drive reports it; a cut-off > 0 passes it through a
    /// first-order low-pass at that frequency, Hz.
    pub velocity_filter_hz: f64,
}

impl Default for Sensors {
    fn default() -> Self {
        Sensors { tau_noise: None, current_noise: None, encoder_counts: 1 << 20, velocity_filter_hz: 0.0 }
    }
}

/// What the robot does when nobody commands it: q(t) = home + s(t)·A·sin(2πft + φ), with
/// s(t) a smooth 0→1 ramp over `ramp_s` (so the arm starts at rest at home). A zero
/// amplitude holds home.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct Trajectory {
    /// Home pose, rad; default the robot preset's home.
    pub home: Option<Vec<f64>>,
    pub amplitude: PerJoint,
    pub frequency_hz: PerJoint,
    pub phase: PerJoint,
    pub ramp_s: f64,
}

impl Default for Trajectory {
    fn default() -> Self {
        Trajectory { home: None, amplitude: PerJoint::All(0.0), frequency_hz: PerJoint::All(0.0), phase: PerJoint::All(0.0), ramp_s: 1.0 }
    }
}

/// A wrench component, for `tool_wrench_sine`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Axis {
    Fx,
    Fy,
    Fz,
    Mx,
    My,
    Mz,
}

impl Axis {
    pub fn index(self) -> usize {
        self as usize
    }
}

fn default_stiffness() -> f64 {
    2.0e4
}
fn default_plane_damping() -> f64 {
    200.0
}
fn default_mu() -> f64 {
    0.3
}
fn default_slip_velocity() -> f64 {
    1e-3
}
fn default_normal() -> [f64; 3] {
    [0.0, 0.0, 1.0]
}

/// A scripted external load, active over `[start_s, end_s)` (no `end_s` = to the end).
/// Wrenches and forces are in the base frame; moments about the tool origin.
///
/// Defaults when a field is omitted: `start_s` 0 (required for a pulse), `end_s` none,
/// `ramp_s` 0, `phase` / `offset` 0, `frame` the tool (pulse), `com` 0 and `inertia` 0
/// (a point mass), `normal` +z, `stiffness` 2·10⁴ N/m, `damping` 200 N·s/m, `friction`
/// μ = 0.3, `slip_velocity` 1 mm/s.
#[derive(Debug, Clone, PartialEq, Serialize)]
#[serde(tag = "kind", rename_all = "snake_case")]
pub enum Load {
    /// Constant wrench at the tool, reached over `ramp_s` (0 = a true step).
    ToolWrenchStep { wrench: [f64; 6], start_s: f64, end_s: Option<f64>, ramp_s: f64 },
    /// One wrench component `offset + amplitude·sin(2πf(t − start) + phase)` at the tool.
    ToolWrenchSine { axis: Axis, amplitude: f64, frequency_hz: f64, phase: f64, offset: f64, start_s: f64, end_s: Option<f64> },
    /// A short collision: half-sine force of `peak` N over `duration_s` along
    /// `direction`, at the tool origin or at the origin of link frame `frame`.
    Pulse { peak: f64, duration_s: f64, direction: [f64; 3], start_s: f64, frame: Option<String> },
    /// A rigid mass attached to the tool (in the TRUE model, so its inertia acts too).
    /// `com` in the tool frame, `inertia` about the com in tool axes (default a point mass).
    Payload { mass: f64, com: [f64; 3], inertia: [[f64; 3]; 3], start_s: f64, end_s: Option<f64> },
    /// A force at the origin of a link frame (by name), e.g. `forearm_link`.
    LinkPush { frame: String, force: [f64; 3], start_s: f64, end_s: Option<f64>, ramp_s: f64 },
    /// A spring–damper plane acting on the tool origin when it penetrates: normal force
    /// max(0, k·d − c·v_n), tangential Coulomb friction μ·F_n against the sliding velocity
    /// (smoothed below `slip_velocity`). Either `point` (base frame) or `home_offset`
    /// (from the tool origin at the home pose) places it.
    ContactPlane {
        point: Option<[f64; 3]>,
        home_offset: Option<[f64; 3]>,
        normal: [f64; 3],
        stiffness: f64,
        damping: f64,
        friction: f64,
        slip_velocity: f64,
        start_s: f64,
        end_s: Option<f64>,
    },
}

/// Every field any load may have. Loads are read through this flat struct rather than
/// an internally tagged enum because serde buffers a tagged enum's content and loses
/// the TOML positions: read directly, a bad value is reported at its own line and key.
#[derive(Debug, Default, Deserialize)]
#[serde(deny_unknown_fields)]
struct RawLoad {
    kind: String,
    wrench: Option<[f64; 6]>,
    start_s: Option<f64>,
    end_s: Option<f64>,
    ramp_s: Option<f64>,
    axis: Option<Axis>,
    amplitude: Option<f64>,
    frequency_hz: Option<f64>,
    phase: Option<f64>,
    offset: Option<f64>,
    peak: Option<f64>,
    duration_s: Option<f64>,
    direction: Option<[f64; 3]>,
    frame: Option<String>,
    mass: Option<f64>,
    com: Option<[f64; 3]>,
    inertia: Option<[[f64; 3]; 3]>,
    force: Option<[f64; 3]>,
    point: Option<[f64; 3]>,
    home_offset: Option<[f64; 3]>,
    normal: Option<[f64; 3]>,
    stiffness: Option<f64>,
    damping: Option<f64>,
    friction: Option<f64>,
    slip_velocity: Option<f64>,
}

const KINDS: &[(&str, &[&str])] = &[
    ("tool_wrench_step", &["wrench", "start_s", "end_s", "ramp_s"]),
    ("tool_wrench_sine", &["axis", "amplitude", "frequency_hz", "phase", "offset", "start_s", "end_s"]),
    ("pulse", &["peak", "duration_s", "direction", "start_s", "frame"]),
    ("payload", &["mass", "com", "inertia", "start_s", "end_s"]),
    ("link_push", &["frame", "force", "start_s", "end_s", "ramp_s"]),
    ("contact_plane", &["point", "home_offset", "normal", "stiffness", "damping", "friction", "slip_velocity", "start_s", "end_s"]),
];

impl RawLoad {
    /// Names of the fields present.
    fn present(&self) -> Vec<&'static str> {
        let mut v = Vec::new();
        macro_rules! has {
            ($($f:ident),*) => { $( if self.$f.is_some() { v.push(stringify!($f)); } )* };
        }
        has!(
            wrench,
            start_s,
            end_s,
            ramp_s,
            axis,
            amplitude,
            frequency_hz,
            phase,
            offset,
            peak,
            duration_s,
            direction,
            frame,
            mass,
            com,
            inertia,
            force,
            point,
            home_offset,
            normal,
            stiffness,
            damping,
            friction,
            slip_velocity
        );
        v
    }

    fn into_load(self) -> Result<Load, String> {
        let Some((kind, allowed)) = KINDS.iter().find(|(k, _)| *k == self.kind) else {
            return Err(format!(
                "unknown load kind `{}`, expected one of {}",
                self.kind,
                KINDS.iter().map(|(k, _)| format!("`{k}`")).collect::<Vec<_>>().join(", ")
            ));
        };
        if let Some(f) = self.present().into_iter().find(|f| !allowed.contains(f)) {
            return Err(format!("field `{f}` does not apply to a `{kind}` load (its fields: {})", allowed.join(", ")));
        }
        fn req<T>(v: Option<T>, kind: &str, field: &str) -> Result<T, String> {
            v.ok_or_else(|| format!("a `{kind}` load needs field `{field}`"))
        }
        let start_s = self.start_s.unwrap_or(0.0);
        Ok(match *kind {
            "tool_wrench_step" => Load::ToolWrenchStep {
                wrench: req(self.wrench, kind, "wrench")?,
                start_s,
                end_s: self.end_s,
                ramp_s: self.ramp_s.unwrap_or(0.0),
            },
            "tool_wrench_sine" => Load::ToolWrenchSine {
                axis: req(self.axis, kind, "axis")?,
                amplitude: req(self.amplitude, kind, "amplitude")?,
                frequency_hz: req(self.frequency_hz, kind, "frequency_hz")?,
                phase: self.phase.unwrap_or(0.0),
                offset: self.offset.unwrap_or(0.0),
                start_s,
                end_s: self.end_s,
            },
            "pulse" => Load::Pulse {
                peak: req(self.peak, kind, "peak")?,
                duration_s: req(self.duration_s, kind, "duration_s")?,
                direction: req(self.direction, kind, "direction")?,
                start_s: req(self.start_s, kind, "start_s")?,
                frame: self.frame,
            },
            "payload" => Load::Payload {
                mass: req(self.mass, kind, "mass")?,
                com: self.com.unwrap_or_default(),
                inertia: self.inertia.unwrap_or_default(),
                start_s,
                end_s: self.end_s,
            },
            "link_push" => Load::LinkPush {
                frame: req(self.frame, kind, "frame")?,
                force: req(self.force, kind, "force")?,
                start_s,
                end_s: self.end_s,
                ramp_s: self.ramp_s.unwrap_or(0.0),
            },
            _ => Load::ContactPlane {
                point: self.point,
                home_offset: self.home_offset,
                normal: self.normal.unwrap_or_else(default_normal),
                stiffness: self.stiffness.unwrap_or_else(default_stiffness),
                damping: self.damping.unwrap_or_else(default_plane_damping),
                friction: self.friction.unwrap_or_else(default_mu),
                slip_velocity: self.slip_velocity.unwrap_or_else(default_slip_velocity),
                start_s,
                end_s: self.end_s,
            },
        })
    }
}

impl<'de> Deserialize<'de> for Load {
    fn deserialize<D: serde::Deserializer<'de>>(d: D) -> Result<Self, D::Error> {
        RawLoad::deserialize(d)?.into_load().map_err(serde::de::Error::custom)
    }
}

impl Load {
    pub fn kind(&self) -> &'static str {
        match self {
            Load::ToolWrenchStep { .. } => "tool_wrench_step",
            Load::ToolWrenchSine { .. } => "tool_wrench_sine",
            Load::Pulse { .. } => "pulse",
            Load::Payload { .. } => "payload",
            Load::LinkPush { .. } => "link_push",
            Load::ContactPlane { .. } => "contact_plane",
        }
    }

    /// Active time window `[start, end)`.
    pub fn window(&self) -> (f64, f64) {
        let (s, e) = match self {
            Load::ToolWrenchStep { start_s, end_s, .. }
            | Load::ToolWrenchSine { start_s, end_s, .. }
            | Load::Payload { start_s, end_s, .. }
            | Load::LinkPush { start_s, end_s, .. }
            | Load::ContactPlane { start_s, end_s, .. } => (*start_s, *end_s),
            Load::Pulse { start_s, duration_s, .. } => (*start_s, Some(start_s + duration_s)),
        };
        (s, e.unwrap_or(f64::INFINITY))
    }

    /// Robot-independent checks; the error names the field.
    fn validate(&self) -> Result<(), String> {
        fn finite(field: &str, v: &[f64]) -> Result<(), String> {
            crate::msg::check_finite(field, v)
        }
        fn nonneg(field: &str, v: f64) -> Result<(), String> {
            if v.is_finite() && v >= 0.0 {
                Ok(())
            } else {
                Err(format!("{field} = {v} must be finite and >= 0"))
            }
        }
        let (start, end) = self.window();
        finite("start_s", &[start])?;
        if end.is_nan() || end <= start {
            return Err(format!("end_s = {end} must be after start_s = {start}"));
        }
        match self {
            Load::ToolWrenchStep { wrench, ramp_s, .. } => {
                finite("wrench", wrench)?;
                nonneg("ramp_s", *ramp_s)
            }
            Load::ToolWrenchSine { amplitude, frequency_hz, phase, offset, .. } => {
                finite("amplitude", &[*amplitude, *phase, *offset])?;
                nonneg("frequency_hz", *frequency_hz)
            }
            Load::Pulse { peak, duration_s, direction, .. } => {
                finite("peak", &[*peak])?;
                finite("direction", direction)?;
                if !(duration_s.is_finite() && *duration_s > 0.0) {
                    return Err(format!("duration_s = {duration_s} must be > 0"));
                }
                if norm3(direction) < 1e-12 {
                    return Err("direction is zero".into());
                }
                Ok(())
            }
            Load::Payload { mass, com, inertia, .. } => {
                nonneg("mass", *mass)?;
                finite("com", com)?;
                finite("inertia", inertia.as_flattened())
            }
            Load::LinkPush { force, ramp_s, .. } => {
                finite("force", force)?;
                nonneg("ramp_s", *ramp_s)
            }
            Load::ContactPlane { point, home_offset, normal, stiffness, damping, friction, slip_velocity, .. } => {
                match (point, home_offset) {
                    (Some(p), None) => finite("point", p)?,
                    (None, Some(p)) => finite("home_offset", p)?,
                    _ => return Err("give exactly one of `point` and `home_offset`".into()),
                }
                finite("normal", normal)?;
                if norm3(normal) < 1e-12 {
                    return Err("normal is zero".into());
                }
                nonneg("stiffness", *stiffness)?;
                nonneg("damping", *damping)?;
                nonneg("friction", *friction)?;
                if !(slip_velocity.is_finite() && *slip_velocity > 0.0) {
                    return Err(format!("slip_velocity = {slip_velocity} must be > 0"));
                }
                Ok(())
            }
        }
    }
}

pub(crate) fn norm3(v: &[f64; 3]) -> f64 {
    (v[0] * v[0] + v[1] * v[1] + v[2] * v[2]).sqrt()
}

fn default_period() -> f64 {
    0.001
}
fn default_substep() -> f64 {
    0.00025
}
fn default_seed() -> u64 {
    1
}
fn default_gravity() -> [f64; 3] {
    [0.0, 0.0, -9.81]
}
fn default_preroll() -> f64 {
    0.5
}

/// A simulator scenario (one TOML file).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Scenario {
    pub name: String,
    #[serde(default)]
    pub description: String,
    /// Robot preset (`Robot::load` name or path) the scenario is written for.
    pub robot: String,
    /// Simulated time, s; absent = run forever.
    #[serde(default)]
    pub duration_s: Option<f64>,
    /// Control (publish) period, s.
    #[serde(default = "default_period")]
    pub period_s: f64,
    /// Physics substep, s; must divide the period.
    #[serde(default = "default_substep")]
    pub substep_s: f64,
    /// Seeds the model mismatch and the sensor noise (separate streams).
    #[serde(default = "default_seed")]
    pub seed: u64,
    /// Gravity of the TRUE world, m/s² (the drive's gravity compensation keeps the
    /// preset's).
    #[serde(default = "default_gravity")]
    pub gravity: [f64; 3],
    /// Simulated settling time at home before t = 0 (not published), so the first
    /// samples are not the start-up transient of the model mismatch.
    #[serde(default = "default_preroll")]
    pub preroll_s: f64,
    /// Initial joint velocity at the start of the pre-roll, rad/s (default 0).
    #[serde(default)]
    pub initial_qd: Option<PerJoint>,
    /// Frictionless joints: neither the preset's friction nor the mismatch extras (for
    /// energy checks).
    #[serde(default)]
    pub frictionless: bool,
    #[serde(default)]
    pub torque_signal: TorqueSignal,
    #[serde(default)]
    pub mismatch: Mismatch,
    #[serde(default)]
    pub drive: DriveSettings,
    #[serde(default)]
    pub sensors: Sensors,
    #[serde(default)]
    pub trajectory: Trajectory,
    #[serde(default)]
    pub loads: Vec<Load>,
}

/// Most physics substeps in one control period (the default is 4).
pub const MAX_SUBSTEPS_PER_PERIOD: u64 = 1000;
/// Most physics substeps of the pre-roll (the default is 2000: 0.5 s of 0.25 ms).
pub const MAX_PREROLL_SUBSTEPS: u64 = 1_000_000;

impl Scenario {
    /// A built-in scenario by name (see [`BUILTIN`]) or a TOML file by path.
    pub fn load(name_or_path: &str) -> Result<Scenario, DriveError> {
        if let Some((name, text)) = BUILTIN.iter().find(|(n, _)| *n == name_or_path) {
            return Scenario::parse(text, &format!("built-in scenario `{name}`"));
        }
        let path = std::path::Path::new(name_or_path);
        if !path.exists() {
            let names: Vec<&str> = BUILTIN.iter().map(|(n, _)| *n).collect();
            return Err(DriveError::Input(format!(
                "scenario `{name_or_path}` is neither a built-in ({}) nor an existing file",
                names.join(", ")
            )));
        }
        let text = std::fs::read_to_string(path).map_err(|source| DriveError::Io { path: name_or_path.to_string(), source })?;
        Scenario::parse(&text, name_or_path)
    }

    /// Parses and checks a scenario; `origin` (a path or a label) prefixes every error.
    pub fn parse(text: &str, origin: &str) -> Result<Scenario, DriveError> {
        // toml's message carries line, column and the offending key.
        let sc: Scenario = toml::from_str(text).map_err(|e| DriveError::Input(format!("{origin}: {e}")))?;
        sc.validate().map_err(|e| DriveError::Input(format!("{origin}: {e}")))?;
        Ok(sc)
    }

    /// Robot-independent checks (lengths and frame names are checked by the simulator).
    pub fn validate(&self) -> Result<(), String> {
        let pos = |field: &str, v: f64| {
            if v.is_finite() && v > 0.0 {
                Ok(())
            } else {
                Err(format!("{field} = {v} must be finite and > 0"))
            }
        };
        pos("period_s", self.period_s)?;
        pos("substep_s", self.substep_s)?;
        let ratio = self.period_s / self.substep_s;
        if ratio < 0.5 || (ratio - ratio.round()).abs() > 1e-6 {
            return Err(format!("substep_s = {} must divide period_s = {} a whole number of times", self.substep_s, self.period_s));
        }
        // The simulator runs every substep of a period, and the whole pre-roll before its
        // first sample: both bounded, so a typo cannot stall it for hours.
        if ratio.round() > MAX_SUBSTEPS_PER_PERIOD as f64 {
            return Err(format!(
                "substep_s = {} gives {} substeps per period_s = {}: at most {MAX_SUBSTEPS_PER_PERIOD}",
                self.substep_s,
                ratio.round(),
                self.period_s
            ));
        }
        if let Some(d) = self.duration_s {
            if !(d.is_finite() && d >= 0.0) {
                return Err(format!("duration_s = {d} must be finite and >= 0"));
            }
        }
        if !(self.preroll_s.is_finite() && self.preroll_s >= 0.0) {
            return Err(format!("preroll_s = {} must be finite and >= 0", self.preroll_s));
        }
        let preroll_substeps = (self.preroll_s / self.period_s).round() * ratio.round();
        if preroll_substeps > MAX_PREROLL_SUBSTEPS as f64 {
            return Err(format!(
                "preroll_s = {} is {preroll_substeps:.0} physics substeps of {} s before t = 0: at most {MAX_PREROLL_SUBSTEPS}",
                self.preroll_s, self.substep_s
            ));
        }
        crate::msg::check_finite("gravity", &self.gravity)?;
        let m = &self.mismatch;
        for (f, v) in [
            ("mismatch.mass_scale", m.mass_scale),
            ("mismatch.friction_scale", m.friction_scale),
            ("mismatch.drive_gain_scale", m.drive_gain_scale),
        ] {
            if !(v.is_finite() && (0.0..1.0).contains(&v)) {
                return Err(format!("{f} = {v} must be in [0, 1)"));
            }
        }
        pos("mismatch.coulomb_velocity", m.coulomb_velocity)?;
        let s = &self.sensors;
        if !(s.velocity_filter_hz.is_finite() && s.velocity_filter_hz >= 0.0) {
            return Err(format!("sensors.velocity_filter_hz = {} must be >= 0", s.velocity_filter_hz));
        }
        if !(self.trajectory.ramp_s.is_finite() && self.trajectory.ramp_s >= 0.0) {
            return Err(format!("trajectory.ramp_s = {} must be >= 0", self.trajectory.ramp_s));
        }
        let mut payloads: Vec<(usize, (f64, f64))> = Vec::new();
        for (i, load) in self.loads.iter().enumerate() {
            load.validate().map_err(|e| format!("loads[{i}] ({}): {e}", load.kind()))?;
            if let Load::Payload { .. } = load {
                let w = load.window();
                if let Some((j, _)) = payloads.iter().find(|(_, o)| w.0 < o.1 && o.0 < w.1) {
                    // One true model per payload; overlapping ones would need a combined one.
                    return Err(format!("loads[{i}] (payload) overlaps loads[{j}] (payload) in time"));
                }
                payloads.push((i, w));
            }
        }
        Ok(())
    }

    /// Number of samples a finite scenario publishes.
    pub fn n_samples(&self) -> Option<u64> {
        self.duration_s.map(|d| (d / self.period_s + 1e-9).floor() as u64)
    }
}
