//! Every stage's `StatusReporter` answers a Zenoh query on its status key with the live
//! counters: samples in/out, rejects by cause, last error, step cost, per-stage latency.
//! Two real sessions on loopback (peer mode, explicit endpoints, no scouting).

use std::time::Duration;

use prost::Message;
use wrenchflow_bus::{open_session, CancellationToken, StatusHandle, StatusReporter, ZenohArgs};
use wrenchflow_core::msg::{Header, Status};

fn port() -> u16 {
    // Below the ephemeral range; spread by pid so parallel test runs do not collide.
    21000 + (std::process::id() % 1000) as u16 * 7 % 6000
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn status_answers_a_query_with_the_live_counters() {
    let p = port();
    let ep = format!("tcp/127.0.0.1:{p}");
    let stage_session = open_session(&ZenohArgs::loopback(std::slice::from_ref(&ep), &[])).await.unwrap();
    let client = open_session(&ZenohArgs::loopback(&[format!("tcp/127.0.0.1:{}", p + 1)], &[ep])).await.unwrap();

    let key = "wf/qr/status/estimator/a".to_string();
    let handle = StatusHandle::new("qr", "estimator", "a");
    let shutdown = CancellationToken::new();
    // A long period: the answer must come from the query, not from a periodic put.
    let task =
        StatusReporter::spawn(&stage_session, key.clone(), handle.clone(), Duration::from_secs(3600), shutdown.clone()).await.unwrap();
    for _ in 0..5 {
        handle.sample_in();
    }
    for _ in 0..3 {
        handle.sample_out();
    }
    handle.reject("non_finite", "seq 4: tau_ext[1] is NaN");
    handle.reject("gap", "2 samples missing before seq 9");
    handle.step_cost(12e-6);
    handle.step_cost(20e-6);
    let mut h = Header::source("qr", 9, 1_000, 0.009);
    h.push_stamp("dynamics", "main", 2_000, 52_000); // 50 µs in the dynamics stage
    handle.observe_trace(&h, 80_000);
    handle.set_detail("algo=momentum");

    // Ask with a wildcard, as a monitor would (`wf/qr/status/**`); retry while the
    // client's session learns the queryable.
    let mut got = None;
    for _ in 0..100 {
        let replies = client.get("wf/qr/status/**").timeout(Duration::from_secs(1)).await.unwrap();
        if let Ok(r) = replies.recv_async().await {
            let s = r.result().expect("an Ok reply");
            assert_eq!(s.key_expr().as_str(), key);
            got = Some(Status::decode(&*s.payload().to_bytes()).expect("a Status"));
            break;
        }
        tokio::time::sleep(Duration::from_millis(20)).await;
    }
    let st = got.expect("the status queryable answered");
    assert_eq!((st.robot.as_str(), st.stage.as_str(), st.instance.as_str()), ("qr", "estimator", "a"));
    assert_eq!((st.samples_in, st.samples_out), (5, 3));
    let rejects: Vec<(String, u64)> = st.rejects.iter().map(|r| (r.cause.clone(), r.count)).collect();
    assert_eq!(rejects, vec![("gap".to_string(), 1), ("non_finite".to_string(), 1)]);
    assert_eq!(st.last_error, "2 samples missing before seq 9");
    assert!((st.step_cost_mean_us - 16.0).abs() < 1e-9 && (st.step_cost_max_us - 20.0).abs() < 1e-9, "{st:?}");
    let dynamics = st.latency.iter().find(|l| l.stage == "dynamics/main").expect("per-stage latency");
    assert!((dynamics.p50_us - 50.0).abs() < 1e-9, "{dynamics:?}");
    let e2e = st.latency.iter().find(|l| l.stage == "end_to_end").expect("end-to-end latency");
    assert!((e2e.p50_us - 79.0).abs() < 1e-9, "{e2e:?}");
    assert_eq!(st.detail, "algo=momentum");

    // The answer follows the counters.
    handle.sample_in();
    let replies = client.get(key.clone()).timeout(Duration::from_secs(2)).await.unwrap();
    let st = Status::decode(&*replies.recv_async().await.unwrap().result().unwrap().payload().to_bytes()).unwrap();
    assert_eq!(st.samples_in, 6);
    shutdown.cancel();
    let _ = task.await;
}
