//! drive-bridge binary: a few lines around `wrenchflow_drive_bridge::run`.
use clap::Parser;
use wrenchflow_bus::{cancel_on_signal, init_tracing, open_session, CancellationToken, RobotArgs, ZenohArgs};
use wrenchflow_drive_bridge::{run, BridgeArgs};

#[derive(Parser, Debug)]
#[command(
    name = "drive-bridge",
    about = "Publishes joint states from a replay, the simulator or a drive; applies commands; holds on a stop"
)]
struct Cli {
    #[command(flatten)]
    zenoh: ZenohArgs,
    #[command(flatten)]
    robot: RobotArgs,
    #[command(flatten)]
    bridge: BridgeArgs,
}

#[tokio::main]
async fn main() -> anyhow::Result<()> {
    init_tracing();
    let cli = Cli::parse();
    let robot = cli.robot.load()?;
    let (config, source) = cli.bridge.build(&robot, &cli.robot.wire_name(&robot))?;
    let session = open_session(&cli.zenoh).await?;
    let shutdown = CancellationToken::new();
    cancel_on_signal(shutdown.clone());
    let report = run(session, config, source, shutdown).await?;
    tracing::info!(samples = report.samples, last_seq = report.last_seq, "drive-bridge done");
    Ok(())
}
