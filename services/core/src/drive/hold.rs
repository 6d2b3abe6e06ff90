//! When the drive bridge holds the arm: on the safety monitor's stop order (or a
//! protective-stop SafetyState, should the order itself be lost), on a stop order it
//! cannot read, and by itself when the monitor's heartbeat (its SafetyState stream) falls
//! silent for longer than the watchdog timeout. Which command reaches the drive, and
//! which acknowledgement the monitor is owed, are decided here too, so the bridge's
//! loop only carries out the decision. Time is any monotonic clock, in seconds.

use crate::msg::{SafetyMode, SafetyState, StopCause, StopCommand};

#[derive(Debug, Clone, PartialEq)]
pub struct HoldLogic {
    /// `Some(t)`: hold when no SafetyState arrived for `t` s. `None`: no watchdog (a
    /// graph without a safety monitor).
    monitor_timeout_s: Option<f64>,
    started_s: f64,
    /// Latest command not yet applied.
    command: Option<(Vec<f64>, Vec<f64>)>,
    /// Stop id currently latched by the monitor (0: none).
    stop_id: u64,
    stop_ordered: bool,
    /// The latch came from a PROTECTIVE_STOP SafetyState, not from an order: the monitor's
    /// own later state may release it (see `on_safety_state`).
    latched_by_state: bool,
    /// The ack owed to the monitor.
    pending_ack: Option<u64>,
    last_heartbeat_s: Option<f64>,
    heartbeat_lost: bool,
    /// The monitor said it was shutting down: its silence is expected, not a fault.
    monitor_left: bool,
    /// The drive itself faulted (a live drive lost, stale, or stopped by its controller):
    /// held until a reset order, whatever the drive does in between.
    drive_fault: bool,
    /// The stop id the latest reset order released.
    reset_id: Option<u64>,
}

/// What the bridge does before its next source step.
#[derive(Debug, Clone, PartialEq)]
pub struct HoldDecision {
    pub hold: bool,
    /// The command to apply (never while holding).
    pub command: Option<(Vec<f64>, Vec<f64>)>,
    /// The stop id to acknowledge with the next sample.
    pub ack: Option<u64>,
    /// The heartbeat was lost just now (log it once).
    pub heartbeat_lost_now: bool,
}

/// How a stop order changed the latch (for the log).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum StopChange {
    Stopped,
    Reset,
    Unchanged,
    /// A stopped state of a stop already reset, queued before the reset: held until the
    /// monitor's next running state (not a new stop).
    Late,
}

impl HoldLogic {
    /// Before the monitor has ever spoken the watchdog gives it the same timeout from
    /// `started_s`.
    pub fn new(monitor_timeout_s: Option<f64>, started_s: f64) -> Self {
        HoldLogic {
            monitor_timeout_s,
            started_s,
            command: None,
            stop_id: 0,
            stop_ordered: false,
            latched_by_state: false,
            pending_ack: None,
            last_heartbeat_s: None,
            heartbeat_lost: false,
            monitor_left: false,
            drive_fault: false,
            reset_id: None,
        }
    }

    /// A validated joint command (the bridge checks length and finiteness).
    pub fn on_command(&mut self, q: Vec<f64>, qd: Vec<f64>) {
        self.command = Some((q, qd));
    }

    /// A stop order: a stop latches and is acknowledged; a reset (stop = false) of the
    /// latched id or a newer one releases it.
    pub fn on_stop(&mut self, c: &StopCommand) -> StopChange {
        if c.stop {
            let change = if self.stop_id != c.stop_id || !self.stop_ordered { StopChange::Stopped } else { StopChange::Unchanged };
            self.stop_ordered = true;
            self.latched_by_state = false;
            self.stop_id = c.stop_id;
            self.pending_ack = Some(c.stop_id);
            change
        } else if c.stop_id >= self.stop_id {
            let change = if self.stop_ordered || self.drive_fault { StopChange::Reset } else { StopChange::Unchanged };
            self.stop_ordered = false;
            self.drive_fault = false;
            self.latched_by_state = false;
            self.stop_id = c.stop_id;
            self.pending_ack = Some(c.stop_id);
            self.reset_id = Some(c.stop_id);
            change
        } else {
            StopChange::Unchanged
        }
    }

    /// The drive faulted. Returns whether this latched it (the first report of a fault:
    /// the bridge tells the monitor once per latch).
    pub fn on_drive_fault(&mut self) -> bool {
        !std::mem::replace(&mut self.drive_fault, true)
    }

    /// Whether a stop is latched (an order, a protective-stop state, a drive fault): what
    /// the drive's own stop path follows. A lost heartbeat is not latched (it ends with
    /// the heartbeat's return) and is carried out at the next step.
    pub fn latched(&self) -> bool {
        self.stop_ordered || self.drive_fault
    }

    /// A stop order that could not be read is taken for a stop: fail safe.
    pub fn on_unreadable_stop(&mut self) {
        self.stop_ordered = true;
    }

    /// Any sample on the monitor's SafetyState stream is a heartbeat; a readable one in
    /// protective stop also latches the stop (the order may have been lost). A stop
    /// latched that way is released by the monitor's own word that it runs past that stop
    /// (a RUNNING state with the same or a newer stop id): states and orders come in two
    /// queues, so a state of a stop already reset can arrive after the reset, and with no
    /// order behind it nothing else would ever release it (the monitor answers a reset
    /// with "nothing to reset"). A stop latched by an order waits for a reset order.
    ///
    /// Returns how it changed the latch: a stop latched here is the same stop as the order
    /// behind it (same id), which then changes nothing, so the bridge logs it from here.
    pub fn on_safety_state(&mut self, state: Option<&SafetyState>, now_s: f64) -> StopChange {
        self.last_heartbeat_s = Some(now_s);
        let Some(st) = state else { return StopChange::Unchanged };
        // Held like a lost heartbeat (until a monitor speaks again), but not a fault.
        self.monitor_left = st.last_event.as_ref().is_some_and(|e| e.cause == StopCause::Shutdown as i32);
        let stopped = st.mode == SafetyMode::ProtectiveStop as i32;
        if stopped && !self.stop_ordered {
            self.stop_ordered = true;
            self.latched_by_state = true;
            self.stop_id = st.stop_id;
            self.pending_ack = Some(st.stop_id);
            if self.reset_id == Some(st.stop_id) {
                StopChange::Late
            } else {
                StopChange::Stopped
            }
        } else if st.mode == SafetyMode::Running as i32 && self.latched_by_state && st.stop_id >= self.stop_id {
            self.stop_ordered = false;
            self.latched_by_state = false;
            StopChange::Reset
        } else {
            StopChange::Unchanged
        }
    }

    /// Decides hold, command and ack for the next step at `now_s`.
    pub fn poll(&mut self, now_s: f64) -> HoldDecision {
        let lost = match self.monitor_timeout_s {
            None => false,
            Some(t) => now_s - self.last_heartbeat_s.unwrap_or(self.started_s) > t,
        };
        let heartbeat_lost_now = lost && !self.heartbeat_lost && !self.monitor_left;
        self.heartbeat_lost = lost;
        let hold = self.stop_ordered || self.drive_fault || lost || self.monitor_left;
        let command = self.command.take().filter(|_| !hold);
        HoldDecision { hold, command, ack: self.pending_ack.take(), heartbeat_lost_now }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn stop(stop: bool, stop_id: u64) -> StopCommand {
        StopCommand { stop, stop_id, ..Default::default() }
    }

    #[test]
    fn stop_latches_is_acked_once_and_a_reset_releases_it() {
        let mut h = HoldLogic::new(None, 0.0);
        h.on_command(vec![1.0], vec![0.0]);
        assert_eq!(h.poll(0.0), HoldDecision { hold: false, command: Some((vec![1.0], vec![0.0])), ack: None, heartbeat_lost_now: false });
        assert_eq!(h.on_stop(&stop(true, 3)), StopChange::Stopped);
        assert_eq!(h.on_stop(&stop(true, 3)), StopChange::Unchanged, "a repeated order");
        h.on_command(vec![2.0], vec![0.0]);
        let d = h.poll(0.1);
        assert!(d.hold && d.command.is_none(), "no command while holding");
        assert_eq!((d.ack, h.poll(0.2).ack), (Some(3), None), "acked once");
        assert_eq!(h.on_stop(&stop(false, 2)), StopChange::Unchanged, "a reset of an older stop");
        assert!(h.poll(0.3).hold);
        assert_eq!(h.on_stop(&stop(false, 3)), StopChange::Reset);
        let d = h.poll(0.4);
        assert!(!d.hold && d.ack == Some(3));
    }

    #[test]
    fn a_drive_fault_holds_until_a_reset_order_whatever_the_drive_does() {
        let mut h = HoldLogic::new(None, 0.0);
        assert!(!h.latched());
        assert!(h.on_drive_fault(), "the first report latches");
        assert!(!h.on_drive_fault(), "a fault that goes on is not reported again");
        h.on_command(vec![1.0], vec![0.0]);
        let d = h.poll(0.1);
        assert!(d.hold && d.command.is_none() && h.latched());
        // The monitor's stop for it, then the operator's reset of that stop.
        assert_eq!(h.on_stop(&stop(true, 4)), StopChange::Stopped);
        assert_eq!(h.on_stop(&stop(false, 4)), StopChange::Reset);
        assert!(!h.poll(0.2).hold && !h.latched());
        // A fault with the monitor already stopped (no new id): the reset of that stop
        // releases it too, and a fault that is still there latches again.
        assert_eq!(h.on_stop(&stop(true, 5)), StopChange::Stopped);
        assert!(h.on_drive_fault());
        assert_eq!(h.on_stop(&stop(false, 5)), StopChange::Reset);
        assert!(!h.latched());
        assert!(h.on_drive_fault(), "still faulty after the reset: latched and reported again");
        assert!(h.poll(0.3).hold);
        assert_eq!(h.on_stop(&stop(false, 4)), StopChange::Unchanged, "a reset of an older stop releases nothing");
        assert!(h.poll(0.4).hold);
    }

    #[test]
    fn watchdog_holds_on_silence_from_start_and_after_the_last_heartbeat() {
        let mut h = HoldLogic::new(Some(0.1), 10.0);
        assert!(!h.poll(10.05).hold, "grace from start");
        let d = h.poll(10.2);
        assert!(d.hold && d.heartbeat_lost_now, "never heard: lost after the timeout");
        assert!(!h.poll(10.3).heartbeat_lost_now, "logged once");
        h.on_safety_state(Some(&SafetyState::default()), 10.4);
        assert!(!h.poll(10.45).hold, "heartbeat back");
        assert!(h.poll(10.6).hold, "silent again");
        assert!(!HoldLogic::new(None, 0.0).poll(1e6).hold, "no watchdog");
    }

    #[test]
    fn a_monitor_that_shut_down_is_held_for_without_a_fault() {
        use crate::msg::SafetyEvent;
        let mut h = HoldLogic::new(Some(0.1), 0.0);
        h.on_safety_state(Some(&SafetyState::default()), 0.0);
        let bye = SafetyEvent { cause: StopCause::Shutdown as i32, ..Default::default() };
        h.on_safety_state(Some(&SafetyState { last_event: Some(bye), ..Default::default() }), 0.05);
        let d = h.poll(0.5);
        assert!(d.hold && !d.heartbeat_lost_now, "held, and the silence is not reported as a lost monitor");
        // A monitor back again: as after a lost heartbeat, its own state decides; its
        // silence is a fault again.
        h.on_safety_state(Some(&SafetyState::default()), 1.0);
        assert!(!h.poll(1.05).hold);
        assert!(h.poll(1.5).heartbeat_lost_now);
    }

    #[test]
    fn unreadable_order_and_a_stopped_state_both_hold() {
        let mut h = HoldLogic::new(None, 0.0);
        h.on_unreadable_stop();
        assert!(h.poll(0.0).hold);
        let mut h = HoldLogic::new(None, 0.0);
        let st = SafetyState { mode: SafetyMode::ProtectiveStop as i32, stop_id: 7, ..Default::default() };
        h.on_safety_state(Some(&st), 0.0);
        let d = h.poll(0.0);
        assert!(d.hold && d.ack == Some(7), "the lost order is made up for");
    }

    #[test]
    fn a_stop_seen_first_in_the_state_is_reported_there_and_its_order_changes_nothing() {
        // States and orders come in two queues: the state of a stop can be handled before
        // its order, and the stop must still be reported once (the fault campaign times
        // the cell ↔ PC cut from that line).
        let mut h = HoldLogic::new(None, 0.0);
        let st = SafetyState { mode: SafetyMode::ProtectiveStop as i32, stop_id: 9, ..Default::default() };
        assert_eq!(h.on_safety_state(Some(&st), 0.0), StopChange::Stopped);
        assert_eq!(h.on_safety_state(Some(&st), 0.01), StopChange::Unchanged, "reported once");
        assert_eq!(h.on_stop(&stop(true, 9)), StopChange::Unchanged, "the same stop");
        assert!(h.poll(0.02).hold);
        assert_eq!(h.on_stop(&stop(false, 9)), StopChange::Reset);
        let run = SafetyState { mode: SafetyMode::Running as i32, stop_id: 9, ..Default::default() };
        assert_eq!(h.on_safety_state(Some(&run), 0.03), StopChange::Unchanged, "released by its order already");
        assert!(!h.poll(0.03).hold);
    }

    #[test]
    fn a_late_stopped_state_of_a_reset_stop_is_released_by_the_next_running_state() {
        let stopped = |id| SafetyState { mode: SafetyMode::ProtectiveStop as i32, stop_id: id, ..Default::default() };
        let running = |id| SafetyState { mode: SafetyMode::Running as i32, stop_id: id, ..Default::default() };
        let mut h = HoldLogic::new(None, 0.0);
        h.on_stop(&stop(true, 3));
        h.on_stop(&stop(false, 3));
        assert!(!h.poll(0.0).hold, "reset");
        // A state queued before the reset, handled after it.
        assert_eq!(h.on_safety_state(Some(&stopped(3)), 0.01), StopChange::Late, "not a new stop");
        assert!(h.poll(0.01).hold, "a stopped state latches (its order may be lost)");
        h.on_safety_state(Some(&running(2)), 0.02);
        assert!(h.poll(0.02).hold, "an older running state is no release");
        h.on_safety_state(Some(&running(3)), 0.03);
        assert!(!h.poll(0.03).hold, "the monitor runs past stop 3");
        // An ordered stop is released only by a reset order, whatever the states say.
        h.on_stop(&stop(true, 4));
        h.on_safety_state(Some(&running(4)), 0.04);
        assert!(h.poll(0.04).hold, "an ordered stop waits for its reset");
        h.on_stop(&stop(false, 4));
        assert!(!h.poll(0.05).hold);
    }
}
