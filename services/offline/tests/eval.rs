//! `wrenchflow eval`: metrics against hand-computed values, tare + magnitude, the
//! vendor's 8.0 N on the real UR5 file, detection scoring, matching by t, errors, outputs.

use std::fmt::Write as _;
use std::path::{Path, PathBuf};

use wrenchflow_offline::eval::{self, csv::Table, events, metrics, EvalError, EvalOptions, Reference, Segment};

fn fixture(name: &str) -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/fixtures/eval").join(name)
}

/// A fresh scratch directory per test (no tempfile crate in this workspace).
fn scratch(name: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("wf-eval-{}-{name}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    std::fs::create_dir_all(&d).unwrap();
    d
}

fn close(a: f64, b: f64, tol: f64) -> bool {
    (a - b).abs() <= tol
}

// ---------------------------------------------------------------- metrics

#[test]
fn identical_series_are_perfect() {
    let x = [0.0, 1.5, -2.0, 3.25, 7.0];
    let m = metrics::compute(&x, &x);
    assert_eq!(m.n, 5);
    assert_eq!((m.rmse, m.mae, m.mse, m.max_abs, m.bias), (0.0, 0.0, 0.0, 0.0, 0.0));
    assert!(close(m.r.unwrap(), 1.0, 1e-12));
    assert!(close(m.slope.unwrap(), 1.0, 1e-12));
    assert!(close(m.intercept.unwrap(), 0.0, 1e-12));
}

#[test]
fn scaled_and_offset_series_give_known_slope_intercept() {
    // est = 2·truth + 3; errors = truth + 3 = 3, 4, 5, 6.
    let truth = [0.0, 1.0, 2.0, 3.0];
    let est: Vec<f64> = truth.iter().map(|t| 2.0 * t + 3.0).collect();
    let m = metrics::compute(&truth, &est);
    assert!(close(m.slope.unwrap(), 2.0, 1e-12));
    assert!(close(m.intercept.unwrap(), 3.0, 1e-12));
    assert!(close(m.r.unwrap(), 1.0, 1e-12));
    assert!(close(m.mse, (9.0 + 16.0 + 25.0 + 36.0) / 4.0, 1e-12));
    assert!(close(m.rmse, 21.5f64.sqrt(), 1e-12));
    assert!(close(m.mae, 4.5, 1e-12));
    assert!(close(m.max_abs, 6.0, 1e-12));
    assert!(close(m.bias, 4.5, 1e-12));
}

#[test]
fn hand_computed_correlation() {
    // truth 1 2 3 4, est 1 3 2 5: Σdt² = 5, Σde² = 8.75, Σdt·de = 5.5.
    let m = metrics::compute(&[1.0, 2.0, 3.0, 4.0], &[1.0, 3.0, 2.0, 5.0]);
    assert!(close(m.r.unwrap(), 5.5 / (5.0f64 * 8.75).sqrt(), 1e-12));
    assert!(close(m.slope.unwrap(), 1.1, 1e-12));
    assert!(close(m.intercept.unwrap(), 2.75 - 1.1 * 2.5, 1e-12));
    assert!(close(m.mse, 0.75, 1e-12));
    assert!(close(m.mae, 0.75, 1e-12));
    // Negated estimate: R = −1.
    let n = metrics::compute(&[1.0, 2.0, 3.0], &[-1.0, -2.0, -3.0]);
    assert!(close(n.r.unwrap(), -1.0, 1e-12));
}

#[test]
fn undefined_correlation_is_none_and_non_finite_is_skipped() {
    // Constant truth (free motion: fext = 0): no slope, no R; the errors still count.
    let m = metrics::compute(&[0.0; 4], &[0.1, -0.1, 0.2, 0.0]);
    assert_eq!((m.r, m.slope, m.intercept), (None, None, None));
    assert!(close(m.max_abs, 0.2, 1e-15));
    let m = metrics::compute(&[1.0, f64::NAN, 3.0, 4.0], &[1.0, 2.0, f64::INFINITY, 4.0]);
    assert_eq!((m.n, m.skipped), (2, 2));
    assert_eq!(m.rmse, 0.0);
    let e = metrics::compute(&[], &[]);
    assert_eq!(e.n, 0);
    assert!(e.rmse.is_nan());
}

#[test]
fn tare_then_magnitude_removes_bias_and_frame() {
    // A sensor rotated 90° about z with a constant bias: tared norms equal the true |F|.
    let n = 40;
    let f: Vec<[f64; 3]> = (0..n).map(|k| if k < 20 { [0.0; 3] } else { [3.0, 4.0, 12.0 * (k as f64 / n as f64)] }).collect();
    let bias = [5.0, -2.0, 30.0];
    let sx: Vec<f64> = f.iter().map(|v| -v[1] + bias[0]).collect();
    let sy: Vec<f64> = f.iter().map(|v| v[0] + bias[1]).collect();
    let sz: Vec<f64> = f.iter().map(|v| v[2] + bias[2]).collect();
    let tared = metrics::tared_norm(&sx, &sy, &sz, 20);
    for (k, v) in f.iter().enumerate() {
        let truth = (v[0] * v[0] + v[1] * v[1] + v[2] * v[2]).sqrt();
        assert!(close(tared[k], truth, 1e-12), "row {k}: {} vs {truth}", tared[k]);
    }
    // Without the tare, the bias stays in the norm.
    assert!(metrics::norm3(&sx, &sy, &sz)[0] > 30.0);
    assert!(close(metrics::tare_offset(&[1.0, 2.0, 3.0, 100.0], 3), 2.0, 1e-15));
}

// ---------------------------------------------------------------- the real UR5

/// Writes an estimate CSV in `wrenchflow estimate`'s layout from chosen force columns.
fn write_estimate(path: &Path, t: &[f64], f: [&[f64]; 3], collision: &[bool], n_tau: usize) {
    let mut s = String::from("t,seq");
    for i in 1..=n_tau {
        let _ = write!(s, ",tau_ext_{i}");
    }
    s.push_str(",fext_fx,fext_fy,fext_fz,fext_mx,fext_my,fext_mz,collision\n");
    for k in 0..t.len() {
        let _ = write!(s, "{:?},{}", t[k], k + 1);
        for _ in 0..n_tau {
            s.push_str(",0.0");
        }
        let _ = writeln!(s, ",{:?},{:?},{:?},0.0,0.0,0.0,{}", f[0][k], f[1][k], f[2][k], collision.get(k).copied().unwrap_or(false) as u8);
    }
    std::fs::write(path, s).unwrap();
}

#[test]
fn vendor_misses_the_ft_sensor_by_8_newton() {
    // The data README: "The controller's own estimate (vendor_*) misses the sensor by an
    // |F| RMSE of 8.0 N on the F/T file (both tared over the first 20 samples)."
    let input = fixture("ur5_standstill_forcesensor_fx.csv");
    let rec = Table::read(&input, |n| n == "t" || n.starts_with("vendor_")).unwrap();
    let (t, vx, vy, vz) =
        (rec.col("t").unwrap(), rec.col("vendor_fx").unwrap(), rec.col("vendor_fy").unwrap(), rec.col("vendor_fz").unwrap());
    // Our "estimate" is the vendor's numbers, so both rows of the report must agree.
    let dir = scratch("ur5");
    let est = dir.join("est.csv");
    write_estimate(&est, t, [vx, vy, vz], &[], 6);
    let report = eval::evaluate(&input, &est, &EvalOptions::default()).unwrap();
    assert_eq!(report.reference, Reference::ForceSensor);
    let vendor = report.metrics("vendor", "|F|").unwrap();
    assert!(close(vendor.rmse, 8.0, 0.1), "vendor |F| RMSE {}", vendor.rmse);
    assert_eq!(vendor.n, 2804);
    let ours = report.metrics("estimate", "|F|").unwrap();
    assert!(close(ours.rmse, vendor.rmse, 1e-9));
    // Moving / standing split (the arm stands still but for a few samples).
    let (moving, standing) = (report.rows.moving.unwrap(), report.rows.standing.unwrap());
    assert_eq!(moving + standing, 2804);
    assert!(standing > 2700, "standing {standing}");
    assert_eq!(report.table("vendor", Segment::Standing).unwrap().rows, standing);
    // Events from the tared sensor (8 pushes above 5 N), and the change windows.
    let d = report.detection.as_ref().unwrap();
    assert_eq!(d.events.len(), 8, "{:?}", d.events);
    // Only the pushes whose tared |F| exceeds the 35 N collision limit are collisions to
    // detect; the synthetic estimate never flags one.
    assert_eq!((d.missed, d.not_collisions), (2, 6));
    assert!(!report.changes.is_empty());
    // The printable report names both sources.
    let text = report.to_string();
    assert!(text.contains("vendor vs F/T sensor"), "{text}");
    report.write_outputs(&dir.join("out")).unwrap();
    let _ = std::fs::remove_dir_all(&dir);
}

/// A free-motion recording (no truth, no sensor) is refused unless the user says it has no
/// contact; then the reference is zero, the estimate and the vendor are tared, and every
/// collision flag is a false alarm.
#[test]
fn no_contact_scores_free_motion_against_zero() {
    let dir = scratch("nocontact");
    let rec = dir.join("free.csv");
    let mut s = String::from("t,q_1,qd_1,vendor_fx,vendor_fy,vendor_fz\n");
    let n = 100;
    let t: Vec<f64> = (0..n).map(|k| k as f64 * 0.008).collect();
    for (k, tk) in t.iter().enumerate() {
        // The vendor reads 1 N on x until row 50, then 5 N: tared, 0 then 4 N.
        let vx = if k < 50 { 1.0 } else { 5.0 };
        let _ = writeln!(s, "{tk:?},0.0,{},{vx:?},0.0,0.0", if k >= 30 { 0.5 } else { 0.0 });
    }
    std::fs::write(&rec, s).unwrap();
    // Ours: 2 N on z from the start (tared away), plus 3 N on y from row 60, flagged twice.
    let fy: Vec<f64> = (0..n).map(|k| if k >= 60 { 3.0 } else { 0.0 }).collect();
    let fz = vec![2.0; n];
    let flags: Vec<bool> = (0..n).map(|k| (62..65).contains(&k) || (80..83).contains(&k)).collect();
    let est = dir.join("est.csv");
    write_estimate(&est, &t, [&vec![0.0; n], &fy, &fz], &flags, 1);
    match eval::evaluate(&rec, &est, &EvalOptions::default()) {
        Err(EvalError::NoReference { .. }) => {}
        other => panic!("expected NoReference without --no-contact, got {other:?}"),
    }
    let report = eval::evaluate(&rec, &est, &EvalOptions { no_contact: true, ..Default::default() }).unwrap();
    assert_eq!(report.reference, Reference::NoContact);
    let ours = report.metrics("estimate", "|F|").unwrap();
    assert!(close(ours.rmse, (40.0 * 9.0 / 100.0f64).sqrt(), 1e-12), "{}", ours.rmse);
    let vendor = report.metrics("vendor", "|F|").unwrap();
    assert!(close(vendor.rmse, (50.0 * 16.0 / 100.0f64).sqrt(), 1e-12), "{}", vendor.rmse);
    let d = report.detection.as_ref().unwrap();
    assert!(d.events.is_empty());
    assert_eq!(d.false_alarms.len(), 2, "{:?}", d.false_alarms);
    // Moving rows are the ones with |qd| > 0.01: rows 30..100.
    assert_eq!(report.rows.moving, Some(70));
    let _ = std::fs::remove_dir_all(&dir);
}

// ---------------------------------------------------------------- detection

#[test]
fn detection_delay_misses_and_false_alarms() {
    let t: Vec<f64> = (0..1000).map(|k| k as f64 * 0.01).collect();
    let events = [events::Event { onset: 2.0, end: 2.5 }, events::Event { onset: 6.0, end: 6.2 }];
    // Flags: 2.03–2.60 (detects event 1 after 30 ms, stays high into the tolerance),
    // 4.00–4.10 (false alarm), 6.35 (rises after event 2's end + tolerance: missed, and a
    // false alarm).
    let flag = |tk: f64| (2.03..2.6).contains(&tk) || (4.0..4.1).contains(&tk) || (6.35..6.4).contains(&tk);
    let c: Vec<bool> = t.iter().map(|&tk| flag(tk + 1e-9)).collect();
    let d = events::detect(&t, &c, &events, 0.1, "test");
    assert_eq!((d.scored, d.detected, d.missed), (2, 1, 1));
    assert!(close(d.events[0].delay_s.unwrap(), 0.03, 1e-9));
    assert_eq!(d.events[1].delay_s, None);
    assert_eq!(d.false_alarms.len(), 2, "{:?}", d.false_alarms);
    assert!(close(d.false_alarms[0], 4.0, 1e-9) && close(d.false_alarms[1], 6.35, 1e-9));
    assert!(close(d.mean_delay_s.unwrap(), 0.03, 1e-9));
    // A flag raised within the tolerance after the end still detects.
    let c2: Vec<bool> = t.iter().map(|&tk| (6.25..6.3).contains(&(tk + 1e-9))).collect();
    let d2 = events::detect(&t, &c2, &events[1..], 0.1, "test");
    assert_eq!(d2.detected, 1);
    assert!(d2.false_alarms.is_empty());
    // A load acting from the first sample has no onset to measure from.
    let d3 = events::detect(&t, &vec![true; t.len()], &[events::Event { onset: -1.0, end: 20.0 }], 0.1, "payload");
    assert_eq!((d3.scored, d3.missed), (0, 0));
    assert!(d3.false_alarms.is_empty());
}

#[test]
fn events_from_contact_flags_and_merging() {
    let t: Vec<f64> = (0..10).map(|k| k as f64).collect();
    let on = [false, true, true, false, true, false, false, true, true, true];
    let ev = events::events_from_flags(&t, |k| on[k]);
    assert_eq!(
        ev,
        vec![events::Event { onset: 1.0, end: 3.0 }, events::Event { onset: 4.0, end: 5.0 }, events::Event { onset: 7.0, end: 9.0 }]
    );
    let merged = events::merge_close(ev, 1.5);
    assert_eq!(merged, vec![events::Event { onset: 1.0, end: 5.0 }, events::Event { onset: 7.0, end: 9.0 }]);
}

/// A synthetic simulated recording: a 10 N step in fx at t = 1 s (1 kHz), `contact`;
/// the estimate a first-order lag (τ = 20 ms) with a collision flag at |F| > 5 N.
fn synthetic_sim(dir: &Path, drop_row: Option<usize>, extra_t: Option<f64>) -> (PathBuf, PathBuf) {
    let n = 2000;
    let dt = 0.001;
    let mut rec = String::from("t,qd_1,qd_2,fext_fx,fext_fy,fext_fz,fext_mx,fext_my,fext_mz,tau_ext_1,tau_ext_2,contact\n");
    let mut est = String::from("t,seq,tau_ext_1,tau_ext_2,fext_fx,fext_fy,fext_fz,fext_mx,fext_my,fext_mz,collision\n");
    let tau = 0.02;
    let mut y = 0.0;
    for k in 0..n {
        let t = k as f64 * dt;
        let truth = if (1.0..1.5).contains(&t) { 10.0 } else { 0.0 };
        // Joint 1 moves for the first half, stands still after.
        let qd1 = if t < 1.0 { 0.5 } else { 0.0 };
        let _ = writeln!(rec, "{t:?},{qd1},0,{truth},0,0,0,0,0,{},0,{}", 0.5 * truth, (truth > 0.0) as u8);
        if drop_row == Some(k) {
            continue;
        }
        let _ = writeln!(est, "{t:?},{},{},0,{y:?},0,0,0,0,0,{}", k + 1, 0.5 * y, (y > 5.0) as u8);
        y += (truth - y) * (1.0 - (-dt / tau).exp());
    }
    if let Some(t) = extra_t {
        let _ = writeln!(est, "{t:?},9999,0,0,0,0,0,0,0,0,0");
    }
    let (r, e) = (dir.join("rec.csv"), dir.join("est.csv"));
    std::fs::write(&r, rec).unwrap();
    std::fs::write(&e, est).unwrap();
    (r, e)
}

#[test]
fn sim_step_response_variance_and_detection() {
    let dir = scratch("step");
    let (r, e) = synthetic_sim(&dir, None, None);
    // A 10 N step flagged at 5 N: score every event as detectable (limit 0).
    let report = eval::evaluate(&r, &e, &EvalOptions { collision_limit_n: 0.0, ..Default::default() }).unwrap();
    assert_eq!(report.reference, Reference::SimTruth);
    assert_eq!(report.rows.matched, 2000);
    // The estimate of row k is the lag state *before* seeing row k: one sample late, so
    // reaching 90 % takes ≈ τ·ln 10 + 1 ms.
    let ch = &report.changes[0];
    assert_eq!(ch.channel, "|F|");
    assert_eq!(ch.windows.len(), 2, "{:?}", ch.windows);
    let rise = &ch.windows[0];
    assert!(close(rise.t_change, 1.0, 1e-12));
    assert!(close(rise.truth_step, 10.0, 1e-9));
    let expect = 0.02 * 10f64.ln() + 0.001;
    assert!(close(rise.response_s.unwrap(), expect, 0.0015), "response {:?} vs {expect}", rise.response_s);
    assert_eq!(rise.truth_response_s, Some(0.0)); // a step: the truth is there at once
    assert!(close(rise.var_before, 0.0, 1e-12));
    assert!(rise.var_after > 1.0);
    let fall = &ch.windows[1];
    assert!(close(fall.truth_step, -10.0, 1e-6));
    assert!(fall.response_s.is_some());
    // Detection: the flag rises when the lag passes 5 N, τ·ln 2 + 1 ms after the onset.
    let d = report.detection.as_ref().unwrap();
    assert_eq!(d.event_source, "contact column");
    assert_eq!((d.detected, d.missed, d.false_alarms.len()), (1, 0, 0));
    assert!(close(d.events[0].delay_s.unwrap(), 0.02 * 2f64.ln() + 0.001, 0.0015));
    // Per-axis, |F| and joint channels; the split by qd_1.
    let all = report.table("estimate", Segment::All).unwrap();
    for c in ["fx", "fy", "fz", "mx", "my", "mz", "|F|", "|M|", "tau_ext_1", "tau_ext_2"] {
        assert!(all.get(c).is_some(), "channel {c}");
    }
    assert!(all.get("fy").unwrap().r.is_none()); // constant zero truth
    assert_eq!((report.rows.moving, report.rows.standing), (Some(1000), Some(1000)));
    let moving = report.table("estimate", Segment::Moving).unwrap().get("fx").unwrap();
    assert_eq!(moving.rmse, 0.0); // nothing happens while moving
                                  // tau_ext_1 = fx/2 on both sides: half the error.
    let (fx, t1) = (all.get("fx").unwrap(), all.get("tau_ext_1").unwrap());
    assert!(close(t1.rmse, fx.rmse / 2.0, 1e-9));
}

#[test]
fn rows_match_by_t_and_unmatched_are_counted() {
    let dir = scratch("match");
    let (r, e) = synthetic_sim(&dir, Some(500), Some(12.345));
    let report = eval::evaluate(&r, &e, &EvalOptions::default()).unwrap();
    assert_eq!(report.rows.input_rows, 2000);
    assert_eq!(report.rows.estimate_rows, 2000); // 1999 + the stray one
    assert_eq!(report.rows.matched, 1999);
    assert_eq!(report.rows.estimate_unmatched, 1);
    assert_eq!(report.rows.input_without_estimate, 1);
    assert_eq!(report.metrics("estimate", "fx").unwrap().n, 1999);
    assert!(report.warnings.iter().any(|w| w.contains("in no recording row")), "{:?}", report.warnings);
    // The time window restricts the scored rows (inclusive bounds).
    let opts = EvalOptions { from: Some(0.8995), to: Some(1.1005), ..EvalOptions::default() };
    let w = eval::evaluate(&r, &e, &opts).unwrap();
    assert_eq!(w.rows.scored, 201);
    assert_eq!(w.metrics("estimate", "fx").unwrap().n, 201);
}

#[test]
fn estimate_t_not_in_recording_at_all_is_an_error() {
    let dir = scratch("nomatch");
    let (r, _) = synthetic_sim(&dir, None, None);
    let e = dir.join("shifted.csv");
    std::fs::write(&e, "t,seq,fext_fx,fext_fy,fext_fz,collision\n0.0005,1,0,0,0,0\n").unwrap();
    let err = eval::evaluate(&r, &e, &EvalOptions::default()).unwrap_err();
    assert!(matches!(err, EvalError::NoMatchedRows { .. }), "{err}");
}

#[test]
fn real_pulse_excerpt_with_sidecar() {
    // The first pulse of sim-panda/collision_pulse, the estimate the truth 5 ms late and
    // scaled by 0.95, flagged at |F| > 20 N.
    let input = fixture("panda_pulse_excerpt.csv");
    let rec = Table::read(&input, |n| n == "t" || n.starts_with("fext_")).unwrap();
    let t = rec.col("t").unwrap();
    let lag = |c: &[f64]| -> Vec<f64> { (0..c.len()).map(|k| if k >= 5 { 0.95 * c[k - 5] } else { 0.0 }).collect() };
    let (fx, fy, fz) = (lag(rec.col("fext_fx").unwrap()), lag(rec.col("fext_fy").unwrap()), lag(rec.col("fext_fz").unwrap()));
    let flags: Vec<bool> = (0..t.len()).map(|k| (fx[k] * fx[k] + fy[k] * fy[k] + fz[k] * fz[k]).sqrt() > 20.0).collect();
    let dir = scratch("pulse");
    let est = dir.join("est.csv");
    write_estimate(&est, t, [&fx, &fy, &fz], &flags, 7);
    let report = eval::evaluate(&input, &est, &EvalOptions::default()).unwrap();
    let d = report.detection.as_ref().unwrap();
    assert!(d.event_source.contains("events.pulses"), "{}", d.event_source);
    assert_eq!((d.detected, d.missed, d.false_alarms.len()), (1, 0, 0));
    // Onset 1.65467 s, truth from the 1.655 sample, estimate 5 samples later.
    let delay = d.events[0].delay_s.unwrap();
    assert!(close(delay, 1.660 - 1.6546688743127937, 1e-6), "delay {delay}");
    let m = report.metrics("estimate", "|F|").unwrap();
    assert!(close(m.slope.unwrap(), 0.95, 0.15), "{m:?}"); // lag lowers the fit a little
    let rise = &report.changes[0].windows[0];
    assert!(close(rise.response_s.unwrap(), 1.660 - 1.6546688743127937, 1e-6), "{rise:?}");
    assert!(close(rise.truth_step, 63.6996, 0.01), "{rise:?}");
}

// ---------------------------------------------------------------- errors

#[test]
fn errors_name_file_line_and_column() {
    let dir = scratch("errors");
    let good = dir.join("good.csv");
    std::fs::write(&good, "t,fext_fx,fext_fy,fext_fz\n0,0,0,0\n0.1,1,1,1\n").unwrap();
    let bad = dir.join("bad.csv");
    std::fs::write(&bad, "t,seq,fext_fx,fext_fy,fext_fz,collision\n0,1,0,0,0,0\n0.1,2,1,abc,1,0\n").unwrap();
    let msg = eval::evaluate(&good, &bad, &EvalOptions::default()).unwrap_err().to_string();
    assert!(msg.contains("bad.csv:3") && msg.contains("fext_fy") && msg.contains("abc"), "{msg}");

    std::fs::write(&bad, "t,seq,fext_fx,fext_fy,fext_fz,collision\n0,1,0,0,0\n").unwrap();
    let msg = eval::evaluate(&good, &bad, &EvalOptions::default()).unwrap_err().to_string();
    assert!(msg.contains("bad.csv:2") && msg.contains("fields"), "{msg}");

    std::fs::write(&bad, "t,seq,fext_fx,fext_fz,collision\n0,1,0,0,0\n").unwrap();
    let msg = eval::evaluate(&good, &bad, &EvalOptions::default()).unwrap_err().to_string();
    assert!(msg.contains("bad.csv") && msg.contains("fext_fy"), "{msg}");

    // Unparsed columns may hold anything; empty fields in parsed ones may not.
    std::fs::write(&bad, "t,seq,note,fext_fx,fext_fy,fext_fz\n0,1,hello,0,0,0\n0.1,2,x,,1,1\n").unwrap();
    let msg = eval::evaluate(&good, &bad, &EvalOptions::default()).unwrap_err().to_string();
    assert!(msg.contains("bad.csv:3") && msg.contains("fext_fx") && msg.contains("empty"), "{msg}");

    let norefs = dir.join("noref.csv");
    std::fs::write(&norefs, "t,q_1\n0,0\n").unwrap();
    let err = eval::evaluate(&norefs, &good, &EvalOptions::default()).unwrap_err();
    assert!(matches!(err, EvalError::NoReference { .. }), "{err}");

    let back = dir.join("back.csv");
    std::fs::write(&back, "t,fext_fx,fext_fy,fext_fz\n0,0,0,0\n0.2,0,0,0\n0.1,0,0,0\n").unwrap();
    let msg = eval::evaluate(&back, &good, &EvalOptions::default()).unwrap_err().to_string();
    assert!(msg.contains("back.csv:4") && msg.contains("does not increase"), "{msg}");

    let missing = dir.join("missing.csv");
    let msg = eval::evaluate(&missing, &good, &EvalOptions::default()).unwrap_err().to_string();
    assert!(msg.contains("missing.csv"), "{msg}");

    let empty = dir.join("empty.csv");
    std::fs::write(&empty, "").unwrap();
    assert!(eval::evaluate(&empty, &good, &EvalOptions::default()).is_err());

    let side = dir.join("good.json");
    std::fs::write(&side, "{\"events\": {\"pulses\": [{\"t_start\": \"x\"}]}}").unwrap();
    let msg = eval::evaluate(&good, &good, &EvalOptions::default()).unwrap_err().to_string();
    assert!(msg.contains("good.json") && msg.contains("t_start"), "{msg}");
    std::fs::remove_file(&side).unwrap();

    let opts = EvalOptions { from: Some(2.0), to: Some(1.0), ..EvalOptions::default() };
    assert!(matches!(eval::evaluate(&good, &good, &opts), Err(EvalError::Options(_))));
}

// ---------------------------------------------------------------- outputs

/// Start and end tags balance (a cheap well-formedness check without an XML crate).
fn tags_balance(svg: &str) -> bool {
    let mut stack: Vec<String> = Vec::new();
    let mut rest = svg;
    while let Some(i) = rest.find('<') {
        let Some(j) = rest[i..].find('>') else { return false };
        let tag = &rest[i + 1..i + j];
        rest = &rest[i + j + 1..];
        if let Some(name) = tag.strip_prefix('/') {
            if stack.pop().as_deref() != Some(name.trim()) {
                return false;
            }
        } else if !tag.ends_with('/') && !tag.starts_with('?') && !tag.starts_with('!') {
            stack.push(tag.split_whitespace().next().unwrap_or("").to_string());
        }
    }
    stack.is_empty()
}

#[test]
fn outputs_are_well_formed() {
    let dir = scratch("outputs");
    let (r, e) = synthetic_sim(&dir, Some(3), None);
    let report = eval::evaluate(&r, &e, &EvalOptions::default()).unwrap();
    let out = dir.join("report");
    let files = report.write_outputs(&out).unwrap();
    assert_eq!(files.len(), 3);
    let wrench = std::fs::read_to_string(out.join("wrench.svg")).unwrap();
    assert!(wrench.starts_with("<svg"));
    assert!(wrench.trim_end().ends_with("</svg>"));
    assert!(wrench.matches("<polyline").count() >= 8, "4 panels × truth and estimate");
    for label in ["fx [N]", "fy [N]", "fz [N]", "|F| [N]", "t [s]", "estimate", "truth"] {
        assert!(wrench.contains(label), "missing {label}");
    }
    assert!(tags_balance(&wrench));
    let scatter = std::fs::read_to_string(out.join("scatter.svg")).unwrap();
    assert!(scatter.starts_with("<svg") && scatter.contains("<circle") && scatter.contains("class=\"fit\""));
    assert!(tags_balance(&scatter));
    let json: serde_json::Value = serde_json::from_str(&std::fs::read_to_string(out.join("report.json")).unwrap()).unwrap();
    assert_eq!(json["reference"], "sim_truth");
    assert_eq!(json["rows"]["matched"], 1999);
    let fx = json["tables"][0]["channels"].as_array().unwrap().iter().find(|c| c["channel"] == "fx").unwrap();
    assert!(fx["rmse"].as_f64().unwrap() > 0.0);
    assert!(fx["slope"].as_f64().is_some());
    // Undefined numbers are null, not NaN (which is not JSON).
    let fy = json["tables"][0]["channels"].as_array().unwrap().iter().find(|c| c["channel"] == "fy").unwrap();
    assert!(fy["r"].is_null());
    // The text report: aligned tables with a header row.
    let text = report.to_string();
    assert!(text.contains("RMSE") && text.contains("collision detection") && text.contains("response [ms]"), "{text}");
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn nice_ticks_are_round() {
    assert_eq!(eval::plot::nice_ticks(0.0, 10.0, 5), vec![0.0, 2.0, 4.0, 6.0, 8.0, 10.0]);
    assert!(eval::plot::nice_ticks(1.0, 1.0, 5).is_empty());
    assert!(eval::plot::nice_ticks(f64::NAN, 1.0, 5).is_empty());
}
