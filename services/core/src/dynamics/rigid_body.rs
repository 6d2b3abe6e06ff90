//! Rigid-body dynamics from the URDF (RNEA, CRBA, Coriolis) plus the robot config's
//! friction model: the default `DynamicsModel` (`--dynamics rnea`).

use super::{DynamicsModel, DynamicsTerms};
use crate::model::{self, Data, Model, Robot};

pub struct RigidBodyDynamics {
    model: Model,
    data: Data,
    friction: Vec<model::Friction>,
    tool: usize,
}

impl RigidBodyDynamics {
    pub fn new(robot: &Robot) -> Self {
        let model = robot.model.clone();
        RigidBodyDynamics {
            data: Data::new(&model),
            friction: robot.config.joints.iter().map(|j| j.friction).collect(),
            tool: model.tool_frame,
            model,
        }
    }
}

impl DynamicsModel for RigidBodyDynamics {
    fn name(&self) -> &str {
        "rnea"
    }
    fn n_joints(&self) -> usize {
        self.model.nv
    }
    fn compute(&mut self, q: &[f64], qd: &[f64], qdd: &[f64], out: &mut DynamicsTerms) {
        let (m, d) = (&self.model, &mut self.data);
        for (i, f) in self.friction.iter().enumerate() {
            out.tau_friction[i] = model::friction_torque(f, qd[i]);
        }
        model::rnea(m, d, q, qd, qdd);
        out.tau_model.copy_from(&d.tau);
        out.tau_model += &out.tau_friction;
        model::gravity(m, d, q);
        out.gravity.copy_from(&d.g);
        model::crba(m, d, q);
        out.mass.copy_from(&d.m);
        out.mass.mul_to(&nalgebra::DVectorView::from_slice(qd, qd.len()), &mut out.momentum);
        model::coriolis_transpose_times_qd(m, d, q, qd);
        for i in 0..m.nv {
            out.beta[i] = d.g[i] - d.ctqd[i] + out.tau_friction[i];
        }
        model::forward_kinematics(m, d, q);
        let (p, r) = model::frame_placement(m, d, self.tool);
        out.tool_position = p;
        out.tool_rotation = r;
        model::frame_jacobian(m, d, q, self.tool, &mut out.jacobian);
    }
}
