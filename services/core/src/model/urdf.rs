//! URDF → [`Model`] for serial chains.
//!
//! Rules:
//! * The chain is the path from the root link (the one link without a parent joint that
//!   leads to the tool) down to the tool link. Its revolute / continuous / prismatic joints
//!   become the model's joints, root to tool.
//! * A fixed joint merges its child link into the parent body: the inertias are summed
//!   (in the body's frame) and the link stays available as a named frame.
//! * Off the chain: a sub-tree reached through fixed joints only is rigidly attached, so it
//!   is merged the same way (mass and frames). A sub-tree behind a moving joint, or a link
//!   that is not connected to the root, is ignored if massless and is an error
//!   ([`ModelError::Branching`] / [`ModelError::Structure`]) otherwise: its motion would
//!   change the dynamics and this model cannot represent it.
//! * Every number used (origins, axes, masses, inertias, limits) must be finite; masses
//!   ≥ 0; axes of moving joints non-zero (they are normalised, as Pinocchio does).
use std::collections::HashMap;

use nalgebra::{Matrix3, Vector3};

use super::spatial::{Inertia, SE3};
use super::{Frame, JointType, Model, ModelError};

fn finite3(v: &[f64; 3]) -> bool {
    v.iter().all(|x| x.is_finite())
}

fn check_link(link: &urdf_rs::Link) -> Result<(), ModelError> {
    let i = &link.inertial;
    let nf = |what: &str| ModelError::NonFinite { kind: "link", name: link.name.clone(), what: what.into() };
    if !finite3(&i.origin.xyz.0) || !finite3(&i.origin.rpy.0) {
        return Err(nf("inertial origin"));
    }
    if !i.mass.value.is_finite() {
        return Err(nf("mass"));
    }
    let t = &i.inertia;
    if ![t.ixx, t.ixy, t.ixz, t.iyy, t.iyz, t.izz].iter().all(|x| x.is_finite()) {
        return Err(nf("inertia"));
    }
    if i.mass.value < 0.0 {
        return Err(ModelError::Invalid { kind: "link", name: link.name.clone(), msg: format!("mass {} is negative", i.mass.value) });
    }
    Ok(())
}

fn check_joint(j: &urdf_rs::Joint) -> Result<(), ModelError> {
    let nf = |what: &str| ModelError::NonFinite { kind: "joint", name: j.name.clone(), what: what.into() };
    if !finite3(&j.origin.xyz.0) || !finite3(&j.origin.rpy.0) {
        return Err(nf("origin"));
    }
    if !finite3(&j.axis.xyz.0) {
        return Err(nf("axis"));
    }
    let l = &j.limit;
    if !(l.lower.is_finite() && l.upper.is_finite() && l.effort.is_finite() && l.velocity.is_finite()) {
        return Err(nf("limit"));
    }
    Ok(())
}

/// Inertia of a URDF link in its own link frame.
fn link_inertia(link: &urdf_rs::Link) -> Inertia {
    let i = &link.inertial;
    let t = &i.inertia;
    let i_inertial = Matrix3::new(t.ixx, t.ixy, t.ixz, t.ixy, t.iyy, t.iyz, t.ixz, t.iyz, t.izz);
    let x = SE3::from_xyz_rpy(i.origin.xyz.0, i.origin.rpy.0);
    let i_link = x.rot * i_inertial * x.rot.transpose();
    Inertia::from_mass_com_inertia(i.mass.value, x.trans, i_link)
}

struct Tree<'a> {
    robot: &'a urdf_rs::Robot,
    link_by_name: HashMap<&'a str, usize>,
    /// link index → index of its parent joint
    parent_joint: Vec<Option<usize>>,
    /// link index → indices of its child joints
    child_joints: Vec<Vec<usize>>,
}

impl<'a> Tree<'a> {
    fn link(&self, name: &str) -> usize {
        self.link_by_name[name]
    }

    /// Total mass of a link and everything below it.
    fn subtree_mass(&self, link: usize) -> f64 {
        let own = self.robot.links[link].inertial.mass.value;
        own + self.child_joints[link].iter().map(|&j| self.subtree_mass(self.link(&self.robot.joints[j].child.link))).sum::<f64>()
    }
}

/// Accumulates the body currently being built while walking the chain.
struct Builder<'a> {
    tool: &'a str,
    frames: Vec<Frame>,
    inertias: Vec<Inertia>,
    base_inertia: Inertia,
}

impl<'a> Builder<'a> {
    /// Merge `link` (placed at `x` in the current body) into body `body`, add its frame,
    /// then merge its fixed off-chain children, skipping the joint `skip` (the chain's
    /// next joint).
    fn merge_link(&mut self, tree: &Tree, link: usize, body: Option<usize>, x: SE3, skip: Option<usize>) -> Result<(), ModelError> {
        let l = &tree.robot.links[link];
        let y = x.act_inertia(&link_inertia(l));
        match body {
            Some(b) => self.inertias[b] = self.inertias[b].add(&y),
            None => self.base_inertia = self.base_inertia.add(&y),
        }
        self.frames.push(Frame { name: l.name.clone(), parent_joint: body, placement: x });
        for &j in &tree.child_joints[link] {
            if Some(j) == skip {
                continue;
            }
            let joint = &tree.robot.joints[j];
            let child = tree.link(&joint.child.link);
            if joint.joint_type == urdf_rs::JointType::Fixed {
                let xc = x.compose(&SE3::from_xyz_rpy(joint.origin.xyz.0, joint.origin.rpy.0));
                self.merge_link(tree, child, body, xc, None)?;
            } else {
                let mass = tree.subtree_mass(child);
                if mass > 0.0 {
                    return Err(ModelError::Branching {
                        tool: self.tool.to_string(),
                        joint: joint.name.clone(),
                        link: l.name.clone(),
                        mass,
                    });
                }
            }
        }
        Ok(())
    }
}

pub(crate) fn build_model(xml: &str, tool_frame: &str) -> Result<Model, ModelError> {
    // urdf-rs panics on nothing we know of, but it is third-party code parsing untrusted
    // text: a panic there must become an error, not take the process down.
    let robot = std::panic::catch_unwind(|| urdf_rs::read_from_string(xml))
        .map_err(|_| ModelError::Parse("the URDF parser panicked on this input".into()))?
        .map_err(|e| ModelError::Parse(e.to_string()))?;

    let mut link_by_name = HashMap::new();
    for (i, l) in robot.links.iter().enumerate() {
        check_link(l)?;
        if link_by_name.insert(l.name.as_str(), i).is_some() {
            return Err(ModelError::Invalid { kind: "link", name: l.name.clone(), msg: "defined twice".into() });
        }
    }
    let mut parent_joint = vec![None; robot.links.len()];
    let mut child_joints = vec![Vec::new(); robot.links.len()];
    let mut joint_names = HashMap::new();
    for (j, joint) in robot.joints.iter().enumerate() {
        check_joint(joint)?;
        if joint_names.insert(joint.name.as_str(), j).is_some() {
            return Err(ModelError::Invalid { kind: "joint", name: joint.name.clone(), msg: "defined twice".into() });
        }
        let unknown = |which: &str, link: &str| ModelError::Invalid {
            kind: "joint",
            name: joint.name.clone(),
            msg: format!("{which} link `{link}` is not defined"),
        };
        let &p = link_by_name.get(joint.parent.link.as_str()).ok_or_else(|| unknown("parent", &joint.parent.link))?;
        let &c = link_by_name.get(joint.child.link.as_str()).ok_or_else(|| unknown("child", &joint.child.link))?;
        if let Some(other) = parent_joint[c] {
            let other: &urdf_rs::Joint = &robot.joints[other];
            return Err(ModelError::Invalid {
                kind: "link",
                name: joint.child.link.clone(),
                msg: format!("has two parent joints, `{}` and `{}`", other.name, joint.name),
            });
        }
        parent_joint[c] = Some(j);
        child_joints[p].push(j);
    }
    let tree = Tree { robot: &robot, link_by_name, parent_joint, child_joints };

    let tool_link = *tree.link_by_name.get(tool_frame).ok_or_else(|| ModelError::UnknownToolFrame(tool_frame.to_string()))?;

    // Walk tool → root; a cycle would never reach a root, so bound the walk.
    let mut chain_joints = Vec::new();
    let mut link = tool_link;
    while let Some(j) = tree.parent_joint[link] {
        chain_joints.push(j);
        if chain_joints.len() > robot.joints.len() {
            return Err(ModelError::Structure(format!("kinematic loop above link `{tool_frame}`")));
        }
        link = tree.link(&robot.joints[j].parent.link);
    }
    chain_joints.reverse();
    let root = link;
    if chain_joints.iter().all(|&j| robot.joints[j].joint_type == urdf_rs::JointType::Fixed) {
        return Err(ModelError::Structure(format!(
            "no moving joint between root link `{}` and tool frame `{tool_frame}`",
            robot.links[root].name
        )));
    }

    // Other roots: disconnected links must not carry mass.
    for (i, l) in robot.links.iter().enumerate() {
        if i != root && tree.parent_joint[i].is_none() {
            let mass = tree.subtree_mass(i);
            if mass > 0.0 {
                return Err(ModelError::Structure(format!(
                    "link `{}` ({mass} kg with its children) is not connected to root link `{}`",
                    l.name, robot.links[root].name
                )));
            }
        }
    }

    let mut b = Builder { tool: tool_frame, frames: Vec::new(), inertias: Vec::new(), base_inertia: Inertia::zero() };
    let mut names = Vec::new();
    let mut types = Vec::new();
    let mut axes = Vec::new();
    let mut placements = Vec::new();
    let (mut lower, mut upper, mut vel, mut eff) = (Vec::new(), Vec::new(), Vec::new(), Vec::new());

    // Placement of the current link in the current body's frame.
    let mut body: Option<usize> = None;
    b.merge_link(&tree, root, None, SE3::identity(), chain_joints.first().copied())?;
    let mut x_body = SE3::identity();
    for (k, &j) in chain_joints.iter().enumerate() {
        let joint = &robot.joints[j];
        let child = tree.link(&joint.child.link);
        let origin = SE3::from_xyz_rpy(joint.origin.xyz.0, joint.origin.rpy.0);
        let x_joint = x_body.compose(&origin);
        let jt = match joint.joint_type {
            urdf_rs::JointType::Fixed => None,
            urdf_rs::JointType::Revolute => Some(JointType::Revolute),
            urdf_rs::JointType::Continuous => Some(JointType::Continuous),
            urdf_rs::JointType::Prismatic => Some(JointType::Prismatic),
            ref other => {
                return Err(ModelError::Invalid {
                    kind: "joint",
                    name: joint.name.clone(),
                    msg: format!("type {other:?} is not supported (revolute, continuous, prismatic, fixed)"),
                })
            }
        };
        let next = chain_joints.get(k + 1).copied();
        match jt {
            None => {
                b.merge_link(&tree, child, body, x_joint, next)?;
                x_body = x_joint;
            }
            Some(t) => {
                let a = Vector3::from(joint.axis.xyz.0);
                let norm = a.norm();
                if !(norm > 1e-12) {
                    return Err(ModelError::Invalid { kind: "joint", name: joint.name.clone(), msg: "axis is zero".into() });
                }
                let i = names.len();
                names.push(joint.name.clone());
                types.push(t);
                axes.push(a / norm);
                placements.push(x_joint);
                b.inertias.push(Inertia::zero());
                let l = &joint.limit;
                if t == JointType::Continuous {
                    lower.push(f64::NEG_INFINITY);
                    upper.push(f64::INFINITY);
                } else {
                    if l.lower > l.upper {
                        return Err(ModelError::Invalid {
                            kind: "joint",
                            name: joint.name.clone(),
                            msg: format!("limit lower {} > upper {}", l.lower, l.upper),
                        });
                    }
                    lower.push(l.lower);
                    upper.push(l.upper);
                }
                vel.push(l.velocity);
                eff.push(l.effort);
                body = Some(i);
                x_body = SE3::identity();
                b.merge_link(&tree, child, body, SE3::identity(), next)?;
            }
        }
    }
    let n = names.len();
    let tool = b.frames.iter().position(|f| f.name == tool_frame).expect("the tool link is on the chain");
    Ok(Model {
        name: robot.name.clone(),
        nq: n,
        nv: n,
        joint_names: names,
        joint_types: types,
        axes,
        parents: (0..n).map(|i| i.checked_sub(1)).collect(),
        joint_placements: placements,
        inertias: b.inertias,
        base_inertia: b.base_inertia,
        frames: b.frames,
        tool_frame: tool,
        gravity: Vector3::new(0.0, 0.0, -9.81),
        lower_limits: lower,
        upper_limits: upper,
        velocity_limits: vel,
        effort_limits: eff,
        armature: vec![0.0; n],
    })
}
