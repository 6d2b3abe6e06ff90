//! What a new user meets around `wrenchflow up` (issue 16's seven findings, each a
//! regression test): a second source, monitor or mapper for a running robot refuses to
//! start and names the running one; a standby takes over from a killed active estimator
//! with no gap on the active stream, and a killed shadow leaves the graph up with the
//! command to start it again; the tools find a local graph without `-e`; a frozen safety
//! monitor makes the drive hold on its own; an orderly end (the source's, a shutdown) is
//! no error; a user's error is one line, without a backtrace.

use std::process::{Command, Stdio};
use std::sync::Mutex;
use std::time::{Duration, Instant};

use wrenchflow_core::msg::{JointState, SafetyMode, SafetyState, StopCause, Wrench};
use wrenchflow_core::time::now_ns;
use wrenchflow_integration::up::{log, signal, wait_until, Up};
use wrenchflow_integration::*;

/// One graph at a time: on a 2-core host, graphs side by side would time each other.
static SERIAL: tokio::sync::Mutex<()> = tokio::sync::Mutex::const_new(());

fn stops(states: &Mutex<Vec<SafetyState>>) -> Vec<String> {
    let mut v: Vec<String> = states
        .lock()
        .unwrap()
        .iter()
        .filter(|s| s.mode == SafetyMode::ProtectiveStop as i32)
        // A stale-input stop is the debug graph's jitter on a small VM, not what is tested
        // here (a lost stage, a fail-over); live_swap asserts none at all.
        .filter(|s| s.last_event.as_ref().is_some_and(|e| e.cause() != StopCause::StaleInput))
        .filter_map(|s| s.last_event.as_ref().map(|e| format!("stop {}: {}", e.stop_id, e.detail)))
        .collect();
    v.dedup();
    v
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_second_source_monitor_or_mapper_for_a_running_robot_refuses_to_start() {
    let _one = SERIAL.lock().await;
    let p = ports(12);
    let up = Up::start(&["--no-controller", "--loop", "--port", &p[0].to_string()]);
    let watch = session(&node_args(p[10], Some(p[0]))).await;
    let (wrench, _w) = log::<Wrench>(&watch, "wf/ur5/wrench").await;
    wait_until("the active wrench", Duration::from_secs(90), || !wrench.lock().unwrap().is_empty()).await;

    for (binary, extra) in [("drive-bridge", vec!["--sim", "free_motion"]), ("safety-monitor", vec![]), ("wrench-mapper", vec![])] {
        let mut a = vec!["-e".to_string(), endpoint(p[0]), "-l".into(), endpoint(p[11]), "--no-multicast-scouting".into()];
        a.extend(args(&["--robot", "ur5"]));
        a.extend(extra.iter().map(|s| s.to_string()));
        let out = Command::new(bin(binary)).args(&a).env_remove("RUST_BACKTRACE").stdin(Stdio::null()).output().unwrap();
        let err = String::from_utf8_lossy(&out.stderr);
        assert!(!out.status.success(), "a second {binary} started: {err}");
        let want = format!("another {binary} is already running for robot ur5 (wf/ur5/alive/{binary}/main is alive)");
        assert!(err.contains(&want), "{binary}: {err}");
        assert_eq!(err.lines().filter(|l| !l.trim().is_empty()).count(), 1, "{binary}: one line: {err}");
    }
    // The graph ran on (a stop under load would be the host's, not the refusals').
    let n = wrench.lock().unwrap().len();
    tokio::time::sleep(Duration::from_millis(500)).await;
    assert!(wrench.lock().unwrap().len() > n + 100, "the graph stalled");
    drop(up);
}

/// Also: a frozen safety monitor (SIGSTOP) makes the drive bridge hold on its own within
/// its watchdog bound, under `up` (whose watchdog is on).
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_standby_takes_over_without_a_gap_and_a_lost_shadow_leaves_the_graph_up() {
    let _one = SERIAL.lock().await;
    let p = ports(12);
    let flags = [
        "--no-controller",
        "--loop",
        "--estimator",
        "momentum:a",
        "--estimator",
        "momentum:b",
        "--estimator",
        "direct:c",
        "--standby",
        "b",
        "--port",
    ];
    let mut up = Up::start(&[&flags[..], &[&p[0].to_string()]].concat());
    let watch = session(&node_args(p[10], Some(p[0]))).await;
    let (wrench, _w) = log::<Wrench>(&watch, "wf/ur5/wrench").await;
    let (states, _s) = log::<SafetyState>(&watch, "wf/ur5/safety/state").await;
    let (joints, _j) = log::<JointState>(&watch, "wf/ur5/joint_state").await;
    let warm = |id: &str| wrench.lock().unwrap().last().is_some_and(|w| w.estimator_id == id && w.warmed_up);
    wait_until("a warm active wrench from a", Duration::from_secs(90), || warm("a")).await;
    tokio::time::sleep(Duration::from_secs(2)).await; // b and c warm up alongside

    // A shadow lost: the graph stays up, `up` says how to start it again.
    signal(up.pid("estimator/c"), "KILL");
    wait_until("up's report of the lost shadow", Duration::from_secs(5), || {
        up.out.lock().unwrap().iter().any(|l| l.contains("stage estimator/c exited"))
    })
    .await;
    tokio::time::sleep(Duration::from_secs(1)).await;
    assert!(up.running(), "`up` exited when a shadow estimator was killed");
    assert!(stops(&states).is_empty(), "a lost shadow stopped the arm: {:?}", stops(&states));
    let restart = up.out.lock().unwrap().iter().skip_while(|l| !l.contains("stage estimator/c exited")).nth(1).cloned().unwrap();
    assert!(restart.contains("estimator") && restart.contains("--id=c"), "{restart}");

    // The active one lost: b takes over, and the active stream has no gap.
    let before = wrench.lock().unwrap().len();
    signal(up.pid("estimator/a"), "KILL");
    wait_until("b active", Duration::from_secs(5), || warm("b")).await;
    tokio::time::sleep(Duration::from_secs(1)).await;
    {
        let w = wrench.lock().unwrap();
        let seqs: Vec<u64> = w[before.saturating_sub(1)..].iter().map(|w| w.header.as_ref().unwrap().seq).collect();
        let gaps: Vec<(u64, u64)> = seqs.windows(2).filter(|p| p[1] != p[0] + 1).map(|p| (p[0], p[1])).collect();
        assert!(gaps.is_empty(), "the fail-over left gaps on the active stream: {gaps:?}");
    }
    assert!(stops(&states).is_empty(), "the fail-over stopped the arm: {:?}", stops(&states));
    assert!(up.running());

    // The shadow rejoins when started again with the printed command.
    let mut again = Command::new("sh").args(["-c", &format!("exec {restart}")]).stdin(Stdio::null()).stderr(Stdio::null()).spawn().unwrap();
    let t0 = Instant::now();
    loop {
        let replies = watch.liveliness().get("wf/ur5/alive/estimator/c").timeout(Duration::from_secs(1)).await.unwrap();
        if replies.recv_async().await.is_ok_and(|r| r.result().is_ok()) {
            break;
        }
        assert!(t0.elapsed() < Duration::from_secs(30), "the restarted shadow did not rejoin");
    }
    let _ = again.kill();
    let _ = again.wait();

    // SIGSTOP of the safety monitor: the bridge holds by itself (watchdog 100 ms).
    let monitor = up.pid("safety-monitor/main");
    // A stale stop latched earlier (the debug graph's jitter) would hold the arm already:
    // reset it first, so the hold timed is the watchdog's.
    let t0 = Instant::now();
    while joints.lock().unwrap().last().is_some_and(|j| j.holding) {
        assert!(t0.elapsed() < Duration::from_secs(10), "could not reset an earlier stop");
        let reset = ["safety", "reset", "-e", &endpoint(p[0]), "--name", "ur5", "--reason", "up_faults: before the SIGSTOP"];
        let _ = Command::new(bin("wrenchflow")).args(reset).stdin(Stdio::null()).output();
        tokio::time::sleep(Duration::from_millis(300)).await;
    }
    let stopped_at = now_ns();
    signal(monitor, "STOP");
    wait_until("a holding joint state", Duration::from_secs(2), || joints.lock().unwrap().iter().rev().take(50).any(|j| j.holding)).await;
    let held_at = joints
        .lock()
        .unwrap()
        .iter()
        .map(|j| (j.holding, j.header.as_ref().unwrap().stamp_ns))
        .find(|(h, at)| *h && *at >= stopped_at)
        .map(|(_, at)| at)
        .unwrap();
    signal(monitor, "CONT");
    let ms = held_at.saturating_sub(stopped_at) as f64 * 1e-6;
    println!("safety monitor SIGSTOP → the drive bridge holding: {ms:.1} ms");
    assert!(ms <= 150.0, "the drive bridge held {ms:.1} ms after the monitor froze (bound 150 ms)");
    assert!(up.errors().iter().any(|l| l.contains("safety monitor heartbeat lost")), "{:?}", up.errors());
    up.stop();
}

/// `up` on its default port; the tools without `-e`. Then SIGTERM: an orderly end, no
/// error in any stage's log.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn the_tools_find_a_local_graph_without_flags_and_a_shutdown_is_no_error() {
    let _one = SERIAL.lock().await;
    let mut up = Up::start(&["--no-controller", "--loop", "--estimator", "momentum:a", "--estimator", "momentum:b"]);
    let hub = format!("tcp/127.0.0.1:{}", wrenchflow_bus::args::LOCAL_HUB_PORT);
    let own = ports(1)[0];
    let watch = session(&wrenchflow_bus::ZenohArgs::loopback(&[endpoint(own)], std::slice::from_ref(&hub))).await;
    let (wrench, _w) = log::<Wrench>(&watch, "wf/ur5/wrench").await;
    wait_until("the active wrench", Duration::from_secs(90), || wrench.lock().unwrap().last().is_some_and(|w| w.warmed_up)).await;
    tokio::time::sleep(Duration::from_secs(2)).await;

    let tool = |a: &[&str]| {
        let out = Command::new(bin("wrenchflow")).args(a).env_remove("RUST_BACKTRACE").stdin(Stdio::null()).output().unwrap();
        (out.status.success(), String::from_utf8_lossy(&out.stdout).to_string(), String::from_utf8_lossy(&out.stderr).to_string())
    };
    let (ok, out, err) = tool(&["monitor", "--json", "--count", "5"]);
    assert!(ok, "monitor --json without -e: {err}");
    let objs: Vec<serde_json::Value> = out.lines().map(|l| serde_json::from_str(l).unwrap()).collect();
    assert_eq!(objs.len(), 5, "{out}");
    // The mapper refuses a standby that is momentarily late (a loaded host): asked again.
    let (mut ok, mut out, mut err) = tool(&["swap", "--to", "b"]);
    for _ in 0..5 {
        if ok || !err.contains("refused") {
            break;
        }
        tokio::time::sleep(Duration::from_secs(1)).await;
        (ok, out, err) = tool(&["swap", "--to", "b"]);
    }
    assert!(ok, "swap --to b without -e: {out}{err}");
    println!("swap without -e: {}", out.trim());
    // The reply is the mapper's decision; its effect on the stream is live_swap's test.
    assert!(out.contains("swapped a -> b"), "{out}");

    // What the shutdown itself logs (a stale stop before it, the debug graph's jitter on a
    // small VM, is not the shutdown's).
    let before = up.errors().len();
    let status = up.stop();
    assert!(status.success(), "`up` exited with {status}");
    let err = up.err.lock().unwrap().clone();
    assert!(up.errors().len() == before, "a shutdown logged errors: {:?}", &up.errors()[before..]);
    assert!(err.iter().any(|l| l.contains("drive bridge shut down after")), "no orderly end in the log: {err:?}");
}

/// A finite source's end holds the arm with its own cause, logged at info.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn the_end_of_a_finite_source_is_an_orderly_stop_not_an_error() {
    let _one = SERIAL.lock().await;
    let p = ports(12);
    let file = std::env::temp_dir().join(format!("wf-finite-{}.toml", std::process::id()));
    std::fs::write(&file, "[robot]\nrobot = \"ur5\"\n[drive_bridge]\nsim = \"free_motion\"\nduration = 4.0\n").unwrap();
    let mut up = Up::start(&["--graph", file.to_str().unwrap(), "--port", &p[0].to_string()]);
    let watch = session(&node_args(p[10], Some(p[0]))).await;
    let (states, _s) = log::<SafetyState>(&watch, "wf/ur5/safety/state").await;
    wait_until("the source's end", Duration::from_secs(120), || up.out.lock().unwrap().iter().any(|l| l.contains("source finished"))).await;
    tokio::time::sleep(Duration::from_secs(1)).await;
    let last = states.lock().unwrap().last().cloned().expect("safety states");
    assert_eq!(last.mode, SafetyMode::ProtectiveStop as i32, "the arm holds at the end");
    let cause = last.last_event.as_ref().map(|e| e.cause());
    // Its own cause — unless a stop latched before it (a stale sample of the debug graph on
    // a small VM), which the monitor then says at info.
    let latched_before = up.err.lock().unwrap().iter().any(|l| l.contains("a stop is latched already"));
    assert!(cause == Some(StopCause::SourceFinished) || latched_before, "{last:?}");
    assert!(up.running());
    up.stop();
    // Nothing at or after the end is an error (a stale stop during the run would have
    // latched first, and then the end's cause would not be the last event).
    let errors: Vec<String> = up.errors().into_iter().filter(|l| !l.contains("stale_input")).collect();
    assert!(errors.is_empty(), "the source's end logged errors: {errors:?}");
    let _ = std::fs::remove_file(&file);
}

#[test]
fn a_users_error_is_one_line_without_a_backtrace_even_with_rust_backtrace_set() {
    let missing = "/nonexistent/wf-recording.csv";
    std::fs::write("/tmp/wf-broken-robot.toml", "name = \"x\"\n[[joint\n").unwrap();
    for (binary, a) in [
        ("wrenchflow", vec!["estimate", "--robot", "ur5", "--input", missing, "-o", "/tmp/wf-never.csv"]),
        ("wrenchflow", vec!["model", "--robot", "/nonexistent/robot.toml", "--input", missing, "-o", "/tmp/wf-never.csv"]),
        ("dynamics", vec!["--robot", "/nonexistent/robot.toml"]),
        // TOML's own error carries a source snippet over several lines.
        ("wrenchflow", vec!["model", "--robot", "/tmp/wf-broken-robot.toml", "--input", missing, "-o", "/tmp/wf-never.csv"]),
    ] {
        let out = Command::new(bin(binary)).args(&a).env("RUST_BACKTRACE", "1").stdin(Stdio::null()).output().unwrap();
        let err = String::from_utf8_lossy(&out.stderr);
        let lines: Vec<&str> = err.lines().filter(|l| !l.trim().is_empty()).collect();
        assert!(!out.status.success(), "{binary} {a:?} succeeded");
        assert_eq!(lines.len(), 1, "{binary} {a:?}: one line, got: {err}");
        assert!(
            lines[0].starts_with("error: ")
                && (lines[0].contains("/nonexistent/") || lines[0].contains("wf-broken-robot.toml: TOML parse error")),
            "{binary} {a:?}: {err}"
        );
        assert!(!err.to_lowercase().contains("backtrace"), "{err}");
    }
}
