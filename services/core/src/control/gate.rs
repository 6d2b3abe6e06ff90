//! The force controller's safety gate: it may move only while the latest SafetyState
//! says RUNNING and is younger than a timeout. A stop id that changed between two
//! RUNNING states (a stop raised and reset in between, both unseen) still counts as a
//! stop, so the controller re-approaches instead of carrying on where it was.

use crate::msg::{SafetyMode, SafetyState};

#[derive(Debug, Clone, Default, PartialEq)]
pub struct SafetyGate {
    /// `Some(t)`: a RUNNING state older than `t` seconds holds. `None`: no monitor is
    /// required (tests, benches, `--no-safety`).
    pub timeout_s: Option<f64>,
    last_running_s: Option<f64>,
    stop_id: Option<u64>,
}

/// What one SafetyState means for the controller.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct GateChange {
    pub running: bool,
    /// The stop id moved on while both states said RUNNING: a stop was missed.
    pub missed_stop: bool,
}

impl SafetyGate {
    pub fn new(timeout_s: Option<f64>) -> Self {
        SafetyGate { timeout_s, ..Default::default() }
    }

    /// Applies a state received at `now_s` (any monotonic clock, seconds).
    pub fn on_state(&mut self, s: &SafetyState, now_s: f64) -> GateChange {
        let running = s.mode == SafetyMode::Running as i32;
        let missed_stop = running && self.stop_id.is_some_and(|id| id != s.stop_id);
        self.stop_id = Some(s.stop_id);
        self.last_running_s = if running { Some(now_s) } else { None };
        GateChange { running, missed_stop }
    }

    /// Whether the last RUNNING state is fresh enough at `now_s`.
    pub fn fresh(&self, now_s: f64) -> bool {
        match self.timeout_s {
            None => true,
            Some(t) => self.last_running_s.is_some_and(|at| now_s - at <= t),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn state(mode: SafetyMode, stop_id: u64) -> SafetyState {
        SafetyState { mode: mode as i32, stop_id, ..Default::default() }
    }

    #[test]
    fn running_only_while_fresh_and_a_missed_stop_is_seen() {
        let mut g = SafetyGate::new(Some(0.5));
        assert!(!g.fresh(0.0), "nothing heard yet");
        assert_eq!(g.on_state(&state(SafetyMode::Running, 0), 1.0), GateChange { running: true, missed_stop: false });
        assert!(g.fresh(1.4) && !g.fresh(1.6), "stale after the timeout");
        assert!(!g.on_state(&state(SafetyMode::ProtectiveStop, 1), 2.0).running);
        assert!(!g.fresh(2.0), "a stop is never fresh");
        assert_eq!(g.on_state(&state(SafetyMode::Running, 1), 3.0), GateChange { running: true, missed_stop: false });
        // Stop 2 raised and reset between two states seen here.
        assert_eq!(g.on_state(&state(SafetyMode::Running, 2), 3.1), GateChange { running: true, missed_stop: true });
        assert!(SafetyGate::new(None).fresh(1e9), "no monitor required");
    }
}
