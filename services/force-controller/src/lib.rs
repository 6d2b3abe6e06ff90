//! force-controller: Wrench (active estimator) + SafetyState → JointCommand.
//!
//! A shell around `wrenchflow_core::control::HybridController`: one JointCommand on
//! `wf/{robot}/cmd/joint` per wrench sample on `wf/{robot}/wrench`, so it runs at the
//! drive rate. Nothing is published while the controller holds (protective stop, stale
//! or invalid wrench, estimator warming up): the drive keeps its last target.
//!
//! Fail safe: unless started with `--no-safety`, the controller moves only while the
//! latest `wf/{robot}/safety/state` says RUNNING and is younger than `--safety-timeout`;
//! a stop id that changed between two states (a stop raised and reset in between) also
//! forces a re-approach.

use std::time::{Duration, Instant};

use serde::{Deserialize, Serialize};
use wrenchflow_bus::zenoh::Session;
use wrenchflow_bus::{decode, serve, subscribe, Admitted, CancellationToken, Inbox, Node, Pub, Qos, Service};
use wrenchflow_core::control::{Axis, AxisSet, ControllerConfig, HoldReason, HybridController, Outcome};
use wrenchflow_core::keys::stage;
use wrenchflow_core::model::Robot;
use wrenchflow_core::msg::{SafetyState, Wrench};
use wrenchflow_core::stage::{Stage, StageContext, StageError};
use wrenchflow_core::time::now_ns;

/// Everything `run` needs besides the session and the robot.
#[derive(Debug, Clone)]
pub struct ForceControllerConfig {
    /// Robot name on the wire (wf/{robot}/...).
    pub robot: String,
    pub instance: String,
    pub controller: ControllerConfig,
    /// `Some(t)`: move only while a RUNNING SafetyState younger than `t` is known.
    /// `None`: no safety monitor is required (tests, benches).
    pub safety_timeout: Option<Duration>,
    /// Stop after this long (from the first command).
    pub duration: Option<Duration>,
}

/// The force controller's own flags.
#[derive(clap::Args, Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct ForceControllerArgs {
    /// Force set-point(s) the tool applies, N (N·m on rotation axes): one per axis of
    /// --axes in the same order, or one value for all of them.
    #[arg(long, value_delimiter = ',', default_value = "40", allow_negative_numbers = true)]
    pub setpoint: Vec<f64>,
    /// Force-controlled axes of the tool frame: comma list of x,y,z,rx,ry,rz.
    #[arg(long, default_value = "z")]
    pub axes: String,
    /// Force PI proportional gain, (m/s)/N [default: 1.33e-3, a 2 rad/s crossover on the UR5's 1.5e3 N/m].
    #[arg(long)]
    pub kp: Option<f64>,
    /// Force PI integral gain, (m/s²)/N [default: kp · 0.5 /s, the PI zero at a quarter of the crossover].
    #[arg(long)]
    pub ki: Option<f64>,
    /// Path cruise speed, m/s.
    #[arg(long, default_value_t = 0.1)]
    pub speed: f64,
    /// Path length, m (contact point → +stroke → back, repeated).
    #[arg(long, default_value_t = 0.2)]
    pub stroke: f64,
    /// Tool-frame axis of the back-and-forth line (x, y or z; not a force axis).
    #[arg(long, default_value = "x")]
    pub path_axis: String,
    /// Speed along the set-point direction until contact, m/s.
    #[arg(long, default_value_t = 0.01)]
    pub approach_speed: f64,
    /// |F| on the force axes that ends the approach, N.
    #[arg(long, default_value_t = 5.0)]
    pub contact_threshold: f64,
    /// Nominal wrench rate, Hz (time step of the first sample after a restart).
    #[arg(long, default_value_t = 1000.0)]
    pub rate: f64,
    /// Hold when the last RUNNING safety state is older than this, s.
    #[arg(long, default_value_t = 0.5)]
    pub safety_timeout: f64,
    /// Move without a safety monitor (no SafetyState required). Not for real arms.
    #[arg(long)]
    pub no_safety: bool,
    /// Stop after this many seconds (from the first command).
    #[arg(long, value_name = "SECS")]
    pub duration: Option<f64>,
    /// Instance id (status, liveliness).
    #[arg(long, default_value = "main")]
    pub id: String,
}

impl Default for ForceControllerArgs {
    fn default() -> Self {
        ForceControllerArgs {
            setpoint: vec![40.0],
            axes: "z".into(),
            kp: None,
            ki: None,
            speed: 0.1,
            stroke: 0.2,
            path_axis: "x".into(),
            approach_speed: 0.01,
            contact_threshold: 5.0,
            rate: 1000.0,
            safety_timeout: 0.5,
            no_safety: false,
            duration: None,
            id: "main".into(),
        }
    }
}

impl ForceControllerArgs {
    /// The controller configuration the flags describe; errors name the flag.
    pub fn controller_config(&self) -> anyhow::Result<ControllerConfig> {
        let mut c = ControllerConfig::default();
        let order: Vec<Axis> = self
            .axes
            .split(',')
            .filter(|p| !p.trim().is_empty())
            .map(|p| p.parse::<Axis>())
            .collect::<Result<_, _>>()
            .map_err(|e| anyhow::anyhow!("--axes {}: {e}", self.axes))?;
        let set: AxisSet = self.axes.parse().map_err(|e| anyhow::anyhow!("--axes {}: {e}", self.axes))?;
        let values: Vec<f64> = match self.setpoint.len() {
            1 => vec![self.setpoint[0]; order.len()],
            k if k == order.len() => self.setpoint.clone(),
            k => anyhow::bail!("--setpoint has {k} values for {} axes ({})", order.len(), self.axes),
        };
        c.force_axes = set;
        c.setpoint = [0.0; 6];
        for (a, v) in order.iter().zip(values) {
            c.setpoint[a.index()] = v;
        }
        if let Some(kp) = self.kp {
            c.force_gains.kp = kp;
        }
        if let Some(ki) = self.ki {
            c.force_gains.ki = ki;
        }
        c.speed = self.speed;
        c.stroke = self.stroke;
        c.path_axis = self.path_axis.parse().map_err(|e| anyhow::anyhow!("--path-axis: {e}"))?;
        c.approach_speed = self.approach_speed;
        c.contact_threshold = self.contact_threshold;
        if !(self.rate.is_finite() && self.rate > 0.0) {
            anyhow::bail!("--rate must be a positive number of Hz, got {}", self.rate);
        }
        c.period = 1.0 / self.rate;
        c.validate().map_err(|e| anyhow::anyhow!("force controller: {e}"))?;
        Ok(c)
    }

    pub fn build(&self, wire_name: &str) -> anyhow::Result<ForceControllerConfig> {
        let secs = |name: &str, v: f64| -> anyhow::Result<Duration> {
            if v.is_finite() && v > 0.0 {
                Ok(Duration::from_secs_f64(v))
            } else {
                anyhow::bail!("{name} must be a positive number of seconds, got {v}")
            }
        };
        Ok(ForceControllerConfig {
            robot: wire_name.to_string(),
            instance: self.id.clone(),
            controller: self.controller_config()?,
            safety_timeout: if self.no_safety { None } else { Some(secs("--safety-timeout", self.safety_timeout)?) },
            duration: self.duration.map(|d| secs("--duration", d)).transpose()?,
        })
    }
}

/// The force-controller stage.
pub struct ForceController {
    pub config: ForceControllerConfig,
    pub controller: HybridController,
}

impl ForceController {
    pub fn new(config: ForceControllerConfig, robot: &Robot) -> Result<Self, StageError> {
        let mut controller =
            HybridController::new(robot, config.controller.clone()).map_err(|e| StageError::invalid(format!("force controller: {e}")))?;
        // Nothing moves until the monitor says RUNNING.
        controller.require_safety_state(config.safety_timeout.map(|t| t.as_secs_f64()));
        Ok(ForceController { config, controller })
    }
}

impl Stage for ForceController {
    const NAME: &'static str = stage::FORCE_CONTROLLER;
    const ABOUT: &'static str =
        "Wrench + SafetyState → JointCommand: hybrid position/force control (PI force law, back-and-forth path, DLS IK)";
    const UNIQUE: bool = true;
    type Args = ForceControllerArgs;

    fn build(args: &ForceControllerArgs, ctx: &StageContext) -> Result<Self, StageError> {
        let config = args.build(&ctx.name).map_err(StageError::invalid)?;
        ForceController::new(config, ctx.robot(Self::NAME)?)
    }
    fn instance(&self) -> &str {
        &self.config.instance
    }
    fn detail(&self) -> String {
        let c = self.controller.config();
        format!(
            "axes={} setpoint={:?} kp={:.3e} ki={:.3e} path={} stroke={} m speed={} m/s safety={}",
            c.force_axes,
            c.force_axes.iter().map(|a| c.setpoint[a.index()]).collect::<Vec<_>>(),
            c.force_gains.kp,
            c.force_gains.ki,
            c.path_axis,
            c.stroke,
            c.speed,
            if self.config.safety_timeout.is_some() { "required" } else { "off" }
        )
    }
}

impl Service for ForceController {
    async fn run(self, node: Node, shutdown: CancellationToken) -> anyhow::Result<()> {
        control(self, node, shutdown).await
    }
}

/// Serves a controller of `config` for `robot` on `session` until `shutdown` (or
/// `config.duration`).
pub async fn run(session: Session, config: ForceControllerConfig, robot: Robot, shutdown: CancellationToken) -> anyhow::Result<()> {
    let ctx = StageContext { name: config.robot.clone(), robot: None };
    serve(session, ForceController::new(config, &robot)?, &ctx, shutdown).await
}

async fn control(stage: ForceController, node: Node, shutdown: CancellationToken) -> anyhow::Result<()> {
    let describe = stage.detail();
    let ForceController { config, controller: mut ctrl } = stage;
    let (session, keys, status) = (&node.session, &node.keys, &node.status);
    // The gate's clock.
    let origin = Instant::now();
    let mono = move || origin.elapsed().as_secs_f64();
    let mut out = Pub::declare(session, keys.cmd_joint(), Qos::Data).await?;
    let wrench_sub = subscribe(session, keys.wrench()).await?;
    let safety_sub = subscribe(session, keys.safety_state()).await?;
    let _token = node.alive().await?;
    if config.safety_timeout.is_none() {
        tracing::warn!("force-controller running without a safety monitor (--no-safety)");
    }
    let mut inbox = Inbox::new(status.clone());
    let mut started: Option<Instant> = None;
    let mut holds = [0u64; 4];
    let mut n_steps = 0u64;
    tracing::info!(%describe, "force-controller up");

    loop {
        let deadline = async {
            match (config.duration, started) {
                (Some(d), Some(t0)) => tokio::time::sleep_until((t0 + d).into()).await,
                _ => std::future::pending::<()>().await,
            }
        };
        tokio::select! {
            _ = shutdown.cancelled() => break,
            _ = deadline => {
                tracing::info!("force-controller: --duration reached");
                break;
            }
            s = safety_sub.recv_async() => {
                let Ok(s) = s else { break };
                let key = s.key_expr().to_string();
                match decode::<SafetyState>(&key, &s.payload().to_bytes()) {
                    Ok(st) => ctrl.on_safety_state(&st, mono()),
                    Err(e) => status.reject("malformed_safety", e),
                }
            }
            s = wrench_sub.recv_async() => {
                let Ok(s) = s else { break };
                let received = now_ns();
                let Ok(Admitted { msg: w, seq, .. }) = inbox.admit_sample::<Wrench>(&s, received) else { continue };
                ctrl.check_safety_state(mono());
                let t0 = Instant::now();
                let outcome = ctrl.step_wrench(&w);
                status.step_cost(t0.elapsed().as_secs_f64());
                n_steps += 1;
                match outcome {
                    Ok(Outcome::Command) => {
                        let mut h = w.header.clone();
                        if let Some(h) = h.as_mut() {
                            node.stamp(h, received);
                        }
                        let cmd = ctrl.joint_command(h, stage::FORCE_CONTROLLER);
                        out.put(&cmd).await?;
                        status.sample_out();
                        started.get_or_insert_with(Instant::now);
                    }
                    Ok(Outcome::Hold(r)) => {
                        holds[match r {
                            HoldReason::Stopped => 0,
                            HoldReason::NotWarmedUp => 1,
                            HoldReason::Stale => 2,
                            HoldReason::Invalid => 3,
                        }] += 1;
                    }
                    Err(e) => status.reject(e.cause(), format!("{} seq {seq}: {e}", s.key_expr())),
                }
                if n_steps % 100 == 1 {
                    status.set_detail(format!(
                        "{} | {describe} | holds stopped={} not_warmed_up={} stale={} invalid={}",
                        ctrl.summary(), holds[0], holds[1], holds[2], holds[3]
                    ));
                }
            }
        }
    }
    Ok(())
}
