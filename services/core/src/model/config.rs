//! Robot configuration (TOML) and the [`Robot`] = model + parameters bundle.
//!
//! ```toml
//! name = "panda"
//! urdf = "panda_arm_hand.urdf"     # relative to this file, or "builtin:panda_arm_hand.urdf"
//! tool_frame = "panda_hand_tcp"
//! gravity = [0.0, 0.0, -9.81]      # optional
//! torque_lag_s = 0.0                # optional: the drive's torque is this late against its
//!                                   # positions, s (a replayed log is aligned, drive/align.rs)
//! velocity_timing = "backward_difference"  # optional, or "at_sample": what the drive's q̇ is
//! [[joints]]                        # none, or exactly one per moving joint, root to tool
//! name = "panda_joint1"             # optional; checked against the URDF when given
//! drive_gain = 1.0                  # N·m/A; 1.0 when the drive reports torque
//! position_min = -2.8973            # optional: default from the URDF
//! position_max = 2.8973
//! velocity_limit = 2.175
//! torque_limit = 87.0
//! current_limit = 10.0              # optional, no default
//! friction = { coulomb_pos = 0.0, coulomb_neg = 0.0, viscous_pos = 0.0, viscous_neg = 0.0,
//!              velocity_scale = 0.01, sigmoid = { phi1 = 0.5, phi2 = 5.0, phi3 = 0.04 } }
//! [payload]                         # optional, in the tool frame
//! mass = 1.0
//! com = [0.0, 0.0, 0.05]
//! inertia = [[1e-3, 0, 0], [0, 1e-3, 0], [0, 0, 1e-3]]
//! ```
//! Presets (`ur5`, `panda`) are compiled in, so binaries work from any directory.
use std::path::{Path, PathBuf};

use serde::{Deserialize, Serialize};

use super::friction::Friction;
use super::{Model, ModelError, Payload};

/// Names accepted by [`Robot::load`] as presets.
pub const PRESETS: &[&str] = &["ur5", "panda"];

const UR5_TOML: &str = include_str!("../../robots/ur5.toml");
const PANDA_TOML: &str = include_str!("../../robots/panda.toml");
const UR5_URDF: &str = include_str!("../../robots/ur5_robot.urdf");
const PANDA_URDF: &str = include_str!("../../robots/panda_arm_hand.urdf");

/// URDFs shipped inside the binary, by file name.
const BUILTIN_URDFS: &[(&str, &str)] = &[("ur5_robot.urdf", UR5_URDF), ("panda_arm_hand.urdf", PANDA_URDF)];

fn default_gravity() -> [f64; 3] {
    [0.0, 0.0, -9.81]
}

fn one() -> f64 {
    1.0
}

/// Whole-robot configuration as written in the TOML file.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RobotConfig {
    pub name: String,
    /// Path relative to the TOML file, or `builtin:<file name>` for a compiled-in URDF.
    pub urdf: String,
    pub tool_frame: String,
    #[serde(default = "default_gravity")]
    pub gravity: [f64; 3],
    /// After loading: exactly one entry per moving joint, root to tool, with the
    /// URDF's limits filled in where the file gave none.
    #[serde(default)]
    pub joints: Vec<JointParams>,
    #[serde(default)]
    pub payload: Option<Payload>,
    /// How late the drive's measured torque (or current) is against its joint positions, s
    /// (`identify --torque-lag`; 0: sampled together). See `drive::align`.
    #[serde(default)]
    pub torque_lag_s: f64,
    #[serde(default)]
    pub velocity_timing: VelocityTiming,
}

/// What a drive's reported joint velocity q̇_k is, which decides how a momentum observer
/// pairs the momentum change p_k − p_{k−1} with the torque over that period.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum VelocityTiming {
    /// (q_k − q_{k−1}) / Δt, the mean over the last period (the simulator; most drives'
    /// encoder difference). It belongs half a period back, so Δp_k is the impulse over a
    /// period centred on t_{k−1}, and the previous sample's torque is the exact pairing.
    #[default]
    BackwardDifference,
    /// The velocity at t_k itself (an observer or filter in the controller, e.g. the UR's
    /// `actual_qd`). Δp_k is then the impulse over [t_{k−1}, t_k]: the trapezoid of the two
    /// samples' torques, right for any spacing (the NTNU logs drop rows: 8 and 24 ms).
    AtSample,
}

impl std::str::FromStr for VelocityTiming {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, String> {
        match s.replace('-', "_").as_str() {
            "backward_difference" => Ok(VelocityTiming::BackwardDifference),
            "at_sample" => Ok(VelocityTiming::AtSample),
            _ => Err(format!("velocity timing {s:?}: backward-difference or at-sample")),
        }
    }
}

/// Per-joint drive, friction and limit parameters.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct JointParams {
    #[serde(default)]
    pub name: Option<String>,
    /// Motor current → joint torque, N·m/A (1.0: the drive reports torque).
    #[serde(default = "one")]
    pub drive_gain: f64,
    #[serde(default)]
    pub friction: Friction,
    #[serde(default)]
    pub position_min: Option<f64>,
    #[serde(default)]
    pub position_max: Option<f64>,
    /// rad/s
    #[serde(default)]
    pub velocity_limit: Option<f64>,
    /// A
    #[serde(default)]
    pub current_limit: Option<f64>,
    /// N·m
    #[serde(default)]
    pub torque_limit: Option<f64>,
    /// 1-σ of this joint's model torque error, N·m (the identification's residual, from
    /// `--params`): the MAP wrench mapping's Σ_τ (`mapping::WrenchPrior`).
    #[serde(default)]
    pub torque_sigma: Option<f64>,
    /// 1-σ of this joint's model torque error at rest, N·m (static friction's spread,
    /// measured by `identify`): the stiction wrapper's σ at rest when larger than F_c/√3.
    #[serde(default)]
    pub rest_torque_sigma: Option<f64>,
}

impl Default for JointParams {
    fn default() -> Self {
        JointParams {
            name: None,
            drive_gain: 1.0,
            friction: Friction::default(),
            position_min: None,
            position_max: None,
            velocity_limit: None,
            current_limit: None,
            torque_limit: None,
            torque_sigma: None,
            rest_torque_sigma: None,
        }
    }
}

/// Configuration errors; each names the file (or preset) and, where it applies, the field.
#[derive(Debug, thiserror::Error)]
pub enum ConfigError {
    #[error("{file}: cannot read: {source}")]
    Io { file: String, source: std::io::Error },
    #[error("{file}: {msg}")]
    Parse { file: String, msg: String },
    #[error("{file}: field `{field}`: {msg}")]
    Field { file: String, field: String, msg: String },
    #[error("{file}: {source}")]
    Model { file: String, source: ModelError },
    #[error("`{0}` is neither a preset ({presets}) nor a path to a .toml file", presets = PRESETS.join(", "))]
    UnknownSpec(String),
}

/// A model together with the parameters it was built from.
#[derive(Clone, Debug)]
pub struct Robot {
    pub model: Model,
    pub config: RobotConfig,
    /// Where the configuration came from (`preset:ur5`, a path, …), for messages.
    pub source: String,
    /// The URDF text the model is built from (kept so the model can be rebuilt after
    /// editing `config`).
    pub urdf_xml: String,
}

impl Robot {
    /// Load a preset by name (`ur5`, `panda`) or a robot TOML by path.
    pub fn load(spec: &str) -> Result<Robot, ConfigError> {
        match spec {
            "ur5" => Robot::from_toml_str(UR5_TOML, "preset:ur5", None),
            "panda" => Robot::from_toml_str(PANDA_TOML, "preset:panda", None),
            _ => {
                let path = Path::new(spec);
                if path.extension().and_then(|e| e.to_str()) != Some("toml") && !path.exists() {
                    return Err(ConfigError::UnknownSpec(spec.to_string()));
                }
                let text = std::fs::read_to_string(path).map_err(|source| ConfigError::Io { file: spec.to_string(), source })?;
                let dir = path.parent().map(Path::to_path_buf).unwrap_or_default();
                Robot::from_toml_str(&text, spec, Some(&dir))
            }
        }
    }

    /// Parse a robot TOML. `file` names it in errors; relative URDF paths are resolved
    /// against `base_dir`, and against the compiled-in URDFs when `base_dir` is `None`.
    pub fn from_toml_str(text: &str, file: &str, base_dir: Option<&Path>) -> Result<Robot, ConfigError> {
        let config: RobotConfig = toml::from_str(text).map_err(|e| ConfigError::Parse { file: file.to_string(), msg: e.to_string() })?;
        let urdf_xml = resolve_urdf(&config.urdf, file, base_dir)?;
        let mut robot = Robot {
            model: Model::from_urdf_str(&urdf_xml, &config.tool_frame)
                .map_err(|source| ConfigError::Model { file: file.to_string(), source })?,
            config,
            source: file.to_string(),
            urdf_xml,
        };
        robot.rebuild_model()?;
        Ok(robot)
    }

    /// A bare URDF: gain 1, no friction, limits from the URDF.
    pub fn from_urdf(path: &Path, tool_frame: &str) -> Result<Robot, ConfigError> {
        let file = path.display().to_string();
        let xml = std::fs::read_to_string(path).map_err(|source| ConfigError::Io { file: file.clone(), source })?;
        let name = path.file_stem().and_then(|s| s.to_str()).unwrap_or("robot").to_string();
        Robot::from_urdf_str(&xml, tool_frame, &name, &file)
    }

    /// [`Robot::from_urdf`] from text; `file` names it in errors.
    pub fn from_urdf_str(xml: &str, tool_frame: &str, name: &str, file: &str) -> Result<Robot, ConfigError> {
        let config = RobotConfig {
            name: name.to_string(),
            urdf: file.to_string(),
            tool_frame: tool_frame.to_string(),
            gravity: default_gravity(),
            joints: Vec::new(),
            payload: None,
            torque_lag_s: 0.0,
            velocity_timing: VelocityTiming::default(),
        };
        let mut robot = Robot {
            model: Model::from_urdf_str(xml, tool_frame).map_err(|source| ConfigError::Model { file: file.to_string(), source })?,
            config,
            source: file.to_string(),
            urdf_xml: xml.to_string(),
        };
        robot.rebuild_model()?;
        Ok(robot)
    }

    /// Validate `config` and rebuild `model` from `urdf_xml` + `config` (tool frame,
    /// gravity, payload). Fills missing joint entries and limits from the URDF.
    pub fn rebuild_model(&mut self) -> Result<(), ConfigError> {
        let file = self.source.clone();
        let field_err = |field: String, msg: String| ConfigError::Field { file: file.clone(), field, msg };
        let model_err = |source: ModelError| ConfigError::Model { file: file.clone(), source };
        let base = Model::from_urdf_str(&self.urdf_xml, &self.config.tool_frame).map_err(model_err)?;
        let n = base.nv;
        let cfg = &mut self.config;
        crate::drive::check_lag(cfg.torque_lag_s).map_err(|m| field_err("torque_lag_s".into(), m))?;
        if cfg.joints.is_empty() {
            cfg.joints = vec![JointParams::default(); n];
        }
        if cfg.joints.len() != n {
            return Err(field_err(
                "joints".into(),
                format!("{} entries given, the URDF chain to `{}` has {n} moving joints", cfg.joints.len(), cfg.tool_frame),
            ));
        }
        for (i, jp) in cfg.joints.iter_mut().enumerate() {
            let f = |name: &str| format!("joints[{i}].{name}");
            if let Some(name) = &jp.name {
                if name != &base.joint_names[i] {
                    return Err(field_err(
                        f("name"),
                        format!("`{name}` but moving joint {} of the URDF is `{}`", i + 1, base.joint_names[i]),
                    ));
                }
            } else {
                jp.name = Some(base.joint_names[i].clone());
            }
            if !jp.drive_gain.is_finite() || jp.drive_gain == 0.0 {
                return Err(field_err(f("drive_gain"), format!("{} must be finite and non-zero", jp.drive_gain)));
            }
            jp.friction.validate().map_err(|m| field_err(f("friction"), m))?;
            jp.position_min.get_or_insert(base.lower_limits[i]);
            jp.position_max.get_or_insert(base.upper_limits[i]);
            if base.velocity_limits[i] > 0.0 {
                jp.velocity_limit.get_or_insert(base.velocity_limits[i]);
            }
            if base.effort_limits[i] > 0.0 {
                jp.torque_limit.get_or_insert(base.effort_limits[i]);
            }
            let (lo, hi) = (jp.position_min.unwrap_or(f64::NEG_INFINITY), jp.position_max.unwrap_or(f64::INFINITY));
            if lo.is_nan() || hi.is_nan() || lo > hi {
                return Err(field_err(f("position_min"), format!("position_min {lo} > position_max {hi}")));
            }
            for (name, v) in [
                ("velocity_limit", jp.velocity_limit),
                ("current_limit", jp.current_limit),
                ("torque_limit", jp.torque_limit),
                ("torque_sigma", jp.torque_sigma),
                ("rest_torque_sigma", jp.rest_torque_sigma),
            ] {
                if let Some(v) = v {
                    if !v.is_finite() || v <= 0.0 {
                        return Err(field_err(f(name), format!("{v} must be finite and > 0")));
                    }
                }
            }
        }
        let mut model = base.with_gravity(cfg.gravity).map_err(|e| field_err("gravity".into(), e.to_string()))?;
        if let Some(p) = &cfg.payload {
            model = model.with_payload(p).map_err(|e| field_err("payload".into(), e.to_string()))?;
        }
        self.model = model;
        Ok(())
    }

    /// Number of moving joints.
    pub fn n(&self) -> usize {
        self.model.nv
    }

    /// Friction torque of every joint at `qd` into `out` (both of length n).
    pub fn friction_torques(&self, qd: &[f64], out: &mut [f64]) {
        for ((o, v), jp) in out.iter_mut().zip(qd).zip(&self.config.joints) {
            *o = jp.friction.torque(*v);
        }
    }

    /// Joint torque from motor current: `drive_gain_i · current_i` into `out`.
    pub fn current_to_torque(&self, current: &[f64], out: &mut [f64]) {
        for ((o, c), jp) in out.iter_mut().zip(current).zip(&self.config.joints) {
            *o = jp.drive_gain * c;
        }
    }
}

fn resolve_urdf(urdf: &str, file: &str, base_dir: Option<&Path>) -> Result<String, ConfigError> {
    let builtin = |name: &str| {
        BUILTIN_URDFS.iter().find(|(n, _)| *n == name).map(|(_, x)| x.to_string()).ok_or_else(|| ConfigError::Field {
            file: file.to_string(),
            field: "urdf".into(),
            msg: format!("no built-in URDF `{name}` (built-in: {})", BUILTIN_URDFS.iter().map(|(n, _)| *n).collect::<Vec<_>>().join(", ")),
        })
    };
    if let Some(name) = urdf.strip_prefix("builtin:") {
        return builtin(name);
    }
    match base_dir {
        None => builtin(urdf),
        Some(dir) => {
            let p: PathBuf = if Path::new(urdf).is_absolute() { PathBuf::from(urdf) } else { dir.join(urdf) };
            std::fs::read_to_string(&p).map_err(|e| ConfigError::Field {
                file: file.to_string(),
                field: "urdf".into(),
                msg: format!("cannot read `{}`: {e}", p.display()),
            })
        }
    }
}
