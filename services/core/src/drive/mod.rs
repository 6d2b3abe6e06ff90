//! Drive sources: where joint states come from (a recording, the simulator, a real drive).
//! The drive-bridge service is a shell around one `DriveSource`.

use crate::msg::TorqueSource;

pub mod align;
pub mod hold;
pub use align::check_lag;
pub use hold::{HoldDecision, HoldLogic, StopChange};

/// Ground truth a source may know (simulation, labelled recordings).
#[derive(Debug, Clone, Default, PartialEq)]
pub struct TruthSample {
    /// True external wrench at the tool, base frame.
    pub wrench: Option<[f64; 6]>,
    /// True external joint torque.
    pub tau_ext: Option<Vec<f64>>,
    pub contact: bool,
}

/// One sample from a drive. Buffers are reused between calls (no allocation per sample
/// once the vectors have their length).
#[derive(Debug, Clone, Default, PartialEq)]
pub struct DriveSample {
    /// Source time, s (replay: the row's `t`).
    pub t: f64,
    pub q: Vec<f64>,
    pub qd: Vec<f64>,
    /// Measured joint torque (from `tau_*`, or drive gain × current).
    pub tau: Vec<f64>,
    /// Motor current when measured, else empty.
    pub current: Vec<f64>,
    /// Commanded position / velocity when known, else empty.
    pub q_cmd: Vec<f64>,
    pub qd_cmd: Vec<f64>,
    pub torque_source: TorqueSource,
    pub truth: Option<TruthSample>,
    /// The drive's own estimate of the tool wrench, base frame (UR: `actual_TCP_force`),
    /// when it makes one: shown beside ours, never used by it.
    pub vendor_wrench: Option<[f64; 6]>,
    /// The drive says it cannot move now, and why (a protective stop, the program not
    /// running): the bridge reports holding and latches a drive fault.
    pub drive_hold: Option<String>,
}

impl DriveSample {
    pub fn with_joints(n: usize) -> Self {
        DriveSample { q: vec![0.0; n], qd: vec![0.0; n], tau: vec![0.0; n], ..Default::default() }
    }
}

/// Errors of a drive source. Messages name the file, line and column where they apply.
#[derive(Debug, thiserror::Error)]
pub enum DriveError {
    #[error("{0}")]
    Input(String),
    #[error("{path}: {source}")]
    Io { path: String, source: std::io::Error },
    #[error("command rejected: {0}")]
    Command(String),
    #[error("{0}")]
    Unsupported(String),
    /// A live drive cannot be read now (connection lost, no package within the deadline):
    /// the bridge holds, reports it and asks again; the source reconnects by itself.
    #[error("{0}")]
    Fault(String),
}

/// How a live drive is stopped from outside its read loop: the bridge calls it from the
/// task that receives the safety monitor's order, so the stop does not wait for the next
/// sample. Both calls must return within a few milliseconds.
pub trait DriveStopper: Send + Sync {
    /// Stops the arm through its controller; `why` goes to the controller's log where it
    /// has one. Returns what was sent, for the bridge's log.
    fn stop(&self, why: &str) -> Result<String, DriveError>;
    /// The stop was reset: the controller may move again once its own state allows.
    fn release(&self) -> Result<(), DriveError>;
}

/// A source of joint states: replay, simulator or real drive.
pub trait DriveSource: Send {
    /// Short name for logs and status ("replay", "sim").
    fn kind(&self) -> &'static str;
    fn n_joints(&self) -> usize;
    /// Nominal sample period, s (the pacing of a replay follows the recorded `t`).
    fn period(&self) -> f64;
    /// Whether the source knows ground truth (then a `Truth` is published per sample).
    fn has_truth(&self) -> bool;
    /// A position command in cyclic-synchronous-position mode. Sources that cannot move
    /// (a replay) ignore it.
    fn command(&mut self, q: &[f64], qd: &[f64]) -> Result<(), DriveError>;
    /// Protective stop: hold the current position and ignore motion commands until
    /// released.
    fn set_hold(&mut self, hold: bool);
    /// Writes the next sample into `out`; `Ok(false)` at the end of a finite source.
    fn next_sample(&mut self, out: &mut DriveSample) -> Result<bool, DriveError>;
    /// Starts again from the beginning (looping replay). Sources that cannot, error.
    fn rewind(&mut self) -> Result<(), DriveError> {
        Err(DriveError::Unsupported(format!("{} cannot rewind", self.kind())))
    }
    /// A live drive paces itself (`next_sample` blocks until the drive's next sample, and
    /// may fail with `DriveError::Fault` and recover); a recording or the simulator is
    /// paced by the bridge.
    fn live(&self) -> bool {
        false
    }
    /// The drive's own stop path, when it has one beyond `set_hold`.
    fn stopper(&self) -> Option<std::sync::Arc<dyn DriveStopper>> {
        None
    }
}

impl DriveSample {
    /// The wire form of this sample (shared by the drive bridge and the offline pipeline).
    pub fn to_joint_state(&self, header: crate::msg::Header, holding: bool) -> crate::msg::JointState {
        crate::msg::JointState {
            header: Some(header),
            q: self.q.clone(),
            qd: self.qd.clone(),
            tau: self.tau.clone(),
            current: self.current.clone(),
            q_cmd: self.q_cmd.clone(),
            qd_cmd: self.qd_cmd.clone(),
            torque_source: self.torque_source as i32,
            holding: holding || self.drive_hold.is_some(),
            vendor_wrench: self.vendor_wrench.map(|w| w.to_vec()).unwrap_or_default(),
        }
    }

    /// The Truth sample of this sample, when the source knows truth.
    pub fn to_truth(&self, header: crate::msg::Header) -> Option<crate::msg::Truth> {
        self.truth.as_ref().map(|truth| crate::msg::Truth {
            header: Some(header),
            wrench: truth.wrench.map(|w| w.to_vec()).unwrap_or_default(),
            tau_ext: truth.tau_ext.clone().unwrap_or_default(),
            contact: truth.contact,
            has_wrench: truth.wrench.is_some(),
            has_tau_ext: truth.tau_ext.is_some(),
        })
    }
}
