//! `wrenchflow up --graph graphs/demo.toml`: the demo's graph file runs as six real
//! processes around the launcher's hub — every stage answers a status query, the active
//! wrench flows — and SIGTERM takes the whole graph down. `--print` shows the graph a file
//! or `up`'s flags describe, as a graph file that parses back to the same structure.

use std::time::{Duration, Instant};

use prost::Message;
use wrenchflow::graph::Graph;
use wrenchflow_core::msg::Status;
use wrenchflow_integration::*;

fn demo_graph() -> String {
    workspace_root().join("graphs/demo.toml").display().to_string()
}

#[test]
fn print_shows_the_graph_of_a_file_and_of_the_flags() {
    let out = std::process::Command::new(bin("wrenchflow")).args(["up", "--graph", &demo_graph(), "--print"]).output().unwrap();
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let printed = Graph::parse(&String::from_utf8_lossy(&out.stdout)).unwrap();
    assert_eq!(printed, Graph::load(std::path::Path::new(&demo_graph())).unwrap());

    let flags = ["up", "--sim", "demo", "--estimator", "momentum:a", "--estimator", "direct:b", "--standby", "b", "--print"];
    let out = std::process::Command::new(bin("wrenchflow")).args(flags).output().unwrap();
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let g = Graph::parse(&String::from_utf8_lossy(&out.stdout)).unwrap();
    let ids: Vec<String> = g.estimators.iter().map(|e| e.id()).collect();
    assert_eq!(ids, ["a", "b"]);
    assert_eq!((g.wrench_mapper.active.as_str(), g.wrench_mapper.standby.clone()), ("a", vec!["b".to_string()]));
    assert!(g.force_controller.is_some(), "up runs the controller unless --no-controller");

    // A broken file is refused before anything starts, naming the file and the field.
    let bad = std::env::temp_dir().join(format!("wf-bad-graph-{}.toml", std::process::id()));
    std::fs::write(&bad, "[drive_bridge]\nsim = \"demo\"\n[wrench_mapper]\nactiv = \"momentum\"\n").unwrap();
    let out = std::process::Command::new(bin("wrenchflow")).args(["up", "--graph", bad.to_str().unwrap()]).output().unwrap();
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(!out.status.success() && err.contains("wf-bad-graph") && err.contains("unknown field `activ`"), "{err}");
    let _ = std::fs::remove_file(&bad);
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn up_runs_the_demo_graph_file_and_sigterm_takes_it_down() {
    let _ = bin("drive-bridge"); // the stage binaries beside `wrenchflow`
    let p = ports(12);
    let mut up = Proc::spawn("wrenchflow", &args(&["up", "--graph", &demo_graph(), "--port", &p[0].to_string()]));
    let watch = session(&node_args(p[10], Some(p[0]))).await;
    let wrench = watch.declare_subscriber("wf/ur5/wrench").await.unwrap();
    tokio::time::timeout(Duration::from_secs(90), wrench.recv_async())
        .await
        .expect("no active wrench within 90 s of `up --graph`")
        .unwrap();

    // Every stage of the file is up and answers on its status key.
    let want =
        ["drive-bridge/main", "dynamics/main", "estimator/momentum", "wrench-mapper/main", "safety-monitor/main", "force-controller/main"];
    let t0 = Instant::now();
    let mut seen: Vec<String> = Vec::new();
    while !want.iter().all(|w| seen.iter().any(|s| s == w)) {
        assert!(t0.elapsed() < Duration::from_secs(20), "status answers {seen:?}, want {want:?}");
        let replies = watch.get("wf/ur5/status/**").timeout(Duration::from_secs(2)).await.unwrap();
        while let Ok(r) = replies.recv_async().await {
            if let Ok(s) = r.result() {
                let st = Status::decode(&*s.payload().to_bytes()).unwrap();
                seen.push(format!("{}/{}", st.stage, st.instance));
            }
        }
        seen.sort();
        seen.dedup();
    }

    up.signal("TERM");
    let status = up.wait_timeout(Duration::from_secs(15)).expect("`up` did not exit on SIGTERM");
    assert!(status.success(), "`up` exited with {status}");
    // Its stages went with it: their liveliness tokens are gone.
    let t0 = Instant::now();
    loop {
        let replies = watch.liveliness().get("wf/ur5/alive/**").timeout(Duration::from_secs(1)).await.unwrap();
        let mut left = Vec::new();
        while let Ok(r) = replies.recv_async().await {
            if let Ok(s) = r.result() {
                left.push(s.key_expr().to_string());
            }
        }
        if left.is_empty() {
            break;
        }
        assert!(t0.elapsed() < Duration::from_secs(10), "stages still alive after `up` exited: {left:?}");
        tokio::time::sleep(Duration::from_millis(200)).await;
    }
}
