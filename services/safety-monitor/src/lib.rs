//! safety-monitor: watches the active wrench, the estimators' joint torques and the
//! liveliness of every stage, and latches a protective stop (paper 003: |F| > 35 N for
//! 10 ms). A shell around `wrenchflow_core::safety::SafetyMonitor`: the rules live there.
//!
//! On the wire:
//! - `safety/state`: SafetyState for every wrench sample and every heartbeat period —
//!   the drive bridge holds by itself when it stops arriving;
//! - `safety/stop`: StopCommand{stop: true} when a stop latches, StopCommand{stop: false}
//!   after a granted reset, each repeated every heartbeat until the bridge acknowledges;
//! - `safety/events`: a SafetyState whose `last_event` is the new event (stop, refused
//!   reset, reset), the schema the recorder expects on that key;
//! - `safety/reset`: queryable, payload = the operator's reason.
//!
//! An orderly end — the drive bridge's `source/end`, or this monitor's own shutdown —
//! latches a stop with that cause, logged at info: what follows is not a fault.

use std::time::{Duration, Instant};

use serde::{Deserialize, Serialize};
use wrenchflow_bus::{
    decode, serve, subscribe, subscribe_latest, text, CancellationToken, Node, Pub, Qos, RobotArgs, Service, StatusHandle,
};
use wrenchflow_core::keys::{stage, Keys};
use wrenchflow_core::model::Robot;
use wrenchflow_core::msg::{ActiveEstimator, ExternalTorque, Header, SafetyEvent, SourceEnd, StopAck, StopCause, Wrench};
use wrenchflow_core::safety::{
    body_regions, cause_name, default_required_stages, is_orderly_end, CollisionRule, JointTorqueRule, MonitorConfig, Now, ResetOutcome,
    SafetyMonitor,
};
use wrenchflow_core::stage::{to_argv, Stage, StageContext, StageError};
use wrenchflow_core::time::now_ns;
use zenoh::sample::SampleKind;
use zenoh::Session;

/// Everything `run` needs.
#[derive(Debug, Clone, PartialEq)]
pub struct SafetyConfig {
    /// Robot name in key expressions.
    pub robot: String,
    pub instance: String,
    pub monitor: MonitorConfig,
    /// Period of the SafetyState heartbeat, of the staleness check and of the repeat of
    /// an unacknowledged stop order.
    pub heartbeat: Duration,
}

impl SafetyConfig {
    /// Defaults of paper 003 for a robot name.
    pub fn new(robot: &str) -> Self {
        SafetyConfig {
            robot: robot.to_string(),
            instance: "main".to_string(),
            monitor: MonitorConfig::default(),
            heartbeat: Duration::from_millis(10),
        }
    }
}

/// The safety monitor's own flags.
#[derive(clap::Args, Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct SafetyArgs {
    /// Force limit, N [default: the limit of --region, 35 N for neck_front].
    #[arg(long, value_name = "N", conflicts_with = "region")]
    pub force_limit: Option<f64>,
    /// Body region of ISO/TS 15066 / BG-BGIA (paper 003, Table 6) the force limit comes
    /// from: skull, face, neck_sides, neck_front, shoulder, chest, arm, leg.
    #[arg(long, value_name = "NAME")]
    pub region: Option<String>,
    /// How long a limit must be exceeded continuously (source time) to stop, ms.
    #[arg(long, value_name = "MS", default_value_t = 10.0)]
    pub persistence_ms: f64,
    /// Joint external-torque limit, N·m: one value for every joint or one per joint
    /// (repeatable or a comma list). Overrides --joint-torque-fraction.
    #[arg(long, value_name = "NM", value_delimiter = ',')]
    pub joint_torque_limit: Vec<f64>,
    /// Without --joint-torque-limit: this fraction of the robot's joint torque limits
    /// (needs --robot; 0 disables the joint torque rule).
    #[arg(long, value_name = "F", default_value_t = 0.25)]
    pub joint_torque_fraction: f64,
    /// Stop when no wrench sample arrives for this long, ms (tolerates non-RT scheduling).
    #[arg(long, value_name = "MS", default_value_t = 50.0)]
    pub deadline_ms: f64,
    /// Stop when a wrench sample arrives more than this long after the drive bridge
    /// stamped it (or stamped this far ahead of this host's clock: the hosts' clocks must
    /// agree, by NTP or PTP), ms; 0 disables it [default: --deadline-ms, so the oldest
    /// force judged is as old as the longest silence tolerated; 0 under a `--fast` bridge].
    #[arg(long, value_name = "MS")]
    pub max_age_ms: Option<f64>,
    /// Largest tolerated number of missing sequence numbers.
    #[arg(long, value_name = "N", default_value_t = 5)]
    pub seq_tolerance: u64,
    /// From start-up, how long the first wrench and the required stages may take, ms.
    #[arg(long, value_name = "MS", default_value_t = 10000.0)]
    pub startup_grace_ms: f64,
    /// Stage that must keep a liveliness token (repeatable or comma list; `none` for
    /// none) [default: drive-bridge,dynamics,wrench-mapper,estimator].
    #[arg(long = "require-stage", value_name = "STAGE", value_delimiter = ',')]
    pub require_stage: Vec<String>,
    /// Heartbeat / stop-order repeat period, ms.
    #[arg(long, value_name = "MS", default_value_t = 10.0)]
    pub heartbeat_ms: f64,
    /// Instance id (status, liveliness).
    #[arg(long, default_value = "main")]
    pub id: String,
}

impl Default for SafetyArgs {
    fn default() -> Self {
        SafetyArgs {
            force_limit: None,
            region: None,
            persistence_ms: 10.0,
            joint_torque_limit: Vec::new(),
            joint_torque_fraction: 0.25,
            deadline_ms: 50.0,
            max_age_ms: None,
            seq_tolerance: 5,
            startup_grace_ms: 10000.0,
            require_stage: Vec::new(),
            heartbeat_ms: 10.0,
            id: "main".to_string(),
        }
    }
}

impl SafetyArgs {
    /// Builds the configuration for the robot of `ctx` (a model gives the default joint
    /// torque limits).
    pub fn config(&self, ctx: &StageContext) -> anyhow::Result<SafetyConfig> {
        self.build(ctx.robot.as_ref(), &ctx.name)
    }

    /// Builds the configuration. `robot` gives the default joint torque limits.
    pub fn build(&self, robot: Option<&Robot>, wire_name: &str) -> anyhow::Result<SafetyConfig> {
        let ms = |name: &str, v: f64, min_exclusive: bool| -> anyhow::Result<f64> {
            if !v.is_finite() || v < 0.0 || (min_exclusive && v == 0.0) {
                anyhow::bail!("--{name} must be a {} number of ms, got {v}", if min_exclusive { "positive" } else { "non-negative" });
            }
            Ok(v / 1e3)
        };
        let persistence_s = ms("persistence-ms", self.persistence_ms, false)?;
        let mut monitor = MonitorConfig::default();
        if let Some(r) = &self.region {
            monitor = monitor.with_region(r).map_err(|e| anyhow::anyhow!("--region: {e}"))?;
        }
        if let Some(f) = self.force_limit {
            monitor.collision.force_limit_n = f;
            monitor.region = "custom".to_string();
        }
        monitor.collision = CollisionRule { persistence_s, ..monitor.collision };
        monitor.collision.validate().map_err(|e| anyhow::anyhow!("--force-limit: {e}"))?;

        monitor.joint_torque = if !self.joint_torque_limit.is_empty() {
            JointTorqueRule { limits: self.joint_torque_limit.clone(), persistence_s }
        } else if self.joint_torque_fraction == 0.0 {
            JointTorqueRule { persistence_s, ..JointTorqueRule::disabled() }
        } else {
            if !(self.joint_torque_fraction.is_finite() && self.joint_torque_fraction > 0.0) {
                anyhow::bail!("--joint-torque-fraction must be a positive number, got {}", self.joint_torque_fraction);
            }
            match robot {
                Some(r) => {
                    let limits: Option<Vec<f64>> = r.config.joints.iter().map(|j| j.torque_limit).collect();
                    match limits {
                        Some(l) if !l.is_empty() => JointTorqueRule::from_torque_limits(&l, self.joint_torque_fraction, persistence_s),
                        _ => {
                            tracing::warn!(
                                "robot {} has no torque limit on every joint: joint torque rule off (give --joint-torque-limit)",
                                r.config.name
                            );
                            JointTorqueRule { persistence_s, ..JointTorqueRule::disabled() }
                        }
                    }
                }
                None => JointTorqueRule { persistence_s, ..JointTorqueRule::disabled() },
            }
        };
        monitor.deadline_s = ms("deadline-ms", self.deadline_ms, true)?;
        monitor.max_age_s = ms("max-age-ms", self.max_age_ms.unwrap_or(self.deadline_ms), false)?;
        monitor.seq_tolerance = self.seq_tolerance;
        monitor.startup_grace_s = ms("startup-grace-ms", self.startup_grace_ms, false)?;
        monitor.required_stages = if self.require_stage.is_empty() {
            default_required_stages()
        } else if self.require_stage.iter().any(|s| s == "none") {
            Vec::new()
        } else {
            self.require_stage.iter().map(|s| s.trim().to_string()).filter(|s| !s.is_empty()).collect()
        };
        monitor.validate().map_err(|e| anyhow::anyhow!("{e}"))?;
        let heartbeat = Duration::from_secs_f64(ms("heartbeat-ms", self.heartbeat_ms, true)?);
        Ok(SafetyConfig { robot: wire_name.to_string(), instance: self.id.clone(), monitor, heartbeat })
    }

    /// The configuration the robot flags and these flags describe.
    pub fn resolve(&self, robot_args: &RobotArgs) -> anyhow::Result<SafetyConfig> {
        self.config(&StageContext::from_args(robot_args)?)
    }

    /// The flags as command-line arguments, to pass on to a child process.
    pub fn to_cli(&self) -> Result<Vec<String>, StageError> {
        to_argv(self)
    }
}

/// The client side of `wrenchflow safety reset --reason TEXT`: asks the monitor of
/// `robot` to reset its stop. Returns its reply ("reset: <reason>", or that nothing was
/// stopped); an error carries the monitor's refusal (which condition is not clear) or
/// says that no monitor answered.
pub async fn reset(session: &Session, robot: &str, reason: &str) -> anyhow::Result<String> {
    let key = Keys::new(robot).safety_reset();
    let replies = session
        .get(key.clone())
        .payload(reason.to_string())
        .timeout(Duration::from_secs(3))
        .await
        .map_err(|e| anyhow::anyhow!("querying {key}: {e}"))?;
    match replies.recv_async().await {
        Ok(reply) => match reply.result() {
            Ok(sample) => Ok(text(sample.payload())),
            Err(err) => anyhow::bail!("{}", text(err.payload())),
        },
        Err(_) => anyhow::bail!("no safety monitor answered on {key} (is one running for robot {robot:?}?)"),
    }
}

/// What the loop publishes, and how it logs.
struct Outputs {
    robot: String,
    instance: String,
    state: Pub,
    stop: Pub,
    events: Pub,
    status: StatusHandle,
}

impl Outputs {
    async fn state(&mut self, mon: &SafetyMonitor, header: Header) -> anyhow::Result<()> {
        let mut st = mon.state();
        st.header = Some(header);
        self.state.put(&st).await
    }

    /// A header for a state that no sample triggered (the heartbeat, an event).
    fn own_header(&self, mon: &SafetyMonitor) -> Header {
        let now = now_ns();
        let mut h = Header::source(&self.robot, mon.last_seq(), now, mon.last_source_time());
        h.push_stamp(stage::SAFETY_MONITOR, &self.instance, now, now);
        h
    }

    /// Logs and publishes an event, then the order it calls for.
    async fn event(&mut self, mon: &SafetyMonitor, ev: SafetyEvent) -> anyhow::Result<()> {
        let cause = StopCause::try_from(ev.cause).unwrap_or(StopCause::Unspecified);
        let name = cause_name(cause);
        match cause {
            StopCause::Reset => tracing::info!(cause = name, stop_id = ev.stop_id, seq = ev.seq, time_ns = ev.time_ns, "{}", ev.detail),
            c if is_orderly_end(c) => {
                tracing::info!(cause = name, stop_id = ev.stop_id, seq = ev.seq, time_ns = ev.time_ns, "holding: {}", ev.detail)
            }
            StopCause::ResetRefused => tracing::warn!(
                cause = name,
                stop_id = ev.stop_id,
                seq = ev.seq,
                time_ns = ev.time_ns,
                values = ?ev.values,
                "{}",
                ev.detail
            ),
            _ => {
                tracing::error!(
                    cause = name,
                    stop_id = ev.stop_id,
                    seq = ev.seq,
                    time_ns = ev.time_ns,
                    values = ?ev.values,
                    "protective stop: {}",
                    ev.detail
                );
                self.status.error(format!("stop {} ({name}): {}", ev.stop_id, ev.detail));
            }
        }
        let mut st = mon.state();
        st.header = Some(self.own_header(mon));
        st.last_event = Some(ev);
        self.events.put(&st).await?;
        self.command(mon).await
    }

    /// Publishes the unacknowledged order, if any (called at once and every heartbeat).
    async fn command(&mut self, mon: &SafetyMonitor) -> anyhow::Result<()> {
        if let Some(cmd) = mon.pending_command() {
            self.stop.put(cmd).await?;
        }
        Ok(())
    }

    fn detail(&self, mon: &SafetyMonitor, ext_dropped: u64) {
        let c = mon.counts();
        let cfg = mon.config();
        self.status.set_detail(format!(
            "mode={} stop_id={} cause={} limit={:.1} N region={} persistence={:.1} ms deadline={:.1} ms max_age={:.1} ms active={} |F|={:.1} N stops={} resets={} refused={} gaps={} dropped={} too_old={} non_finite={} malformed={} ext_torque_late={}",
            if mon.is_stopped() { "protective_stop" } else { "running" },
            mon.stop_id(),
            cause_name(mon.stop_cause()),
            cfg.collision.force_limit_n,
            cfg.region,
            cfg.collision.persistence_s * 1e3,
            cfg.deadline_s * 1e3,
            cfg.max_age_s * 1e3,
            mon.active_estimator(),
            mon.force_norm(),
            c.stops,
            c.resets,
            c.refused_resets,
            c.gaps,
            c.stale_dropped,
            c.too_old,
            c.non_finite,
            c.malformed,
            ext_dropped
        ));
    }
}

/// The newest estimator torques the monitor keeps (64 ms at 4 kHz with one estimator).
const EXT_TORQUE_DEPTH: usize = 256;

/// `wf/{robot}/alive/{stage}/{instance}` → (stage, instance).
fn parse_alive<'a>(prefix: &str, key: &'a str) -> Option<(&'a str, &'a str)> {
    key.strip_prefix(prefix)?.split_once('/')
}

/// The safety-monitor stage.
pub struct SafetyMonitorStage {
    pub config: SafetyConfig,
}

impl Stage for SafetyMonitorStage {
    const NAME: &'static str = stage::SAFETY_MONITOR;
    const ABOUT: &'static str = "Wrench, joint torques and stage liveliness → latched protective stop (|F| > 35 N for 10 ms by default)";
    const UNIQUE: bool = true;
    type Args = SafetyArgs;

    fn build(args: &SafetyArgs, ctx: &StageContext) -> Result<Self, StageError> {
        Ok(SafetyMonitorStage { config: args.config(ctx).map_err(StageError::invalid)? })
    }
    fn instance(&self) -> &str {
        &self.config.instance
    }
}

impl Service for SafetyMonitorStage {
    async fn run(self, node: Node, shutdown: CancellationToken) -> anyhow::Result<()> {
        monitor(node, self.config, shutdown).await
    }
}

/// Serves a monitor of `config` on `session` until `shutdown`.
pub async fn run(session: Session, config: SafetyConfig, shutdown: CancellationToken) -> anyhow::Result<()> {
    let ctx = StageContext { robot: None, name: config.robot.clone() };
    serve(session, SafetyMonitorStage { config }, &ctx, shutdown).await
}

async fn monitor(node: Node, config: SafetyConfig, shutdown: CancellationToken) -> anyhow::Result<()> {
    let (session, keys, status) = (&node.session, &node.keys, &node.status);
    let origin = Instant::now();
    let clock = move || Now::new(origin.elapsed().as_secs_f64(), now_ns());
    let mut mon = SafetyMonitor::new(config.monitor.clone(), clock()).map_err(|e| anyhow::anyhow!("safety config: {e}"))?;
    let cfg = mon.config();
    tracing::info!(
        robot = %config.robot,
        force_limit_n = cfg.collision.force_limit_n,
        region = %cfg.region,
        persistence_ms = cfg.collision.persistence_s * 1e3,
        joint_limits = ?cfg.joint_torque.limits,
        deadline_ms = cfg.deadline_s * 1e3,
        max_age_ms = cfg.max_age_s * 1e3,
        seq_tolerance = cfg.seq_tolerance,
        startup_grace_ms = cfg.startup_grace_s * 1e3,
        required = ?cfg.required_stages,
        "safety monitor starting"
    );
    if body_regions::region(&cfg.region).is_none() {
        tracing::info!(region = %cfg.region, "force limit not taken from a body region");
    }

    let mut out = Outputs {
        robot: config.robot.clone(),
        instance: config.instance.clone(),
        state: Pub::declare(session, keys.safety_state(), Qos::Heartbeat).await?,
        stop: Pub::declare(session, keys.safety_stop(), Qos::Safety).await?,
        events: Pub::declare(session, keys.safety_events(), Qos::Safety).await?,
        status: status.clone(),
    };
    out.detail(&mon, 0);

    let wrench_sub = subscribe(session, keys.wrench()).await?;
    // The estimators' torques are judged here one hop before the wrench that carries the
    // active one's again (its `tau_ext`, under the same rules): a late one is worth nothing
    // and is dropped, oldest first, rather than queued — under load the loop serves the
    // wrench first, and this queue fell 4 096 samples (1 s) behind it in the 4 kHz soak,
    // 3 MB of memory for judgements the wrench had made already.
    let ext_sub = subscribe_latest(session, keys.ext_torque_all(), EXT_TORQUE_DEPTH).await?;
    let ack_sub = subscribe(session, keys.safety_ack()).await?;
    let end_sub = subscribe(session, keys.source_end()).await?;
    let fault_sub = subscribe(session, keys.drive_fault()).await?;
    // The wrench mapper's swaps, fail-overs and losses of the active estimator.
    let active_sub = subscribe(session, keys.swap()).await?;
    // History: stages that were up before the monitor are reported at once.
    let alive_sub = session
        .liveliness()
        .declare_subscriber(keys.alive_all())
        .history(true)
        .with(zenoh::handlers::FifoChannel::new(1024))
        .await
        .map_err(|e| anyhow::anyhow!("declaring liveliness subscriber {}: {e}", keys.alive_all()))?;
    let reset_key = keys.safety_reset();
    let queryable =
        session.declare_queryable(reset_key.clone()).await.map_err(|e| anyhow::anyhow!("declaring queryable {reset_key}: {e}"))?;
    let _token = node.alive().await?;
    let alive_prefix = format!("{}/", keys.alive_all().trim_end_matches("/**"));
    let ext_prefix = format!("{}/", keys.ext_torque_all().trim_end_matches("/*"));

    let mut tick = tokio::time::interval(config.heartbeat);
    tick.set_missed_tick_behavior(tokio::time::MissedTickBehavior::Skip);
    let ticks_per_detail = (Duration::from_millis(500).as_secs_f64() / config.heartbeat.as_secs_f64()).ceil().max(1.0) as u64;
    let mut ticks: u64 = 0;

    loop {
        // Biased: the heartbeat and the control inputs (liveliness, acks, resets) must
        // not wait behind a 1 kHz data stream.
        tokio::select! {
            biased;
            _ = shutdown.cancelled() => {
                // The last word to the drive: hold, and the silence that follows is ours.
                let ev = mon.on_shutdown(clock());
                out.event(&mon, ev).await?;
                let h = out.own_header(&mon);
                out.state(&mon, h).await?;
                break;
            }
            _ = tick.tick() => {
                if let Some(ev) = mon.tick(clock()) {
                    out.event(&mon, ev).await?;
                } else {
                    out.command(&mon).await?;
                }
                let h = out.own_header(&mon);
                out.state(&mon, h).await?;
                ticks += 1;
                if ticks.is_multiple_of(ticks_per_detail) {
                    out.detail(&mon, ext_sub.dropped());
                }
            }
            s = alive_sub.recv_async() => {
                let Ok(s) = s else { break };
                let key = s.key_expr().as_str();
                let Some((stage_name, instance)) = parse_alive(&alive_prefix, key) else {
                    status.reject("bad_liveliness_key", format!("unexpected liveliness key {key}"));
                    continue;
                };
                let alive = s.kind() == SampleKind::Put;
                tracing::info!(stage = stage_name, instance, alive, "liveliness");
                if let Some(ev) = mon.on_liveliness(stage_name, instance, alive, clock()) {
                    out.event(&mon, ev).await?;
                }
            }
            s = active_sub.recv_async() => {
                let Ok(s) = s else { break };
                match decode::<ActiveEstimator>(s.key_expr().as_str(), &s.payload().to_bytes()) {
                    Err(e) => status.reject("malformed", e),
                    Ok(a) => {
                        tracing::info!(kind = a.kind, active = %a.active, previous = %a.previous, seq = a.seq, "active estimator: {}", a.detail);
                        if let Some(ev) = mon.on_active_estimator(&a, clock()) {
                            out.event(&mon, ev).await?;
                        }
                    }
                }
            }
            s = end_sub.recv_async() => {
                let Ok(s) = s else { break };
                match decode::<SourceEnd>(s.key_expr().as_str(), &s.payload().to_bytes()) {
                    Err(e) => status.reject("malformed", e),
                    Ok(end) => match mon.on_source_end(&end, clock()) {
                        Some(ev) => out.event(&mon, ev).await?,
                        None => tracing::info!(last_seq = end.last_seq, "the source ended ({}); a stop is latched already", end.detail),
                    },
                }
            }
            s = fault_sub.recv_async() => {
                let Ok(s) = s else { break };
                match decode::<SafetyEvent>(s.key_expr().as_str(), &s.payload().to_bytes()) {
                    Err(e) => status.reject("malformed", e),
                    Ok(f) => match mon.on_drive_fault(&f, clock()) {
                        Some(ev) => out.event(&mon, ev).await?,
                        None => tracing::warn!(seq = f.seq, "drive fault while stopped already: {}", f.detail),
                    },
                }
            }
            s = ack_sub.recv_async() => {
                let Ok(s) = s else { break };
                match decode::<StopAck>(s.key_expr().as_str(), &s.payload().to_bytes()) {
                    Err(e) => status.reject("malformed", e),
                    Ok(ack) => {
                        if mon.on_ack(&ack) {
                            tracing::info!(stop_id = ack.stop_id, holding = ack.holding, "drive bridge acknowledged");
                        }
                    }
                }
            }
            q = queryable.recv_async() => {
                let Ok(q) = q else { break };
                let reason = q.payload().map(text).unwrap_or_default();
                let outcome = mon.reset(&reason, clock());
                let reply = match outcome {
                    ResetOutcome::Reset(ev) => {
                        out.event(&mon, ev).await?;
                        q.reply(reset_key.clone(), format!("reset: {}", reason.trim())).await
                    }
                    ResetOutcome::Refused(ev) => {
                        let detail = ev.detail.clone();
                        out.event(&mon, ev).await?;
                        q.reply_err(detail).await
                    }
                    ResetOutcome::NotStopped => {
                        tracing::info!(reason = %reason, "reset requested while running: nothing to reset");
                        q.reply(reset_key.clone(), "not stopped: nothing to reset".to_string()).await
                    }
                };
                if let Err(e) = reply {
                    status.error(format!("replying on {reset_key}: {e}"));
                }
                out.detail(&mon, ext_sub.dropped());
            }
            s = wrench_sub.recv_async() => {
                let Ok(s) = s else { break };
                let received = now_ns();
                status.sample_in();
                let key = s.key_expr().as_str();
                match decode::<Wrench>(key, &s.payload().to_bytes()) {
                    Err(e) => {
                        status.reject("malformed", e.clone());
                        if let Some(ev) = mon.on_malformed(key, &e, true, clock()) {
                            out.event(&mon, ev).await?;
                        }
                        let h = out.own_header(&mon);
                        out.state(&mon, h).await?;
                    }
                    Ok(w) => {
                        let started = Instant::now();
                        let ev = mon.on_wrench(&w, clock());
                        status.step_cost(started.elapsed().as_secs_f64());
                        if let Some(ev) = ev {
                            out.event(&mon, ev).await?;
                        }
                        let header = match w.header {
                            Some(mut h) => {
                                status.observe_trace(&h, received);
                                node.stamp(&mut h, received);
                                h
                            }
                            None => out.own_header(&mon),
                        };
                        out.state(&mon, header).await?;
                        status.sample_out();
                    }
                }
            }
            s = ext_sub.recv_async() => {
                let Ok(s) = s else { break };
                let key = s.key_expr().as_str();
                match decode::<ExternalTorque>(key, &s.payload().to_bytes()) {
                    Err(e) => {
                        let id = key.strip_prefix(&ext_prefix).unwrap_or("");
                        let active = !id.is_empty() && id == mon.active_estimator();
                        status.reject(if active { "malformed" } else { "malformed_shadow" }, e.clone());
                        if let Some(ev) = mon.on_malformed(key, &e, active, clock()) {
                            out.event(&mon, ev).await?;
                        }
                    }
                    Ok(x) => {
                        if let Some(ev) = mon.on_ext_torque(&x, clock()) {
                            out.event(&mon, ev).await?;
                        }
                    }
                }
            }
        }
    }
    Ok(())
}
