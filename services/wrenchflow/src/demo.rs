//! `wrenchflow demo`: the whole graph on the simulator, over Zenoh on loopback (peer
//! mode, no router), through four phases — free motion, a collision that must stop the
//! arm, an operator reset, 30 s of force-controlled contact at 40 N along the grinding
//! path — then a summary against the simulator's truth. Exits non-zero when any result is
//! outside its stated bound.

use std::collections::HashMap;
use std::time::{Duration, Instant};

use prost::Message;
use wrenchflow_core::keys::Keys;
use wrenchflow_core::msg::{SafetyMode, SafetyState, Truth, Wrench};
use wrenchflow_core::time::now_ns;

use crate::graph::{Graph, Health, Running, StageSpec};

/// The demo's graph: `graphs/demo.toml`, the file `wrenchflow up --graph` runs too.
pub const DEMO_GRAPH: &str = include_str!("../../../graphs/demo.toml");

/// The bounds the demo's results must meet, and why.
pub struct Bounds {
    /// Wrench RMSE per force axis against truth over free motion + contact, N. The sim
    /// bars of the estimator on contact recordings are 2 N for |F|.
    pub force_rmse_n: f64,
    /// Per moment axis, N·m.
    pub moment_rmse_nm: f64,
    /// Collision onset → latched stop, s: 10 ms persistence + the observer's rise.
    pub detection_delay_s: f64,
    /// Force-tracking error of the true normal force against the 40 N set-point, N.
    pub force_mae_n: f64,
    pub force_rmse_track_n: f64,
    /// End-to-end latency, drive bridge → active wrench at a subscriber, p99, s.
    pub latency_p99_s: f64,
}

impl Default for Bounds {
    fn default() -> Self {
        Bounds {
            force_rmse_n: 2.0,
            moment_rmse_nm: 0.5,
            detection_delay_s: 0.050,
            force_mae_n: 3.0,
            force_rmse_track_n: 4.0,
            latency_p99_s: 0.020,
        }
    }
}

pub struct DemoOptions {
    pub base_port: u16,
    pub keep_running: bool,
    /// Seconds of force-controlled contact to score.
    pub contact_s: f64,
    pub setpoint_n: f64,
    /// The certificates of a secure graph (`--secure DIR`).
    pub secure: Option<std::path::PathBuf>,
}

/// A subscriber with a FIFO, drained between the phases.
type Sub = wrenchflow_bus::Subscription;

#[derive(Default)]
struct Collected {
    wrench: Vec<(u64, f64, [f64; 6])>,
    truth: HashMap<u64, (f64, [f64; 6], bool)>,
    latency_s: Vec<f64>,
    states: Vec<SafetyState>,
}

fn drain(c: &mut Collected, w: &Sub, t: &Sub, s: &Sub) {
    while let Ok(Some(x)) = w.try_recv() {
        if let Ok(m) = Wrench::decode(&*x.payload().to_bytes()) {
            if let (Some(h), true) = (m.header.as_ref(), m.wrench.len() == 6) {
                let mut f = [0.0; 6];
                f.copy_from_slice(&m.wrench);
                c.wrench.push((h.seq, h.source_time, f));
            }
        }
    }
    while let Ok(Some(x)) = t.try_recv() {
        if let Ok(m) = Truth::decode(&*x.payload().to_bytes()) {
            if let (Some(h), true) = (m.header.as_ref(), m.wrench.len() == 6) {
                let mut f = [0.0; 6];
                f.copy_from_slice(&m.wrench);
                c.truth.insert(h.seq, (h.source_time, f, m.contact));
            }
        }
    }
    while let Ok(Some(x)) = s.try_recv() {
        if let Ok(m) = SafetyState::decode(&*x.payload().to_bytes()) {
            c.states.push(m);
        }
    }
}

fn percentile(v: &[f64], q: f64) -> f64 {
    if v.is_empty() {
        return f64::NAN;
    }
    let mut s = v.to_vec();
    s.sort_by(|a, b| a.total_cmp(b));
    s[((s.len() - 1) as f64 * q).round() as usize]
}

/// Waits, collecting, for `d` or until `until` holds.
async fn pump(
    c: &mut Collected,
    subs: (&Sub, &Sub, &Sub),
    graph: &mut Running,
    d: Duration,
    until: impl Fn(&Collected) -> bool,
) -> anyhow::Result<bool> {
    let end = Instant::now() + d;
    while Instant::now() < end {
        tokio::time::sleep(Duration::from_millis(20)).await;
        drain(c, subs.0, subs.1, subs.2);
        if let Health::Crashed { stage, detail } = graph.poll() {
            anyhow::bail!("stage {stage} exited: {detail}");
        }
        if until(c) {
            return Ok(true);
        }
    }
    Ok(false)
}

pub async fn demo(opts: &DemoOptions) -> anyhow::Result<bool> {
    let bounds = Bounds::default();
    let mut spec = Graph::parse(DEMO_GRAPH)?;
    spec.base_port = opts.base_port;
    spec.secure = opts.secure.clone();
    let Some(mut fc) = spec.force_controller.clone() else { anyhow::bail!("graphs/demo.toml: no [force_controller]") };
    fc.setpoint = vec![opts.setpoint_n];
    let wire = spec.wire_name()?;
    let session = wrenchflow_bus::open_session(&spec.hub_args()).await?;
    let keys = Keys::new(&wire);
    let ws = wrenchflow_bus::subscribe(&session, keys.wrench()).await?;
    let ts = wrenchflow_bus::subscribe(&session, keys.truth()).await?;
    let ss = wrenchflow_bus::subscribe(&session, keys.safety_state()).await?;
    let _token = session.liveliness().declare_token(keys.alive("demo", "main")).await.map_err(|e| anyhow::anyhow!("{e}"))?;
    let how = if spec.secure.is_some() { "mutual TLS, stages clients of the hub" } else { "peer mode" };
    outln!("demo: starting the graph on loopback ({how}, ports {}..), simulator scenario `demo`", opts.base_port);
    // The force controller joins in phase 4, after the collision and the reset.
    let mut graph = Running::start(&spec, &session, &[keys.alive("demo", "*")], false, &[StageSpec::ForceController(fc.clone()).binary()])?;
    let subs = (&ws, &ts, &ss);
    // End-to-end latency is stamped the moment a sample arrives, by a callback of its
    // own, so the demo's polling of the other streams does not inflate it.
    let latency = std::sync::Arc::new(std::sync::Mutex::new(Vec::<f64>::with_capacity(1 << 16)));
    let lat = latency.clone();
    let _latency_sub = session
        .declare_subscriber(keys.wrench())
        .callback(move |x| {
            let now = now_ns();
            if let Ok(m) = Wrench::decode(&*x.payload().to_bytes()) {
                if let Some(h) = m.header.as_ref() {
                    if let Ok(mut v) = lat.lock() {
                        v.push(now.saturating_sub(h.stamp_ns) as f64 * 1e-9);
                    }
                }
            }
        })
        .await
        .map_err(|e| anyhow::anyhow!("{e}"))?;
    let mut c = Collected::default();

    // Phase 1: free motion until just before the pulse (scenario t = 6 s).
    let started = pump(&mut c, subs, &mut graph, Duration::from_secs(60), |c| c.wrench.len() > 10).await?;
    if !started {
        anyhow::bail!("no wrench sample within 60 s: the graph did not come up");
    }
    outln!("phase 1: free motion");
    pump(&mut c, subs, &mut graph, Duration::from_secs(30), |c| c.wrench.last().is_some_and(|w| w.1 >= 5.9)).await?;
    let free_stops = c.states.iter().filter(|s| s.mode == SafetyMode::ProtectiveStop as i32).map(|s| s.stop_id).max().unwrap_or(0) as usize;

    // Phase 2: the collision must latch a stop.
    outln!("phase 2: collision pulse at t = 6.0 s");
    let stopped =
        pump(&mut c, subs, &mut graph, Duration::from_secs(5), |c| c.states.iter().any(|s| s.mode == SafetyMode::ProtectiveStop as i32))
            .await?;
    let stop_state = c.states.iter().find(|s| s.mode == SafetyMode::ProtectiveStop as i32).cloned();
    let onset =
        c.truth.values().filter(|(t, _, contact)| *contact && *t >= 5.9 && *t < 6.5).map(|(t, _, _)| *t).fold(f64::INFINITY, f64::min);
    let stop_seq = stop_state.as_ref().and_then(|s| s.last_event.as_ref()).map(|e| e.seq);
    let stop_t = stop_seq.and_then(|seq| c.wrench.iter().find(|w| w.0 == seq).map(|w| w.1));
    let delay = match stop_t {
        Some(t) if onset.is_finite() => t - onset,
        _ => f64::NAN,
    };
    if let Some(e) = stop_state.as_ref().and_then(|s| s.last_event.as_ref()) {
        outln!("  stop latched: {}", e.detail);
    }

    // Phase 3: operator reset once the conditions are clear again.
    outln!("phase 3: reset");
    tokio::time::sleep(Duration::from_millis(500)).await;
    let mut reset_ok = false;
    for _ in 0..40 {
        drain(&mut c, subs.0, subs.1, subs.2);
        match wrenchflow_safety_monitor::reset(&session, &wire, "demo: collision cleared").await {
            Ok(r) => {
                outln!("  {r}");
                reset_ok = true;
                break;
            }
            Err(e) => tracing::info!("reset refused (retrying): {e}"),
        }
        tokio::time::sleep(Duration::from_millis(250)).await;
    }
    let stops_before_contact =
        c.states.iter().filter(|s| s.mode == SafetyMode::ProtectiveStop as i32).map(|s| s.stop_id).max().unwrap_or(0);

    // Phase 4: the force controller (the sixth binary) takes over.
    outln!("phase 4: force control, {} N along the path, {} s", opts.setpoint_n, opts.contact_s);
    graph.start_stage(&StageSpec::ForceController(fc))?;
    let contact_from = c.wrench.last().map(|w| w.1).unwrap_or(0.0);
    // Contact: the true normal force reaches 90 % of the set-point.
    let sp = opts.setpoint_n;
    let touched = pump(&mut c, subs, &mut graph, Duration::from_secs(30), |c| {
        c.truth.values().any(|(t, f, _)| *t > contact_from && f[2] >= 0.9 * sp)
    })
    .await?;
    let t_touch =
        c.truth.values().filter(|(t, f, _)| *t > contact_from && f[2] >= 0.9 * sp).map(|(t, _, _)| *t).fold(f64::INFINITY, f64::min);
    // Settle 2 s, then score `contact_s` seconds.
    let score_from = t_touch + 2.0;
    let score_to = score_from + opts.contact_s;
    if touched {
        pump(&mut c, subs, &mut graph, Duration::from_secs_f64(opts.contact_s + 10.0), |c| {
            c.wrench.last().is_some_and(|w| w.1 >= score_to)
        })
        .await?;
    }
    drain(&mut c, subs.0, subs.1, subs.2);

    // The contact phase at a glance: true and estimated normal force, 2 s buckets.
    let mut buckets: std::collections::BTreeMap<i64, (f64, f64, usize)> = Default::default();
    for (seq, t, w) in &c.wrench {
        if *t < contact_from {
            continue;
        }
        if let Some((_, f, _)) = c.truth.get(seq) {
            let b = buckets.entry((*t / 2.0).floor() as i64).or_default();
            b.0 += f[2];
            b.1 += w[2];
            b.2 += 1;
        }
    }
    outln!("  contact phase, mean normal force per 2 s (truth / estimate, N):");
    for (k, (ft, fe, n)) in &buckets {
        outln!("    t {:>5.0}–{:<5.0} {:>7.2} / {:>7.2}", *k as f64 * 2.0, *k as f64 * 2.0 + 2.0, ft / *n as f64, fe / *n as f64);
    }

    // ---- Summary ----
    let mut sq = [0.0; 6];
    let mut n = 0usize;
    let pulse = (5.95, 6.5);
    for (seq, t, w) in &c.wrench {
        if *t >= pulse.0 && *t <= pulse.1 {
            continue; // the stop phase: scored by the detection delay instead
        }
        if let Some((_, f, _)) = c.truth.get(seq) {
            for k in 0..6 {
                sq[k] += (w[k] - f[k]).powi(2);
            }
            n += 1;
        }
    }
    let rmse: Vec<f64> = sq.iter().map(|s| (s / n.max(1) as f64).sqrt()).collect();
    let track: Vec<f64> = c.truth.values().filter(|(t, _, _)| *t >= score_from && *t <= score_to).map(|(_, f, _)| f[2] - sp).collect();
    let mae = track.iter().map(|e| e.abs()).sum::<f64>() / track.len().max(1) as f64;
    let trmse = (track.iter().map(|e| e * e).sum::<f64>() / track.len().max(1) as f64).sqrt();
    c.latency_s = latency.lock().map(|v| v.clone()).unwrap_or_default();
    let p50 = percentile(&c.latency_s, 0.5);
    let p99 = percentile(&c.latency_s, 0.99);
    // Distinct stops latched after the collision's was reset.
    let stops_after = c
        .states
        .iter()
        .filter(|s| s.mode == SafetyMode::ProtectiveStop as i32 && s.stop_id > stops_before_contact)
        // The source's own end (or a shutdown) holds the arm too, and is no false stop.
        .filter(|s| !s.last_event.as_ref().is_some_and(|e| wrenchflow_core::safety::is_orderly_end(e.cause())))
        .map(|s| s.stop_id)
        .collect::<std::collections::BTreeSet<_>>()
        .len();
    let false_stops = free_stops + stops_after;
    let scored_contact_s = track.len() as f64 / 1000.0;

    let mut rows: Vec<(String, String, String, bool)> = Vec::new();
    let axes = ["fx", "fy", "fz", "mx", "my", "mz"];
    for k in 0..6 {
        let (b, unit) = if k < 3 { (bounds.force_rmse_n, "N") } else { (bounds.moment_rmse_nm, "N·m") };
        rows.push((format!("wrench RMSE {}", axes[k]), format!("{:.3} {unit}", rmse[k]), format!("≤ {b} {unit}"), rmse[k] <= b));
    }
    rows.push(("collision stopped the arm".into(), format!("{}", stopped), "yes".into(), stopped));
    rows.push((
        "detection delay (onset → stop)".into(),
        format!("{:.1} ms", delay * 1e3),
        format!("≤ {:.0} ms", bounds.detection_delay_s * 1e3),
        delay.is_finite() && delay <= bounds.detection_delay_s,
    ));
    rows.push(("reset accepted".into(), format!("{reset_ok}"), "yes".into(), reset_ok));
    rows.push(("false stops".into(), format!("{false_stops}"), "0".into(), false_stops == 0));
    rows.push((
        "contact scored".into(),
        format!("{scored_contact_s:.1} s"),
        format!("≥ {:.0} s", opts.contact_s * 0.95),
        scored_contact_s >= opts.contact_s * 0.95,
    ));
    rows.push((
        "force tracking MAE".into(),
        format!("{mae:.3} N"),
        format!("≤ {} N", bounds.force_mae_n),
        !track.is_empty() && mae <= bounds.force_mae_n,
    ));
    rows.push((
        "force tracking RMSE".into(),
        format!("{trmse:.3} N"),
        format!("≤ {} N", bounds.force_rmse_track_n),
        !track.is_empty() && trmse <= bounds.force_rmse_track_n,
    ));
    rows.push(("end-to-end latency p50".into(), format!("{:.2} ms", p50 * 1e3), "—".into(), true));
    rows.push((
        "end-to-end latency p99".into(),
        format!("{:.2} ms", p99 * 1e3),
        format!("≤ {:.0} ms", bounds.latency_p99_s * 1e3),
        p99 <= bounds.latency_p99_s,
    ));
    outln!();
    outln!("{:<34} {:>14}   {:<12} {}", "result", "measured", "bound", "ok");
    let mut all = true;
    for (name, v, b, ok) in &rows {
        all &= *ok;
        outln!("{:<34} {:>14}   {:<12} {}", name, v, b, if *ok { "ok" } else { "FAIL" });
    }
    outln!("({} wrench samples scored against truth; latency over {} samples)", n, c.latency_s.len());
    outln!("demo {}", if all { "passed" } else { "FAILED" });

    if opts.keep_running {
        outln!("--keep-running: the graph stays up on {} (Ctrl-C stops it)", spec.hub_endpoint());
        let _ = tokio::signal::ctrl_c().await;
    }
    graph.shutdown();
    Ok(all)
}
