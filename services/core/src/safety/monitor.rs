//! The safety monitor's state machine: RUNNING → PROTECTIVE_STOP (latched) → RUNNING only
//! through an operator reset that is granted when every condition is clear at that moment.
//!
//! Two clocks, both passed in (no hidden clock, so every path is unit-testable):
//! the samples' source time drives the persistence of the collision rules; a monotonic
//! clock (`Now::mono_s`) drives staleness, the start-up grace and liveliness. Wall time
//! (`Now::wall_ns`) only stamps events.

use std::fmt::Write as _;

use crate::msg::{
    ActiveEstimator, ExternalTorque, SafetyEvent, SafetyMode, SafetyState, SourceEnd, StopAck, StopCause, StopCommand, SwitchKind, Wrench,
};
use crate::seq::{SeqCheck, SeqTracker};

use super::body_regions::{self, DEFAULT_REGION};
use super::rules::{CollisionDetector, CollisionRule, JointTorqueDetector, JointTorqueRule};

/// The current time on both clocks.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Now {
    /// Monotonic seconds from any fixed origin.
    pub mono_s: f64,
    /// Wall clock, ns since the UNIX epoch (event stamps only).
    pub wall_ns: u64,
}

impl Now {
    pub fn new(mono_s: f64, wall_ns: u64) -> Self {
        Now { mono_s, wall_ns }
    }
}

/// What the monitor watches and how strictly.
#[derive(Debug, Clone, PartialEq)]
pub struct MonitorConfig {
    pub collision: CollisionRule,
    /// Body region the force limit comes from ("custom" when given as a number).
    pub region: String,
    pub joint_torque: JointTorqueRule,
    /// A wrench sample must arrive within this long of the previous one, s. The default,
    /// 50 ms, is fifty nominal 1 kHz periods: the four-hop chain (bridge → dynamics →
    /// estimator → mapper) runs on a non-real-time OS where scheduling and network hiccups
    /// of tens of ms are ordinary, and a 5 ms deadline would stop on them. It stays
    /// well inside the drive bridge's own 100 ms watchdog on the monitor.
    pub deadline_s: f64,
    /// Oldest a wrench sample may be when it arrives, by its source stamp (the drive
    /// bridge's wall clock) against this host's, s; as far ahead is a clock disagreement.
    /// 0 disables it (a replay run as fast as the graph takes it queues by design).
    pub max_age_s: f64,
    /// Largest tolerated run of missing sequence numbers.
    pub seq_tolerance: u64,
    /// From start-up, how long to wait for the first wrench and for every required stage
    /// before their absence is a stop, s.
    pub startup_grace_s: f64,
    /// Stages of which at least one instance must hold a liveliness token.
    pub required_stages: Vec<String>,
}

impl Default for MonitorConfig {
    fn default() -> Self {
        MonitorConfig {
            collision: CollisionRule::default(),
            region: DEFAULT_REGION.to_string(),
            joint_torque: JointTorqueRule::disabled(),
            deadline_s: 0.050,
            max_age_s: 0.050,
            seq_tolerance: 5,
            startup_grace_s: 10.0,
            required_stages: default_required_stages(),
        }
    }
}

/// drive-bridge, dynamics, wrench-mapper and at least one estimator.
pub fn default_required_stages() -> Vec<String> {
    use crate::keys::stage;
    [stage::DRIVE_BRIDGE, stage::DYNAMICS, stage::WRENCH_MAPPER, stage::ESTIMATOR].iter().map(|s| s.to_string()).collect()
}

impl MonitorConfig {
    /// The force limit of a body region of paper 003's Table 6.
    pub fn with_region(mut self, name: &str) -> Result<Self, String> {
        let r =
            body_regions::region(name).ok_or_else(|| format!("unknown body region {name:?} (known: {})", body_regions::region_names()))?;
        self.collision.force_limit_n = r.force_limit_n();
        self.region = r.name.to_string();
        Ok(self)
    }

    pub fn validate(&self) -> Result<(), String> {
        self.collision.validate()?;
        self.joint_torque.validate()?;
        if !(self.deadline_s.is_finite() && self.deadline_s > 0.0) {
            return Err(format!("deadline must be a positive number of s, got {}", self.deadline_s));
        }
        if !(self.max_age_s.is_finite() && self.max_age_s >= 0.0) {
            return Err(format!("max age must be a non-negative number of s (0: off), got {}", self.max_age_s));
        }
        if !(self.startup_grace_s.is_finite() && self.startup_grace_s >= 0.0) {
            return Err(format!("start-up grace must be a non-negative number of s, got {}", self.startup_grace_s));
        }
        Ok(())
    }
}

/// Outcome of an operator reset.
#[derive(Debug, Clone, PartialEq)]
pub enum ResetOutcome {
    /// The stop was cleared; the event records it and `pending_command` now holds the
    /// release order for the drive bridge.
    Reset(SafetyEvent),
    /// A condition is not clear; the event's detail says which.
    Refused(SafetyEvent),
    /// Nothing was latched.
    NotStopped,
}

/// Why the last input sample was not usable (cleared by the next good one).
#[derive(Debug, Clone, Copy, PartialEq)]
struct Fault {
    cause: StopCause,
    seq: u64,
}

/// Counters for the stage's status.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct MonitorCounts {
    pub wrench_samples: u64,
    pub ext_torque_samples: u64,
    pub malformed: u64,
    pub non_finite: u64,
    pub gaps: u64,
    pub stale_dropped: u64,
    /// Wrench samples older (or further ahead) than the max age.
    pub too_old: u64,
    pub stops: u64,
    pub refused_resets: u64,
    pub resets: u64,
}

pub struct SafetyMonitor {
    config: MonitorConfig,
    started_s: f64,
    force: CollisionDetector,
    joints_wrench: JointTorqueDetector,
    joints_ext: JointTorqueDetector,
    seq: SeqTracker,
    last_wrench_s: Option<f64>,
    last_seq: u64,
    last_t: f64,
    wrench_fault: Option<Fault>,
    ext_fault: Option<Fault>,
    /// Estimator id of the latest active wrench: whose ExternalTorque counts.
    active_estimator: String,
    /// (stage, instance) of every liveliness token seen alive.
    alive: Vec<(String, String)>,
    /// Per required stage: some instance has been seen alive.
    seen: Vec<bool>,
    stopped: bool,
    stop_id: u64,
    stop_cause: StopCause,
    /// The order owed to the drive bridge and whether it acknowledged it.
    command: Option<StopCommand>,
    command_acked: bool,
    last_event: Option<SafetyEvent>,
    counts: MonitorCounts,
    /// The mapper reported that no healthy estimator is left (its detail); cleared by the
    /// next valid wrench sample (an active estimator again).
    estimator_lost: Option<String>,
}

impl SafetyMonitor {
    /// A monitor started at `now` (the start-up grace counts from here).
    pub fn new(config: MonitorConfig, now: Now) -> Result<Self, String> {
        config.validate()?;
        let seen = vec![false; config.required_stages.len()];
        Ok(SafetyMonitor {
            force: CollisionDetector::new(config.collision),
            joints_wrench: JointTorqueDetector::new(config.joint_torque.clone()),
            joints_ext: JointTorqueDetector::new(config.joint_torque.clone()),
            config,
            started_s: now.mono_s,
            seq: SeqTracker::default(),
            last_wrench_s: None,
            last_seq: 0,
            last_t: 0.0,
            wrench_fault: None,
            ext_fault: None,
            active_estimator: String::with_capacity(64),
            alive: Vec::new(),
            seen,
            stopped: false,
            stop_id: 0,
            stop_cause: StopCause::Unspecified,
            command: None,
            command_acked: true,
            last_event: None,
            counts: MonitorCounts::default(),
            estimator_lost: None,
        })
    }

    pub fn config(&self) -> &MonitorConfig {
        &self.config
    }
    pub fn mode(&self) -> SafetyMode {
        if self.stopped {
            SafetyMode::ProtectiveStop
        } else {
            SafetyMode::Running
        }
    }
    pub fn is_stopped(&self) -> bool {
        self.stopped
    }
    pub fn stop_id(&self) -> u64 {
        self.stop_id
    }
    /// Cause of the latched stop (Unspecified while running).
    pub fn stop_cause(&self) -> StopCause {
        if self.stopped {
            self.stop_cause
        } else {
            StopCause::Unspecified
        }
    }
    pub fn last_event(&self) -> Option<&SafetyEvent> {
        self.last_event.as_ref()
    }
    pub fn force_norm(&self) -> f64 {
        self.force.last_norm()
    }
    pub fn counts(&self) -> MonitorCounts {
        self.counts
    }
    /// Sequence number and source time of the last wrench sample taken.
    pub fn last_seq(&self) -> u64 {
        self.last_seq
    }
    pub fn last_source_time(&self) -> f64 {
        self.last_t
    }
    pub fn active_estimator(&self) -> &str {
        &self.active_estimator
    }

    /// The stop or release order not yet acknowledged by the drive bridge: the service
    /// repeats it until `on_ack` clears it.
    pub fn pending_command(&self) -> Option<&StopCommand> {
        if self.command_acked {
            None
        } else {
            self.command.as_ref()
        }
    }

    /// The drive bridge's orderly end: a latched stop with the end's own cause (the drive
    /// holds from here on), so what follows — the stream going silent, the stages
    /// leaving — is not a fault. None when a stop is latched already.
    pub fn on_source_end(&mut self, end: &SourceEnd, now: Now) -> Option<SafetyEvent> {
        let cause = match StopCause::try_from(end.cause) {
            Ok(StopCause::Shutdown) => StopCause::Shutdown,
            _ => StopCause::SourceFinished,
        };
        let what = if cause == StopCause::Shutdown { "drive bridge shut down" } else { "source finished" };
        self.trip(now, cause, end.last_seq, &[], |d| {
            let _ = write!(d, "{what} after seq {} (epoch {}): {}; the drive holds", end.last_seq, end.epoch, end.detail);
        })
    }

    /// The drive bridge's report that the arm's controller cannot be trusted to move (the
    /// connection lost, a package past its deadline, the controller in a protective stop
    /// or not running): a stop like any other, cleared by an operator's reset. The bridge
    /// holds by itself and releases only on that reset's order.
    pub fn on_drive_fault(&mut self, ev: &SafetyEvent, now: Now) -> Option<SafetyEvent> {
        self.trip(now, StopCause::DriveFault, ev.seq, &ev.values, |d| {
            let _ = write!(d, "drive fault: {}", ev.detail);
        })
    }

    /// The monitor itself is shut down: a stop with that cause, its last order to the drive
    /// (which holds without a monitor, and so knows not to call the silence a fault).
    /// The event is the state's last one either way (a stop latched before stays that stop).
    pub fn on_shutdown(&mut self, now: Now) -> SafetyEvent {
        let (seq, detail) = (self.last_seq, "safety monitor shut down; the drive holds");
        if let Some(ev) = self.trip(now, StopCause::Shutdown, seq, &[], |d| d.push_str(detail)) {
            return ev;
        }
        let ev = SafetyEvent {
            time_ns: now.wall_ns,
            cause: StopCause::Shutdown as i32,
            detail: detail.to_string(),
            values: Vec::new(),
            seq,
            stop_id: self.stop_id,
        };
        self.last_event = Some(ev.clone());
        ev
    }

    /// The drive bridge's acknowledgement. A stop counts as acknowledged when the bridge
    /// reports it is holding, a release when it reports it is not: both orders of one
    /// stop carry the same id, and a late ack of the stop must not pass for the release.
    /// Returns true when it acknowledged the pending order.
    pub fn on_ack(&mut self, ack: &StopAck) -> bool {
        match &self.command {
            Some(c) if !self.command_acked && c.stop_id == ack.stop_id && c.stop == ack.holding => {
                self.command_acked = true;
                true
            }
            _ => false,
        }
    }

    /// The safety state to publish (the shell adds the header).
    pub fn state(&self) -> SafetyState {
        SafetyState {
            header: None,
            mode: self.mode() as i32,
            stop_id: self.stop_id,
            acknowledged: self.command_acked,
            last_event: self.last_event.clone(),
            force_norm: self.force.last_norm(),
            force_limit: self.config.collision.force_limit_n,
            region: self.config.region.clone(),
        }
    }

    /// One sample of the active estimator's wrench. Returns the event of the stop it
    /// latched, if any. No allocation unless it latches.
    pub fn on_wrench(&mut self, w: &Wrench, now: Now) -> Option<SafetyEvent> {
        self.counts.wrench_samples += 1;
        let Some(header) = w.header.as_ref() else {
            return self.wrench_malformed_at(now, 0, |d| d.push_str("wrench sample without header"));
        };
        let seq = header.seq;
        let t = header.source_time;
        let mut event = None;

        // A late sample after a silence the timer did not see (a stalled executor) is
        // still a staleness stop.
        if let Some(last) = self.last_wrench_s {
            let age = now.mono_s - last;
            if age > self.config.deadline_s {
                let deadline = self.config.deadline_s;
                event = event.or(self.trip(now, StopCause::StaleInput, seq, &[age * 1e3, deadline * 1e3], |d| {
                    let _ = write!(d, "wrench stream silent for {:.1} ms (deadline {:.1} ms)", age * 1e3, deadline * 1e3);
                }));
            }
        }

        match self.seq.check_in_run(seq, header.epoch) {
            SeqCheck::Next => {}
            SeqCheck::Gap(missing) => {
                self.counts.gaps += 1;
                if missing > self.config.seq_tolerance {
                    let (last, tol) = (self.last_seq, self.config.seq_tolerance);
                    event = event.or(self.trip(now, StopCause::SequenceJump, seq, &[missing as f64, tol as f64], |d| {
                        let _ = write!(d, "wrench seq jumped from {last} to {seq}: {missing} samples missing (tolerance {tol})");
                    }));
                }
            }
            SeqCheck::Stale => {
                // A duplicate or older sample: dropped; it must not count as fresh data.
                self.counts.stale_dropped += 1;
                return event;
            }
        }
        self.last_seq = seq;

        if w.wrench.len() != 6 {
            let len = w.wrench.len();
            return event.or(self.wrench_malformed_at(now, seq, |d| {
                let _ = write!(d, "wrench seq {seq} has {len} values, expected 6");
            }));
        }
        // tau_ext is optional on a Wrench; when present it must fit the joint limits.
        if !w.tau_ext.is_empty() {
            if let Err(e) = self.config.joint_torque.check_len(w.tau_ext.len()) {
                return event.or(self.wrench_malformed_at(now, seq, |d| {
                    let _ = write!(d, "wrench seq {seq}: tau_ext: {e}");
                }));
            }
        }
        let bad = w.wrench.iter().chain(w.tau_ext.iter()).position(|v| !v.is_finite());
        if bad.is_some() || !t.is_finite() {
            self.counts.non_finite += 1;
            self.wrench_fault = Some(Fault { cause: StopCause::NonFinite, seq });
            let (field, i, v) = match bad {
                Some(i) if i < 6 => ("wrench", i, w.wrench[i]),
                Some(i) => ("tau_ext", i - 6, w.tau_ext[i - 6]),
                None => ("header.source_time", 0, t),
            };
            // Still feed the force rule: a NaN |F| counts as exceeding there too.
            self.force.update_norm(if t.is_finite() { t } else { self.last_t }, f64::NAN);
            return event.or(self.trip(now, StopCause::NonFinite, seq, &[v], |d| {
                let _ = write!(d, "wrench seq {seq}: {field}[{i}] is not finite ({v})");
            }));
        }

        // The silence deadline catches a stream that stops; only the stamp catches one that
        // keeps arriving late (a stage queueing behind its input), whose forces are as stale.
        // An unstamped sample (0) is not judged: no stage of the graph sends one.
        if self.config.max_age_s > 0.0 && header.stamp_ns > 0 {
            let age_s = (now.wall_ns as i128 - header.stamp_ns as i128) as f64 * 1e-9;
            let max = self.config.max_age_s;
            if age_s.abs() > max {
                self.counts.too_old += 1;
                self.wrench_fault = Some(Fault { cause: StopCause::StaleInput, seq });
                return event.or(self.trip(now, StopCause::StaleInput, seq, &[age_s * 1e3, max * 1e3], |d| {
                    if age_s > 0.0 {
                        let _ = write!(
                            d,
                            "wrench seq {seq} arrived {:.1} ms after its source stamp (max age {:.1} ms): the graph is behind its source (or this host's clock ahead of the source's)",
                            age_s * 1e3,
                            max * 1e3
                        );
                    } else {
                        let _ = write!(
                            d,
                            "wrench seq {seq} is stamped {:.1} ms ahead of this host's clock (max age {:.1} ms): the source's clock and this one disagree (synchronise them: NTP/PTP)",
                            -age_s * 1e3,
                            max * 1e3
                        );
                    }
                }));
            }
        }

        // A well-formed, finite sample: the input is fresh and healthy again.
        self.wrench_fault = None;
        self.estimator_lost = None;
        self.last_wrench_s = Some(now.mono_s);
        self.last_t = t;
        if self.active_estimator != w.estimator_id {
            // The active estimator changed (a swap): its torques are now the ones to judge.
            self.active_estimator.clear();
            self.active_estimator.push_str(&w.estimator_id);
            self.joints_ext.reset();
            self.ext_fault = None;
        }

        // While latched the rule keeps running (a reset needs its state) but formats nothing.
        if self.force.update(t, &w.wrench) && !self.stopped {
            let (norm, limit, el) = (self.force.last_norm(), self.config.collision.force_limit_n, self.force.elapsed());
            let region = self.config.region.clone();
            event = event.or(self.trip(now, StopCause::ForceLimit, seq, &[norm, limit, el], |d| {
                let _ = write!(
                    d,
                    "|F| = {norm:.1} N above {limit:.1} N ({region}) for {:.1} ms at t = {t:.4} s, F = [{:.1}, {:.1}, {:.1}] N",
                    el * 1e3,
                    w.wrench[0],
                    w.wrench[1],
                    w.wrench[2]
                );
            }));
        }
        if !w.tau_ext.is_empty() {
            if let Some(x) = self.joints_wrench.update(t, &w.tau_ext) {
                event = event.or(self.joint_trip(now, seq, t, x, "wrench"));
            }
        }
        event
    }

    /// One ExternalTorque sample. Only the active estimator's (the one the latest wrench
    /// came from) can stop: shadows are under evaluation, not on the safety path.
    pub fn on_ext_torque(&mut self, x: &ExternalTorque, now: Now) -> Option<SafetyEvent> {
        self.counts.ext_torque_samples += 1;
        if x.estimator_id != self.active_estimator || self.active_estimator.is_empty() {
            return None;
        }
        let Some(header) = x.header.as_ref() else {
            return self.ext_malformed_at(now, 0, |d| {
                let _ = write!(d, "ExternalTorque of active estimator {} without header", x.estimator_id);
            });
        };
        let (seq, t) = (header.seq, header.source_time);
        if let Err(e) = self.config.joint_torque.check_len(x.tau_ext.len()) {
            return self.ext_malformed_at(now, seq, |d| {
                let _ = write!(d, "ExternalTorque {} seq {seq}: {e}", x.estimator_id);
            });
        }
        if let Some(i) = x.tau_ext.iter().position(|v| !v.is_finite()) {
            self.counts.non_finite += 1;
            self.ext_fault = Some(Fault { cause: StopCause::NonFinite, seq });
            let v = x.tau_ext[i];
            return self.trip(now, StopCause::NonFinite, seq, &[v], |d| {
                let _ = write!(d, "ExternalTorque {} seq {seq}: tau_ext[{i}] is not finite ({v})", x.estimator_id);
            });
        }
        if !t.is_finite() {
            self.counts.non_finite += 1;
            self.ext_fault = Some(Fault { cause: StopCause::NonFinite, seq });
            return self.trip(now, StopCause::NonFinite, seq, &[t], |d| {
                let _ = write!(d, "ExternalTorque {} seq {seq}: header.source_time is not finite", x.estimator_id);
            });
        }
        self.ext_fault = None;
        match self.joints_ext.update(t, &x.tau_ext) {
            Some(j) => self.joint_trip(now, seq, t, j, "ext_torque"),
            None => None,
        }
    }

    /// A sample that could not be decoded. `stream` names it for the event; `active`
    /// says whether it was on the safety path (the wrench, or the active estimator's
    /// ExternalTorque). Shadows' garbage is only counted.
    pub fn on_malformed(&mut self, stream: &str, detail: &str, active: bool, now: Now) -> Option<SafetyEvent> {
        if !active {
            self.counts.malformed += 1;
            return None;
        }
        let is_wrench = !stream.contains("ext_torque");
        let seq = self.last_seq;
        let f = |d: &mut String| {
            let _ = write!(d, "malformed sample on {stream}: {detail}");
        };
        if is_wrench {
            self.wrench_malformed_at(now, seq, f)
        } else {
            self.ext_malformed_at(now, seq, f)
        }
    }

    /// The wrench mapper's report of its active estimator (`config/active_estimator`). A
    /// loss with no healthy standby left is a stop at once, naming the estimator, rather
    /// than after the staleness deadline of a silent wrench stream. Swaps and fail-overs
    /// need nothing here: the next wrench sample names its estimator.
    pub fn on_active_estimator(&mut self, a: &ActiveEstimator, now: Now) -> Option<SafetyEvent> {
        if a.kind != SwitchKind::Lost as i32 {
            return None;
        }
        let detail =
            format!("active estimator {} lost and no healthy standby: {}", if a.previous.is_empty() { "?" } else { &a.previous }, a.detail);
        self.estimator_lost = Some(detail.clone());
        let seq = self.last_seq;
        self.trip(now, StopCause::StageLost, seq, &[], |d| d.push_str(&detail))
    }

    /// A liveliness token appeared (`alive`) or vanished. Losing the last instance of a
    /// required stage is a stop, at any time.
    pub fn on_liveliness(&mut self, stage: &str, instance: &str, alive: bool, now: Now) -> Option<SafetyEvent> {
        let pos = self.alive.iter().position(|(s, i)| s == stage && i == instance);
        match (alive, pos) {
            (true, None) => self.alive.push((stage.to_string(), instance.to_string())),
            (false, Some(p)) => {
                self.alive.swap_remove(p);
            }
            _ => return None,
        }
        let r = self.config.required_stages.iter().position(|s| s == stage)?;
        if alive {
            self.seen[r] = true;
            return None;
        }
        if self.stage_alive(stage) {
            return None;
        }
        let seq = self.last_seq;
        self.trip(now, StopCause::StageLost, seq, &[], |d| {
            let _ = write!(d, "required stage {stage} lost (token of instance {instance} gone, no other instance alive)");
        })
    }

    /// Timer check: staleness of the wrench stream, and absence of data or of required
    /// stages once the start-up grace is over.
    pub fn tick(&mut self, now: Now) -> Option<SafetyEvent> {
        let in_grace = now.mono_s - self.started_s <= self.config.startup_grace_s;
        let seq = self.last_seq;
        let mut event = None;
        match self.last_wrench_s {
            None if !in_grace => {
                let g = self.config.startup_grace_s;
                event = event.or(self.trip(now, StopCause::StaleInput, seq, &[g * 1e3], |d| {
                    let _ = write!(d, "no valid wrench sample within the start-up grace of {:.0} ms", g * 1e3);
                }));
            }
            None => {}
            Some(last) => {
                let age = now.mono_s - last;
                if age > self.config.deadline_s {
                    let deadline = self.config.deadline_s;
                    event = event.or(self.trip(now, StopCause::StaleInput, seq, &[age * 1e3, deadline * 1e3], |d| {
                        let _ = write!(d, "wrench stream silent for {:.1} ms (deadline {:.1} ms)", age * 1e3, deadline * 1e3);
                    }));
                }
            }
        }
        if !in_grace && !self.stopped {
            for r in 0..self.config.required_stages.len() {
                if self.stage_alive(&self.config.required_stages[r]) {
                    continue;
                }
                let stage = self.config.required_stages[r].clone();
                let seen = self.seen[r];
                let g = self.config.startup_grace_s;
                event = event.or(self.trip(now, StopCause::StageLost, seq, &[], |d| {
                    if seen {
                        let _ = write!(d, "required stage {stage} has no live instance");
                    } else {
                        let _ = write!(d, "required stage {stage} did not come up within the start-up grace of {:.0} ms", g * 1e3);
                    }
                }));
            }
        }
        event
    }

    /// An operator stop (e.g. a stop button on the bus).
    pub fn operator_stop(&mut self, reason: &str, now: Now) -> Option<SafetyEvent> {
        let seq = self.last_seq;
        self.trip(now, StopCause::Operator, seq, &[], |d| {
            let _ = write!(d, "operator stop: {reason}");
        })
    }

    /// Every condition that keeps a reset from being granted now; empty when clear.
    pub fn unclear_conditions(&self, now: Now) -> Vec<String> {
        let mut v = Vec::new();
        let limit = self.config.collision.force_limit_n;
        match self.last_wrench_s {
            None => v.push("no valid wrench sample received yet".to_string()),
            Some(last) => {
                let age = now.mono_s - last;
                if age > self.config.deadline_s {
                    v.push(format!(
                        "wrench input stale: last sample {:.1} ms ago (deadline {:.1} ms)",
                        age * 1e3,
                        self.config.deadline_s * 1e3
                    ));
                }
                let norm = self.force.last_norm();
                if norm.is_nan() || norm >= limit {
                    v.push(format!("force still at or above the limit: |F| = {norm:.1} N, limit {limit:.1} N"));
                }
            }
        }
        if let Some(f) = self.wrench_fault {
            v.push(format!("last wrench sample (seq {}) was rejected: {}", f.seq, cause_name(f.cause)));
        }
        if let Some(f) = self.ext_fault {
            v.push(format!(
                "last ExternalTorque of estimator {} (seq {}) was rejected: {}",
                self.active_estimator,
                f.seq,
                cause_name(f.cause)
            ));
        }
        for (name, det) in [("wrench", &self.joints_wrench), ("ext_torque", &self.joints_ext)] {
            if let Some(x) = det.over() {
                v.push(format!(
                    "joint {} torque still above its limit ({name}): |τ| = {:.2} N·m, limit {:.2} N·m",
                    x.joint,
                    x.tau.abs(),
                    x.limit
                ));
            }
        }
        if let Some(d) = &self.estimator_lost {
            v.push(format!("no active estimator ({d})"));
        }
        for stage in &self.config.required_stages {
            if !self.stage_alive(stage) {
                v.push(format!("required stage {stage} not alive"));
            }
        }
        if let Some(c) = &self.command {
            if c.stop && !self.command_acked {
                v.push(format!("stop {} not yet acknowledged by the drive bridge (holding)", c.stop_id));
            }
        }
        v
    }

    /// The operator's reset: granted only when latched and every condition is clear now.
    pub fn reset(&mut self, reason: &str, now: Now) -> ResetOutcome {
        if !self.stopped {
            return ResetOutcome::NotStopped;
        }
        let reason = reason.trim();
        let mut unclear = self.unclear_conditions(now);
        if reason.is_empty() {
            unclear.insert(0, "a reason is required".to_string());
        }
        if !unclear.is_empty() {
            self.counts.refused_resets += 1;
            let ev = SafetyEvent {
                time_ns: now.wall_ns,
                cause: StopCause::ResetRefused as i32,
                detail: format!("reset of stop {} refused (reason: {reason:?}): {}", self.stop_id, unclear.join("; ")),
                values: vec![self.force.last_norm(), self.config.collision.force_limit_n],
                seq: self.last_seq,
                stop_id: self.stop_id,
            };
            self.last_event = Some(ev.clone());
            return ResetOutcome::Refused(ev);
        }
        self.counts.resets += 1;
        self.stopped = false;
        // A fresh start for the rules: nothing that led to the stop carries over.
        self.force.reset();
        self.joints_wrench.reset();
        self.joints_ext.reset();
        let detail = format!("reset: {reason}");
        self.command = Some(StopCommand {
            stop_id: self.stop_id,
            stop: false,
            cause: StopCause::Reset as i32,
            detail: detail.clone(),
            time_ns: now.wall_ns,
        });
        self.command_acked = false;
        let ev = SafetyEvent {
            time_ns: now.wall_ns,
            cause: StopCause::Reset as i32,
            detail,
            values: vec![self.force.last_norm(), self.config.collision.force_limit_n],
            seq: self.last_seq,
            stop_id: self.stop_id,
        };
        self.last_event = Some(ev.clone());
        ResetOutcome::Reset(ev)
    }

    fn stage_alive(&self, stage: &str) -> bool {
        self.alive.iter().any(|(s, _)| s == stage)
    }

    fn wrench_malformed_at(&mut self, now: Now, seq: u64, detail: impl FnOnce(&mut String)) -> Option<SafetyEvent> {
        self.counts.malformed += 1;
        self.wrench_fault = Some(Fault { cause: StopCause::Malformed, seq });
        self.trip(now, StopCause::Malformed, seq, &[], detail)
    }

    fn ext_malformed_at(&mut self, now: Now, seq: u64, detail: impl FnOnce(&mut String)) -> Option<SafetyEvent> {
        self.counts.malformed += 1;
        self.ext_fault = Some(Fault { cause: StopCause::Malformed, seq });
        self.trip(now, StopCause::Malformed, seq, &[], detail)
    }

    fn joint_trip(&mut self, now: Now, seq: u64, t: f64, x: super::rules::JointExcess, stream: &str) -> Option<SafetyEvent> {
        self.trip(now, StopCause::JointTorqueLimit, seq, &[x.joint as f64, x.tau, x.limit, x.elapsed], |d| {
            let _ = write!(
                d,
                "joint {} |τ_ext| = {:.2} N·m above {:.2} N·m for {:.1} ms at t = {t:.4} s ({stream})",
                x.joint,
                x.tau.abs(),
                x.limit,
                x.elapsed * 1e3
            );
        })
    }

    /// Latches a stop unless one is latched already (the first cause is the one that
    /// counts; later ones do not make new stops). The detail is only formatted here, so
    /// the per-sample path does not allocate.
    fn trip(&mut self, now: Now, cause: StopCause, seq: u64, values: &[f64], detail: impl FnOnce(&mut String)) -> Option<SafetyEvent> {
        if self.stopped {
            return None;
        }
        self.stopped = true;
        self.stop_id += 1;
        self.stop_cause = cause;
        self.counts.stops += 1;
        let mut d = String::new();
        detail(&mut d);
        let ev = SafetyEvent {
            time_ns: now.wall_ns,
            cause: cause as i32,
            detail: d.clone(),
            values: values.to_vec(),
            seq,
            stop_id: self.stop_id,
        };
        self.command = Some(StopCommand { stop_id: self.stop_id, stop: true, cause: cause as i32, detail: d, time_ns: now.wall_ns });
        self.command_acked = false;
        self.last_event = Some(ev.clone());
        Some(ev)
    }
}

/// A stop that is an orderly end (a finite source's end, a shutdown), not a fault: logged
/// at info, and not counted as a protective stop by the tools.
pub fn is_orderly_end(c: StopCause) -> bool {
    matches!(c, StopCause::SourceFinished | StopCause::Shutdown)
}

/// Short name of a cause, for logs and messages.
pub fn cause_name(c: StopCause) -> &'static str {
    match c {
        StopCause::Unspecified => "unspecified",
        StopCause::ForceLimit => "force_limit",
        StopCause::JointTorqueLimit => "joint_torque_limit",
        StopCause::StaleInput => "stale_input",
        StopCause::SequenceJump => "sequence_jump",
        StopCause::NonFinite => "non_finite",
        StopCause::StageLost => "stage_lost",
        StopCause::Malformed => "malformed",
        StopCause::MonitorLost => "monitor_lost",
        StopCause::Operator => "operator",
        StopCause::Reset => "reset",
        StopCause::ResetRefused => "reset_refused",
        StopCause::SourceFinished => "source_finished",
        StopCause::Shutdown => "shutdown",
        StopCause::DriveFault => "drive_fault",
        // Causes appended to the schema later still get a name.
        #[allow(unreachable_patterns)]
        _ => "other",
    }
}
