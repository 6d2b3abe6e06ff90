//! External loads of a scenario, resolved against a model (frame names → ids, planes
//! placed), and their evaluation at a state: τ_ext = J_toolᵀ W_tool + Σ J_linkᵀ F_link.
//!
//! Payloads are not evaluated here: they are bodies of the true model (so their inertia
//! acts), switched in by the simulator; see `Simulator::payload_truth`.

use nalgebra::{DMatrix, Vector3};

use super::scenario::{norm3, Load};
use crate::model::{forward_kinematics, frame_jacobian, frame_placement, Model};

/// Where a force acts.
#[derive(Debug, Clone, Copy, PartialEq)]
pub(crate) enum Site {
    Tool,
    /// A frame other than the tool (its force is not part of the tool wrench truth).
    Frame(usize),
}

#[derive(Debug, Clone)]
pub(crate) enum Kind {
    Wrench {
        wrench: [f64; 6],
        ramp_s: f64,
    },
    Sine {
        axis: usize,
        amplitude: f64,
        omega: f64,
        phase: f64,
        offset: f64,
    },
    Pulse {
        peak: f64,
        duration_s: f64,
        dir: Vector3<f64>,
        site: Site,
    },
    Push {
        force: Vector3<f64>,
        ramp_s: f64,
        site: Site,
    },
    Plane {
        point: Vector3<f64>,
        normal: Vector3<f64>,
        stiffness: f64,
        damping: f64,
        mu: f64,
        slip_velocity: f64,
    },
    /// Index into the simulator's payload models.
    Payload(usize),
}

#[derive(Debug, Clone)]
pub(crate) struct ResolvedLoad {
    pub start: f64,
    pub end: f64,
    pub kind: Kind,
}

impl ResolvedLoad {
    pub fn active(&self, t: f64) -> bool {
        t >= self.start && t < self.end
    }
}

fn ramp(t: f64, start: f64, ramp_s: f64) -> f64 {
    if ramp_s <= 0.0 {
        1.0
    } else {
        ((t - start) / ramp_s).clamp(0.0, 1.0)
    }
}

fn site(model: &Model, frame: Option<&str>, i: usize) -> Result<Site, String> {
    match frame {
        None => Ok(Site::Tool),
        Some(name) => match model.frame_id(name) {
            Some(id) if id == model.tool_frame => Ok(Site::Tool),
            Some(id) => Ok(Site::Frame(id)),
            None => Err(format!(
                "loads[{i}]: frame `{name}` is not a frame of the model (frames: {})",
                model.frames.iter().map(|f| f.name.as_str()).collect::<Vec<_>>().join(", ")
            )),
        },
    }
}

/// Resolves the scenario's loads against `model`; `home_tool` is the tool origin at the
/// home pose (for planes placed by `home_offset`). Payloads are numbered in order.
pub(crate) fn resolve(model: &Model, loads: &[Load], home_tool: Vector3<f64>) -> Result<Vec<ResolvedLoad>, String> {
    let mut out = Vec::with_capacity(loads.len());
    let mut n_payload = 0;
    for (i, load) in loads.iter().enumerate() {
        let (start, end) = load.window();
        let kind = match load {
            Load::ToolWrenchStep { wrench, ramp_s, .. } => Kind::Wrench { wrench: *wrench, ramp_s: *ramp_s },
            Load::ToolWrenchSine { axis, amplitude, frequency_hz, phase, offset, .. } => Kind::Sine {
                axis: axis.index(),
                amplitude: *amplitude,
                omega: 2.0 * std::f64::consts::PI * frequency_hz,
                phase: *phase,
                offset: *offset,
            },
            Load::Pulse { peak, duration_s, direction, frame, .. } => Kind::Pulse {
                peak: *peak,
                duration_s: *duration_s,
                dir: Vector3::from(*direction) / norm3(direction),
                site: site(model, frame.as_deref(), i)?,
            },
            Load::LinkPush { frame, force, ramp_s, .. } => {
                Kind::Push { force: Vector3::from(*force), ramp_s: *ramp_s, site: site(model, Some(frame.as_str()), i)? }
            }
            Load::ContactPlane { point, home_offset, normal, stiffness, damping, friction, slip_velocity, .. } => {
                let point = match (point, home_offset) {
                    (Some(p), _) => Vector3::from(*p),
                    (None, Some(o)) => home_tool + Vector3::from(*o),
                    (None, None) => return Err(format!("loads[{i}]: contact_plane has no point")),
                };
                Kind::Plane {
                    point,
                    normal: Vector3::from(*normal) / norm3(normal),
                    stiffness: *stiffness,
                    damping: *damping,
                    mu: *friction,
                    slip_velocity: *slip_velocity,
                }
            }
            Load::Payload { .. } => {
                n_payload += 1;
                Kind::Payload(n_payload - 1)
            }
        };
        out.push(ResolvedLoad { start, end, kind });
    }
    Ok(out)
}

/// Workspace and result of one load evaluation.
pub(crate) struct LoadEval {
    /// Total external wrench at the tool origin (base frame) from tool loads.
    pub wrench: [f64; 6],
    /// τ_ext of every load evaluated here (tool and link loads).
    pub tau_ext: Vec<f64>,
    /// Any load active, or the plane penetrated.
    pub contact: bool,
    j_tool: DMatrix<f64>,
    j_link: DMatrix<f64>,
}

impl LoadEval {
    pub fn new(n: usize) -> Self {
        LoadEval { wrench: [0.0; 6], tau_ext: vec![0.0; n], contact: false, j_tool: DMatrix::zeros(6, n), j_link: DMatrix::zeros(6, n) }
    }

    /// Evaluates every active load at time `t` and state (q, q̇) of `model`.
    pub fn evaluate(&mut self, model: &Model, data: &mut crate::model::Data, loads: &[ResolvedLoad], t: f64, q: &[f64], qd: &[f64]) {
        self.wrench = [0.0; 6];
        self.tau_ext.fill(0.0);
        self.contact = false;
        if !loads.iter().any(|l| l.active(t)) {
            return;
        }
        // The tool Jacobian is needed by every tool load and by the plane (tool velocity).
        frame_jacobian(model, data, q, model.tool_frame, &mut self.j_tool);
        forward_kinematics(model, data, q);
        let (p_tool, _) = frame_placement(model, data, model.tool_frame);
        for load in loads.iter().filter(|l| l.active(t)) {
            match &load.kind {
                Kind::Wrench { wrench, ramp_s } => {
                    let s = ramp(t, load.start, *ramp_s);
                    for k in 0..6 {
                        self.wrench[k] += s * wrench[k];
                    }
                    self.contact = true;
                }
                Kind::Sine { axis, amplitude, omega, phase, offset } => {
                    self.wrench[*axis] += offset + amplitude * (omega * (t - load.start) + phase).sin();
                    self.contact = true;
                }
                Kind::Pulse { peak, duration_s, dir, site } => {
                    let f = dir * (peak * (std::f64::consts::PI * (t - load.start) / duration_s).sin());
                    self.add_force(model, data, q, *site, &f);
                    self.contact = true;
                }
                Kind::Push { force, ramp_s, site } => {
                    let f = force * ramp(t, load.start, *ramp_s);
                    self.add_force(model, data, q, *site, &f);
                    self.contact = true;
                }
                Kind::Plane { point, normal, stiffness, damping, mu, slip_velocity } => {
                    let depth = (point - p_tool).dot(normal);
                    if depth <= 0.0 {
                        continue;
                    }
                    let mut v = Vector3::zeros();
                    for r in 0..3 {
                        for j in 0..qd.len() {
                            v[r] += self.j_tool[(r, j)] * qd[j];
                        }
                    }
                    let vn = v.dot(normal);
                    // A plane pushes, never pulls: the damper may not make the force negative.
                    let fn_ = (stiffness * depth - damping * vn).max(0.0);
                    let vt = v - normal * vn;
                    // Smooth Coulomb: μ F_n against the sliding direction, linear below
                    // `slip_velocity` so the force is continuous through zero velocity.
                    let vt_norm = vt.norm();
                    let ft = -vt * (mu * fn_ / (vt_norm * vt_norm + slip_velocity * slip_velocity).sqrt());
                    let f = normal * fn_ + ft;
                    for k in 0..3 {
                        self.wrench[k] += f[k];
                    }
                    self.contact = true;
                }
                // Payloads act through the true model.
                Kind::Payload(_) => self.contact = true,
            }
        }
        // τ_ext += J_toolᵀ W_tool.
        for j in 0..q.len() {
            let mut s = 0.0;
            for k in 0..6 {
                s += self.j_tool[(k, j)] * self.wrench[k];
            }
            self.tau_ext[j] += s;
        }
    }

    fn add_force(&mut self, model: &Model, data: &mut crate::model::Data, q: &[f64], site: Site, f: &Vector3<f64>) {
        match site {
            Site::Tool => {
                for k in 0..3 {
                    self.wrench[k] += f[k];
                }
            }
            Site::Frame(id) => {
                frame_jacobian(model, data, q, id, &mut self.j_link);
                for j in 0..q.len() {
                    self.tau_ext[j] += (0..3).map(|k| self.j_link[(k, j)] * f[k]).sum::<f64>();
                }
            }
        }
    }
}

impl LoadEval {
    /// The tool Jacobian of the last evaluation with an active load.
    pub(crate) fn j_tool(&self) -> &DMatrix<f64> {
        &self.j_tool
    }
}
