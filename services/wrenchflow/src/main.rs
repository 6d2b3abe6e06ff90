//! `wrenchflow`: the command-line tool. Each subcommand is a thin wrapper over a library
//! function (this crate's or a stage's).

use std::path::PathBuf;
use std::time::Duration;

use clap::{Parser, Subcommand};
use wrenchflow::outln;
use wrenchflow_bus::{cancel_on_signal, init_tracing, open_session, CancellationToken, RobotArgs, ZenohArgs};

#[derive(Parser, Debug)]
#[command(name = "wrenchflow", version, about = "A virtual force/torque sensor for any robot arm")]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand, Debug)]
enum Command {
    /// Model terms for each input state: tau, g, C(q,qd)qd, M, J and the tool pose.
    Model {
        #[command(flatten)]
        robot: RobotArgs,
        /// CSV with columns q_i, qd_i, qdd_i (1-based).
        #[arg(long)]
        input: PathBuf,
        /// Output CSV.
        #[arg(short = 'o', long)]
        output: PathBuf,
    },
    /// Estimate τ_ext and the tool wrench from a recording, in one process (the same
    /// step code as the graph).
    Estimate {
        #[command(flatten)]
        robot: RobotArgs,
        #[command(flatten)]
        pipeline: wrenchflow::estimate::PipelineArgs,
        /// Recording: CSV (../shared/data/README.md columns) or wrenchflow MCAP.
        #[arg(long)]
        input: PathBuf,
        /// Output CSV: t, seq, tau_ext_1..n, fext_fx..fext_mz, collision.
        #[arg(short = 'o', long)]
        output: PathBuf,
    },
    /// Compare an estimate with a recording's ground truth (or F/T sensor): RMSE, MAE, R,
    /// slope and intercept per axis and for |F|, detection delay and false alarms, plots.
    Eval {
        /// The recording with truth columns (fext_*, tau_ext_*, contact) or ft_*.
        #[arg(long)]
        input: PathBuf,
        /// The estimate CSV of `wrenchflow estimate` / `run`.
        #[arg(long)]
        estimate: PathBuf,
        /// Directory for report.json, wrench.svg and scatter.svg [default: next to the estimate].
        #[arg(short = 'o', long)]
        output: Option<PathBuf>,
        /// Only rows with t >= FROM.
        #[arg(long)]
        from: Option<f64>,
        /// Only rows with t <= TO.
        #[arg(long)]
        to: Option<f64>,
        /// The recording has no contact (free motion): without truth or an F/T sensor, the
        /// reference wrench is zero, every newton is error and every stop a false alarm.
        #[arg(long)]
        no_contact: bool,
    },
    /// Every chosen estimator on the same recordings: one table (|F| and per-axis RMSE,
    /// R, error variance before/after changes, response time, detection, false alarms),
    /// cost per step, compare.json / compare.md and an overlay plot per recording.
    Compare {
        #[command(flatten)]
        robot: RobotArgs,
        #[command(flatten)]
        compare: wrenchflow::compare::CompareArgs,
    },
    /// The same estimate as `estimate`, through the real graph of separate processes over
    /// Zenoh (loopback, peer mode).
    Run {
        #[command(flatten)]
        robot: RobotArgs,
        #[command(flatten)]
        pipeline: wrenchflow::estimate::PipelineArgs,
        /// Recording to replay through the graph.
        #[arg(long, required_unless_present = "rtde", conflicts_with = "rtde")]
        replay: Option<PathBuf>,
        /// A Universal Robots controller over RTDE instead of a recording (docs/ur.md).
        #[arg(long, value_name = "HOST[:PORT]", requires = "duration")]
        rtde: Option<String>,
        /// The controller's dashboard server [default: the RTDE host, port 29999].
        #[arg(long, value_name = "HOST[:PORT]", requires = "rtde")]
        rtde_dashboard: Option<String>,
        /// RTDE stream frequency [default: the controller's maximum].
        #[arg(long, value_name = "HZ", requires = "rtde")]
        rtde_frequency: Option<f64>,
        /// Seconds of the live stream to estimate (--rtde).
        #[arg(long, value_name = "SECONDS", requires = "rtde")]
        duration: Option<f64>,
        #[arg(short = 'o', long)]
        output: PathBuf,
        /// Replay speed factor.
        #[arg(long, default_value_t = 1.0)]
        speed: f64,
        /// Replay as fast as the graph takes it.
        #[arg(long)]
        fast: bool,
        /// First of the loopback TCP ports the graph uses (one per stage).
        #[arg(long, default_value_t = 17447)]
        port: u16,
        /// Run the stages as tasks of this process (one shared session).
        #[arg(long)]
        in_process: bool,
        /// Also start the force controller (the sixth binary).
        #[arg(long)]
        with_controller: bool,
    },
    /// Start a graph until interrupted: from a graph file (--graph), or from the shorthand
    /// flags (all six stages, any number of estimators).
    Up {
        /// A graph file (TOML; e.g. graphs/demo.toml): every stage instance with its flags.
        #[arg(long, value_name = "FILE", conflicts_with_all = ["sim", "replay", "estimators", "active", "standby", "rate", "no_controller", "wrench_prior"])]
        graph: Option<PathBuf>,
        #[command(flatten)]
        args: wrenchflow::up::UpArgs,
        /// All stages as tasks of this process sharing one Zenoh session.
        #[arg(long)]
        in_process: bool,
        /// Print the graph (TOML) instead of starting it.
        #[arg(long)]
        print: bool,
        /// Run it secure with the certificates of `wrenchflow certs init DIR`: mutual TLS,
        /// the hub a router on tls/127.0.0.1:PORT enforcing the access control.
        #[arg(long, value_name = "DIR")]
        secure: Option<PathBuf>,
    },
    /// The step cost of every stage of a graph on a recording (no bus): dynamics, each
    /// estimator, the wrench mapping, the safety rules; and the load at the graph's rate.
    /// `bench soak`: the graph as processes with the recorder for minutes (losses, memory, rate).
    #[command(args_conflicts_with_subcommands = true)]
    Bench {
        #[command(subcommand)]
        command: Option<BenchCommand>,
        /// The graph file (robot, stages and their flags).
        #[arg(long, value_name = "FILE", default_value = "graphs/deploy.toml")]
        graph: PathBuf,
        /// A recording for the graph's robot [default: the graph's replay file].
        #[arg(long, value_name = "FILE")]
        input: Option<PathBuf>,
        /// Passes over the recording (the first only warms up when there are more).
        #[arg(long, default_value_t = 3)]
        passes: usize,
    },
    /// Certificates for a secure graph: a private CA, one certificate and key per identity
    /// and the Zenoh config file each connects with (`-c DIR/<identity>.json5`).
    Certs {
        #[command(subcommand)]
        command: CertsCommand,
    },
    /// Deployment files made from a graph file.
    Deploy {
        #[command(subcommand)]
        command: DeployCommand,
    },
    /// The main job: the six binaries and the simulator on loopback — free motion, a
    /// collision that must stop the arm, a reset, then 30 s of force control at 40 N —
    /// and a summary table; exits 0 only when every result is within its bound.
    Demo {
        /// Leave the graph up after the summary.
        #[arg(long)]
        keep_running: bool,
        /// First loopback TCP port.
        #[arg(long, default_value_t = 17547)]
        port: u16,
        /// Seconds of force-controlled contact to score.
        #[arg(long, default_value_t = 30.0)]
        contact_s: f64,
        /// Force set-point, N.
        #[arg(long, default_value_t = 40.0)]
        setpoint: f64,
        /// Run it secure with the certificates of `wrenchflow certs init DIR`.
        #[arg(long, value_name = "DIR")]
        secure: Option<PathBuf>,
    },
    /// A recording (CSV) served as a Universal Robots controller: RTDE on --port (30004)
    /// at the recording's own rate and the dashboard server on --dashboard-port (29999);
    /// what clients send (stop, pause, register writes) is printed.
    UrReplay(wrenchflow::ur_replay::UrReplayArgs),
    /// Fit drive gains, friction and payload (optionally link inertias) by linear least
    /// squares on the joint-torque equation, from free-motion recordings without contact.
    Identify(wrenchflow::identify::IdentifyArgs),
    /// Train a learned model off the hot path (`train svr`, `train gbt`).
    #[command(subcommand)]
    Train(wrenchflow::train::Train),
    /// Noise calibration of the Kalman filters (ckf, akf) from free-motion recordings
    /// without contact: velocity noise, torque-vs-model noise per moving-average period,
    /// the AKF's period and switching threshold, the wrench random walk (load it with
    /// --calibration on estimate, run and the estimator service).
    Calibrate {
        #[command(flatten)]
        robot: RobotArgs,
        /// Free-motion recordings (CSV or MCAP), all at one rate.
        #[arg(long, num_args = 1.., required = true)]
        input: Vec<PathBuf>,
        /// Output calibration TOML.
        #[arg(short = 'o', long)]
        output: PathBuf,
        #[command(flatten)]
        args: wrenchflow::calibrate::CalibrateArgs,
    },
    /// Safety operations.
    Safety {
        #[command(subcommand)]
        command: SafetyCommand,
    },
    /// Live view of a running graph: safety state, active and shadow estimators with
    /// their disagreement, wrench, per-stage latency; --json: one object per sample.
    Monitor {
        #[command(flatten)]
        zenoh: ZenohArgs,
        /// The robot's name on the wire [default: the one robot whose graph is running].
        #[arg(long = "name", value_name = "NAME")]
        robot: Option<String>,
        /// One JSON object per active sample (seq, estimator, wrench, tau_ext, safety, stamps).
        #[arg(long)]
        json: bool,
        /// Stop after this many active samples.
        #[arg(long)]
        count: Option<u64>,
        /// Stop after this many seconds.
        #[arg(long)]
        duration: Option<f64>,
        /// Refresh period of the text view, ms.
        #[arg(long, default_value_t = 250)]
        refresh_ms: u64,
    },
    /// Web dashboard of a running graph: live plots over a WebSocket, swap buttons.
    Dashboard {
        /// Zenoh flags as elsewhere, except that the Zenoh listen endpoint is
        /// --zenoh-listen: --listen is the page's address.
        #[command(flatten)]
        zenoh: wrenchflow_observe::dashboard::DashboardZenohArgs,
        /// HTTP address to serve the page on, e.g. 127.0.0.1:8080 (port 0: any free port).
        #[arg(long = "listen", value_name = "ADDR", default_value = "127.0.0.1:8080")]
        listen_http: std::net::SocketAddr,
        /// The robot's name on the wire [default: the one robot whose graph is running].
        #[arg(long = "name", value_name = "NAME")]
        robot: Option<String>,
        /// How long a swap waits for the wrench mapper's reply, ms.
        #[arg(long, default_value_t = 3000)]
        swap_timeout_ms: u64,
    },
    /// Record every sample of wf/{robot}/** into an MCAP file (protobuf schemas embedded).
    Record {
        #[command(flatten)]
        zenoh: ZenohArgs,
        /// The robot's name on the wire (default: every robot, wf/**).
        #[arg(long = "name", value_name = "NAME")]
        robot: Option<String>,
        /// The MCAP file, or a directory (existing, or ending in `/`): a new
        /// `{name}-{unix ms}.mcap` in it per run, so a restart never overwrites one.
        #[arg(short = 'o', long)]
        output: PathBuf,
        /// Flush the open chunk at least this often, ms (bounds what a kill -9 loses).
        #[arg(long, default_value_t = 200)]
        flush_ms: u64,
        /// Stop after this many seconds (default: until interrupted).
        #[arg(long)]
        duration: Option<f64>,
        /// Record only these key expressions under wf/{name}/ (repeatable), e.g.
        /// `joint_state`, `safety/**` [default: `**`, everything].
        #[arg(long = "key", value_name = "KEYEXPR")]
        keys: Vec<String>,
        /// Go on in a new file once the current one holds this many MB: the parts are
        /// `{stem}_0000.mcap`, `{stem}_0001.mcap`, … beside -o, each a whole MCAP file
        /// (0: one file).
        #[arg(long, value_name = "MB", default_value_t = 0.0)]
        split_mb: f64,
    },
    /// Make another running estimator instance active, at a sample boundary. The wrench
    /// mapper refuses one that is not running, not warmed up or unhealthy (exit code 2).
    Swap {
        #[command(flatten)]
        zenoh: ZenohArgs,
        /// The robot's name on the wire [default: the only robot running, from its liveliness tokens].
        #[arg(long = "name", value_name = "NAME")]
        robot: Option<String>,
        /// Id of the estimator instance to make active.
        #[arg(long)]
        to: String,
        /// How long to wait for the mapper, s.
        #[arg(long, default_value_t = 3.0)]
        timeout: f64,
    },
}

#[derive(Subcommand, Debug)]
enum BenchCommand {
    /// The graph as processes, the simulator at --rate, `wrenchflow record` on everything,
    /// for --minutes: no joint state lost, the active wrench's holes explained by the
    /// stages' counters, every process's resident memory flat (growth after the first
    /// minute), the rate held, no protective stop; a table, exit code 1 when a bar is missed.
    Soak(wrenchflow::soak::SoakArgs),
    /// The graph's latency against a bare Zenoh relay chain of the same shape, in one run:
    /// N rounds, each the graph as processes, the bare chain and the graph in one process;
    /// per hop, per stage and end to end (drive sample → safety decision, → joint
    /// command): p50, p99, p99.9, max, the ratio to the bare chain, CPU per process.
    Latency(wrenchflow::latency::LatencyArgs),
    /// One link of `bench latency`'s bare chain (started by it).
    #[command(hide = true)]
    Relay(wrenchflow::latency::RelayArgs),
}

#[derive(Subcommand, Debug)]
enum CertsCommand {
    /// A new CA in DIR and every identity: drive-bridge, dynamics, estimator, wrench-mapper,
    /// safety-monitor, force-controller, hub, operator, monitor.
    Init {
        dir: PathBuf,
        #[command(flatten)]
        args: wrenchflow::certs::CertsArgs,
    },
    /// Re-issue identities under DIR's CA (renewal; keys are new, the CA stays).
    Issue {
        dir: PathBuf,
        #[arg(required = true)]
        identities: Vec<String>,
        #[command(flatten)]
        args: wrenchflow::certs::CertsArgs,
    },
    /// One identity's files for one machine or container: the CA certificate, its
    /// certificate and key, its Zenoh config (paths as that machine sees OUT: --mount).
    Export {
        dir: PathBuf,
        identity: String,
        #[arg(long, value_name = "OUT")]
        out: PathBuf,
        #[command(flatten)]
        args: wrenchflow::certs::CertsArgs,
    },
}

#[derive(Subcommand, Debug)]
enum DeployCommand {
    /// The docker-compose file of a graph: one service per stage instance, the router,
    /// the dashboard and the recorders, on the networks `cell` and `pc`.
    Compose {
        /// The graph file (its `[deploy]` section places the stages).
        #[arg(long, value_name = "FILE", default_value = "graphs/deploy.toml")]
        graph: PathBuf,
        /// Compare with this compose file instead of printing; exit 1 when they differ.
        #[arg(long, value_name = "FILE")]
        check: Option<PathBuf>,
    },
}

#[derive(Subcommand, Debug)]
enum SafetyCommand {
    /// Clear a latched protective stop — accepted only when every condition is clear.
    Reset {
        #[command(flatten)]
        zenoh: ZenohArgs,
        /// The robot's name on the wire [default: the only robot running, from its liveliness tokens].
        #[arg(long)]
        name: Option<String>,
        /// Why the stop may be cleared (logged with the event).
        #[arg(long)]
        reason: String,
    },
}

#[tokio::main]
async fn main() -> std::process::ExitCode {
    init_tracing();
    wrenchflow_bus::exit_code(run(Cli::parse()).await)
}

async fn run(cli: Cli) -> anyhow::Result<()> {
    match cli.command {
        Command::Model { robot, input, output } => {
            let robot = robot.load()?;
            let n = wrenchflow_offline::model_csv::run_model_csv(&robot, &input, &output).map_err(|e| anyhow::anyhow!("{e}"))?;
            eprintln!("wrote {n} rows to {}", output.display());
        }
        Command::Estimate { robot: robot_args, pipeline, input, output } => {
            let robot = robot_args.load()?;
            let outcome = wrenchflow::estimate::estimate(&robot, &robot_args.wire_name(&robot), &pipeline, &input)?;
            wrenchflow::estimate::write(&output, &outcome)?;
            eprintln!("wrote {} rows to {}", outcome.rows.len(), output.display());
            if !outcome.rejected.is_empty() {
                eprintln!("{} samples rejected; first: {}", outcome.rejected.len(), outcome.rejected[0]);
            }
        }
        Command::Eval { input, estimate, output, from, to, no_contact } => {
            let opts = wrenchflow_offline::eval::EvalOptions { from, to, no_contact, ..Default::default() };
            let report = wrenchflow_offline::eval::evaluate(&input, &estimate, &opts).map_err(|e| anyhow::anyhow!("{e}"))?;
            outln!("{report}");
            let dir = output.unwrap_or_else(|| {
                let stem = estimate.file_stem().and_then(|s| s.to_str()).unwrap_or("estimate");
                estimate.with_file_name(format!("{stem}_eval"))
            });
            report.write_outputs(&dir).map_err(|e| anyhow::anyhow!("{}: {e}", dir.display()))?;
            outln!("report: {}/report.json, plots: {}/wrench.svg, {}/scatter.svg", dir.display(), dir.display(), dir.display());
        }
        Command::Compare { robot, compare } => {
            let c = wrenchflow::compare::compare(&robot, &compare)?;
            outln!("{}", c.report);
            outln!("{}", c.costs);
            let dir = wrenchflow::compare::output_dir(&compare);
            c.write_outputs(&dir).map_err(|e| anyhow::anyhow!("{e}"))?;
            outln!("wrote {}/compare.json, compare.md, cost.json and {} plot(s)", dir.display(), c.plots.len());
            let failed: usize = c.report.summary.iter().map(|s| s.failed).sum();
            if failed > 0 {
                eprintln!("{failed} estimator run(s) failed (see the table)");
                std::process::exit(1);
            }
        }
        Command::Run {
            robot: robot_args,
            pipeline,
            replay,
            rtde,
            rtde_dashboard,
            rtde_frequency,
            duration,
            output,
            speed,
            fast,
            port,
            in_process,
            with_controller,
        } => {
            let robot = robot_args.load()?;
            let opts = wrenchflow::run::RunOptions {
                speed,
                fast,
                base_port: port,
                force_controller: with_controller,
                timeout: Duration::from_secs(3600),
                in_process,
            };
            let outcome = match replay {
                Some(replay) => wrenchflow::run::run(&robot_args, &robot, &pipeline, &replay, &opts).await?,
                None => {
                    let bridge =
                        wrenchflow_drive_bridge::BridgeArgs { rtde, rtde_dashboard, rtde_frequency, duration, ..Default::default() };
                    wrenchflow::run::run_live(&robot_args, &robot, &pipeline, bridge, &opts).await?
                }
            };
            wrenchflow::estimate::write(&output, &outcome)?;
            eprintln!("wrote {} rows to {} ({} rejected)", outcome.rows.len(), output.display(), outcome.rejected.len());
        }
        Command::Up { graph, args, in_process, print, secure } => {
            let mut g = match graph {
                Some(path) => {
                    if args.robot != RobotArgs::default() || args.looping {
                        anyhow::bail!("--graph: the file names the robot and the source; give them there");
                    }
                    wrenchflow::graph::Graph::load(&path)?
                }
                None => args.graph()?,
            };
            if let Some(p) = args.port {
                g.base_port = p;
            }
            if secure.is_some() {
                g.secure = secure;
            }
            if print {
                print!("{}", g.to_toml()?);
                return Ok(());
            }
            let shutdown = CancellationToken::new();
            cancel_on_signal(shutdown.clone());
            wrenchflow::up::up(&g, in_process, shutdown).await?;
        }
        Command::UrReplay(args) => {
            let shutdown = CancellationToken::new();
            cancel_on_signal(shutdown.clone());
            wrenchflow::ur_replay::serve(&args, shutdown).await?;
        }
        Command::Bench { command: Some(BenchCommand::Soak(args)), .. } => {
            let shutdown = CancellationToken::new();
            cancel_on_signal(shutdown.clone());
            let report = wrenchflow::soak::soak(&args, shutdown).await?;
            outln!("{report}");
            if !report.passed() {
                std::process::exit(1);
            }
        }
        Command::Bench { command: Some(BenchCommand::Latency(args)), .. } => {
            let shutdown = CancellationToken::new();
            cancel_on_signal(shutdown.clone());
            let report = wrenchflow::latency::latency(&args, shutdown).await?;
            if args.json {
                outln!("{}", report.to_json());
            } else {
                outln!("{report}");
            }
        }
        Command::Bench { command: Some(BenchCommand::Relay(args)), .. } => {
            let shutdown = CancellationToken::new();
            cancel_on_signal(shutdown.clone());
            wrenchflow::latency::relay(&args, shutdown).await?;
        }
        Command::Bench { command: None, graph, input, passes } => {
            let g = wrenchflow::graph::Graph::load(&graph)?;
            let input = match input.or_else(|| g.drive_bridge.replay.clone()) {
                Some(p) => p,
                None => anyhow::bail!("--input: {} replays no recording; give one for its robot", graph.display()),
            };
            let rate = g.dynamics.rate;
            let rows = wrenchflow::bench::bench(&g, &input, passes)?;
            outln!("step cost per sample on {} ({} passes), µs; load at {rate} Hz", input.display(), passes);
            outln!("{:<32} {:>8} {:>8} {:>8} {:>9} {:>8}", "stage", "mean", "p50", "p99", "max", "load");
            for r in &rows {
                outln!(
                    "{:<32} {:>8.2} {:>8.2} {:>8.2} {:>9.1} {:>7.2}%",
                    r.stage,
                    r.mean_us,
                    r.p50_us,
                    r.p99_us,
                    r.max_us,
                    r.load_percent(rate)
                );
            }
        }
        Command::Certs { command: CertsCommand::Init { dir, args } } => {
            for f in wrenchflow::certs::init(&dir, &args)? {
                outln!("{}", f.display());
            }
            eprintln!("keys in {} are secret (mode 0600); ca-key.pem signs new identities: keep it off the robot's network", dir.display());
        }
        Command::Certs { command: CertsCommand::Issue { dir, identities, args } } => {
            wrenchflow::certs::reissue(&dir, &identities, &args)?;
            eprintln!("issued {} under {}/ca.pem; restart the processes that use them", identities.join(", "), dir.display());
        }
        Command::Certs { command: CertsCommand::Export { dir, identity, out, args } } => {
            wrenchflow::certs::export(&dir, &identity, &out, &args)?;
            eprintln!("{identity}'s files in {}", out.display());
        }
        Command::Deploy { command: DeployCommand::Compose { graph, check } } => {
            let text = wrenchflow::deploy::compose(&wrenchflow::graph::Graph::load(&graph)?)?;
            match check {
                None => print!("{text}"),
                Some(path) => {
                    let have = std::fs::read_to_string(&path).map_err(|e| anyhow::anyhow!("{}: {e}", path.display()))?;
                    if have != text {
                        eprintln!(
                            "{} differs from the compose file of {}: regenerate it with `wrenchflow deploy compose --graph {} > {}`",
                            path.display(),
                            graph.display(),
                            graph.display(),
                            path.display()
                        );
                        std::process::exit(1);
                    }
                    eprintln!("{} is the compose file of {}", path.display(), graph.display());
                }
            }
        }
        Command::Demo { keep_running, port, contact_s, setpoint, secure } => {
            let opts = wrenchflow::demo::DemoOptions { base_port: port, keep_running, contact_s, setpoint_n: setpoint, secure };
            if !wrenchflow::demo::demo(&opts).await? {
                std::process::exit(1);
            }
        }
        Command::Identify(args) => wrenchflow::identify::run(&args)?,
        Command::Train(cmd) => wrenchflow::train::run(cmd)?,
        Command::Calibrate { robot: robot_args, input, output, args } => {
            let robot = robot_args.load()?;
            let report = wrenchflow::calibrate::calibrate(&robot, &robot_args.wire_name(&robot), &input, &args)?;
            outln!("{report}");
            let cmd: Vec<String> = std::env::args().collect();
            report
                .calibration
                .save(
                    &output,
                    &format!(
                        "# Kalman filter noise calibration (wrenchflow calibrate; paper 001 §3.2–3.4)\n# Produced by: {}\n",
                        cmd.join(" ")
                    ),
                )
                .map_err(|e| anyhow::anyhow!(e))?;
            outln!("wrote {}", output.display());
        }
        Command::Safety { command: SafetyCommand::Reset { zenoh, name, reason } } => {
            let session = open_session(&zenoh.or_local_hub()).await?;
            let robot_name = match name {
                Some(n) => n,
                None => wrenchflow_bus::swap::single_robot(&session, Duration::from_secs(3)).await.map_err(|e| anyhow::anyhow!(e))?,
            };
            let reply = wrenchflow_safety_monitor::reset(&session, &robot_name, &reason).await?;
            outln!("{reply}");
        }
        Command::Swap { zenoh, robot, to, timeout } => {
            if !(timeout.is_finite() && timeout > 0.0) {
                anyhow::bail!("--timeout must be a positive number of seconds, got {timeout}");
            }
            let session = open_session(&zenoh.or_local_hub()).await?;
            let t = Duration::from_secs_f64(timeout);
            let robot = match robot {
                Some(r) => r,
                None => wrenchflow_bus::swap::single_robot(&session, t).await.map_err(|e| anyhow::anyhow!(e))?,
            };
            match wrenchflow_bus::swap::request(&session, &robot, &to, t).await {
                Ok(reply) => outln!("{reply}"),
                Err(e) => {
                    eprintln!("{e}");
                    std::process::exit(2);
                }
            }
        }
        Command::Monitor { zenoh, robot, json, count, duration, refresh_ms } => {
            let session = open_session(&zenoh.or_local_hub()).await?;
            let shutdown = CancellationToken::new();
            cancel_on_signal(shutdown.clone());
            let opts = wrenchflow_observe::monitor::MonitorOptions {
                robot,
                json,
                count,
                duration: duration.map(Duration::from_secs_f64),
                refresh: Duration::from_millis(refresh_ms),
            };
            wrenchflow_observe::monitor::monitor(session, opts, shutdown).await?;
        }
        Command::Dashboard { zenoh, listen_http, robot, swap_timeout_ms } => {
            let session = open_session(&zenoh.into_zenoh_args().or_local_hub()).await?;
            let shutdown = CancellationToken::new();
            cancel_on_signal(shutdown.clone());
            let opts = wrenchflow_observe::dashboard::DashboardOptions {
                listen: listen_http,
                robot,
                swap_timeout: Duration::from_millis(swap_timeout_ms),
            };
            wrenchflow_observe::dashboard::dashboard(session, opts, shutdown).await?;
        }
        Command::Record { zenoh, robot, output, flush_ms, duration, keys, split_mb } => {
            if !(split_mb.is_finite() && split_mb >= 0.0) {
                anyhow::bail!("--split-mb must be a non-negative number of MB (0: one file), got {split_mb}");
            }
            let session = open_session(&zenoh.or_local_hub()).await?;
            let shutdown = CancellationToken::new();
            cancel_on_signal(shutdown.clone());
            let config = wrenchflow::record::RecordConfig {
                robot,
                output,
                flush_interval: Duration::from_millis(flush_ms),
                duration: duration.map(Duration::from_secs_f64),
                keys,
                split_bytes: (split_mb * 1e6) as u64,
            };
            let report = wrenchflow::record::record(session, config, shutdown).await?;
            eprintln!("recorded {} messages ({} on unknown keys skipped)", report.messages, report.skipped_unknown_key);
        }
    }
    Ok(())
}
