//! Safety rules and the protective-stop state machine (paper 003, section 4.4): the
//! body-region force limits, the |F| > limit for ≥ persistence collision rule, the joint
//! torque rule, input health (staleness, sequence jumps, non-finite or malformed
//! samples, lost stages) and the latched stop with its guarded reset. Pure and
//! deterministic: time comes in with the samples and as an argument.

pub mod body_regions;
pub mod monitor;
pub mod rules;

pub use body_regions::{region, BodyRegion, BODY_REGIONS, DEFAULT_REGION};
pub use monitor::{cause_name, default_required_stages, is_orderly_end, MonitorConfig, MonitorCounts, Now, ResetOutcome, SafetyMonitor};
pub use rules::{force_norm, CollisionDetector, CollisionRule, JointExcess, JointTorqueDetector, JointTorqueRule, PersistenceTimer};
