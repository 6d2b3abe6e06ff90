//! The web dashboard in a real headless browser (Debian's chromium over the DevTools
//! protocol) against the real graph (simulated UR5 at 1 kHz, two estimators): the page
//! loads, its plots update (the sample counter and the latest seq grow, frames arrive at
//! the server's ~30 Hz), truth is plotted next to the estimate, both estimators are
//! listed, and the swap buttons swap — the page shows the mapper's reply and the new
//! active estimator, and the mapper's wrench stream carries it with no seq missing or
//! repeated. Saves a screenshot (target/tmp/dashboard.png, and $WRENCHFLOW_SCREENSHOT; docs/dashboard.png is one).
//!
//! Before the mapper answers swap queries (the swap issue), a stand-in queryable answers
//! instead and only the page's handling of the reply is checked; the test says so loudly.

use std::time::{Duration, Instant};

use prost::Message;
use serde_json::Value;
use wrenchflow_core::msg::Wrench;
use wrenchflow_integration::monitoring::*;
use wrenchflow_integration::*;

fn num(v: &Value) -> f64 {
    v.as_str().and_then(|s| s.parse().ok()).or_else(|| v.as_f64()).unwrap_or(-1.0)
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn dashboard_in_headless_chromium_plots_and_swaps() {
    // Fails first, and clearly, without a browser. Started before the graph, so that
    // chromium's own start-up does not starve the 1 kHz graph on a 2-core machine.
    let mut b = Browser::launch_blank().await;
    let p = ports(14);
    let wire = "ur5dash";
    let mut spec = sim_graph_spec(wire, p[0], 90.0);
    // This test is about the page following operator swaps. The 1 kHz graph next to
    // chromium starves a 2-core host, and the two healthy estimators then drift 20+
    // samples apart, which failed over right after a swap in 3 of 4 runs on one CI-class
    // machine. Fail-over is live_swap's subject; here the deadline is as loose as the
    // mapper allows (its ring holds 256 samples), and under the monitor's 50 ms.
    spec.wrench_mapper.deadline_samples = 120;
    spec.wrench_mapper.deadline_ms = 45.0;
    // Staleness is safety's subject, not this page's: as in `graphs/demo.toml`, the
    // monitor's deadline is the drive bridge's own 100 ms watchdog. On two fresh CI-class
    // clones a 58 ms stall 0.3 s into the stream (chromium starting beside the graph)
    // latched a stop before the page was looked at.
    spec.safety_monitor.deadline_ms = 100.0;
    // The age of what arrives likewise (it follows the deadline): on a fresh CI clone the
    // mapper fell 256 samples behind its two estimators while the page rendered, and the
    // wrench reached the monitor 102.5 ms after its source stamp, a stop before the page
    // was looked at. The rule itself is tested in services/core/tests/safety.rs.
    spec.safety_monitor.max_age_ms = Some(1000.0);
    let hub = session(&spec.hub_args()).await;
    let _graph = spawn_graph(&spec, &hub);
    wait_for_wrench(&hub, wire, Duration::from_secs(60)).await;
    let real_mapper = mapper_answers_swaps(&hub, wire).await;
    let _responder = if real_mapper {
        None
    } else {
        eprintln!("WARNING: the wrench mapper does not answer swap queries yet; a stand-in answers, the wrench-stream check is not done");
        Some(swap_responder(&hub, wire).await)
    };

    let http = format!("127.0.0.1:{}", p[12]);
    let _dash = Proc::spawn(
        "wrenchflow",
        &args(&["dashboard", "--listen", &http, "-e", &spec.hub_endpoint(), "--zenoh-listen", &endpoint(p[13]), "--no-multicast-scouting"]),
    );
    let deadline = Instant::now() + Duration::from_secs(30);
    while !http_get(&http, "/").is_ok_and(|b| b.contains("wrenchflow")) {
        assert!(Instant::now() < deadline, "dashboard not serving on {http}");
        tokio::time::sleep(Duration::from_millis(100)).await;
    }
    let js = http_get(&http, "/dashboard.js").unwrap();
    assert!(js.contains("WebSocket"), "the script is served");

    let url = format!("http://{http}/");
    b.navigate(&url).await;
    let long = Duration::from_secs(30);
    b.wait_for("document.getElementById('robot').textContent", long, |v| v == wire).await;
    // Plots update: counters grow between two looks, frames come at ~30 Hz.
    let s1 = num(&b.wait_for("document.getElementById('samples').textContent", long, |v| num(v) > 0.0).await);
    let q1 = num(&b.eval("document.getElementById('seq').textContent").await);
    // The frames' own server times, not the wall clock here: a page that fell behind
    // (chromium starting on a loaded CI host) drains the server's queued frames in a
    // burst, which says nothing about the decimation (65 frames/s seen once that way).
    let last_t = "(d => d.t[d.t.length - 1])(window.wrenchflowDashboard)";
    let f1 = b.eval("window.wrenchflowDashboard.frames").await.as_f64().unwrap();
    let t1 = b.eval(last_t).await.as_f64().unwrap();
    tokio::time::sleep(Duration::from_secs(2)).await;
    let s2 = num(&b.eval("document.getElementById('samples').textContent").await);
    let q2 = num(&b.eval("document.getElementById('seq').textContent").await);
    let f2 = b.eval("window.wrenchflowDashboard.frames").await.as_f64().unwrap();
    let t2 = b.eval(last_t).await.as_f64().unwrap();
    assert!(s2 > s1 && q2 > q1, "samples {s1} → {s2}, seq {q1} → {q2}");
    assert!(t2 - t1 > 0.5, "frames arrive: server time {t1} → {t2} s in 2 s here");
    let fps = (f2 - f1) / (t2 - t1);
    assert!((10.0..=45.0).contains(&fps), "≈30 frames/s decimated by the server, got {fps}");
    let plotted = b.eval("window.wrenchflowDashboard.wrench.filter(w => w && w.length === 6).length").await.as_f64().unwrap();
    assert!(plotted > 20.0, "wrench history for the plots: {plotted}");
    let truth = b.eval("window.wrenchflowDashboard.truth.filter(w => w && w.length === 6).length").await.as_f64().unwrap();
    assert!(truth > 0.0, "the sim's truth is plotted against the estimate");
    assert_eq!(b.eval("document.getElementById('safety').textContent").await, "RUNNING");
    let ids = b
        .wait_for("Array.from(document.querySelectorAll('#estimators tbody tr')).map(r => r.dataset.id).join(',')", long, |v| {
            v.as_str().is_some_and(|s| s.contains(EST_A) && s.contains(EST_B))
        })
        .await;
    eprintln!("estimators on the page: {ids}");
    assert_eq!(b.eval("document.getElementById('active').textContent").await, EST_A);
    // The latency histogram has counts.
    let hist = b.eval("document.querySelectorAll('#stages tbody tr').length").await.as_f64().unwrap();
    assert!(hist >= 5.0, "a latency row per stage and end to end: {hist}");

    // Watch the active stream ourselves across the swaps.
    let sub = hub.declare_subscriber(format!("wf/{wire}/wrench")).with(zenoh::handlers::FifoChannel::new(1 << 16)).await.unwrap();
    // A declaration reaches the publisher asynchronously: do not swap before samples flow
    // here, or the first switch can happen before this subscriber sees the stream (seen
    // once in ~10 runs on a loaded host: only the swap back was on the stream).
    let first = tokio::time::timeout(long, sub.recv_async()).await.expect("the active stream reaches the test's subscriber").unwrap();
    let first = Wrench::decode(&*first.payload().to_bytes()).unwrap();
    assert_eq!(first.estimator_id, EST_A, "active before the swaps");

    // Swap to the shadow with its button, then back.
    for (to, from) in [(EST_B, EST_A), (EST_A, EST_B)] {
        b.wait_for(&format!("!document.getElementById('swap-{to}').disabled"), long, |v| v == true).await;
        b.eval(&format!("document.getElementById('swap-{to}').click(), document.getElementById('swap-reply').textContent")).await;
        let reply = b
            .wait_for(
                "document.getElementById('swap-reply').dataset.ok + ' ' + document.getElementById('swap-reply').textContent",
                long,
                |v| v.as_str().is_some_and(|s| s.contains(&format!(" {to}: "))),
            )
            .await;
        eprintln!("page shows the swap reply: {reply}");
        let reply = reply.as_str().unwrap();
        assert!(reply.starts_with("true "), "swap to {to} accepted: {reply}");
        assert!(reply.contains(&format!("swapped {from} -> {to}")), "{reply}");
        if real_mapper {
            b.wait_for("document.getElementById('active').textContent", long, |v| v == to).await;
            let row = b.eval(&format!("document.querySelector('#estimators tr[data-id=\"{to}\"] .role').textContent")).await;
            assert_eq!(row, "active");
        }
        if to == EST_B {
            tokio::time::sleep(Duration::from_millis(800)).await;
            let dir = std::path::PathBuf::from(env!("CARGO_TARGET_TMPDIR"));
            let png = dir.join("dashboard.png");
            b.screenshot(&png).await;
            if let Some(extra) = std::env::var_os("WRENCHFLOW_SCREENSHOT") {
                std::fs::copy(&png, &extra).unwrap();
            }
            let size = std::fs::metadata(&png).unwrap().len();
            assert!(size > 20_000, "a real screenshot: {size} bytes");
            eprintln!("screenshot: {} ({size} bytes)", png.display());
        }
    }
    tokio::time::sleep(Duration::from_millis(500)).await;

    // What the mapper's active stream carried meanwhile.
    let mut seqs = vec![first.header.as_ref().unwrap().seq];
    let mut ids = vec![first.estimator_id];
    while let Ok(Some(s)) = sub.try_recv() {
        let w = Wrench::decode(&*s.payload().to_bytes()).unwrap();
        seqs.push(w.header.as_ref().unwrap().seq);
        ids.push(w.estimator_id);
    }
    assert!(seqs.len() > 100, "active samples during the swaps: {}", seqs.len());
    for w in seqs.windows(2) {
        assert_eq!(w[1], w[0] + 1, "active stream seq contiguous across the swaps");
    }
    if real_mapper {
        let switches: Vec<(u64, &str, &str)> =
            ids.windows(2).zip(&seqs[1..]).filter(|(w, _)| w[0] != w[1]).map(|(w, s)| (*s, w[0].as_str(), w[1].as_str())).collect();
        // The two swaps; a fail-over the mapper made on its own in between (a late
        // estimator on a loaded machine) would add switches, not remove these.
        eprintln!("switches on the active stream: {switches:?}");
        assert!(switches.iter().any(|s| (s.1, s.2) == (EST_A, EST_B)), "switched to {EST_B}: {switches:?}");
        assert_eq!(switches.last().map(|s| (s.1, s.2)), Some((EST_B, EST_A)), "and back: {switches:?}");
        // And the page saw both switches on the stream.
        let seen = b.eval("document.getElementById('switches').textContent").await;
        assert!(seen.as_str().is_some_and(|s| s.contains(&format!("{EST_A} → {EST_B}"))), "page lists the swaps: {seen}");
    }
    drop(b);
}
