//! The whole graph as real processes against a replay (10 000 samples of the simulated
//! Panda with collision pulses): `wrenchflow run` and `wrenchflow estimate` agree sample
//! for sample, nothing is lost or duplicated, and the scripted collisions stop the arm.
//! The same with the stages as tasks of one process (`--in-process`). Every estimator of
//! the registry that needs no model or calibration file runs in the same graph, side by
//! side (momentum active, the others shadows), and each matches its own `estimate`.

use std::time::Duration;

use prost::Message;
use wrenchflow_bus::RobotArgs;
use wrenchflow_core::msg::StopCommand;
use wrenchflow_integration::*;

fn robot_args() -> RobotArgs {
    RobotArgs {
        urdf: Some(fixture("panda_arm_hand.urdf")),
        tool_frame: Some("panda_hand_tcp".into()),
        name: Some("panda".into()),
        ..Default::default()
    }
}

/// The registry's estimators that build without a model or calibration file, the
/// active one (momentum) first.
fn file_free_algorithms(n: usize) -> Vec<String> {
    let p = wrenchflow_core::estimator::EstimatorParams::for_rate(1000.0);
    let mut v: Vec<String> = wrenchflow_core::estimator::ALGORITHMS
        .iter()
        .filter(|a| wrenchflow_core::estimator::build(a, n, &p).is_ok())
        .map(|a| a.to_string())
        .collect();
    v.sort_by_key(|a| a != "momentum");
    v
}

async fn run_and_compare(in_process: bool) {
    // Build the stage binaries first (a test crate cannot depend on other packages' bins).
    let _ = bin("drive-bridge");
    let input = fixture("collision_pulse.csv");
    let ra = robot_args();
    let robot = ra.load().unwrap();
    let names = file_free_algorithms(robot.model.nv);
    assert_eq!(names[0], "momentum");
    assert!(names.iter().any(|a| a == "direct"), "{names:?}");
    let all_args: Vec<wrenchflow::estimate::PipelineArgs> =
        names.iter().map(|a| wrenchflow::estimate::PipelineArgs { estimator: a.clone(), ..Default::default() }).collect();
    let offline: Vec<_> = all_args.iter().map(|a| wrenchflow::estimate::estimate(&robot, "panda", a, &input).unwrap()).collect();
    for (o, a) in offline.iter().zip(&names) {
        assert_eq!(o.rows.len(), 10_000, "{a}");
        assert!(o.rejected.is_empty(), "{a}: {:?}", o.rejected.first());
    }

    let p = ports(13 + names.len() as u16);
    // Watch the stop orders from our own session, connected to the launcher's hub.
    let watch_port = p[p.len() - 1];
    let watcher = session(&node_args(watch_port, Some(p[0]))).await;
    let stops = watcher
        .declare_subscriber("wf/panda/safety/stop")
        .with(zenoh::handlers::FifoChannel::new(1 << 14))
        .await
        .unwrap();
    let opts = wrenchflow::run::RunOptions {
        speed: 2.0,
        fast: false,
        base_port: p[0],
        force_controller: true,
        timeout: Duration::from_secs(300),
        in_process,
    };
    let online = wrenchflow::run::run_many(&ra, &robot, &all_args, &input, &opts).await.unwrap();
    assert_eq!(online.len(), names.len());

    for ((online, offline), name) in online.iter().zip(&offline).zip(&names) {
        // No sample lost or duplicated: seq 1..=10000 in order.
        assert_eq!(online.rows.len(), 10_000, "{name}: samples through the graph");
        for (i, r) in online.rows.iter().enumerate() {
            assert_eq!(r.seq, i as u64 + 1, "{name}: row {i}");
        }
        // Identical numbers, sample for sample.
        let mut worst: f64 = 0.0;
        for (a, b) in online.rows.iter().zip(&offline.rows) {
            assert_eq!(a.t, b.t);
            assert_eq!(a.collision, b.collision, "{name}: collision flag at t = {}", a.t);
            for (x, y) in a.tau_ext.iter().zip(&b.tau_ext).chain(a.wrench.iter().zip(&b.wrench)) {
                worst = worst.max((x - y).abs());
            }
        }
        assert!(worst <= 1e-12, "{name}: run and estimate differ by {worst}");
    }
    // The scripted pulses are collisions: flagged offline, and the live graph stopped.
    assert!(offline[0].rows.iter().any(|r| r.collision), "the default rule flags the pulses");
    let mut stop_orders = 0;
    while let Ok(Some(s)) = stops.try_recv() {
        let c = StopCommand::decode(&*s.payload().to_bytes()).unwrap();
        if c.stop {
            stop_orders += 1;
        }
    }
    assert!(stop_orders > 0, "the safety monitor ordered a protective stop");
}

#[tokio::test(flavor = "multi_thread", worker_threads = 4)]
async fn six_process_graph_matches_offline_estimate_and_stops_on_collision() {
    run_and_compare(false).await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 4)]
async fn in_process_graph_matches_offline_estimate() {
    run_and_compare(true).await;
}

/// The simulator publishes at its scenario's period whatever the stages are told, so
/// `up` takes the graph's rate from the scenario and refuses a --rate that disagrees
/// before it starts anything.
#[test]
fn up_refuses_a_rate_the_simulator_does_not_run_at() {
    let out = std::process::Command::new(bin("wrenchflow"))
        .args(["up", "--sim", "free_motion", "--rate", "250", "--no-controller", "--port", "23470"])
        .env_remove("RUST_BACKTRACE")
        .output()
        .unwrap();
    assert!(!out.status.success());
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(err.contains("--rate 250 disagrees with scenario free_motion") && err.contains("1000 Hz"), "{err}");
}
