//! The drive bridge, as a real process, publishes every sample of a replay and of a
//! 10 s simulator run, in order, with no gap — seen by a subscriber on a real Zenoh
//! session over loopback.

use std::time::Duration;

use prost::Message;
use wrenchflow_core::msg::{JointState, Truth};
use wrenchflow_integration::*;

struct Collected {
    states: Vec<JointState>,
    truths: Vec<Truth>,
}

/// Subscribes (and announces the subscriber with a liveliness token the bridge waits
/// for), runs the bridge with `bridge_args`, and collects until it exits.
async fn collect(robot: &str, bridge_args: Vec<String>, timeout: Duration) -> Collected {
    let p = ports(2);
    let session = session(&node_args(p[0], None)).await;
    let js_sub =
        session.declare_subscriber(format!("wf/{robot}/joint_state")).with(zenoh::handlers::FifoChannel::new(1 << 16)).await.unwrap();
    let truth_sub = session.declare_subscriber(format!("wf/{robot}/truth")).with(zenoh::handlers::FifoChannel::new(1 << 16)).await.unwrap();
    let _token = session.liveliness().declare_token(format!("wf/{robot}/alive/test/collector")).await.unwrap();

    let mut a = node_args(p[1], Some(p[0])).to_cli().unwrap();
    a.extend(bridge_args);
    a.extend(args(&["--no-safety-watchdog", "--wait-for", &format!("wf/{robot}/alive/test/*")]));
    let mut bridge = Proc::spawn("drive-bridge", &a);
    let status = tokio::task::spawn_blocking(move || {
        let s = bridge.wait_timeout(timeout);
        (s, bridge)
    })
    .await
    .unwrap();
    let (exit, _bridge) = status;
    let exit = exit.expect("drive-bridge did not finish in time");
    assert!(exit.success(), "drive-bridge failed: {exit:?}");
    tokio::time::sleep(Duration::from_millis(300)).await;

    let mut states = Vec::new();
    while let Ok(Some(s)) = js_sub.try_recv() {
        states.push(JointState::decode(&*s.payload().to_bytes()).expect("decodes"));
    }
    let mut truths = Vec::new();
    while let Ok(Some(s)) = truth_sub.try_recv() {
        truths.push(Truth::decode(&*s.payload().to_bytes()).expect("decodes"));
    }
    Collected { states, truths }
}

fn assert_contiguous(seqs: &[u64], expected: usize, what: &str) {
    assert_eq!(seqs.len(), expected, "{what}: {} samples, expected {expected}", seqs.len());
    for (i, s) in seqs.iter().enumerate() {
        assert_eq!(*s, i as u64 + 1, "{what}: sample {i} has seq {s}");
    }
}

#[tokio::test(flavor = "multi_thread", worker_threads = 4)]
async fn replay_of_the_ur5_force_sensor_file_publishes_every_row_in_order() {
    let file = fixture("movement_no10_standstill_forcesensor_fx.csv");
    let text = std::fs::read_to_string(&file).unwrap();
    let rows: Vec<&str> = text.lines().skip(1).filter(|l| !l.trim().is_empty()).collect();
    let t_file: Vec<f64> = rows.iter().map(|r| r.split(',').next().unwrap().parse().unwrap()).collect();

    let c = collect("ur5", args(&["--robot", "ur5", "--replay", file.to_str().unwrap(), "--speed", "10"]), Duration::from_secs(60)).await;
    let seqs: Vec<u64> = c.states.iter().map(|s| s.header.as_ref().unwrap().seq).collect();
    assert_contiguous(&seqs, rows.len(), "joint_state");
    // Every row, in the file's order, carrying its own `t`.
    for (js, t) in c.states.iter().zip(&t_file) {
        assert_eq!(js.header.as_ref().unwrap().source_time, *t);
        assert_eq!(js.q.len(), 6);
        assert!(js.q.iter().chain(&js.tau).all(|v| v.is_finite()));
    }
    // The file has no truth columns, so no truth stream.
    assert!(c.truths.is_empty());
}

#[tokio::test(flavor = "multi_thread", worker_threads = 4)]
async fn ten_seconds_of_sim_publish_every_sample_with_truth() {
    let c = collect("ur5", args(&["--robot", "ur5", "--sim", "free_motion", "--duration", "10"]), Duration::from_secs(60)).await;
    let seqs: Vec<u64> = c.states.iter().map(|s| s.header.as_ref().unwrap().seq).collect();
    assert_contiguous(&seqs, 10_000, "joint_state");
    let tseqs: Vec<u64> = c.truths.iter().map(|s| s.header.as_ref().unwrap().seq).collect();
    assert_contiguous(&tseqs, 10_000, "truth");
    // The simulator's clock advances one period per sample.
    let t: Vec<f64> = c.states.iter().map(|s| s.header.as_ref().unwrap().source_time).collect();
    for w in t.windows(2) {
        assert!((w[1] - w[0] - 0.001).abs() < 1e-9, "sim period {}", w[1] - w[0]);
    }
}
