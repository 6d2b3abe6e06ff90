//! `wrenchflow bench latency` on this machine, short: one round of the graph as processes,
//! the bare relay chain and the graph in one process, `--json`. Every mode measures both
//! ends (the safety decision and the joint command) over the whole chain, every sample,
//! the bare chain carries the graph's own message sizes, and the report's ratios are
//! those of its own runs. Numbers are the bench's to claim, not this test's.

use std::process::{Command, Stdio};

use serde_json::Value;
use wrenchflow_integration::*;

#[test]
fn bench_latency_measures_every_mode_at_both_ends() {
    let p = ports(30);
    let out = Command::new(bin("wrenchflow"))
        .args(["bench", "latency", "--rate", "1000", "--duration", "2", "--warmup", "1", "--rounds", "1", "--json"])
        .args(["--port", &p[0].to_string()])
        .stdin(Stdio::null())
        .output()
        .expect("running wrenchflow bench latency");
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(out.status.success(), "bench latency failed: {stderr}");
    let r: Value =
        serde_json::from_slice(&out.stdout).unwrap_or_else(|e| panic!("not JSON ({e}): {}", String::from_utf8_lossy(&out.stdout)));
    let sizes = &r["message_sizes"];
    for k in ["joint_state", "model", "ext_torque", "wrench", "safety_state"] {
        assert!(sizes[k].as_u64().unwrap_or(0) > 50, "the graph's {k} size was taken: {sizes}");
    }
    assert!(sizes["model"].as_u64() > sizes["joint_state"].as_u64(), "the model sample is the big one: {sizes}");
    let runs = r["runs"].as_array().expect("runs");
    let modes: Vec<&str> = runs.iter().map(|x| x["mode"].as_str().unwrap()).collect();
    assert_eq!(modes, ["process", "bare", "in-process"]);
    for run in runs {
        let mode = run["mode"].as_str().unwrap();
        // 2 s at 1 kHz after the warm-up: the decisions span the window's 2 000 drive
        // samples; the monitor's state is dropped on a congested link by design (a loaded
        // machine lost 20 of 2 000), so most, not all, are measured.
        let e = &run["ends"]["decision"];
        let n = e["samples"].as_u64().unwrap_or(0);
        let span = n + e["seq_gaps"].as_u64().unwrap_or(u64::MAX / 2);
        assert!((1990..=2002).contains(&span), "{mode}: decisions over 2 s at 1 kHz: {run}");
        assert!(n >= 1900, "{mode}: {n} of {span} decisions measured: {run}");
        // The controller commands only while in contact (the bare chain's relay: always).
        assert!(run["ends"]["command"]["samples"].as_u64().unwrap_or(0) > 100, "{mode}: commands measured: {run}");
        let m = &run["metrics"];
        for hop in
            ["hop drive-bridge→dynamics", "hop dynamics→estimator", "hop estimator→wrench-mapper", "hop wrench-mapper→safety-monitor"]
        {
            assert!(m[hop]["n"].as_u64().unwrap_or(0) > 1000, "{mode}: {hop} measured: {m}");
        }
        let e2e = &m["end to end: drive sample → decision"];
        let (p50, p99, max) = (e2e["p50_us"].as_f64().unwrap(), e2e["p99_us"].as_f64().unwrap(), e2e["max_us"].as_f64().unwrap());
        assert!(0.0 < p50 && p50 <= p99 && p99 <= max, "{mode}: ordered percentiles: {e2e}");
        if mode == "process" {
            assert!(run["cpu_percent"].as_object().is_some_and(|c| c.len() >= 6), "CPU of every stage process: {run}");
        }
    }
    let ratio = r["summary"]["process"]["end to end: drive sample → decision"]["p99_over_bare"].as_f64().expect("a ratio");
    let p = |m: &str| {
        runs.iter().find(|x| x["mode"] == m).unwrap()["metrics"]["end to end: drive sample → decision"]["p99_us"].as_f64().unwrap()
    };
    assert!((ratio - p("process") / p("bare")).abs() < 1e-9, "the ratio is the run's own");
}
