//! The Python example subscriber (`examples/python/subscribe_wrench.py`, official Zenoh
//! client + protobuf classes generated from proto/ at start) against the real graph: it
//! decodes live samples — seq increasing, the active estimator, six finite values.
//! Needs `eclipse-zenoh` 1.10.x, protobuf and grpcio-tools (scripts/setup.sh); fails
//! with that message when they are missing.

use std::process::{Command, Stdio};
use std::time::Duration;

use serde_json::Value;
use wrenchflow_integration::monitoring::*;
use wrenchflow_integration::*;

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn python_subscriber_decodes_live_wrench_samples() {
    let py = python_with_packages();
    let p = ports(12);
    let wire = "ur5py";
    let spec = sim_graph_spec(wire, p[0], 60.0);
    let hub = session(&spec.hub_args()).await;
    let _graph = spawn_graph(&spec, &hub);
    wait_for_wrench(&hub, wire, Duration::from_secs(60)).await;

    let script = workspace_root().join("examples/python/subscribe_wrench.py");
    let out = Command::new(&py)
        .arg(&script)
        .args(["--connect", &spec.hub_endpoint(), "--listen", &endpoint(p[11]), "--count", "50", "--shadows", "--timeout", "20"])
        .stdin(Stdio::null())
        .output()
        .expect("running the Python subscriber");
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(out.status.success(), "subscribe_wrench.py failed: {stderr}");
    let rows: Vec<Value> = String::from_utf8(out.stdout)
        .unwrap()
        .lines()
        .map(|l| serde_json::from_str(l).unwrap_or_else(|e| panic!("not JSON: {l}: {e}")))
        .collect();
    assert_eq!(rows.len(), 50, "--count 50");
    let mut last: std::collections::HashMap<String, u64> = Default::default();
    let mut shadows = 0;
    for r in &rows {
        let key = r["key"].as_str().unwrap().to_string();
        let seq = r["seq"].as_u64().unwrap();
        assert!(seq > 0);
        if let Some(l) = last.insert(key.clone(), seq) {
            assert!(seq > l, "{key}: seq {seq} after {l}");
        }
        let w = r["wrench"].as_array().unwrap();
        assert_eq!(w.len(), 6, "{r}");
        assert!(w.iter().all(|x| x.as_f64().is_some_and(f64::is_finite)), "finite: {r}");
        if key == format!("wf/{wire}/wrench") {
            assert_eq!(r["estimator"], EST_A);
            assert_eq!(r["active"], true);
        } else {
            assert_eq!(key, format!("wf/{wire}/wrench/{EST_B}"));
            assert_eq!(r["estimator"], EST_B);
            assert_eq!(r["active"], false);
            shadows += 1;
        }
        assert!(r["stages"].as_array().unwrap().iter().any(|s| s == "wrench-mapper"));
    }
    assert!(shadows > 0 && shadows < 50, "both the active stream and the shadow decoded ({shadows} shadow samples)");
}
