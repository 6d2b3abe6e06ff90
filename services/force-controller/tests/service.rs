//! The force-controller service in-process against real Zenoh sessions on loopback (peer
//! mode, explicit tcp/127.0.0.1 endpoints, no multicast scouting): Wrench and
//! SafetyState samples in, JointCommands out; nothing moves on a protective stop.
#![allow(clippy::approx_constant)] // the scenarios' home pose is written as ±1.5708

use std::time::{Duration, Instant};

use prost::Message;
use wrenchflow_bus::zenoh::handlers::FifoChannelHandler;
use wrenchflow_bus::zenoh::pubsub::{Publisher, Subscriber};
use wrenchflow_bus::zenoh::sample::Sample;
use wrenchflow_bus::zenoh::Session;
use wrenchflow_bus::{open_session, CancellationToken, ZenohArgs};
use wrenchflow_core::keys::Keys;
use wrenchflow_core::model::Robot;
use wrenchflow_core::msg::{Header, JointCommand, SafetyMode, SafetyState, Wrench};
use wrenchflow_force_controller::{run, ForceControllerArgs};

const HOME: [f64; 6] = [0.0, -1.5708, 1.5708, -1.5708, -1.5708, 0.0];

/// A free loopback port (the OS picks it, so concurrent tests do not collide).
fn free_port() -> u16 {
    std::net::TcpListener::bind("127.0.0.1:0").unwrap().local_addr().unwrap().port()
}

fn ep(port: u16) -> String {
    format!("tcp/127.0.0.1:{port}")
}

struct Bench {
    test: Session,
    shutdown: CancellationToken,
    task: tokio::task::JoinHandle<anyhow::Result<()>>,
    wrench_pub: Publisher<'static>,
    safety_pub: Publisher<'static>,
    cmd_sub: Subscriber<FifoChannelHandler<Sample>>,
    robot: String,
    seq: u64,
}

impl Bench {
    async fn start(robot_name: &str, args: ForceControllerArgs) -> Bench {
        let (pc, pt) = (free_port(), free_port());
        let test = open_session(&ZenohArgs::loopback(&[ep(pt)], &[])).await.unwrap();
        let keys = Keys::new(robot_name);
        let cmd_sub =
            test.declare_subscriber(keys.cmd_joint()).with(wrenchflow_bus::zenoh::handlers::FifoChannel::new(100_000)).await.unwrap();
        let wrench_pub = test.declare_publisher(keys.wrench()).await.unwrap();
        let safety_pub = test.declare_publisher(keys.safety_state()).await.unwrap();

        let session = open_session(&ZenohArgs::loopback(&[ep(pc)], &[ep(pt)])).await.unwrap();
        let robot = Robot::load("ur5").unwrap();
        let config = args.build(robot_name).unwrap();
        let shutdown = CancellationToken::new();
        let task = tokio::spawn(run(session, config, robot, shutdown.clone()));

        // Up when its liveliness token is visible; a short settle lets its
        // subscriptions propagate.
        let deadline = Instant::now() + Duration::from_secs(10);
        loop {
            let replies = test.liveliness().get(keys.alive("force-controller", "*")).await.unwrap();
            if let Ok(r) = replies.recv_async().await {
                if r.result().is_ok() {
                    break;
                }
            }
            assert!(Instant::now() < deadline, "the force controller did not come up");
            tokio::time::sleep(Duration::from_millis(50)).await;
        }
        tokio::time::sleep(Duration::from_millis(300)).await;
        Bench { test, shutdown, task, wrench_pub, safety_pub, cmd_sub, robot: robot_name.to_string(), seq: 0 }
    }

    async fn safety(&self, mode: SafetyMode, stop_id: u64) {
        let s = SafetyState { header: Some(Header::source(&self.robot, 0, 0, 0.0)), mode: mode as i32, stop_id, ..Default::default() };
        self.safety_pub.put(s.encode_to_vec()).await.unwrap();
    }

    /// Publishes `count` wrench samples 1 ms apart (source time), measured at `q`.
    async fn wrenches(&mut self, count: usize, q: &[f64], f_ext_z: f64) {
        for _ in 0..count {
            self.seq += 1;
            let w = Wrench {
                header: Some(Header::source(&self.robot, self.seq, 0, self.seq as f64 * 1e-3)),
                estimator_id: "momentum".into(),
                algorithm: "momentum".into(),
                active: true,
                wrench: vec![0.0, 0.0, f_ext_z, 0.0, 0.0, 0.0],
                q: q.to_vec(),
                warmed_up: true,
                ..Default::default()
            };
            self.wrench_pub.put(w.encode_to_vec()).await.unwrap();
            tokio::time::sleep(Duration::from_micros(300)).await;
        }
    }

    /// Every JointCommand that arrives within `wait`.
    async fn commands(&self, wait: Duration) -> Vec<JointCommand> {
        let mut out = Vec::new();
        let deadline = tokio::time::Instant::now() + wait;
        while let Ok(Ok(s)) = tokio::time::timeout_at(deadline, self.cmd_sub.recv_async()).await {
            out.push(JointCommand::decode(&*s.payload().to_bytes()).unwrap());
        }
        out
    }

    async fn stop(self) {
        self.shutdown.cancel();
        self.task.await.unwrap().unwrap();
        let _ = self.test.close().await;
    }
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn commands_follow_wrenches_and_stop_on_a_protective_stop() {
    let robot = "fc_test_a";
    // A generous safety timeout: this test is about stop and reset, not staleness.
    let mut b = Bench::start(robot, ForceControllerArgs { safety_timeout: 5.0, ..Default::default() }).await;

    // No safety state yet: the controller must not move.
    b.wrenches(50, &HOME, 0.0).await;
    assert!(b.commands(Duration::from_millis(300)).await.is_empty(), "moved without a RUNNING safety state");

    // RUNNING: one command per wrench sample, answering its sequence number.
    b.safety(SafetyMode::Running, 0).await;
    tokio::time::sleep(Duration::from_millis(100)).await;
    b.wrenches(200, &HOME, 0.0).await;
    let cmds = b.commands(Duration::from_millis(500)).await;
    assert!(cmds.len() >= 190, "{} commands for 200 wrench samples", cmds.len());
    let seqs: Vec<u64> = cmds.iter().map(|c| c.header.as_ref().unwrap().seq).collect();
    assert!(seqs.windows(2).all(|w| w[1] > w[0]), "commands out of order");
    let last = cmds.last().unwrap();
    assert_eq!(last.q.len(), 6);
    assert_eq!(last.qd.len(), 6);
    assert_eq!(last.source, "force-controller");
    let trace = &last.header.as_ref().unwrap().trace;
    assert_eq!(trace.last().unwrap().stage, "force-controller");
    // Approaching: slow motion near home, with a velocity feed-forward.
    assert!(last.q.iter().zip(HOME).all(|(a, b)| (a - b).abs() < 0.05));
    assert!(last.qd.iter().any(|v| v.abs() > 1e-4) && last.qd.iter().all(|v| v.abs() < 0.2));

    // Protective stop: no new motion commands, whatever the wrench says.
    b.safety(SafetyMode::ProtectiveStop, 1).await;
    tokio::time::sleep(Duration::from_millis(200)).await;
    let _ = b.commands(Duration::from_millis(50)).await;
    b.wrenches(200, &HOME, -30.0).await;
    let during = b.commands(Duration::from_millis(500)).await;
    assert!(during.is_empty(), "{} commands during a protective stop", during.len());

    // Reset: motion resumes with a re-approach from the measured pose.
    b.safety(SafetyMode::Running, 1).await;
    tokio::time::sleep(Duration::from_millis(100)).await;
    let q_now = [0.02, -1.55, 1.56, -1.58, -1.57, 0.01];
    b.wrenches(20, &q_now, 0.0).await;
    let after = b.commands(Duration::from_millis(500)).await;
    assert!(after.len() >= 15, "{} commands after the reset", after.len());
    assert!(after[0].q.iter().zip(q_now).all(|(a, b)| (a - b).abs() < 1e-3), "did not restart from the measured pose: {:?}", after[0].q);
    b.stop().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn malformed_and_stale_inputs_never_move_the_arm() {
    let robot = "fc_test_b";
    let mut b = Bench::start(robot, ForceControllerArgs::default()).await;
    b.safety(SafetyMode::Running, 0).await;
    tokio::time::sleep(Duration::from_millis(100)).await;
    // Garbage bytes and a non-finite wrench: rejected, no command, no crash.
    b.wrench_pub.put(vec![0xffu8, 0x13, 0x37]).await.unwrap();
    b.seq += 1;
    let bad = Wrench {
        header: Some(Header::source(robot, b.seq, 0, b.seq as f64 * 1e-3)),
        wrench: vec![f64::NAN, 0.0, 0.0, 0.0, 0.0, 0.0],
        q: HOME.to_vec(),
        warmed_up: true,
        ..Default::default()
    };
    b.wrench_pub.put(bad.encode_to_vec()).await.unwrap();
    assert!(b.commands(Duration::from_millis(300)).await.is_empty());
    // The safety state goes stale (> 0.5 s without RUNNING): hold.
    tokio::time::sleep(Duration::from_millis(700)).await;
    b.wrenches(50, &HOME, 0.0).await;
    assert!(b.commands(Duration::from_millis(300)).await.is_empty(), "moved on a stale safety state");
    // Fresh RUNNING again: moves.
    b.safety(SafetyMode::Running, 0).await;
    tokio::time::sleep(Duration::from_millis(100)).await;
    b.wrenches(50, &HOME, 0.0).await;
    assert!(!b.commands(Duration::from_millis(300)).await.is_empty());
    b.stop().await;
}

#[test]
fn flags_build_the_controller_configuration() {
    use clap::Parser;
    #[derive(Parser)]
    struct Cli {
        #[command(flatten)]
        fc: ForceControllerArgs,
    }
    let cli = Cli::parse_from([
        "fc",
        "--setpoint",
        "30",
        "--axes",
        "z",
        "--kp",
        "0.001",
        "--ki",
        "0.0005",
        "--speed",
        "0.05",
        "--stroke",
        "0.1",
        "--path-axis",
        "y",
        "--approach-speed",
        "0.005",
        "--contact-threshold",
        "3",
        "--duration",
        "5",
    ]);
    let c = cli.fc.build("ur5").unwrap();
    assert_eq!(c.controller.setpoint[2], 30.0);
    assert_eq!(c.controller.force_gains.kp, 0.001);
    assert_eq!(c.controller.force_gains.ki, 0.0005);
    assert_eq!(c.controller.path_axis, wrenchflow_core::control::Axis::Y);
    assert_eq!(c.controller.stroke, 0.1);
    assert_eq!(c.duration, Some(Duration::from_secs(5)));
    let cli = Cli::parse_from(["fc", "--axes", "x,z", "--setpoint", "10,-20", "--path-axis", "y"]);
    let c = cli.fc.build("ur5").unwrap().controller;
    assert_eq!((c.setpoint[0], c.setpoint[2]), (10.0, -20.0));
    // Errors name the flag.
    let bad = |v: &[&str]| {
        let mut a = vec!["fc"];
        a.extend_from_slice(v);
        Cli::parse_from(a).fc.build("ur5").unwrap_err().to_string()
    };
    assert!(bad(&["--axes", "z,q"]).contains("--axes"));
    assert!(bad(&["--axes", "x,z", "--setpoint", "1,2,3"]).contains("--setpoint"));
    assert!(bad(&["--path-axis", "z"]).contains("path axis"));
    assert!(bad(&["--duration", "0"]).contains("--duration"));
}
