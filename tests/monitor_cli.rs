//! `wrenchflow monitor` against the real graph (simulated UR5 at 1 kHz, two estimators):
//! `--json` finds the robot by itself and prints one object per active sample — seq
//! contiguous, the active estimator's id, six finite wrench values, τ_ext per joint, the
//! safety state and every stage's stamp; the text view names both estimators with the
//! shadow's disagreement, the safety state and the per-stage latency.

use std::process::{Command, Stdio};
use std::time::Duration;

use serde_json::Value;
use wrenchflow_integration::monitoring::*;
use wrenchflow_integration::*;

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn monitor_json_and_text_view_on_the_live_graph() {
    let p = ports(12);
    let wire = "ur5mon";
    let spec = sim_graph_spec(wire, p[0], 60.0);
    let hub = session(&spec.hub_args()).await;
    let _graph = spawn_graph(&spec, &hub);
    wait_for_wrench(&hub, wire, Duration::from_secs(60)).await;
    let hub_ep = spec.hub_endpoint();

    // --json, robot discovered from the liveliness tokens.
    let out = Command::new(bin("wrenchflow"))
        .args(["monitor", "--json", "--count", "300", "--duration", "30", "-e", &hub_ep, "-l", &endpoint(p[11])])
        .arg("--no-multicast-scouting")
        .stdin(Stdio::null())
        .output()
        .expect("running wrenchflow monitor --json");
    assert!(out.status.success(), "monitor --json failed: {}", String::from_utf8_lossy(&out.stderr));
    let text = String::from_utf8(out.stdout).unwrap();
    let rows: Vec<Value> = text.lines().map(|l| serde_json::from_str(l).unwrap_or_else(|e| panic!("not JSON: {l}: {e}"))).collect();
    assert_eq!(rows.len(), 300, "one object per sample, --count 300");
    let mut last_seq = None;
    for r in &rows {
        let seq = r["seq"].as_u64().expect("seq");
        if let Some(l) = last_seq {
            assert_eq!(seq, l + 1, "active stream seq contiguous");
        }
        last_seq = Some(seq);
        assert_eq!(r["robot"], wire);
        assert_eq!(r["estimator"], EST_A, "the active estimator");
        assert_eq!(r["active"], true);
        let w = r["wrench"].as_array().expect("wrench");
        assert_eq!(w.len(), 6);
        assert!(w.iter().all(|x| x.as_f64().is_some_and(f64::is_finite)), "finite wrench: {w:?}");
        assert_eq!(r["tau_ext"].as_array().map(|t| t.len()), Some(6), "τ_ext per joint of the UR5");
        let stages: Vec<&str> = r["stamps"].as_array().unwrap().iter().map(|s| s["stage"].as_str().unwrap()).collect();
        for s in ["drive-bridge", "dynamics", "estimator", "wrench-mapper"] {
            assert!(stages.contains(&s), "stamp of {s} in {stages:?}");
        }
        for s in r["stamps"].as_array().unwrap() {
            assert!(s["sent_ns"].as_u64().unwrap() >= s["received_ns"].as_u64().unwrap());
        }
    }
    // The safety state arrives within the first samples (the monitor publishes per sample).
    let tail = &rows[rows.len() - 1];
    assert_eq!(tail["safety"]["mode"], "RUNNING", "safety state in the sample: {}", tail["safety"]);

    // The text view (a pipe gets one view per refresh, separated by ----).
    let out = Command::new(bin("wrenchflow"))
        .args(["monitor", "--name", wire, "--duration", "3", "--refresh-ms", "500", "-e", &hub_ep, "-l", &endpoint(p[10])])
        .arg("--no-multicast-scouting")
        .stdin(Stdio::null())
        .output()
        .expect("running wrenchflow monitor");
    assert!(out.status.success(), "monitor failed: {}", String::from_utf8_lossy(&out.stderr));
    let text = String::from_utf8(out.stdout).unwrap();
    let last_view = text.rsplit("----").next().unwrap();
    eprintln!("{last_view}");
    assert!(last_view.contains("safety: RUNNING"), "safety state shown");
    let line_a = last_view.lines().find(|l| l.contains(EST_A)).expect("active estimator listed");
    let line_b = last_view.lines().find(|l| l.contains(EST_B) && !l.contains("->")).expect("shadow estimator listed");
    assert!(line_a.trim_start().starts_with('*') && line_a.contains("(active)"), "{line_a}");
    // The shadow's |ΔF| against the active one at the same seq: a number.
    let dis: f64 = line_b.split_whitespace().nth(4).and_then(|x| x.parse().ok()).unwrap_or_else(|| panic!("|ΔF| in {line_b:?}"));
    assert!(dis.is_finite() && dis >= 0.0);
    for stage in ["drive-bridge/", "dynamics/", "estimator/obs-a", "wrench-mapper/", "end to end"] {
        assert!(last_view.contains(stage), "latency row of {stage}");
    }
}
