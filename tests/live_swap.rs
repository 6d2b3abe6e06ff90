//! Live estimator swap, fail-over and loss through the real graph of processes at 1 kHz
//! (simulated UR5 in free motion, moving all the time), two momentum observers `a` and
//! `b`, the mapper with `--standby a,b`:
//!
//! 1. `wrenchflow swap` (robot discovered from liveliness) swaps a → b; a swap to an
//!    instance that does not run is refused with exit code 2;
//! 2. 20 swaps back and forth through `wrenchflow_bus::swap::request`;
//! 3. three times: SIGKILL the active estimator → fail-over to the other one, then the
//!    killed one is restarted with the same `--id` and rejoins as a shadow;
//! 4. blue/green: a new instance `c` starts as a shadow, is watched until healthy, swapped
//!    in, and both old ones are stopped (SIGTERM);
//! 5. SIGKILL of `c`, the last estimator: no healthy estimator remains → the mapper
//!    reports the loss and the safety monitor stops the arm, naming the estimator.
//!
//! Throughout 1–4 the active stream `wf/ur5/wrench` carries every sequence number exactly
//! once and the safety monitor never stops. Swap time = from sending the request to the
//! first active sample of the new estimator at this subscriber; fail-over time = from the
//! SIGKILL to the first active sample of the standby; both also in samples (how many
//! seqs past the last one this subscriber had seen the new estimator's first one is).
//! Printed as p50/p99 with the mapper's own decision → publication times.

use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use prost::Message;
use wrenchflow::graph::StageSpec;
use wrenchflow::up::estimator_spec;
use wrenchflow_bus::RobotArgs;
use wrenchflow_core::msg::{ActiveEstimator, SafetyState, Status, StopCause, SwitchKind, Wrench};
use wrenchflow_core::time::now_ns;
use wrenchflow_drive_bridge::BridgeArgs;
use wrenchflow_integration::*;

#[derive(Debug, Clone)]
struct Rx {
    t_ns: u64,
    seq: u64,
    id: String,
    active: bool,
}

type Log<T> = Arc<Mutex<Vec<T>>>;

fn collect<T: Send + 'static>(
    sub: zenoh::pubsub::Subscriber<zenoh::handlers::FifoChannelHandler<zenoh::sample::Sample>>,
    f: impl Fn(&[u8], u64) -> Option<T> + Send + 'static,
) -> Log<T> {
    let log: Log<T> = Arc::new(Mutex::new(Vec::new()));
    let l = log.clone();
    tokio::spawn(async move {
        while let Ok(s) = sub.recv_async().await {
            let t = now_ns();
            if let Some(x) = f(&s.payload().to_bytes(), t) {
                l.lock().unwrap().push(x);
            }
        }
    });
    log
}

async fn wait_until(what: &str, timeout: Duration, mut cond: impl FnMut() -> bool) {
    let t0 = Instant::now();
    while !cond() {
        assert!(t0.elapsed() < timeout, "timed out after {timeout:?} waiting for {what}");
        tokio::time::sleep(Duration::from_millis(2)).await;
    }
}

fn pct(v: &[f64], q: f64) -> f64 {
    let mut s = v.to_vec();
    s.sort_by(|a, b| a.total_cmp(b));
    s[((s.len() - 1) as f64 * q).round() as usize]
}

/// The mapper's status, answered on query.
async fn mapper_status(session: &zenoh::Session) -> Option<Status> {
    let replies = session.get("wf/ur5/status/wrench-mapper/main").timeout(Duration::from_secs(1)).await.ok()?;
    let r = replies.recv_async().await.ok()?;
    Status::decode(&*r.result().ok()?.payload().to_bytes()).ok()
}

/// Waits until the mapper reports `id` as a healthy shadow ("id:ok").
async fn wait_healthy(session: &zenoh::Session, id: &str, timeout: Duration) {
    let t0 = Instant::now();
    loop {
        if let Some(s) = mapper_status(session).await {
            if s.detail.contains(&format!(" {id}:ok")) || s.detail.contains(&format!("[{id}:ok")) {
                return;
            }
            assert!(t0.elapsed() < timeout, "{id} not healthy after {timeout:?}: {}", s.detail);
        }
        assert!(t0.elapsed() < timeout, "no mapper status within {timeout:?}");
        tokio::time::sleep(Duration::from_millis(20)).await;
    }
}

struct Graph {
    next_port: u16,
    spec: wrenchflow::graph::Graph,
    procs: Vec<(String, Proc)>,
}

impl Graph {
    fn spawn_estimator(&mut self, id: &str) {
        // The same flags as the graph's own estimators, on a fresh port.
        let mut e = self.spec.estimators[0].clone();
        e.id = Some(id.to_string());
        let k = (self.next_port - self.spec.base_port - 1) as usize;
        self.next_port += 1;
        let a = self.spec.argv(k, &StageSpec::Estimator(e)).unwrap();
        self.procs.push((format!("estimator/{id}"), Proc::spawn("estimator", &a)));
    }
    fn proc(&mut self, name: &str) -> &mut Proc {
        let k = self.procs.iter().rposition(|(n, _)| n == name).unwrap_or_else(|| panic!("no process {name}"));
        &mut self.procs[k].1
    }
    fn kill9(&mut self, name: &str) -> u64 {
        let p = self.proc(name);
        let t = now_ns();
        p.child.kill().unwrap(); // SIGKILL
        let _ = p.child.wait();
        t
    }
}

#[tokio::test(flavor = "multi_thread", worker_threads = 4)]
async fn swap_failover_and_loss_at_1khz_keep_the_active_stream_whole() {
    let _ = bin("wrenchflow");
    let p = ports(40);
    let bridge = BridgeArgs { sim: Some("free_motion".into()), duration: Some(120.0), ..Default::default() };
    let mut spec = wrenchflow::graph::Graph::new(RobotArgs::preset("ur5"), bridge);
    spec.estimators = vec![estimator_spec("momentum:a").unwrap(), estimator_spec("momentum:b").unwrap()];
    spec.wrench_mapper.active = "a".into();
    spec.wrench_mapper.standby = vec!["a".into(), "b".into()];
    spec.base_port = p[0];
    // The test's session is the hub the stages connect to.
    let hub = session(&spec.hub_args()).await;
    let fifo = || zenoh::handlers::FifoChannel::new(1 << 17);
    let wrench = collect(hub.declare_subscriber("wf/ur5/wrench").with(fifo()).await.unwrap(), |b, t| {
        let w = Wrench::decode(b).ok()?;
        Some(Rx { t_ns: t, seq: w.header?.seq, id: w.estimator_id, active: w.active })
    });
    let shadow_b = collect(hub.declare_subscriber("wf/ur5/wrench/*").with(fifo()).await.unwrap(), |b, _| {
        let w = Wrench::decode(b).ok()?;
        Some((w.estimator_id, w.header?.seq))
    });
    let switches = collect(hub.declare_subscriber("wf/ur5/config/active_estimator").with(fifo()).await.unwrap(), |b, t| {
        Some((t, ActiveEstimator::decode(b).ok()?))
    });
    let events =
        collect(hub.declare_subscriber("wf/ur5/safety/events").with(fifo()).await.unwrap(), |b, _| SafetyState::decode(b).ok()?.last_event);
    let _token = hub.liveliness().declare_token("wf/ur5/alive/test/watch").await.unwrap();

    let lines = spec.command_lines(&["wf/ur5/alive/test/watch".to_string()]).unwrap();
    let mut g = Graph { next_port: p[20], spec: spec.clone(), procs: Vec::new() };
    for (name, bin, args) in &lines {
        g.procs.push((name.clone(), Proc::spawn(bin, args)));
    }
    let stops = |events: &Log<wrenchflow_core::msg::SafetyEvent>| -> Vec<wrenchflow_core::msg::SafetyEvent> {
        events
            .lock()
            .unwrap()
            .iter()
            .filter(|e| e.cause != StopCause::Reset as i32 && e.cause != StopCause::ResetRefused as i32)
            .cloned()
            .collect()
    };
    let latest = |w: &Log<Rx>| w.lock().unwrap().last().cloned();

    // The graph runs, both estimators warm up.
    wait_until("the active stream", Duration::from_secs(40), || wrench.lock().unwrap().len() > 50).await;
    wait_healthy(&hub, "b", Duration::from_secs(10)).await;

    // Every stage answers a status query.
    let replies = hub.get("wf/ur5/status/**").timeout(Duration::from_secs(2)).await.unwrap();
    let mut stages = Vec::new();
    while let Ok(r) = replies.recv_async().await {
        if let Ok(s) = r.result() {
            let st = Status::decode(&*s.payload().to_bytes()).unwrap();
            assert!(st.samples_in > 0 || st.stage == "drive-bridge", "{st:?}");
            stages.push(format!("{}/{}", st.stage, st.instance));
        }
    }
    stages.sort();
    for s in ["dynamics/", "estimator/a", "estimator/b", "wrench-mapper/main", "safety-monitor/", "drive-bridge/"] {
        assert!(stages.iter().any(|x| x.starts_with(s)), "no status answer from {s}: {stages:?}");
    }

    // 1. The CLI: robot discovered, swap a -> b; a refused swap exits 2.
    let cli = |to: &str, port: u16| {
        let mut a = ZenohArgsCli::args(port, p[0]);
        a.extend(["--to".to_string(), to.to_string()]);
        std::process::Command::new(bin("wrenchflow")).arg("swap").args(&a).output().unwrap()
    };
    let out = cli("b", p[30]);
    let stdout = String::from_utf8_lossy(&out.stdout).to_string();
    assert!(out.status.success(), "wrenchflow swap --to b: {stdout} {}", String::from_utf8_lossy(&out.stderr));
    assert!(stdout.starts_with("swapped a -> b at seq "), "{stdout}");
    let out = cli("nosuch", p[31]);
    assert_eq!(out.status.code(), Some(2), "refused swap exit code");
    let stderr = String::from_utf8_lossy(&out.stderr).to_string();
    assert!(stderr.contains("refused: nosuch is not running"), "{stderr}");
    // A swap to the instance already active is answered as such. Which one that is is
    // read off the active stream: on a loaded host a deadline fail-over may have moved it
    // back since the swap above (seen once on a fresh CI clone: b → a 100 ms after it).
    let now_active = latest(&wrench).expect("active samples").id;
    let out = cli(&now_active, p[32]);
    assert_eq!(String::from_utf8_lossy(&out.stdout).trim(), "already active");

    // 2. 20 swaps back and forth, 100 ms apart.
    let mut swap_ms = Vec::new();
    let mut swap_samples = Vec::new();
    // The active one is read off the active stream before each swap: a deadline fail-over
    // between the two healthy instances (a debug build on a loaded host drifts 20+ samples
    // now and then) is allowed behaviour and may come between two scripted swaps.
    let mut active: String;
    let mut overtaken = 0;
    let mut i = 0;
    while i < 20 {
        tokio::time::sleep(Duration::from_millis(100)).await;
        active = latest(&wrench).unwrap().id.clone();
        let to = if active == "a" { "b" } else { "a" };
        let before = latest(&wrench).unwrap().seq;
        let t_req = now_ns();
        let reply = wrenchflow_bus::swap::request(&hub, "ur5", to, Duration::from_secs(3))
            .await
            .unwrap_or_else(|e| panic!("swap {i} to {to}: {e}"));
        if reply == "already active" {
            overtaken += 1;
            assert!(overtaken <= 5, "swap {i}: {to} kept becoming active on its own ({overtaken} times)");
            continue;
        }
        let prefix = format!("swapped {active} -> {to} at seq ");
        assert!(reply.starts_with(&prefix), "swap {i}: {reply}");
        let n: u64 = reply[prefix.len()..].parse().unwrap();
        wait_until("the new estimator on the active stream", Duration::from_secs(2), || {
            wrench.lock().unwrap().iter().rev().take(200).any(|r| r.id == to && r.seq >= n)
        })
        .await;
        let first = wrench.lock().unwrap().iter().find(|r| r.id == to && r.seq >= n).cloned().unwrap();
        assert_eq!(first.seq, n, "swap {i}: the first sample of {to} is the boundary");
        swap_ms.push((first.t_ns.saturating_sub(t_req)) as f64 / 1e6);
        swap_samples.push((n as f64) - (before as f64));
        i += 1;
    }
    assert!(stops(&events).is_empty(), "no stop during the swaps: {:?}", stops(&events));

    // 3. Three fail-overs: SIGKILL the active one, restart it as a shadow.
    let mut fo_ms = Vec::new();
    let mut fo_samples = Vec::new();
    for k in 0..3 {
        tokio::time::sleep(Duration::from_millis(150)).await;
        active = latest(&wrench).unwrap().id.clone();
        let standby = if active == "a" { "b" } else { "a" };
        let before = latest(&wrench).unwrap().seq;
        let t_kill = g.kill9(&format!("estimator/{active}"));
        wait_until("the fail-over", Duration::from_secs(2), || {
            wrench.lock().unwrap().iter().rev().take(50).any(|r| r.id == standby && r.t_ns > t_kill)
        })
        .await;
        let first = wrench.lock().unwrap().iter().find(|r| r.id == standby && r.t_ns > t_kill).cloned().unwrap();
        fo_ms.push((first.t_ns - t_kill) as f64 / 1e6);
        fo_samples.push(first.seq as f64 - before as f64);
        // The ActiveEstimator report travels apart from the wrench stream: wait for it too.
        let last_failover =
            || switches.lock().unwrap().iter().rev().find(|(_, s)| s.kind == SwitchKind::Failover as i32).map(|(_, s)| s.clone());
        wait_until("the fail-over report", Duration::from_secs(2), || last_failover().is_some_and(|s| s.previous == active)).await;
        let sw = last_failover().unwrap();
        assert_eq!((sw.previous.as_str(), sw.active.as_str()), (active.as_str(), standby), "fail-over {k}: {sw:?}");
        assert!(
            sw.detail.contains(&format!("liveliness token of {active} vanished")) || sw.detail.contains("missed its deadline"),
            "{}",
            sw.detail
        );
        // The killed one restarts and rejoins as a shadow.
        g.spawn_estimator(&active);
        let restarted = active.clone();
        wait_until("the restarted estimator's shadow stream", Duration::from_secs(20), || {
            shadow_b.lock().unwrap().iter().rev().take(100).any(|(id, s)| *id == restarted && *s > first.seq)
        })
        .await;
        assert_eq!(latest(&wrench).unwrap().id, standby, "a restarted estimator does not take over");
        wait_healthy(&hub, &restarted, Duration::from_secs(10)).await;
    }
    assert!(stops(&events).is_empty(), "no stop during the fail-overs: {:?}", stops(&events));

    // 4. Blue/green: c starts as a shadow, is watched, swapped in; the old ones stop.
    g.spawn_estimator("c");
    wait_healthy(&hub, "c", Duration::from_secs(20)).await;
    active = latest(&wrench).unwrap().id.clone();
    let reply = wrenchflow_bus::swap::request(&hub, "ur5", "c", Duration::from_secs(3)).await.unwrap();
    assert!(reply.starts_with(&format!("swapped {active} -> c at seq")), "{reply}");
    tokio::time::sleep(Duration::from_millis(100)).await;
    for id in ["a", "b"] {
        g.proc(&format!("estimator/{id}")).signal("TERM");
    }
    for id in ["a", "b"] {
        assert!(g.proc(&format!("estimator/{id}")).wait_timeout(Duration::from_secs(5)).is_some(), "{id} stopped");
    }
    tokio::time::sleep(Duration::from_millis(200)).await;
    assert_eq!(latest(&wrench).unwrap().id, "c");
    assert!(stops(&events).is_empty(), "no stop during blue/green: {:?}", stops(&events));

    // The active stream so far: every seq once, in order, each sample marked active.
    let rx = wrench.lock().unwrap().clone();
    assert!(rx.iter().all(|r| r.active));
    for w in rx.windows(2) {
        assert_eq!(w[1].seq, w[0].seq + 1, "active stream: {} -> {} ({} -> {})", w[0].seq, w[1].seq, w[0].id, w[1].id);
    }
    let arrivals: Vec<f64> = rx.windows(2).map(|w| (w[1].t_ns.saturating_sub(w[0].t_ns)) as f64 / 1e6).collect();

    // 5. No healthy estimator left: SIGKILL c → the arm stops, naming the estimator.
    let n_before = rx.len();
    let t_kill = g.kill9("estimator/c");
    wait_until("a protective stop", Duration::from_secs(2), || !stops(&events).is_empty()).await;
    let stop = stops(&events)[0].clone();
    let stop_ms = (now_ns() - t_kill) as f64 / 1e6;
    assert_eq!(stop.cause, StopCause::StageLost as i32, "{stop:?}");
    assert!(stop.detail.contains("estimator"), "the stop names the estimator loss: {}", stop.detail);
    wait_until("the mapper's loss report", Duration::from_secs(2), || {
        switches.lock().unwrap().iter().any(|(_, s)| s.kind == SwitchKind::Lost as i32 && s.previous == "c")
    })
    .await;
    tokio::time::sleep(Duration::from_millis(100)).await;
    let after = wrench.lock().unwrap()[n_before..].iter().filter(|r| r.t_ns > t_kill + 20_000_000).count();
    assert_eq!(after, 0, "no active stream once no estimator is left");

    // Raw values, one line each, for pooling over repeated runs.
    let raw = |v: &[f64]| v.iter().map(|x| format!("{x:.3}")).collect::<Vec<_>>().join(" ");
    println!("raw swap_ms: {}", raw(&swap_ms));
    println!("raw failover_ms: {}", raw(&fo_ms));
    println!("raw inter_arrival_ms: {}", raw(&arrivals));
    let status = mapper_status(&hub).await.expect("mapper status");
    println!("mapper status: {}", status.detail);
    println!(
        "live swap at 1 kHz: {} swaps, request -> first active sample of the new estimator: p50 {:.2} ms, p99 {:.2} ms, max {:.2} ms; in samples past the last seen: p50 {:.0}, p99 {:.0}",
        swap_ms.len(),
        pct(&swap_ms, 0.5),
        pct(&swap_ms, 0.99),
        pct(&swap_ms, 1.0),
        pct(&swap_samples, 0.5),
        pct(&swap_samples, 0.99)
    );
    println!(
        "fail-over: {} SIGKILLs, kill -> first active sample of the standby: p50 {:.2} ms, p99 {:.2} ms (each: {:?}); in samples past the last seen: {:?}",
        fo_ms.len(),
        pct(&fo_ms, 0.5),
        pct(&fo_ms, 0.99),
        fo_ms.iter().map(|x| format!("{x:.2}")).collect::<Vec<_>>(),
        fo_samples
    );
    println!(
        "active stream: {} samples, seq {}..{} contiguous; inter-arrival p50 {:.2} ms, p99 {:.2} ms, max {:.2} ms; loss -> stop seen here after {:.1} ms: {}",
        rx.len(),
        rx[0].seq,
        rx[rx.len() - 1].seq,
        pct(&arrivals, 0.5),
        pct(&arrivals, 0.99),
        pct(&arrivals, 1.0),
        stop_ms,
        stop.detail
    );
}

/// Zenoh flags of a CLI call: its own port, connected to the hub.
struct ZenohArgsCli;
impl ZenohArgsCli {
    fn args(own: u16, hub: u16) -> Vec<String> {
        node_args(own, Some(hub)).to_cli().unwrap()
    }
}
