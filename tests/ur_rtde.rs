//! A Universal Robots arm over RTDE (issue 17), against `wrenchflow ur-replay` of a shared
//! UR5 recording:
//! - the test server speaks real RTDE: SDU's `ur_rtde` client (PyPI `ur_rtde` 1.6.x, its
//!   C++ client's Python bindings — third-party code written against real controllers)
//!   reads `getActualQ()`, `getActualQd()`, `getActualCurrent()`, `getTargetQ()` and
//!   `getTimestamp()` equal to the recording's rows, in order; its `DashboardClient.stop()`
//!   reaches the server. Needs `ur_rtde` (scripts/setup.sh); fails saying so without it.
//! - `drive-bridge --rtde` publishes the same JointStates as `drive-bridge --replay` of the
//!   file, and `wrenchflow run --rtde` writes the same estimate as `wrenchflow estimate`.
//! - a safety stop reaches the controller (input bit and dashboard `stop`) within 5 ms of
//!   the monitor's decision; a lost connection and the controller's own protective stop
//!   are held and reported, the bridge reconnects by itself and moves again only after
//!   the operator's reset; so does a bridge that fell behind the stream (its packages read
//!   late).

use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

use serde_json::Value;
use wrenchflow_core::msg::{JointState, SafetyEvent, SafetyMode, SafetyState, StopCause, StopCommand};
use wrenchflow_integration::up::{log, signal, wait_until, Up};
use wrenchflow_integration::ur::UrReplay;
use wrenchflow_integration::*;
use wrenchflow_offline::drive::csv_table::{family_names, CsvTable};

fn python_with_ur_rtde() -> String {
    wrenchflow_integration::monitoring::python_with("rtde_receive, dashboard_client", "ur_rtde", "ur_rtde==1.6.*")
}

/// A number the reader sent as its Python repr (parsed correctly rounded: bit for bit).
fn exact(v: &Value) -> f64 {
    v.as_str().and_then(|s| s.parse().ok()).unwrap_or_else(|| panic!("not a number string: {v}"))
}

/// The first row at or after `from` whose six values are exactly `v`.
fn row_of(block: &[f64], v: &[f64], from: usize) -> Option<usize> {
    (from..block.len() / 6).find(|r| block[r * 6..r * 6 + 6] == *v)
}

#[test]
fn ur_rtde_reads_the_recording_in_order_and_its_dashboard_stop_arrives() {
    let py = python_with_ur_rtde();
    let file = fixture("ur5_ntnu_no9_wdist_excerpt.csv");
    // ur_rtde's receive interface always connects to port 30004: a loopback address of
    // this process's own (all of 127/8 is loopback on Linux) keeps it apart.
    let pid = std::process::id();
    let host = format!("127.0.{}.{}", 100 + pid % 100, 2 + pid % 200);
    let dash = ports(1)[0].to_string();
    let server = UrReplay::start(&args(&["ur-replay", file.to_str().unwrap(), "--host", &host, "--dashboard-port", &dash]));
    let banner = server.wait_for("RTDE on", Duration::from_secs(1));
    assert!(banner.contains("as a UR controller 3.15"), "a 125 Hz recording is served as a CB3: {banner}");

    let script = workspace_root().join("tests/python/ur_rtde_read.py");
    let out = Command::new(&py)
        .arg(&script)
        .args(["--host", &host, "--dashboard-port", &dash, "--count", "40"])
        .stdin(Stdio::null())
        .output()
        .expect("running ur_rtde_read.py");
    assert!(out.status.success(), "ur_rtde_read.py failed: {}", String::from_utf8_lossy(&out.stderr));
    let rows: Vec<Value> = String::from_utf8(out.stdout)
        .unwrap()
        .lines()
        .map(|l| serde_json::from_str(l).unwrap_or_else(|e| panic!("not JSON: {l}: {e}")))
        .collect();
    assert_eq!(rows.len(), 41, "40 readings and the dashboard's line");

    let table = CsvTable::read(&file).unwrap();
    let t = table.numeric_groups(&[&["t".to_string()]]).unwrap().remove(0);
    let blocks: Vec<(&str, Vec<f64>)> = [("actual_q", "q"), ("actual_qd", "qd"), ("actual_current", "i"), ("target_q", "q_target")]
        .iter()
        .map(|(var, prefix)| (*var, table.numeric_groups(&[&family_names(prefix, 6)]).unwrap().remove(0)))
        .collect();
    // Every value the client read is a row of the file, bit for bit, and the rows come in
    // order (each getter on its own: the client's receive thread may update between two).
    let mut first_q = None;
    let mut last_q = 0;
    for (var, block) in &blocks {
        let mut at = 0;
        for (k, r) in rows[..40].iter().enumerate() {
            let v: Vec<f64> = r[var].as_array().unwrap().iter().map(exact).collect();
            let Some(row) = row_of(block, &v, at) else {
                panic!("reading {k}: {var} = {v:?} is no row of the recording at or after row {at}")
            };
            at = row;
            if *var == "actual_q" {
                first_q.get_or_insert(row);
                last_q = row;
            }
        }
    }
    let (first, last) = (first_q.unwrap(), last_q);
    assert!(last >= first + 60, "the stream advances at the recording's rate: rows {first} → {last} in ~1 s of readings");
    let mut at = 0;
    for r in &rows[..40] {
        let ts = exact(&r["timestamp"]);
        at = (at..t.len()).find(|&k| t[k] == ts).unwrap_or_else(|| panic!("timestamp {ts} is no row's t"));
    }

    assert_eq!(rows[40]["dashboard"], "stop sent");
    server.wait_for("ur-replay: dashboard \"stop\"", Duration::from_secs(5));
}

/// One graph (or bridge) at a time: on a 2-core host they would time each other.
static SERIAL: tokio::sync::Mutex<()> = tokio::sync::Mutex::const_new(());

const RECORDING: &str = "ur5_ntnu_no9_wdist_excerpt.csv";

/// The NTNU UR5's identified parameters: its drive gains and its 3 ms torque lag, so the
/// live path's delay line is exercised too.
fn params() -> String {
    workspace_root().join("services/core/robots/ur5_ntnu_params.toml").display().to_string()
}

/// The recording's rows and its length on its own clock (last row + one period).
fn rows_and_span(file: &Path) -> (usize, f64) {
    let table = CsvTable::read(file).unwrap();
    let t = table.numeric_groups(&[&["t".to_string()]]).unwrap().remove(0);
    let n = t.len();
    (n, (t[n - 1] - t[0]) * n as f64 / (n - 1) as f64)
}

fn server(file: &Path, rtde: u16, dash: u16, extra: &[&str]) -> UrReplay {
    let mut a = args(&["ur-replay", file.to_str().unwrap(), "--port", &rtde.to_string(), "--dashboard-port", &dash.to_string()]);
    a.extend(args(extra));
    UrReplay::start(&a)
}

/// A JointState without what the bridge stamps (wall-clock stamp, trace, run epoch).
fn values(js: &JointState) -> JointState {
    let mut v = js.clone();
    if let Some(h) = v.header.as_mut() {
        h.stamp_ns = 0;
        h.trace.clear();
        h.epoch = 0;
    }
    v
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn the_bridge_over_rtde_publishes_the_joint_states_of_the_replay_of_the_file() {
    let _one = SERIAL.lock().await;
    let file = fixture(RECORDING);
    let (rows, _) = rows_and_span(&file);
    let p = ports(5);
    let _server = server(&file, p[0], p[1], &[]);
    let s = session(&node_args(p[2], None)).await;
    let (js, _sub) = log::<JointState>(&s, "wf/ur5/joint_state").await;
    let _token = s.liveliness().declare_token("wf/ur5/alive/collector/test").await.unwrap();
    let bridge = |own: u16, source: &[String]| {
        let mut a = args(&["--robot", "ur5", "--params", &params(), "--no-safety-watchdog", "--wait-for", "wf/ur5/alive/collector/*"]);
        a.extend_from_slice(source);
        a.extend(node_args(own, Some(p[2])).to_cli().unwrap());
        Proc::spawn("drive-bridge", &a)
    };

    let rtde = bridge(p[3], &[format!("--rtde=127.0.0.1:{}", p[0]), format!("--rtde-dashboard=127.0.0.1:{}", p[1])]);
    wait_until("the recording over RTDE", Duration::from_secs(60), || js.lock().unwrap().len() >= rows).await;
    drop(rtde);
    tokio::time::sleep(Duration::from_millis(300)).await;
    let over_rtde: Vec<JointState> = std::mem::take(&mut *js.lock().unwrap());
    // The server closes the stream after the last row; the bridge reconnects and the
    // second pass is a new run (epoch): only the first is compared.
    let epoch = over_rtde[0].header.as_ref().unwrap().epoch;
    let first_run: Vec<&JointState> = over_rtde.iter().take_while(|j| j.header.as_ref().unwrap().epoch == epoch).collect();
    assert_eq!(first_run.len(), rows, "one pass of the recording over RTDE");

    let mut replay = bridge(p[4], &[format!("--replay={}", file.display()), "--fast".into()]);
    assert!(replay.wait_timeout(Duration::from_secs(60)).is_some_and(|s| s.success()), "the replay bridge did not finish");
    tokio::time::sleep(Duration::from_millis(300)).await;
    let replayed = std::mem::take(&mut *js.lock().unwrap());
    assert_eq!(replayed.len(), rows);
    for (k, (a, b)) in first_run.iter().zip(&replayed).enumerate() {
        assert_eq!(values(a), values(b), "sample {k}: over RTDE ≠ replay of the file");
    }
    let first = first_run[0];
    assert_eq!(first.vendor_wrench.len(), 6, "the controller's own TCP force rides along");
    assert!(!first.current.is_empty() && !first.q_cmd.is_empty(), "currents and targets are carried");
    assert!(first_run.iter().all(|j| !j.holding), "nothing held: the controller runs, no monitor");
}

#[test]
fn run_over_rtde_writes_the_estimate_of_the_file() {
    let _one = SERIAL.blocking_lock();
    let file = fixture(RECORDING);
    let (rows, span) = rows_and_span(&file);
    let p = ports(12);
    let _server = server(&file, p[0], p[1], &[]);
    let dir = std::env::temp_dir().join(format!("wf-ur-run-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let (over_rtde, estimate) = (dir.join("run.csv"), dir.join("estimate.csv"));
    let robot = args(&["--robot", "ur5", "--params", &params()]);
    let mut run = args(&["run", "--rtde", &format!("127.0.0.1:{}", p[0]), "--rtde-dashboard", &format!("127.0.0.1:{}", p[1])]);
    run.extend(args(&["--duration", &span.to_string(), "--port", &p[2].to_string(), "-o", over_rtde.to_str().unwrap()]));
    run.extend(robot.clone());
    let mut est = args(&["estimate", "--input", file.to_str().unwrap(), "-o", estimate.to_str().unwrap()]);
    est.extend(robot);
    for a in [&run, &est] {
        let out = Command::new(bin("wrenchflow")).args(a).stdin(Stdio::null()).output().unwrap();
        assert!(out.status.success(), "wrenchflow {a:?}: {}", String::from_utf8_lossy(&out.stderr));
    }
    let (a, b) = (std::fs::read_to_string(&over_rtde).unwrap(), std::fs::read_to_string(&estimate).unwrap());
    assert_eq!(a.lines().count(), rows + 1, "a header and every row of the recording");
    for (k, (x, y)) in a.lines().zip(b.lines()).enumerate() {
        assert_eq!(x, y, "line {k}: `run --rtde` ≠ `estimate`");
    }
    assert_eq!(a.lines().count(), b.lines().count());
    let _ = std::fs::remove_dir_all(&dir);
}

/// A graph over RTDE: the recording's UR5 with momentum at its 125 Hz, the monitor's limits
/// `limits` (TOML lines of its section); its stream starts once the test's subscribers declare
/// `wf/ur5/alive/collector/test`.
fn rtde_graph(dir: &Path, base: u16, rtde: u16, dash: u16, limits: &str) -> PathBuf {
    let graph = format!(
        "base_port = {base}\n[robot]\nrobot = \"ur5\"\nparams = {:?}\n[drive_bridge]\nrtde = \"127.0.0.1:{rtde}\"\nrtde_dashboard = \"127.0.0.1:{dash}\"\nwait_for = [\"wf/ur5/alive/collector/*\"]\n\
         [dynamics]\nrate = 125.0\n[[estimator]]\nestimator = \"momentum\"\nrate = 125.0\n[wrench_mapper]\nactive = \"momentum\"\n\
         [safety_monitor]\n{limits}\ndeadline_ms = 100.0\n",
        params()
    );
    std::fs::create_dir_all(dir).unwrap();
    let path = dir.join("rtde.toml");
    std::fs::write(&path, graph).unwrap();
    path
}

/// Limits above the recording's own push (80 N·m on joint 1 at 8.2 s): only the fault
/// under test stops the graph.
const NO_LIMIT_TRIPS: &str = "force_limit = 1000.0\njoint_torque_limit = [1000.0, 1000.0, 1000.0, 1000.0, 1000.0, 1000.0]";

/// A graph over RTDE against `ur-replay` of the recording (started with `server_args`),
/// the monitor's limits `limits`, and a session of the test's own on its hub.
struct RtdeGraph {
    p: Vec<u16>,
    srv: UrReplay,
    up: Up,
    watch: zenoh::Session,
    dir: PathBuf,
}

impl RtdeGraph {
    async fn start(tag: &str, server_args: &[&str], limits: &str) -> RtdeGraph {
        let p = ports(24);
        let srv = server(&fixture(RECORDING), p[0], p[1], server_args);
        let dir = std::env::temp_dir().join(format!("wf-ur-{tag}-{}", std::process::id()));
        let graph = rtde_graph(&dir, p[2], p[0], p[1], limits);
        let up = Up::start(&["--graph", graph.to_str().unwrap()]);
        let watch = session(&node_args(p[20], Some(p[2]))).await;
        RtdeGraph { p, srv, up, watch, dir }
    }
}

impl Drop for RtdeGraph {
    fn drop(&mut self) {
        let _ = std::fs::remove_dir_all(&self.dir);
    }
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_safety_stop_reaches_the_controller_within_5_ms_and_its_protective_stop_is_held() {
    let _one = SERIAL.lock().await;
    // 1 N: the first estimate over noise stops the arm.
    let g = RtdeGraph::start("stop", &["--loop"], "force_limit = 1.0").await;
    let (srv, up, watch) = (&g.srv, &g.up, &g.watch);
    let (stops, _a) = log::<StopCommand>(watch, "wf/ur5/safety/stop").await;
    let (joints, _b) = log::<JointState>(watch, "wf/ur5/joint_state").await;
    let (faults, _c) = log::<SafetyEvent>(watch, "wf/ur5/drive/fault").await;
    let _token = watch.liveliness().declare_token("wf/ur5/alive/collector/test").await.unwrap();
    wait_until("a stop order", Duration::from_secs(90), || stops.lock().unwrap().iter().any(|c| c.stop)).await;
    let order = stops.lock().unwrap().iter().find(|c| c.stop).cloned().unwrap();
    assert_eq!(order.cause(), StopCause::ForceLimit, "{order:?}");

    let bit = srv.wait_for("input_bit_register_64=Bool(true)", Duration::from_secs(5));
    let dash = srv.wait_for("dashboard \"stop\"", Duration::from_secs(5));
    let after = |line: &str| (UrReplay::t_ns(line).expect("t_ns") as f64 - order.time_ns as f64) * 1e-6;
    let (bit_ms, dash_ms) = (after(&bit), after(&dash));
    eprintln!("monitor's decision → at the controller: stop bit {bit_ms:.2} ms, dashboard stop {dash_ms:.2} ms");
    assert!((0.0..=5.0).contains(&bit_ms), "the stop bit arrived {bit_ms:.2} ms after the decision");
    assert!((0.0..=5.0).contains(&dash_ms), "the dashboard stop arrived {dash_ms:.2} ms after the decision");

    // The controller now reports its protective stop (the script's answer to the bit):
    // the bridge says it holds, and why.
    wait_until("a drive fault naming the protective stop", Duration::from_secs(10), || {
        faults.lock().unwrap().iter().any(|f| f.detail.contains("PROTECTIVE_STOP") && f.cause() == StopCause::DriveFault)
    })
    .await;
    let since = joints.lock().unwrap().len();
    wait_until("joint states after the stop", Duration::from_secs(10), || joints.lock().unwrap().len() > since + 20).await;
    assert!(joints.lock().unwrap()[since..].iter().all(|j| j.holding), "held while the controller is stopped");
    let logged = up.err.lock().unwrap().iter().any(|l| l.contains("ms after the monitor's decision"));
    assert!(logged, "the bridge logs the decision → command time");
}

/// The operator's recovery: unlock the protective stop and play on the controller (its
/// dashboard), then `wrenchflow reset` (retried while the monitor still refuses, e.g. the
/// stream not fresh yet); returns the monitor's reply.
async fn recover(watch: &zenoh::Session, dash: u16) -> String {
    let mut d = wrenchflow_rtde::dashboard::Dashboard::connect(&format!("127.0.0.1:{dash}"), Duration::from_secs(2)).unwrap();
    d.command("unlock protective stop").unwrap();
    d.command("play").unwrap();
    let mut granted = Err(anyhow::anyhow!("not asked"));
    for _ in 0..50 {
        granted = wrenchflow_safety_monitor::reset(watch, "ur5", "test: the controller is back").await;
        if granted.as_ref().is_ok_and(|r| r.starts_with("reset")) {
            break;
        }
        tokio::time::sleep(Duration::from_millis(100)).await;
    }
    granted.expect("reset granted")
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn the_controller_s_own_stop_and_a_lost_connection_are_held_and_reported_until_a_reset() {
    let _one = SERIAL.lock().await;
    // The controller stops the arm by itself 8 s into the stream (a UR's own collision
    // detection), once the graph is up.
    let mut g = RtdeGraph::start("lost", &["--loop", "--protective-stop-at", "8"], NO_LIMIT_TRIPS).await;
    let (p, watch) = (g.p.clone(), g.watch.clone());
    let (joints, _b) = log::<JointState>(&watch, "wf/ur5/joint_state").await;
    let (faults, _c) = log::<SafetyEvent>(&watch, "wf/ur5/drive/fault").await;
    let (states, _d) = log::<SafetyState>(&watch, "wf/ur5/safety/state").await;
    let (stops, _e) = log::<StopCommand>(&watch, "wf/ur5/safety/stop").await;
    let _token = watch.liveliness().declare_token("wf/ur5/alive/collector/test").await.unwrap();
    let count = |j: &std::sync::Mutex<Vec<JointState>>| j.lock().unwrap().len();
    let stopped_for =
        |cause: StopCause| {
            let states = states.clone();
            move || {
                states.lock().unwrap().last().is_some_and(|s| {
                    s.mode == SafetyMode::ProtectiveStop as i32 && s.last_event.as_ref().is_some_and(|e| e.cause() == cause)
                })
            }
        };
    wait_until("joint states over RTDE", Duration::from_secs(90), || count(&joints) > 50).await;
    assert!(joints.lock().unwrap().iter().all(|j| !j.holding), "nothing holds before the controller's stop");
    let early = stops.lock().unwrap().iter().find(|c| c.stop).cloned();
    assert!(early.is_none(), "a stop before the controller's own: {early:?}");

    // 1. The controller's own protective stop: held, reported with its cause, the monitor
    // stops for it; the operator's recovery releases it.
    wait_until("a drive fault naming the controller's protective stop", Duration::from_secs(20), || {
        faults.lock().unwrap().iter().any(|f| f.cause() == StopCause::DriveFault && f.detail.contains("PROTECTIVE_STOP"))
    })
    .await;
    wait_until("the monitor's drive-fault stop", Duration::from_secs(5), stopped_for(StopCause::DriveFault)).await;
    let n = count(&joints);
    wait_until("joint states while stopped", Duration::from_secs(5), || count(&joints) > n + 20).await;
    assert!(joints.lock().unwrap()[n..].iter().all(|j| j.holding), "held while the controller is stopped");
    let reply = recover(&watch, p[1]).await;
    assert!(reply.starts_with("reset"), "{reply}");
    let n = count(&joints);
    wait_until("the arm released", Duration::from_secs(5), || joints.lock().unwrap()[n..].iter().any(|j| !j.holding)).await;
    g.srv.wait_for("input_bit_register_64=Bool(false)", Duration::from_secs(5));

    // 2. The controller goes away: held and reported; the stream stops.
    let n_faults = faults.lock().unwrap().len();
    g.srv.kill();
    let cut = Instant::now();
    wait_until("a drive fault for the lost connection", Duration::from_secs(5), || {
        faults.lock().unwrap()[n_faults..].iter().any(|f| f.cause() == StopCause::DriveFault && f.detail.contains("RTDE"))
    })
    .await;
    eprintln!("lost connection reported after {:.0} ms", cut.elapsed().as_secs_f64() * 1e3);
    wait_until("the monitor's stop", Duration::from_secs(5), || {
        states.lock().unwrap().last().is_some_and(|s| s.mode == SafetyMode::ProtectiveStop as i32)
    })
    .await;

    // 3. It comes back: the bridge reconnects by itself and streams, still holding (its
    // stop bit, sent again on the new connection, stops the "controller" too) until the
    // operator's recovery.
    let n = count(&joints);
    g.srv = server(&fixture(RECORDING), p[0], p[1], &["--loop"]);
    wait_until("joint states after the reconnect", Duration::from_secs(10), || count(&joints) > n + 100).await;
    assert!(joints.lock().unwrap()[n..].iter().all(|j| j.holding), "held after the reconnect, before any reset");
    g.srv.wait_for("input_bit_register_64=Bool(true)", Duration::from_secs(5));
    let reply = recover(&watch, p[1]).await;
    assert!(reply.starts_with("reset"), "{reply}");
    let n = count(&joints);
    wait_until("the arm released", Duration::from_secs(5), || joints.lock().unwrap()[n..].iter().any(|j| !j.holding)).await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_bridge_that_fell_behind_the_stream_holds_for_its_old_packages() {
    let _one = SERIAL.lock().await;
    let g = RtdeGraph::start("late", &["--loop"], NO_LIMIT_TRIPS).await;
    let (up, watch) = (&g.up, &g.watch);
    let (joints, _b) = log::<JointState>(watch, "wf/ur5/joint_state").await;
    let (faults, _c) = log::<SafetyEvent>(watch, "wf/ur5/drive/fault").await;
    let _token = watch.liveliness().declare_token("wf/ur5/alive/collector/test").await.unwrap();
    wait_until("joint states over RTDE", Duration::from_secs(90), || joints.lock().unwrap().len() > 50).await;
    assert!(faults.lock().unwrap().is_empty(), "no fault before the stall: {:?}", faults.lock().unwrap());

    // The bridge is descheduled for 150 ms (a slow host): the controller's packages queue
    // in its socket and arrive at once — no read timeout sees them, their age does.
    let bridge = up.pid("drive-bridge/main");
    signal(bridge, "STOP");
    tokio::time::sleep(Duration::from_millis(150)).await;
    signal(bridge, "CONT");
    wait_until("a drive fault for the old packages", Duration::from_secs(5), || {
        faults.lock().unwrap().iter().any(|f| f.cause() == StopCause::DriveFault && f.detail.contains("ms old"))
    })
    .await;
    let said = faults.lock().unwrap().iter().find(|f| f.detail.contains("ms old")).map(|f| f.detail.clone());
    eprintln!("after the stall: {}", said.unwrap_or_default());
    let n = joints.lock().unwrap().len();
    wait_until("joint states after the stall", Duration::from_secs(5), || joints.lock().unwrap().len() > n + 20).await;
    assert!(joints.lock().unwrap()[n..].iter().all(|j| j.holding), "held after the stall, until a reset");
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn position_commands_reach_the_controller_only_with_allow_motion_and_near_the_arm() {
    use prost::Message;
    let _one = SERIAL.lock().await;
    let file = fixture(RECORDING);
    let p = ports(6);
    let srv = server(&file, p[0], p[1], &["--loop"]);
    let s = session(&node_args(p[2], None)).await;
    let (js, _sub) = log::<JointState>(&s, "wf/ur5/joint_state").await;
    let _token = s.liveliness().declare_token("wf/ur5/alive/collector/test").await.unwrap();
    // Targets a hair off the arm's latest position, and one far away, at 50 Hz for 1 s.
    let command = |s: &zenoh::Session, js: &std::sync::Arc<std::sync::Mutex<Vec<JointState>>>, offset: f64| {
        let q: Vec<f64> = js.lock().unwrap().last().map(|j| j.q.iter().map(|q| q + offset).collect()).unwrap_or_default();
        let c = wrenchflow_core::msg::JointCommand { q, source: "test".into(), ..Default::default() };
        let s = s.clone();
        async move { s.put("wf/ur5/cmd/joint", c.encode_to_vec()).await.unwrap() }
    };
    for (k, allow) in [false, true].into_iter().enumerate() {
        let mut a = args(&["--robot", "ur5", "--params", &params(), "--no-safety-watchdog", "--wait-for", "wf/ur5/alive/collector/*"]);
        a.extend([format!("--rtde=127.0.0.1:{}", p[0]), format!("--rtde-dashboard=127.0.0.1:{}", p[1])]);
        if allow {
            a.push("--allow-motion".into());
        }
        a.extend(node_args(p[3 + k], Some(p[2])).to_cli().unwrap());
        let bridge = Proc::spawn("drive-bridge", &a);
        let n = js.lock().unwrap().len();
        wait_until("joint states over RTDE", Duration::from_secs(30), || js.lock().unwrap().len() > n + 10).await;
        let before = srv.lines().len();
        for _ in 0..50 {
            command(&s, &js, 0.001).await;
            tokio::time::sleep(Duration::from_millis(20)).await;
        }
        command(&s, &js, 0.5).await;
        tokio::time::sleep(Duration::from_millis(300)).await;
        drop(bridge);
        let said: Vec<String> = srv.lines()[before..].iter().filter(|l| l.contains("input_int_register_24")).cloned().collect();
        if allow {
            assert!(said.len() >= 40, "the targets reach the controller's registers with a fresh counter each: {said:?}");
            assert!(said.iter().all(|l| !l.contains("input_bit_register_64=Bool(true)")), "{said:?}");
        } else {
            assert!(said.is_empty(), "without --allow-motion no target reaches the controller: {said:?}");
        }
        // The far target (0.5 rad off) never reaches it: the last one written is near.
        let last_q1 = said.last().and_then(|l| l.split("input_double_register_24=Double(").nth(1)).and_then(|v| v.split(')').next());
        if let (true, Some(v)) = (allow, last_q1) {
            let q1: f64 = v.parse().unwrap();
            let near = js.lock().unwrap().iter().any(|j| (j.q[0] - q1).abs() < 0.01);
            assert!(near, "the last target written ({q1}) is near the arm, not the far one");
        }
    }
}
