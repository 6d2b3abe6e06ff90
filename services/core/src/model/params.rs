//! Identified parameters as a file (`--params P`) and their application onto a [`Robot`].
//!
//! ```toml
//! robot = "ur5"                       # informational: what they were identified for
//! torque_lag_s = 0.004                # optional: the torque's lag against the positions, s
//! velocity_timing = "at_sample"       # optional: what the drive's q̇ is (default backward_difference)
//! [[joints]]                          # exactly one per moving joint, root to tool
//! name = "shoulder_pan_joint"         # optional; checked against the robot when given
//! drive_gain = 10.7                   # N·m/A
//! friction = { coulomb_pos = 1.0, coulomb_neg = 1.2, viscous_pos = 0.5, viscous_neg = 0.4 }
//! armature = 0.0                      # optional: reflected rotor inertia, kg·m² (into model.armature)
//! residual_sigma = 1.2                # optional: the fit's RMS residual, N·m (into torque_sigma)
//! rest_sigma = 4.0                    # optional: RMS residual at rest, N·m (into rest_torque_sigma)
//! [payload]                           # optional: replaces the robot's payload
//! mass = 0.3
//! com = [0.0, 0.0, 0.03]
//! [[bodies]]                          # optional: inertial parameters of every moving body
//! mass = 3.7                          # (without payload) in its joint frame: mass,
//! h = [0.0, 0.0, 0.0]                 # first moment m·c (kg·m) and rotational inertia
//! i_o = [[...], [...], [...]]         # about the joint frame origin (kg·m²)
//! ```
//!
//! `bodies` replace `model.inertias` (and `armature` sets `model.armature`) after the model
//! is rebuilt from the URDF, so they are lost if `Robot::rebuild_model` runs again: apply the
//! params last.
use std::path::Path;

use nalgebra::{Matrix3, Vector3};
use serde::{Deserialize, Serialize};

use crate::model::{Friction, Inertia, Payload, Robot};

/// One joint's identified drive and friction parameters.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct JointIdent {
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub name: Option<String>,
    /// Motor current → joint torque, N·m/A.
    pub drive_gain: f64,
    #[serde(default)]
    pub friction: Friction,
    /// Reflected rotor inertia, kg·m², when it was identified: `apply` puts it into the
    /// model's `armature` (M_jj += a_j, τ_j += a_j q̈_j).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub armature: Option<f64>,
    /// RMS residual of the fit on this joint's moving samples, N·m, as `identify` measured
    /// it (with `--sigma-from-estimate`: the RMS of the default estimator's τ_ext there):
    /// `apply` puts it into the joint's `torque_sigma` (the MAP wrench mapping's Σ_τ).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub residual_sigma: Option<f64>,
    /// RMS residual on this joint's samples at rest (|q̇_j| below the friction model's
    /// velocity scale), N·m: static friction's spread; into `rest_torque_sigma`.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub rest_sigma: Option<f64>,
}

/// Inertial parameters of one moving body in its joint frame (see [`Inertia`]).
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct BodyIdent {
    pub mass: f64,
    pub h: [f64; 3],
    pub i_o: [[f64; 3]; 3],
}

impl BodyIdent {
    pub fn from_inertia(y: &Inertia) -> Self {
        let mut i_o = [[0.0; 3]; 3];
        for (r, row) in i_o.iter_mut().enumerate() {
            for (c, v) in row.iter_mut().enumerate() {
                *v = y.i_o[(r, c)];
            }
        }
        BodyIdent { mass: y.mass, h: [y.h[0], y.h[1], y.h[2]], i_o }
    }
    pub fn to_inertia(&self) -> Inertia {
        let i = &self.i_o;
        Inertia {
            mass: self.mass,
            h: Vector3::from(self.h),
            i_o: Matrix3::new(i[0][0], i[0][1], i[0][2], i[1][0], i[1][1], i[1][2], i[2][0], i[2][1], i[2][2]),
        }
    }
}

/// The identified parameters of one robot.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Params {
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub robot: Option<String>,
    /// How late the drive's torque is against its positions, s, as identification assumed
    /// it (`identify --torque-lag`): into the robot's `torque_lag_s`. Absent: 0.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub torque_lag_s: Option<f64>,
    /// What the recordings' q̇ is (`identify --velocity-timing`): into the robot's
    /// `velocity_timing`. Absent: the default (a backward difference), as for the lag —
    /// the params were identified under that timing, whatever the robot file says
    /// (identify writes any other timing it used).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub velocity_timing: Option<crate::model::VelocityTiming>,
    pub joints: Vec<JointIdent>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub payload: Option<Payload>,
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub bodies: Vec<BodyIdent>,
}

impl Params {
    /// The robot's current parameters (gains, friction, payload), no bodies.
    pub fn from_robot(robot: &Robot) -> Params {
        Params {
            robot: Some(robot.config.name.clone()),
            torque_lag_s: (robot.config.torque_lag_s != 0.0).then_some(robot.config.torque_lag_s),
            velocity_timing: (robot.config.velocity_timing != Default::default()).then_some(robot.config.velocity_timing),
            joints: robot
                .config
                .joints
                .iter()
                .zip(&robot.model.armature)
                .map(|(j, &a)| JointIdent {
                    name: j.name.clone(),
                    drive_gain: j.drive_gain,
                    friction: j.friction,
                    armature: (a != 0.0).then_some(a),
                    residual_sigma: j.torque_sigma,
                    rest_sigma: j.rest_torque_sigma,
                })
                .collect(),
            payload: robot.config.payload,
            bodies: Vec::new(),
        }
    }

    pub fn from_toml_str(text: &str, file: &str) -> Result<Params, String> {
        let p: Params = toml::from_str(text).map_err(|e| format!("{file}: {e}"))?;
        p.validate().map_err(|e| format!("{file}: {e}"))?;
        Ok(p)
    }

    /// Reads a params TOML; errors name the file (and the line, from the TOML parser).
    pub fn load(path: impl AsRef<Path>) -> Result<Params, String> {
        let path = path.as_ref();
        let text = std::fs::read_to_string(path).map_err(|e| format!("{}: cannot read: {e}", path.display()))?;
        Params::from_toml_str(&text, &path.display().to_string())
    }

    /// The TOML text, with `header` (each line prefixed with `# `) on top.
    pub fn to_toml_string(&self, header: &str) -> Result<String, String> {
        let body = toml::to_string(self).map_err(|e| e.to_string())?;
        let mut out = String::new();
        for line in header.lines() {
            out.push_str(if line.is_empty() { "#" } else { "# " });
            out.push_str(line);
            out.push('\n');
        }
        out.push_str(&body);
        Ok(out)
    }

    pub fn save(&self, path: impl AsRef<Path>) -> Result<(), String> {
        self.save_with_header(path, "")
    }

    pub fn save_with_header(&self, path: impl AsRef<Path>, header: &str) -> Result<(), String> {
        let path = path.as_ref();
        let text = self.to_toml_string(header).map_err(|e| format!("{}: {e}", path.display()))?;
        std::fs::write(path, text).map_err(|e| format!("{}: cannot write: {e}", path.display()))
    }

    /// Checks every value on its own (not against a robot); messages name the field.
    pub fn validate(&self) -> Result<(), String> {
        if let Some(lag) = self.torque_lag_s {
            crate::drive::check_lag(lag)?;
        }
        for (i, j) in self.joints.iter().enumerate() {
            if !j.drive_gain.is_finite() || j.drive_gain == 0.0 {
                return Err(format!("joints[{i}].drive_gain = {}: must be finite and non-zero", j.drive_gain));
            }
            j.friction.validate().map_err(|m| format!("joints[{i}].friction: {m}"))?;
            if let Some(a) = j.armature {
                if !(a.is_finite() && a >= 0.0) {
                    return Err(format!("joints[{i}].armature = {a}: must be finite and >= 0"));
                }
            }
            for (what, v) in [("residual_sigma", j.residual_sigma), ("rest_sigma", j.rest_sigma)] {
                if let Some(s) = v {
                    if !(s.is_finite() && s > 0.0) {
                        return Err(format!("joints[{i}].{what} = {s}: must be finite and > 0"));
                    }
                }
            }
        }
        if let Some(p) = &self.payload {
            let flat = p.com.iter().chain(p.inertia.iter().flatten());
            if !p.mass.is_finite() || p.mass < 0.0 || flat.clone().any(|v| !v.is_finite()) {
                return Err(format!("payload: mass must be finite and >= 0, com and inertia finite: {p:?}"));
            }
        }
        for (k, b) in self.bodies.iter().enumerate() {
            let flat = b.h.iter().chain(b.i_o.iter().flatten());
            if !b.mass.is_finite() || flat.clone().any(|v| !v.is_finite()) {
                return Err(format!("bodies[{k}]: non-finite value"));
            }
        }
        Ok(())
    }
}

/// Applies `params` onto `robot`: gains, friction and payload into its configuration, the
/// model rebuilt, then the bodies' inertial parameters (if any) with the payload on top.
/// Errors (robot unchanged) on a wrong joint or body count, a joint name that does not
/// match, or an invalid value.
pub fn apply(robot: &mut Robot, params: &Params) -> Result<(), String> {
    let src = robot.source.clone();
    params.validate()?;
    let n = robot.n();
    if params.joints.len() != n {
        return Err(format!("params have {} joints, robot `{src}` has {n}", params.joints.len()));
    }
    if !params.bodies.is_empty() && params.bodies.len() != n {
        return Err(format!("params have {} bodies, robot `{src}` has {n} moving bodies", params.bodies.len()));
    }
    for (i, j) in params.joints.iter().enumerate() {
        if let Some(name) = &j.name {
            if name != &robot.model.joint_names[i] {
                return Err(format!(
                    "params joints[{i}] is `{name}`, joint {} of robot `{src}` is `{}`",
                    i + 1,
                    robot.model.joint_names[i]
                ));
            }
        }
    }
    let mut r = robot.clone();
    for (jp, j) in r.config.joints.iter_mut().zip(&params.joints) {
        jp.drive_gain = j.drive_gain;
        jp.friction = j.friction;
        jp.torque_sigma = j.residual_sigma;
        jp.rest_torque_sigma = j.rest_sigma;
    }
    if params.payload.is_some() {
        r.config.payload = params.payload;
    }
    // The drive timing the parameters were identified under; absent is the default.
    r.config.torque_lag_s = params.torque_lag_s.unwrap_or(0.0);
    r.config.velocity_timing = params.velocity_timing.unwrap_or_default();
    if params.bodies.is_empty() {
        r.rebuild_model().map_err(|e| e.to_string())?;
    } else {
        // The bodies exclude the payload: rebuild without it, swap the bodies in, add it.
        let payload = r.config.payload.take();
        r.rebuild_model().map_err(|e| e.to_string())?;
        for (y, b) in r.model.inertias.iter_mut().zip(&params.bodies) {
            *y = b.to_inertia();
        }
        if let Some(p) = &payload {
            r.model = r.model.with_payload(p).map_err(|e| format!("{src}: payload: {e}"))?;
        }
        r.config.payload = payload;
    }
    for (a, j) in r.model.armature.iter_mut().zip(&params.joints) {
        *a = j.armature.unwrap_or(0.0);
    }
    *robot = r;
    Ok(())
}
