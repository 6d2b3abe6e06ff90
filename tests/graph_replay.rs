//! The whole graph as real processes against a replay (10 000 samples of the simulated
//! Panda with collision pulses): `wrenchflow run` and `wrenchflow estimate` agree sample
//! for sample, nothing is lost or duplicated, and the scripted collisions stop the arm.
//! The same with the stages as tasks of one process (`--in-process`). Every estimator of
//! the registry runs in the same graph, side by side (momentum active, the others
//! shadows), and each matches its own `estimate`; those that load a file (the Kalman
//! filters' calibration, the SVR's model) get one made by `wrenchflow calibrate` and
//! `wrenchflow train svr`, as a user would.

use std::path::{Path, PathBuf};
use std::time::Duration;

use prost::Message;
use wrenchflow::estimate::PipelineArgs;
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

/// Every estimator of the registry, the active one (momentum) first; those that load a
/// file get one made in `dir` by the CLI from the fixture.
fn estimator_args(n: usize, dir: &Path) -> Vec<PipelineArgs> {
    let p = wrenchflow_core::estimator::EstimatorParams::for_rate(1000.0);
    let mut names: Vec<&str> = wrenchflow_core::estimator::ALGORITHMS.to_vec();
    names.sort_by_key(|a| *a != "momentum");
    let mut out = Vec::new();
    for name in names {
        let mut a = PipelineArgs::algo(name);
        if wrenchflow_core::estimator::build(name, n, &p).is_err() {
            match name {
                "ckf" | "akf" => a.estimator.calibration = Some(kalman_calibration(dir)),
                "svr" => a.estimator.model = Some(svr_model(dir)),
                other => panic!("estimator {other} needs a file this test does not know how to make"),
            }
        }
        out.push(a);
    }
    out
}

/// The fixture's rows before its first pulse (no contact), as a recording of its own.
fn free_motion_part(dir: &Path) -> PathBuf {
    let path = dir.join("free_motion_part.csv");
    if !path.exists() {
        let text = std::fs::read_to_string(fixture("collision_pulse.csv")).unwrap();
        let mut lines = text.lines();
        let header = lines.next().unwrap();
        let contact = header.split(',').position(|c| c == "contact").expect("contact column");
        let mut part = vec![header];
        part.extend(lines.take_while(|l| l.split(',').nth(contact) == Some("0")));
        assert!(part.len() > 1000, "only {} free rows before the first pulse", part.len() - 1);
        std::fs::write(&path, part.join("\n") + "\n").unwrap();
    }
    path
}

/// Runs `wrenchflow SUBCOMMAND... ARGS...` and asserts it succeeded.
fn cli(subcommand: &[&str], args: &[String]) {
    let out = std::process::Command::new(bin("wrenchflow")).args(subcommand).args(args).output().unwrap();
    assert!(out.status.success(), "wrenchflow {subcommand:?} {args:?}: {}", String::from_utf8_lossy(&out.stderr));
}

fn robot_flags() -> Vec<String> {
    vec!["--urdf".into(), fixture("panda_arm_hand.urdf").display().to_string(), "--tool-frame".into(), "panda_hand_tcp".into()]
}

/// `wrenchflow calibrate` on the fixture's free motion (paper 001's calibration routine).
fn kalman_calibration(dir: &Path) -> PathBuf {
    let path = dir.join("kalman.toml");
    if !path.exists() {
        let input = free_motion_part(dir);
        let mut args = robot_flags();
        args.extend(["--input".into(), input.display().to_string(), "-o".into(), path.display().to_string()]);
        cli(&["calibrate"], &args);
    }
    path
}

/// `wrenchflow train svr` on the fixture, kept small (a model to run, not to score).
fn svr_model(dir: &Path) -> PathBuf {
    let path = dir.join("svr.json");
    let mut args = robot_flags();
    args.extend(["--input".into(), fixture("collision_pulse.csv").display().to_string(), "-o".into(), path.display().to_string()]);
    for (flag, v) in [("--samples", "150"), ("--validation-samples", "300"), ("--particles", "4"), ("--iterations", "1")] {
        args.extend([flag.into(), v.into()]);
    }
    args.push("--quiet".into());
    cli(&["train", "svr"], &args);
    path
}

async fn run_and_compare(in_process: bool) {
    let robot = robot_args().load().unwrap();
    let dir = std::env::temp_dir().join(format!("wf-graph-{}-{in_process}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let all_args = estimator_args(robot.model.nv, &dir);
    let names: Vec<&str> = all_args.iter().map(|a| a.estimator.estimator.as_str()).collect();
    assert_eq!(names[0], "momentum");
    assert_eq!(names.len(), wrenchflow_core::estimator::ALGORITHMS.len(), "{names:?}");
    let (offline, stop_orders) = graph_matches_estimate(in_process, &all_args).await;
    // The scripted pulses are collisions: flagged offline, and the live graph stopped.
    assert!(offline[0].rows.iter().any(|r| r.collision), "the default rule flags the pulses");
    assert!(stop_orders > 0, "the safety monitor ordered a protective stop");
    let _ = std::fs::remove_dir_all(&dir);
}

/// Runs `all_args` side by side in one graph against the fixture and checks each
/// estimator against its own `estimate`: every sample, in order, the same numbers.
/// Returns the offline outcomes and the protective stops the graph ordered.
async fn graph_matches_estimate(in_process: bool, all_args: &[PipelineArgs]) -> (Vec<wrenchflow::estimate::EstimateOutcome>, usize) {
    // Build the stage binaries first (a test crate cannot depend on other packages' bins).
    let _ = bin("drive-bridge");
    let input = fixture("collision_pulse.csv");
    let ra = robot_args();
    let robot = ra.load().unwrap();
    let names: Vec<&str> = all_args.iter().map(|a| a.estimator.estimator.as_str()).collect();
    let offline: Vec<_> = all_args.iter().map(|a| wrenchflow::estimate::estimate(&robot, "panda", a, &input).unwrap()).collect();
    for (o, a) in offline.iter().zip(&names) {
        assert_eq!(o.rows.len(), 10_000, "{a}");
        assert!(o.rejected.is_empty(), "{a}: {:?}", o.rejected.first());
    }

    let p = ports(13 + names.len() as u16);
    // Watch the stop orders from our own session, connected to the launcher's hub.
    let watch_port = p[p.len() - 1];
    let watcher = session(&node_args(watch_port, Some(p[0]))).await;
    let stops = watcher.declare_subscriber("wf/panda/safety/stop").with(zenoh::handlers::FifoChannel::new(1 << 14)).await.unwrap();
    let opts = wrenchflow::run::RunOptions {
        speed: 2.0,
        fast: false,
        base_port: p[0],
        force_controller: true,
        timeout: Duration::from_secs(300),
        in_process,
    };
    let online = wrenchflow::run::run_many(&ra, &robot, all_args, &input, &opts).await.unwrap();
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
    let mut stop_orders = 0;
    while let Ok(Some(s)) = stops.try_recv() {
        let c = StopCommand::decode(&*s.payload().to_bytes()).unwrap();
        if c.stop && !wrenchflow_core::safety::is_orderly_end(c.cause()) {
            stop_orders += 1;
        }
    }
    (offline, stop_orders)
}

#[tokio::test(flavor = "multi_thread", worker_threads = 4)]
async fn six_process_graph_matches_offline_estimate_and_stops_on_collision() {
    run_and_compare(false).await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 4)]
async fn in_process_graph_matches_offline_estimate() {
    run_and_compare(true).await;
}

/// Paper 003's learned dynamics in the dynamics service: `--dynamics gbt` and `--dynamics
/// rnea+gbt` with trees from `wrenchflow train gbt` (a few shallow trees on the fixture's
/// free motion: a model to run, not to score), each graph against `estimate --dynamics`.
#[tokio::test(flavor = "multi_thread", worker_threads = 4)]
async fn learned_dynamics_graph_matches_offline_estimate() {
    let dir = std::env::temp_dir().join(format!("wf-graph-{}-gbt", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let input = free_motion_part(&dir);
    // The rigid body's direct estimate, which the trees must change.
    let rnea = wrenchflow::estimate::estimate(
        &robot_args().load().unwrap(),
        "panda",
        &PipelineArgs::algo("direct"),
        &fixture("collision_pulse.csv"),
    )
    .unwrap();
    for dynamics in ["gbt", "rnea+gbt"] {
        let model = dir.join(format!("{dynamics}.json"));
        let mut args = robot_flags();
        args.extend(["--input".into(), input.display().to_string(), "-o".into(), model.display().to_string()]);
        args.extend(["--trees".into(), "20".into(), "--depth".into(), "4".into()]);
        if dynamics == "rnea+gbt" {
            args.push("--residual".into());
        }
        cli(&["train", "gbt"], &args);
        let all_args: Vec<PipelineArgs> = ["momentum", "direct"]
            .into_iter()
            .map(|e| {
                let mut a = PipelineArgs::algo(e);
                a.dynamics.dynamics = dynamics.into();
                a.dynamics.gbt_model = Some(model.clone());
                a
            })
            .collect();
        let (offline, _) = graph_matches_estimate(false, &all_args).await;
        // The trees are in the loop: their τ differs from the rigid body's.
        let differs =
            offline[1].rows.iter().zip(&rnea.rows).any(|(a, b)| a.tau_ext.iter().zip(&b.tau_ext).any(|(x, y)| (x - y).abs() > 1e-3));
        assert!(differs, "{dynamics}: direct's τ_ext is the rigid body's");
    }
    let _ = std::fs::remove_dir_all(&dir);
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
