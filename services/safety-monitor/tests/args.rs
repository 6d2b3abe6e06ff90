//! The safety monitor's flags and the configuration they build.

use clap::Parser;
use wrenchflow_bus::RobotArgs;
use wrenchflow_safety_monitor::SafetyArgs;

#[derive(Parser, Debug)]
struct Cli {
    #[command(flatten)]
    robot: RobotArgs,
    #[command(flatten)]
    safety: SafetyArgs,
}

fn parse(args: &[&str]) -> Result<Cli, clap::Error> {
    Cli::try_parse_from(std::iter::once("safety-monitor").chain(args.iter().copied()))
}

#[test]
fn defaults_are_the_papers() {
    let cli = parse(&["--name", "r1"]).unwrap();
    assert_eq!((&cli.safety, cli.robot.name.as_deref()), (&SafetyArgs::default(), Some("r1")));
    let c = cli.safety.resolve(&cli.robot).unwrap();
    assert_eq!(c.robot, "r1");
    assert_eq!(c.monitor.collision.force_limit_n, 35.0);
    assert!((c.monitor.collision.persistence_s - 0.010).abs() < 1e-12);
    assert_eq!(c.monitor.region, "neck_front");
    assert!((c.monitor.deadline_s - 0.050).abs() < 1e-12);
    assert!((c.monitor.max_age_s - 0.050).abs() < 1e-12, "the max age follows the deadline");
    let raised = parse(&["--name", "r1", "--deadline-ms", "100"]).unwrap().safety;
    assert!((raised.build(None, "r1").unwrap().monitor.max_age_s - 0.100).abs() < 1e-12);
    let own = parse(&["--name", "r1", "--deadline-ms", "100", "--max-age-ms", "0"]).unwrap().safety;
    assert_eq!(own.build(None, "r1").unwrap().monitor.max_age_s, 0.0);
    let bad = parse(&["--name", "r1", "--max-age-ms=-1"]).unwrap().safety;
    assert!(bad.build(None, "r1").unwrap_err().to_string().contains("--max-age-ms"));
    assert_eq!(c.monitor.seq_tolerance, 5);
    assert_eq!(c.monitor.required_stages, vec!["drive-bridge", "dynamics", "wrench-mapper", "estimator"]);
    assert!(c.monitor.joint_torque.limits.is_empty(), "no robot model: no default joint limits");
    assert_eq!(c.heartbeat.as_millis(), 10);
    assert_eq!(c.instance, "main");
}

#[test]
fn region_limit_and_joint_limits() {
    let cli = parse(&["--name", "r", "--region", "chest", "--persistence-ms", "20"]).unwrap();
    let c = cli.safety.resolve(&cli.robot).unwrap();
    assert_eq!((c.monitor.collision.force_limit_n, c.monitor.region.as_str()), (140.0, "chest"));
    assert!((c.monitor.joint_torque.persistence_s - 0.020).abs() < 1e-12);

    assert!(parse(&["--name", "r", "--region", "chest", "--force-limit", "50"]).is_err(), "they conflict");
    let cli = parse(&["--name", "r", "--region", "elbow"]).unwrap();
    assert!(cli.safety.resolve(&cli.robot).unwrap_err().to_string().contains("unknown body region"));

    let cli = parse(&[
        "--name",
        "r",
        "--force-limit",
        "50",
        "--joint-torque-limit",
        "10,10",
        "--joint-torque-limit",
        "5",
        "--require-stage",
        "dynamics,estimator",
        "--deadline-ms",
        "20",
        "--seq-tolerance",
        "2",
        "--id",
        "b",
    ])
    .unwrap();
    let c = cli.safety.resolve(&cli.robot).unwrap();
    assert_eq!((c.monitor.collision.force_limit_n, c.monitor.region.as_str()), (50.0, "custom"));
    assert_eq!(c.monitor.joint_torque.limits, vec![10.0, 10.0, 5.0]);
    assert_eq!(c.monitor.required_stages, vec!["dynamics", "estimator"]);
    assert!((c.monitor.deadline_s - 0.020).abs() < 1e-12);
    assert_eq!((c.monitor.seq_tolerance, c.instance.as_str()), (2, "b"));
    // The flags survive a round trip to a child process's command line.
    let again = cli.safety.to_cli().unwrap();
    let again: Vec<&str> = again.iter().map(|s| s.as_str()).collect();
    assert_eq!(parse(&again).unwrap().safety, cli.safety);

    let cli = parse(&["--name", "r", "--require-stage", "none"]).unwrap();
    assert!(cli.safety.resolve(&cli.robot).unwrap().monitor.required_stages.is_empty());
}

#[test]
fn default_joint_limits_come_from_the_robot() {
    let cli = parse(&["--robot", "ur5"]).unwrap();
    let c = cli.safety.resolve(&cli.robot).unwrap();
    assert_eq!(c.robot, "ur5");
    // UR5: 150 N·m (base, shoulder, elbow), 28 N·m (wrists), × 0.25.
    assert_eq!(c.monitor.joint_torque.limits, vec![37.5, 37.5, 37.5, 7.0, 7.0, 7.0]);
    let cli = parse(&["--robot", "ur5", "--joint-torque-fraction", "0"]).unwrap();
    assert!(cli.safety.resolve(&cli.robot).unwrap().monitor.joint_torque.limits.is_empty());
    let cli = parse(&["--robot", "ur5", "--name", "left"]).unwrap();
    assert_eq!(cli.safety.resolve(&cli.robot).unwrap().robot, "left");
}

#[test]
fn bad_values_are_refused() {
    for bad in [
        vec!["--force-limit=-3"],
        vec!["--deadline-ms", "0"],
        vec!["--persistence-ms", "NaN"],
        vec!["--joint-torque-limit", "0"],
        vec!["--heartbeat-ms", "0"],
    ] {
        let mut a = vec!["--name", "r"];
        a.extend(bad.iter());
        let cli = parse(&a).unwrap();
        assert!(cli.safety.resolve(&cli.robot).is_err(), "{bad:?} accepted");
    }
    let cli = parse(&[]).unwrap();
    assert!(cli.safety.resolve(&cli.robot).is_err(), "a robot name is needed");
}
