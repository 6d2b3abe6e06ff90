//! Universal Robots' Real-Time Data Exchange (RTDE), protocol version 2, as UR's RTDE guide
//! describes it: the package codec ([`protocol`]), the controller's variables and their
//! types ([`catalog`]), recipes that turn a data package into values and back
//! ([`recipe`]), the controller's side of a connection ([`session`], pure: bytes in,
//! bytes out), a blocking client ([`client`], [`dashboard`]) and the arm as the drive
//! bridge's source ([`drive`]).

pub mod catalog;
pub mod client;
pub mod dashboard;
pub mod drive;
pub mod protocol;
pub mod recipe;
pub mod session;

pub use catalog::VarType;
pub use protocol::{Package, PackageType, RtdeError};
pub use recipe::{Recipe, Value};

/// The controller's RTDE port.
pub const RTDE_PORT: u16 = 30004;
/// The dashboard server's port (text commands: `stop`, `pause`, `play`, …).
pub const DASHBOARD_PORT: u16 = 29999;
