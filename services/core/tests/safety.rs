//! The safety rules and the protective-stop state machine, driven by hand-made samples
//! and explicit clocks (no Zenoh, no wall clock).

use wrenchflow_core::msg::{ExternalTorque, Header, SafetyMode, StopAck, StopCause, Wrench};
use wrenchflow_core::safety::{region, CollisionDetector, CollisionRule, JointTorqueRule, MonitorConfig, Now, ResetOutcome, SafetyMonitor};

const DT: f64 = 0.001;

fn now(mono_s: f64) -> Now {
    Now::new(mono_s, (mono_s * 1e9) as u64 + 1_000_000_000)
}

fn wrench(seq: u64, t: f64, fx: f64) -> Wrench {
    Wrench {
        header: Some(Header::source("ur5", seq, 0, t)),
        estimator_id: "m1".into(),
        algorithm: "momentum".into(),
        active: true,
        wrench: vec![fx, 0.0, 0.0, 0.0, 0.0, 0.0],
        ..Default::default()
    }
}

fn ext(id: &str, seq: u64, t: f64, tau: Vec<f64>) -> ExternalTorque {
    ExternalTorque { header: Some(Header::source("ur5", seq, 0, t)), estimator_id: id.into(), tau_ext: tau, ..Default::default() }
}

/// A monitor with every required stage alive, started at mono time 0.
fn monitor(config: MonitorConfig) -> SafetyMonitor {
    let mut m = SafetyMonitor::new(config, now(0.0)).unwrap();
    for stage in m.config().required_stages.clone() {
        assert!(m.on_liveliness(&stage, "main", true, now(0.0)).is_none());
    }
    m
}

/// Feeds samples seq, seq+1, … at 1 ms of source and monotonic time (both = t) with the
/// forces given; returns the index of the sample that latched a stop, if any.
fn feed(m: &mut SafetyMonitor, seq0: u64, t0: f64, forces: &[f64]) -> Option<(usize, wrenchflow_core::msg::SafetyEvent)> {
    let mut hit = None;
    for (i, &f) in forces.iter().enumerate() {
        let t = t0 + i as f64 * DT;
        if let Some(ev) = m.on_wrench(&wrench(seq0 + i as u64, t, f), now(t)) {
            hit.get_or_insert((i, ev));
        }
    }
    hit
}

fn ack_stop(m: &mut SafetyMonitor) {
    let id = m.pending_command().expect("a pending stop").stop_id;
    assert!(m.on_ack(&StopAck { stop_id: id, holding: true, time_ns: 0 }));
}

#[test]
fn default_rule_is_35_newton_10_ms_of_the_front_of_the_neck() {
    let c = MonitorConfig::default();
    assert_eq!(c.collision, CollisionRule { force_limit_n: 35.0, persistence_s: 0.010 });
    assert_eq!(c.region, "neck_front");
    assert_eq!(region("neck_front").unwrap().force_limit_n(), 35.0);
    let chest = MonitorConfig::default().with_region("chest").unwrap();
    assert_eq!((chest.collision.force_limit_n, chest.region.as_str()), (140.0, "chest"));
    assert!(MonitorConfig::default().with_region("elbow").is_err());
}

#[test]
fn persistence_exactly_at_the_boundary_stops() {
    let mut m = monitor(MonitorConfig::default());
    feed(&mut m, 1, 0.0, &[0.0; 100]);
    // Over from t = 0.100: the sample at 0.110 is the first with 10 ms of excess.
    let (i, ev) = feed(&mut m, 101, 0.100, &[36.0; 20]).expect("a stop");
    assert_eq!(i, 10);
    assert_eq!(ev.cause, StopCause::ForceLimit as i32);
    assert_eq!(ev.stop_id, 1);
    assert_eq!(ev.seq, 111);
    assert!((ev.values[0] - 36.0).abs() < 1e-12 && ev.values[1] == 35.0);
    assert!((ev.values[2] - 0.010).abs() < 1e-9);
    assert!(ev.detail.contains("36.0 N") && ev.detail.contains("neck_front"), "{}", ev.detail);
    assert_eq!(m.mode(), SafetyMode::ProtectiveStop);
}

#[test]
fn a_9_ms_spike_does_not_stop_an_11_ms_one_does() {
    let mut m = monitor(MonitorConfig::default());
    // 10 samples over = 9 ms of continuous excess, then below.
    let mut forces = vec![0.0; 10];
    forces.extend([80.0; 10]);
    forces.extend([0.0; 10]);
    assert!(feed(&mut m, 1, 0.0, &forces).is_none());
    assert_eq!(m.mode(), SafetyMode::Running);
    // 12 samples over = 11 ms.
    let mut forces = vec![80.0; 12];
    forces.extend([0.0; 5]);
    let (i, ev) = feed(&mut m, 31, 0.030, &forces).expect("a stop");
    assert_eq!(i, 10);
    assert_eq!(ev.cause, StopCause::ForceLimit as i32);
}

#[test]
fn the_offline_collision_flag_is_not_latched() {
    let mut d = CollisionDetector::new(CollisionRule::default());
    let flags: Vec<bool> = (0..30).map(|i| d.update(i as f64 * DT, &[0.0, if i < 15 { 40.0 } else { 0.0 }, 0.0, 0.0, 0.0, 0.0])).collect();
    assert_eq!(flags.iter().position(|f| *f), Some(10));
    assert!(flags[10..15].iter().all(|f| *f));
    assert!(flags[15..].iter().all(|f| !*f));
}

#[test]
fn the_stop_latches_and_later_causes_do_not_make_new_stops() {
    let mut m = monitor(MonitorConfig::default());
    feed(&mut m, 1, 0.0, &[50.0; 20]).expect("a stop");
    assert!(feed(&mut m, 21, 0.020, &[0.0; 50]).is_none());
    assert_eq!(m.mode(), SafetyMode::ProtectiveStop);
    assert!(feed(&mut m, 71, 0.070, &[50.0; 50]).is_none());
    assert_eq!(m.stop_id(), 1);
    assert_eq!(m.stop_cause(), StopCause::ForceLimit);
    let cmd = m.pending_command().expect("the stop order");
    assert!(cmd.stop && cmd.stop_id == 1 && cmd.cause == StopCause::ForceLimit as i32);
}

#[test]
fn reset_refused_while_force_high_or_unacknowledged_accepted_when_clear() {
    let mut m = monitor(MonitorConfig::default());
    feed(&mut m, 1, 0.0, &[50.0; 20]).expect("a stop");
    let t = 0.019;

    // Not acknowledged and force high: both named.
    let ResetOutcome::Refused(ev) = m.reset("cleared the cell", now(t)) else { panic!("refused expected") };
    assert_eq!(ev.cause, StopCause::ResetRefused as i32);
    assert!(ev.detail.contains("force still at or above"), "{}", ev.detail);
    assert!(ev.detail.contains("not yet acknowledged"), "{}", ev.detail);
    assert_eq!(m.last_event().unwrap().cause, StopCause::ResetRefused as i32);

    // An ack that says "not holding" does not acknowledge a stop.
    assert!(!m.on_ack(&StopAck { stop_id: 1, holding: false, time_ns: 0 }));
    assert!(!m.on_ack(&StopAck { stop_id: 7, holding: true, time_ns: 0 }));
    ack_stop(&mut m);
    assert!(m.pending_command().is_none());
    assert!(m.state().acknowledged);

    let ResetOutcome::Refused(ev) = m.reset("cleared the cell", now(t)) else { panic!("refused expected") };
    assert!(ev.detail.contains("force still"), "{}", ev.detail);
    assert!(!ev.detail.contains("acknowledged"), "{}", ev.detail);

    // Force back below the limit: granted.
    feed(&mut m, 21, 0.020, &[10.0; 5]);
    assert!(matches!(m.reset("  ", now(0.024)), ResetOutcome::Refused(ev) if ev.detail.contains("a reason is required")));
    let ResetOutcome::Reset(ev) = m.reset("cleared the cell", now(0.024)) else { panic!("reset expected") };
    assert_eq!(ev.cause, StopCause::Reset as i32);
    assert_eq!(ev.detail, "reset: cleared the cell");
    assert_eq!(m.mode(), SafetyMode::Running);
    // The release order is owed until the bridge says it no longer holds.
    let cmd = m.pending_command().unwrap().clone();
    assert!(!cmd.stop && cmd.stop_id == 1);
    assert!(!m.on_ack(&StopAck { stop_id: 1, holding: true, time_ns: 0 }), "a late stop ack is not a release ack");
    assert!(m.on_ack(&StopAck { stop_id: 1, holding: false, time_ns: 0 }));
    assert!(m.pending_command().is_none());
    assert!(matches!(m.reset("again", now(0.025)), ResetOutcome::NotStopped));

    // The next stop gets the next id.
    let (_, ev) = feed(&mut m, 26, 0.025, &[50.0; 20]).expect("a second stop");
    assert_eq!(ev.stop_id, 2);
    assert_eq!(m.stop_id(), 2);
    assert_eq!(m.counts().stops, 2);
    assert_eq!(m.counts().resets, 1);
    assert_eq!(m.counts().refused_resets, 3);
}

#[test]
fn reset_refused_while_input_stale() {
    let mut m = monitor(MonitorConfig::default());
    feed(&mut m, 1, 0.0, &[50.0; 20]).expect("a stop");
    feed(&mut m, 21, 0.020, &[0.0; 5]);
    ack_stop(&mut m);
    // 80 ms without a sample: stale (deadline 50 ms).
    let ResetOutcome::Refused(ev) = m.reset("ok", now(0.104)) else { panic!("refused expected") };
    assert!(ev.detail.contains("stale"), "{}", ev.detail);
    // Data again: granted.
    feed(&mut m, 26, 0.105, &[0.0; 3]);
    assert!(matches!(m.reset("ok", now(0.107)), ResetOutcome::Reset(_)));
}

#[test]
fn silence_after_data_is_a_stop_but_not_during_start_up_grace() {
    let config = MonitorConfig { startup_grace_s: 1.0, ..Default::default() };
    let mut m = monitor(config);
    // Before any data, within the grace: no stop.
    for k in 0..100 {
        assert!(m.tick(now(k as f64 * 0.01)).is_none());
    }
    feed(&mut m, 1, 0.995, &[0.0; 5]); // last sample at mono 0.999
    assert!(m.tick(now(1.040)).is_none());
    assert!(m.tick(now(1.048)).is_none());
    let ev = m.tick(now(1.0495)).expect("a stale stop");
    assert_eq!(ev.cause, StopCause::StaleInput as i32);
    assert!(ev.detail.contains("silent"), "{}", ev.detail);
    assert!((ev.values[1] - 50.0).abs() < 1e-9);
}

#[test]
fn no_data_after_the_start_up_grace_is_a_stop() {
    let mut m = monitor(MonitorConfig { startup_grace_s: 0.5, ..Default::default() });
    assert!(m.tick(now(0.5)).is_none());
    let ev = m.tick(now(0.51)).expect("a stop");
    assert_eq!(ev.cause, StopCause::StaleInput as i32);
    assert!(ev.detail.contains("start-up grace"), "{}", ev.detail);
}

#[test]
fn a_late_sample_after_a_silence_stops_even_without_a_tick() {
    let mut m = monitor(MonitorConfig::default());
    feed(&mut m, 1, 0.0, &[0.0; 5]);
    let ev = m.on_wrench(&wrench(6, 0.005, 0.0), now(0.2)).expect("a stop");
    assert_eq!(ev.cause, StopCause::StaleInput as i32);
}

#[test]
fn non_finite_values_stop() {
    for bad in [f64::NAN, f64::INFINITY] {
        let mut m = monitor(MonitorConfig::default());
        feed(&mut m, 1, 0.0, &[0.0; 5]);
        let mut w = wrench(6, 0.005, 0.0);
        w.wrench[4] = bad;
        let ev = m.on_wrench(&w, now(0.005)).expect("a stop");
        assert_eq!(ev.cause, StopCause::NonFinite as i32);
        assert!(ev.detail.contains("wrench[4]"), "{}", ev.detail);
        // Not resettable while the last sample is bad.
        ack_stop(&mut m);
        assert!(matches!(m.reset("x", now(0.006)), ResetOutcome::Refused(e) if e.detail.contains("non_finite")));
        feed(&mut m, 7, 0.006, &[0.0; 2]);
        assert!(matches!(m.reset("x", now(0.007)), ResetOutcome::Reset(_)));
    }
    let mut m = monitor(MonitorConfig::default());
    let w = wrench(1, f64::NAN, 0.0);
    assert_eq!(m.on_wrench(&w, now(0.0)).unwrap().cause, StopCause::NonFinite as i32);
}

#[test]
fn sequence_gap_beyond_tolerance_stops() {
    let mut m = monitor(MonitorConfig::default());
    feed(&mut m, 1, 0.0, &[0.0; 5]);
    // 5 missing (6..=10): tolerated.
    assert!(m.on_wrench(&wrench(11, 0.010, 0.0), now(0.010)).is_none());
    // 6 missing (12..=17): a stop.
    let ev = m.on_wrench(&wrench(18, 0.017, 0.0), now(0.017)).expect("a stop");
    assert_eq!(ev.cause, StopCause::SequenceJump as i32);
    assert_eq!(ev.values, vec![6.0, 5.0]);
    assert_eq!(m.counts().gaps, 2);
}

#[test]
fn duplicates_are_dropped_and_do_not_count_as_fresh() {
    let mut m = monitor(MonitorConfig::default());
    feed(&mut m, 1, 0.0, &[0.0; 5]);
    for k in 0..10 {
        assert!(m.on_wrench(&wrench(3, 0.002, 0.0), now(0.005 + k as f64 * 0.004)).is_none());
    }
    assert_eq!(m.counts().stale_dropped, 10);
    assert_eq!(m.tick(now(0.06)).expect("stale").cause, StopCause::StaleInput as i32);
}

#[test]
fn malformed_samples_stop() {
    let mut m = monitor(MonitorConfig::default());
    let mut w = wrench(1, 0.0, 0.0);
    w.wrench.truncate(3);
    assert_eq!(m.on_wrench(&w, now(0.0)).unwrap().cause, StopCause::Malformed as i32);

    let mut m = monitor(MonitorConfig::default());
    let w = Wrench { header: None, ..wrench(1, 0.0, 0.0) };
    assert_eq!(m.on_wrench(&w, now(0.0)).unwrap().cause, StopCause::Malformed as i32);

    let mut m = monitor(MonitorConfig::default());
    let ev = m.on_malformed("wf/ur5/wrench", "invalid wire type", true, now(0.0)).unwrap();
    assert!(ev.detail.contains("invalid wire type"));
    // A shadow's garbage is counted, not a stop.
    let mut m = monitor(MonitorConfig::default());
    assert!(m.on_malformed("wf/ur5/ext_torque/shadow", "bad", false, now(0.0)).is_none());
    assert_eq!(m.counts().malformed, 1);
}

#[test]
fn losing_a_required_stage_stops() {
    let mut m = monitor(MonitorConfig::default());
    feed(&mut m, 1, 0.0, &[0.0; 5]);
    // Two estimators; losing one leaves "at least one estimator".
    assert!(m.on_liveliness("estimator", "shadow", true, now(0.005)).is_none());
    assert!(m.on_liveliness("estimator", "main", false, now(0.005)).is_none());
    // A stage that is not required does not matter.
    assert!(m.on_liveliness("force-controller", "main", true, now(0.005)).is_none());
    assert!(m.on_liveliness("force-controller", "main", false, now(0.005)).is_none());
    let ev = m.on_liveliness("dynamics", "main", false, now(0.006)).expect("a stop");
    assert_eq!(ev.cause, StopCause::StageLost as i32);
    assert!(ev.detail.contains("dynamics"), "{}", ev.detail);
    feed(&mut m, 6, 0.006, &[0.0; 3]);
    ack_stop(&mut m);
    let ResetOutcome::Refused(r) = m.reset("x", now(0.008)) else { panic!() };
    assert!(r.detail.contains("required stage dynamics not alive"), "{}", r.detail);
    m.on_liveliness("dynamics", "b", true, now(0.008));
    feed(&mut m, 9, 0.009, &[0.0; 1]);
    assert!(matches!(m.reset("x", now(0.009)), ResetOutcome::Reset(_)));
}

#[test]
fn a_stage_that_never_comes_up_stops_after_the_grace() {
    let mut m = SafetyMonitor::new(MonitorConfig { startup_grace_s: 0.2, ..Default::default() }, now(0.0)).unwrap();
    for s in ["drive-bridge", "dynamics", "estimator"] {
        m.on_liveliness(s, "main", true, now(0.0));
    }
    feed(&mut m, 1, 0.0, &[0.0; 5]);
    for k in 0..20 {
        let t = 0.005 + k as f64 * 0.009;
        m.on_wrench(&wrench(6 + k, t, 0.0), now(t));
        assert!(m.tick(now(t)).is_none());
    }
    m.on_wrench(&wrench(26, 0.201, 0.0), now(0.201));
    let ev = m.tick(now(0.201)).expect("a stop");
    assert_eq!(ev.cause, StopCause::StageLost as i32);
    assert!(ev.detail.contains("wrench-mapper"), "{}", ev.detail);
}

#[test]
fn joint_torque_rule() {
    let config =
        MonitorConfig { joint_torque: JointTorqueRule { limits: vec![20.0, 20.0, 5.0], persistence_s: 0.010 }, ..Default::default() };
    let mut m = monitor(config.clone());
    feed(&mut m, 1, 0.0, &[0.0; 2]); // active estimator m1
                                     // A shadow far over the limit does not stop.
    for i in 0..20 {
        let t = 0.002 + i as f64 * DT;
        assert!(m.on_ext_torque(&ext("shadow", 3 + i, t, vec![0.0, 0.0, 100.0]), now(t)).is_none());
        assert!(m.on_ext_torque(&ext("shadow", 3 + i, t, vec![f64::NAN, 0.0, 0.0]), now(t)).is_none());
    }
    // The active one: joint 2 over 5 N·m for 10 ms.
    let mut hit = None;
    for i in 0..20 {
        let t = 0.100 + i as f64 * DT;
        if let Some(ev) = m.on_ext_torque(&ext("m1", 100 + i, t, vec![1.0, -2.0, -6.0]), now(t)) {
            hit.get_or_insert((i, ev));
        }
    }
    let (i, ev) = hit.expect("a stop");
    assert_eq!(i, 10);
    assert_eq!(ev.cause, StopCause::JointTorqueLimit as i32);
    assert_eq!(&ev.values[..3], &[2.0, -6.0, 5.0]);

    // The same rule on the torques a Wrench carries; wrong joint count is malformed.
    let mut m = monitor(config.clone());
    let mut w = wrench(1, 0.0, 0.0);
    w.tau_ext = vec![0.0, 0.0];
    assert_eq!(m.on_wrench(&w, now(0.0)).unwrap().cause, StopCause::Malformed as i32);
    let mut m = monitor(config);
    let mut hit = None;
    for i in 0..20u64 {
        let t = i as f64 * DT;
        let mut w = wrench(1 + i, t, 0.0);
        w.tau_ext = vec![25.0, 0.0, 0.0];
        if let Some(ev) = m.on_wrench(&w, now(t)) {
            hit.get_or_insert((i, ev));
        }
    }
    assert_eq!(hit.map(|(i, e)| (i, e.cause)), Some((10, StopCause::JointTorqueLimit as i32)));
    // Active estimator's non-finite torque stops.
    let mut m = monitor(MonitorConfig::default());
    feed(&mut m, 1, 0.0, &[0.0; 2]);
    let ev = m.on_ext_torque(&ext("m1", 3, 0.002, vec![0.0, f64::NAN]), now(0.002)).unwrap();
    assert_eq!(ev.cause, StopCause::NonFinite as i32);
}

#[test]
fn operator_stop_and_state() {
    let mut m = monitor(MonitorConfig::default());
    feed(&mut m, 1, 0.0, &[12.0; 3]);
    let s = m.state();
    assert_eq!(s.mode, SafetyMode::Running as i32);
    assert_eq!((s.force_norm, s.force_limit, s.region.as_str(), s.stop_id), (12.0, 35.0, "neck_front", 0));
    assert!(s.acknowledged);
    let ev = m.operator_stop("button", now(0.003)).unwrap();
    assert_eq!(ev.cause, StopCause::Operator as i32);
    let s = m.state();
    assert_eq!((s.mode, s.stop_id, s.acknowledged), (SafetyMode::ProtectiveStop as i32, 1, false));
    assert_eq!(s.last_event.unwrap().detail, "operator stop: button");
}

#[test]
fn invalid_configs_are_refused() {
    let bad = [
        MonitorConfig { collision: CollisionRule { force_limit_n: -1.0, persistence_s: 0.01 }, ..Default::default() },
        MonitorConfig { collision: CollisionRule { force_limit_n: 35.0, persistence_s: f64::NAN }, ..Default::default() },
        MonitorConfig { deadline_s: 0.0, ..Default::default() },
        MonitorConfig { joint_torque: JointTorqueRule { limits: vec![1.0, 0.0], persistence_s: 0.01 }, ..Default::default() },
    ];
    for c in bad {
        assert!(SafetyMonitor::new(c, now(0.0)).is_err());
    }
}

/// A wrench stamped by the source at `stamp_s` of the wall clock of `now`.
fn stamped(seq: u64, t: f64, stamp_s: f64) -> Wrench {
    let mut w = wrench(seq, t, 0.0);
    w.header.as_mut().unwrap().stamp_ns = (stamp_s * 1e9) as u64 + 1_000_000_000;
    w
}

#[test]
fn a_stream_that_keeps_arriving_but_late_is_a_stale_input_stop_and_refuses_reset_until_fresh() {
    let mut m = monitor(MonitorConfig::default());
    // 30 ms behind its stamp every sample: inside the 50 ms max age, no stop.
    for k in 0..100u64 {
        let t = k as f64 * DT;
        assert!(m.on_wrench(&stamped(k + 1, t, t - 0.030), now(t)).is_none(), "sample {k} 30 ms old stopped");
    }
    // Falling behind by 1 ms a sample: the first one past 50 ms stops, although samples
    // never stop arriving (the silence deadline alone would not see it).
    let mut hit = None;
    for k in 100..200u64 {
        let t = k as f64 * DT;
        let lag = 0.0305 + (k - 99) as f64 * 0.001;
        if let Some(ev) = m.on_wrench(&stamped(k + 1, t, t - lag), now(t)) {
            hit.get_or_insert((k, ev));
        }
    }
    let (k, ev) = hit.expect("a stop on age");
    assert_eq!(k, 119, "the stop came at the wrong sample: {}", ev.detail);
    assert_eq!(ev.cause, StopCause::StaleInput as i32);
    assert!(ev.detail.contains("after its source stamp") && ev.detail.contains("max age 50.0 ms"), "{}", ev.detail);
    assert!(m.counts().too_old >= 1);
    ack_stop(&mut m);
    // Still late: the reset names the rejected sample.
    let ResetOutcome::Refused(r) = m.reset("checked", now(0.200)) else { panic!("reset granted on late samples") };
    assert!(r.detail.contains("stale_input"), "{}", r.detail);
    // Caught up: fresh samples clear it.
    assert!(m.on_wrench(&stamped(201, 0.201, 0.2005), now(0.201)).is_none());
    assert!(matches!(m.reset("caught up", now(0.201)), ResetOutcome::Reset(_)));
}

#[test]
fn a_stamp_ahead_of_this_hosts_clock_is_a_clock_disagreement_stop_and_zero_disables_the_rule() {
    let mut m = monitor(MonitorConfig::default());
    assert!(m.on_wrench(&stamped(1, 0.0, 0.049), now(0.0)).is_none(), "49 ms ahead is within the tolerance");
    let ev = m.on_wrench(&stamped(2, 0.001, 1.001), now(0.001)).expect("a stop on a stamp 1 s ahead");
    assert_eq!(ev.cause, StopCause::StaleInput as i32);
    assert!(ev.detail.contains("ahead of this host's clock") && ev.detail.contains("NTP"), "{}", ev.detail);

    let mut off = monitor(MonitorConfig { max_age_s: 0.0, ..MonitorConfig::default() });
    for k in 0..50u64 {
        let t = k as f64 * DT;
        assert!(off.on_wrench(&stamped(k + 1, t, t - 5.0), now(t)).is_none());
    }
    assert!(MonitorConfig { max_age_s: f64::NAN, ..MonitorConfig::default() }.validate().is_err());
}
