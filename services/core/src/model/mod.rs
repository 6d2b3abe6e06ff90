//! Robot model and rigid-body dynamics, Pinocchio style.
//!
//! * [`Model`] is built once (from URDF, optionally with a payload and scaled masses) and
//!   never changes; algorithms take it by `&`.
//! * [`Data`] holds every workspace the algorithms need, sized from the model in
//!   [`Data::new`]. No algorithm allocates afterwards: they only index into these
//!   preallocated `Vec`s / `DVector`s / `DMatrix`es and use fixed-size nalgebra types
//!   on the stack (checked with a counting global allocator in `tests/oracle.rs`).
//! * Algorithms are free functions `f(&model, &mut data, q, ...)` writing into named
//!   `Data` fields (see each function's doc).
//!
//! Scope: serial chains (joint `i`'s parent is joint `i-1`), fixed base, revolute /
//! continuous / prismatic joints, 1 DoF each (`nq == nv == n`).
//!
//! Slices passed to the algorithms must have length `model.nv` (and Jacobian outputs
//! must be 6×nv): a wrong length is a programming error and panics. Services validate
//! message lengths before calling in.

pub mod aba;
pub mod config;
pub mod coriolis;
pub mod crba;
pub mod forward_dynamics;
pub mod friction;
pub mod jacobian;
pub mod kinematics;
pub mod params;
pub mod rnea;
pub mod spatial;
pub mod urdf;

pub use aba::aba;
pub use config::{ConfigError, JointParams, Robot, RobotConfig, VelocityTiming, PRESETS};
pub use coriolis::{coriolis_matrix, coriolis_transpose_times_qd};
pub use crba::crba;
pub use forward_dynamics::{forward_dynamics, forward_dynamics_with_external};
pub use friction::{friction_torque, Friction, Sigmoid};
pub use jacobian::{frame_jacobian, tool_jacobian};
pub use kinematics::{forward_kinematics, frame_placement, tool_pose};
pub use rnea::{coriolis_times_qd, gravity, nonlinear_effects, rnea, rnea_with_external};
pub use spatial::{Force, Inertia, Motion, SE3};

use nalgebra::{DMatrix, DVector, Matrix3, Matrix6, Vector3, Vector6};
use serde::{Deserialize, Serialize};

/// Kind of a moving joint.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum JointType {
    /// Revolute with position limits.
    Revolute,
    /// Revolute without position limits (limits are ±∞ in the model).
    Continuous,
    /// Translation along the axis.
    Prismatic,
}

/// A named frame rigidly attached to a joint's body (or to the fixed base).
#[derive(Clone, Debug, PartialEq)]
pub struct Frame {
    pub name: String,
    /// Index of the moving joint whose body carries the frame; `None` = the fixed base
    /// (world).
    pub parent_joint: Option<usize>,
    /// Placement of the frame in the parent joint's frame (or in world).
    pub placement: SE3,
}

/// A rigid payload held at the tool. `com` and `inertia` (about the centre of mass) are
/// expressed in the tool frame.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Payload {
    pub mass: f64,
    #[serde(default)]
    pub com: [f64; 3],
    #[serde(default)]
    pub inertia: [[f64; 3]; 3],
}

/// Errors building or modifying a model. Messages name the offending link, joint or
/// field.
#[derive(Debug, thiserror::Error, Clone, PartialEq)]
pub enum ModelError {
    #[error("URDF could not be parsed: {0}")]
    Parse(String),
    #[error("URDF {kind} `{name}`: {what} is not finite")]
    NonFinite { kind: &'static str, name: String, what: String },
    #[error("URDF {kind} `{name}`: {msg}")]
    Invalid { kind: &'static str, name: String, msg: String },
    #[error("unknown tool frame `{0}` (not a link of the URDF)")]
    UnknownToolFrame(String),
    #[error("URDF is not a serial chain to `{tool}`: joint `{joint}` branches off link `{link}` and carries {mass} kg off the chain")]
    Branching { tool: String, joint: String, link: String, mass: f64 },
    #[error("URDF structure: {0}")]
    Structure(String),
    #[error("payload: {0}")]
    Payload(String),
    #[error("link mass scaling: {0}")]
    Scaling(String),
}

/// Immutable robot model (serial chain, fixed base).
#[derive(Clone, Debug, PartialEq)]
pub struct Model {
    /// Robot name from the URDF.
    pub name: String,
    pub nq: usize,
    pub nv: usize,
    /// Moving joints, root to tool.
    pub joint_names: Vec<String>,
    pub joint_types: Vec<JointType>,
    /// Unit joint axes in the joint frame.
    pub axes: Vec<Vector3<f64>>,
    /// Parent of each joint (`None` for the first): `Some(i - 1)` on a serial chain.
    pub parents: Vec<Option<usize>>,
    /// Placement of joint `i`'s frame in its parent joint's frame (world for joint 0) at
    /// `q_i = 0`; fixed joints in between are folded in.
    pub joint_placements: Vec<SE3>,
    /// Spatial inertia of the body moved by joint `i`, in joint `i`'s frame, including
    /// every link fixed to it (and the payload, if attached).
    pub inertias: Vec<Inertia>,
    /// Inertia of everything fixed to the base (does not enter fixed-base dynamics).
    pub base_inertia: Inertia,
    /// Every link on the chain (and links fixed to it), then nothing else; the tool
    /// frame is one of them.
    pub frames: Vec<Frame>,
    /// Index into `frames` of the tool frame.
    pub tool_frame: usize,
    /// Gravity in world, m/s² (default `[0, 0, -9.81]`).
    pub gravity: Vector3<f64>,
    /// URDF position limits, rad or m (±∞ for continuous joints).
    pub lower_limits: Vec<f64>,
    pub upper_limits: Vec<f64>,
    /// URDF velocity and effort limits (0 when the URDF gives none).
    pub velocity_limits: Vec<f64>,
    pub effort_limits: Vec<f64>,
    /// Reflected rotor inertia per joint, kg·m² (0 from a URDF, which has none; set from
    /// identified params). Adds `a_j q̈_j` to the RNEA torque and `a_j` to `M_jj`: a rotor
    /// turning with the joint through a gear of ratio r adds r²·I_rotor about the joint axis.
    pub armature: Vec<f64>,
}

impl Model {
    /// Build from URDF text; `tool_frame` must be a link name. See [`urdf`].
    pub fn from_urdf_str(xml: &str, tool_frame: &str) -> Result<Model, ModelError> {
        urdf::build_model(xml, tool_frame)
    }

    /// Index of a named frame (a link name).
    pub fn frame_id(&self, name: &str) -> Option<usize> {
        self.frames.iter().position(|f| f.name == name)
    }

    /// Index of a moving joint by name.
    pub fn joint_id(&self, name: &str) -> Option<usize> {
        self.joint_names.iter().position(|n| n == name)
    }

    /// The same model with another gravity vector.
    pub fn with_gravity(&self, gravity: [f64; 3]) -> Result<Model, ModelError> {
        if gravity.iter().any(|g| !g.is_finite()) {
            return Err(ModelError::Structure(format!("gravity {gravity:?} is not finite")));
        }
        let mut m = self.clone();
        m.gravity = Vector3::from(gravity);
        Ok(m)
    }

    /// The same model with a payload rigidly attached to the tool frame's body.
    /// Errors on a non-finite or negative mass, or a tool frame fixed to the base.
    pub fn with_payload(&self, payload: &Payload) -> Result<Model, ModelError> {
        let flat = payload.com.iter().chain(payload.inertia.iter().flatten());
        if !payload.mass.is_finite() || flat.clone().any(|v| !v.is_finite()) {
            return Err(ModelError::Payload(format!("non-finite value in {payload:?}")));
        }
        if payload.mass < 0.0 {
            return Err(ModelError::Payload(format!("mass {} is negative", payload.mass)));
        }
        let frame = &self.frames[self.tool_frame];
        let Some(body) = frame.parent_joint else {
            return Err(ModelError::Payload(format!("tool frame `{}` is fixed to the base; a payload there has no effect", frame.name)));
        };
        let i = payload.inertia;
        let i_com = Matrix3::new(i[0][0], i[0][1], i[0][2], i[1][0], i[1][1], i[1][2], i[2][0], i[2][1], i[2][2]);
        let y_tool = Inertia::from_mass_com_inertia(payload.mass, Vector3::from(payload.com), i_com);
        let mut m = self.clone();
        m.inertias[body] = m.inertias[body].add(&frame.placement.act_inertia(&y_tool));
        Ok(m)
    }

    /// The same model with the mass and inertia of each moving body scaled by
    /// `factors[i]` (a deliberate model mismatch for simulation). `factors.len()` must be
    /// `nv`, each factor finite and ≥ 0.
    pub fn with_scaled_link_masses(&self, factors: &[f64]) -> Result<Model, ModelError> {
        if factors.len() != self.nv {
            return Err(ModelError::Scaling(format!("{} factors given for {} moving bodies", factors.len(), self.nv)));
        }
        if let Some((i, f)) = factors.iter().enumerate().find(|(_, f)| !f.is_finite() || **f < 0.0) {
            return Err(ModelError::Scaling(format!("factor {f} for body of joint `{}` must be finite and >= 0", self.joint_names[i])));
        }
        let mut m = self.clone();
        for (y, f) in m.inertias.iter_mut().zip(factors) {
            *y = y.scaled(*f);
        }
        Ok(m)
    }

    /// Total mass of the moving bodies, kg.
    pub fn moving_mass(&self) -> f64 {
        self.inertias.iter().map(|y| y.mass).sum()
    }
}

/// Preallocated workspace for one [`Model`]. Output fields:
///
/// | field | written by |
/// |---|---|
/// | `li_m_i`, `o_m_i` | every algorithm that takes `q` (joint placements, parent / world) |
/// | `v`, `a`, `f` | `rnea` family (body twist, acceleration, force, local frames) |
/// | `tau` | `rnea`, `rnea_with_external` |
/// | `g` | `gravity` |
/// | `nle` | `nonlinear_effects` (`C q̇ + g`) |
/// | `cqd` | `coriolis_times_qd` (`C q̇`) |
/// | `m` | `crba` (full symmetric) |
/// | `c` | `coriolis_matrix` |
/// | `ctqd` | `coriolis_transpose_times_qd` (`Cᵀ q̇`, also fills `c`) |
/// | `ddq` | `forward_dynamics` (also fills `m`, `nle`, `chol`) |
#[derive(Clone, Debug)]
pub struct Data {
    pub li_m_i: Vec<SE3>,
    pub o_m_i: Vec<SE3>,
    pub v: Vec<Motion>,
    pub a: Vec<Motion>,
    pub f: Vec<Force>,
    pub tau: DVector<f64>,
    pub g: DVector<f64>,
    pub nle: DVector<f64>,
    pub cqd: DVector<f64>,
    pub m: DMatrix<f64>,
    pub c: DMatrix<f64>,
    pub ctqd: DVector<f64>,
    pub ddq: DVector<f64>,
    /// Lower Cholesky factor of `m` (forward dynamics).
    pub chol: DMatrix<f64>,
    // Workspaces.
    pub(crate) ycrb: Vec<Inertia>,
    pub(crate) o_s: Vec<Motion>,
    pub(crate) o_ds: Vec<Motion>,
    pub(crate) o_ycrb: Vec<Matrix6<f64>>,
    pub(crate) o_bcrb: Vec<Matrix6<f64>>,
    pub(crate) tmp: DVector<f64>,
    // ABA: articulated inertias and bias forces, `U = I^A S`, `D = Sᵀ U`, `u = τ − Sᵀ p^A`,
    // velocity-product accelerations `c`.
    pub(crate) ia: Vec<Matrix6<f64>>,
    pub(crate) pa: Vec<Vector6<f64>>,
    pub(crate) ua: Vec<Vector6<f64>>,
    pub(crate) da: Vec<f64>,
    pub(crate) uu: Vec<f64>,
    pub(crate) ca: Vec<Motion>,
}

impl Data {
    pub fn new(model: &Model) -> Data {
        let n = model.nv;
        Data {
            li_m_i: vec![SE3::identity(); n],
            o_m_i: vec![SE3::identity(); n],
            v: vec![Motion::zero(); n],
            a: vec![Motion::zero(); n],
            f: vec![Force::zero(); n],
            tau: DVector::zeros(n),
            g: DVector::zeros(n),
            nle: DVector::zeros(n),
            cqd: DVector::zeros(n),
            m: DMatrix::zeros(n, n),
            c: DMatrix::zeros(n, n),
            ctqd: DVector::zeros(n),
            ddq: DVector::zeros(n),
            chol: DMatrix::zeros(n, n),
            ycrb: vec![Inertia::zero(); n],
            o_s: vec![Motion::zero(); n],
            o_ds: vec![Motion::zero(); n],
            o_ycrb: vec![Matrix6::zeros(); n],
            o_bcrb: vec![Matrix6::zeros(); n],
            tmp: DVector::zeros(n),
            ia: vec![Matrix6::zeros(); n],
            pa: vec![Vector6::zeros(); n],
            ua: vec![Vector6::zeros(); n],
            da: vec![0.0; n],
            uu: vec![0.0; n],
            ca: vec![Motion::zero(); n],
        }
    }
}

/// Joint motion `X_J(q)` of joint `i`, in the joint frame (any axis).
#[inline]
fn joint_transform(model: &Model, i: usize, q: f64) -> SE3 {
    let u = model.axes[i];
    match model.joint_types[i] {
        JointType::Revolute | JointType::Continuous => SE3::new(spatial::axis_angle(&u, q), Vector3::zeros()),
        JointType::Prismatic => SE3::new(Matrix3::identity(), u * q),
    }
}

/// `li_m_i(q)`: joint `i`'s frame in its parent's, the fixed placement composed with the
/// joint's motion. A revolute joint about a coordinate axis (every joint of the UR and Panda
/// URDFs) turns two columns of the placement's rotation: 12 products instead of Rodrigues'
/// formula and a 3×3 product, in every algorithm's forward pass.
#[inline]
pub(crate) fn parent_placement(model: &Model, i: usize, q: f64) -> SE3 {
    let u = model.axes[i];
    let xp = &model.joint_placements[i];
    if matches!(model.joint_types[i], JointType::Revolute | JointType::Continuous) {
        // The axis's index if it is ±e_k, with its sign.
        let aligned = match (u.x, u.y, u.z) {
            (x, 0.0, 0.0) if x.abs() == 1.0 => Some((0, x)),
            (0.0, y, 0.0) if y.abs() == 1.0 => Some((1, y)),
            (0.0, 0.0, z) if z.abs() == 1.0 => Some((2, z)),
            _ => None,
        };
        if let Some((k, sign)) = aligned {
            let (s, c) = (sign * q).sin_cos();
            // Rotation about e_k mixes the two other columns a, b (in cyclic order k, a, b).
            let (a, b) = ((k + 1) % 3, (k + 2) % 3);
            let (ca, cb) = (xp.rot.column(a).into_owned(), xp.rot.column(b).into_owned());
            let mut rot = xp.rot;
            rot.set_column(a, &(ca * c + cb * s));
            rot.set_column(b, &(cb * c - ca * s));
            return SE3 { rot, trans: xp.trans };
        }
    }
    xp.compose(&joint_transform(model, i, q))
}

/// Motion subspace `S` of joint `i` in its own frame (constant for 1-DoF joints).
#[inline]
pub(crate) fn motion_subspace(model: &Model, i: usize) -> Motion {
    let u = model.axes[i];
    match model.joint_types[i] {
        JointType::Revolute | JointType::Continuous => Motion::new(Vector3::zeros(), u),
        JointType::Prismatic => Motion::new(u, Vector3::zeros()),
    }
}

/// Fill `li_m_i` and `o_m_i` for configuration `q`.
#[inline]
pub(crate) fn update_placements(model: &Model, data: &mut Data, q: &[f64]) {
    assert_eq!(q.len(), model.nq, "q has {} entries, model has nq = {}", q.len(), model.nq);
    for i in 0..model.nv {
        data.li_m_i[i] = parent_placement(model, i, q[i]);
        data.o_m_i[i] = match model.parents[i] {
            Some(p) => data.o_m_i[p].compose(&data.li_m_i[i]),
            None => data.li_m_i[i],
        };
    }
}

#[inline]
pub(crate) fn check_len(name: &str, v: &[f64], n: usize) {
    assert_eq!(v.len(), n, "{name} has {} entries, model has nv = {n}", v.len());
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The coordinate-axis fast path of `parent_placement` against the general one, for
    /// every ±e_k (the shipped URDFs have only +y and +z) and both joint kinds.
    #[test]
    fn a_joint_about_a_coordinate_axis_moves_as_rodrigues_says() {
        let mut model = Robot::load("ur5").expect("preset").model;
        let placement = SE3::from_xyz_rpy([0.1, -0.2, 0.3], [0.4, -0.5, 0.6]);
        for axis in [Vector3::x(), Vector3::y(), Vector3::z(), -Vector3::x(), -Vector3::y(), -Vector3::z()] {
            for kind in [JointType::Revolute, JointType::Continuous, JointType::Prismatic] {
                model.axes[0] = axis;
                model.joint_types[0] = kind;
                model.joint_placements[0] = placement;
                for q in [-2.7, -0.3, 0.0, 1.1, 3.0] {
                    let fast = parent_placement(&model, 0, q);
                    let general = placement.compose(&joint_transform(&model, 0, q));
                    assert!((fast.rot - general.rot).abs().max() < 1e-14, "{axis:?} {kind:?} q = {q}");
                    assert!((fast.trans - general.trans).abs().max() < 1e-14, "{axis:?} {kind:?} q = {q}");
                }
            }
        }
    }
}
