//! Hybrid position/force control for a position-controlled arm (paper 003, §3.4, §4.5):
//! the force axes close an explicit force loop around the virtual force sensor, the
//! remaining axes follow a path, and a damped-least-squares differential IK turns the
//! task twist into the cyclic-synchronous-position target the drive tracks.
//!
//! * [`hybrid`]: the controller ([`HybridController`]): phases, selection, safety gate.
//! * [`pi`]: the PI force law with anti-windup.
//! * [`path`]: the back-and-forth grinding line.
//! * [`ik`]: DLS differential IK and its integration into q targets.
//! * [`axes`]: task axes and selections in the tool frame.

pub mod axes;
pub mod gate;
pub mod hybrid;
pub mod ik;
pub mod path;
pub mod pi;

pub use axes::{Axis, AxisSet};
pub use gate::{GateChange, SafetyGate};
pub use hybrid::{ControlInput, ControlState, ControllerConfig, HoldReason, HybridController, Outcome, Phase, StepError};
pub use ik::{dls_solve, IkInfo, IkIntegrator, JointLimits};
pub use path::{LinePath, PathPoint};
pub use pi::{Pi, PiGains};
