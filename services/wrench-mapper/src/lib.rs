//! wrench-mapper: ExternalTorque of every estimator → Wrench at the tool. The active
//! estimator goes out on `wrench` (what the safety monitor and the force controller
//! consume), every other one as a shadow on `wrench/{id}`. Which one is active is runtime
//! state (`selector`): an operator swaps it with a query on `config/active_estimator`
//! (`wrenchflow swap`, the dashboard), and the mapper fails over to a standby when the
//! active one dies or misses its deadline.

pub mod selector;

use std::collections::HashMap;
use std::time::{Duration, Instant};

use selector::{Selector, SelectorConfig, SwapOutcome, Switch};
use serde::{Deserialize, Serialize};
use wrenchflow_bus::{subscribe, text, CancellationToken, Inbox, Node, Pub, Qos, Service};
use wrenchflow_core::keys::stage;
use wrenchflow_core::mapping::{wrench_prior_for, wrench_prior_from, wrench_sample_with, DampingConfig, WrenchPrior};
use wrenchflow_core::msg::{ActiveEstimator, ExternalTorque, SwitchKind};
use wrenchflow_core::safety::MonitorConfig;
use wrenchflow_core::stage::{Stage, StageContext, StageError};
use wrenchflow_core::time::now_ns;
use zenoh::sample::SampleKind;

pub struct MapperConfig {
    pub robot: String,
    pub instance: String,
    /// Active at start-up, the fail-over order and the health bounds.
    pub selector: SelectorConfig,
    pub damping: DampingConfig,
    /// MAP mapping instead of the DLS (see `wrenchflow_core::mapping`).
    pub prior: Option<WrenchPrior>,
}

#[derive(clap::Args, Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct MapperArgs {
    /// Id of the estimator active at start-up (published on wf/{robot}/wrench).
    #[arg(long, default_value = "momentum")]
    pub active: String,
    /// Fail-over order: estimator ids that may take over when the active one is lost or
    /// late (comma list or repeated). The start-up active one is the last fallback.
    #[arg(long, value_name = "ID", value_delimiter = ',')]
    pub standby: Vec<String>,
    /// The active estimator misses its deadline when others delivered this many samples
    /// from the awaited seq on without it. Default: `DEADLINE_FRACTION` of the safety
    /// monitor's staleness deadline in 1 kHz periods (20 of 50). While the active one is
    /// late the active stream waits for it, so this bounds how long the stream is held
    /// back before the standby takes over: it must stay well below the monitor's
    /// `--deadline-ms`, or the monitor stops the arm before the fail-over can help.
    /// (On a loaded non-RT host two instances drift 5+ samples apart without failing —
    /// measured: 5 spurious fail-overs within 1 s with 5 samples / 10 ms; a dead one is
    /// caught at once by its liveliness token anyway.)
    #[arg(long, value_name = "N", default_value_t = default_deadline_samples())]
    pub deadline_samples: u64,
    /// ... or when it has not delivered a seq this long after another instance did, ms.
    /// Default: `DEADLINE_FRACTION` of the safety monitor's default deadline (20 of 50 ms).
    #[arg(long, value_name = "MS", default_value_t = default_deadline_ms())]
    pub deadline_ms: f64,
    /// A swap / fail-over target must have delivered a sample within this long, ms.
    #[arg(long, value_name = "MS", default_value_t = 50.0)]
    pub fresh_ms: f64,
    /// A rejected sample keeps an instance unhealthy for this long, ms.
    #[arg(long, value_name = "MS", default_value_t = 100.0)]
    pub fault_hold_ms: f64,
    /// Smallest singular value of J before damping starts.
    #[arg(long, default_value_t = DampingConfig::default().epsilon)]
    pub damping_epsilon: f64,
    /// Damping at a singularity.
    #[arg(long, default_value_t = DampingConfig::default().lambda_max)]
    pub damping_max: f64,
    /// Map τ_ext to the wrench by MAP / weighted least squares with this prior 1-σ of the
    /// force (N) and the moment (N·m), Σ_τ the per-joint torque σ (--tau-sigma, else the
    /// `residual_sigma` that `identify` stored in --params); `off`: the damped
    /// pseudo-inverse [default: 30,3 when there are such σ, else the pseudo-inverse].
    #[arg(long, value_name = "F,M|off")]
    pub wrench_prior: Option<String>,
    /// Per-joint 1-σ of the model torque, N·m, instead of the robot's `residual_sigma`.
    #[arg(long, value_name = "S", value_delimiter = ',')]
    pub tau_sigma: Vec<f64>,
    /// Instance id (status, liveliness).
    #[arg(long, default_value = "main")]
    pub id: String,
}

/// The mapper's fail-over deadline as a share of the safety monitor's staleness deadline:
/// a late active estimator holds the active stream back at most this share of what the
/// monitor tolerates, leaving the rest for the standby's samples to reach it.
pub const DEADLINE_FRACTION: f64 = 0.4;

/// `DEADLINE_FRACTION` of the safety monitor's default staleness deadline, ms.
pub fn default_deadline_ms() -> f64 {
    (DEADLINE_FRACTION * MonitorConfig::default().deadline_s * 1e3).round()
}

/// The same in periods of a 1 kHz graph.
pub fn default_deadline_samples() -> u64 {
    default_deadline_ms().max(1.0) as u64
}

impl Default for MapperArgs {
    fn default() -> Self {
        let d = DampingConfig::default();
        let s = SelectorConfig::new("momentum", &[]);
        MapperArgs {
            active: s.active,
            standby: Vec::new(),
            deadline_samples: s.deadline_samples,
            deadline_ms: s.deadline_s * 1e3,
            fresh_ms: s.fresh_s * 1e3,
            fault_hold_ms: s.fault_hold_s * 1e3,
            damping_epsilon: d.epsilon,
            damping_max: d.lambda_max,
            wrench_prior: None,
            tau_sigma: Vec::new(),
            id: "main".into(),
        }
    }
}

impl MapperArgs {
    /// The configuration for the robot of `ctx` (its torque σ give the default prior).
    pub fn config(&self, ctx: &StageContext) -> Result<MapperConfig, StageError> {
        for (name, v) in [("--damping-epsilon", self.damping_epsilon), ("--damping-max", self.damping_max)] {
            if !(v.is_finite() && v >= 0.0) {
                return Err(StageError::flag(name, format!("must be a non-negative number, got {v}")));
            }
        }
        for id in std::iter::once(&self.active).chain(&self.standby) {
            wrenchflow_core::keys::check_name(id).map_err(|e| StageError::flag("--active/--standby", format!("estimator id {e}")))?;
        }
        let mut selector = SelectorConfig::new(&self.active, &self.standby);
        selector.deadline_samples = self.deadline_samples;
        selector.deadline_s = self.deadline_ms / 1e3;
        selector.fresh_s = self.fresh_ms / 1e3;
        selector.fault_hold_s = self.fault_hold_ms / 1e3;
        selector.validate().map_err(StageError::invalid)?;
        let spec = self.wrench_prior.as_deref();
        let prior = match (&ctx.robot, self.tau_sigma.is_empty()) {
            (_, false) => wrench_prior_from(Some(self.tau_sigma.clone()), spec, "--tau-sigma"),
            (Some(robot), true) => wrench_prior_for(robot, spec),
            (None, true) => wrench_prior_from(None, spec, "a mapper without --robot or --tau-sigma"),
        }
        .map_err(StageError::invalid)?;
        Ok(MapperConfig {
            prior,
            robot: ctx.name.clone(),
            instance: self.id.clone(),
            selector,
            damping: DampingConfig { epsilon: self.damping_epsilon, lambda_max: self.damping_max },
        })
    }
}

/// What the mapper remembers of its switches for the log and the status.
struct SwitchLog {
    mapper: String,
    standby: Vec<String>,
    events: Pub,
    last: String,
    /// A switch waiting for its first sample on the active stream: (when decided, to,
    /// kind, seq) — the time from the decision to that sample is the switch time.
    pending: Option<(Instant, String, SwitchKind, u64)>,
    swap_us: Vec<f64>,
    failover_us: Vec<f64>,
    /// Late-but-kept events are logged at most once a second (a slow estimator without a
    /// standby can be late many times a second; every one is counted in the status).
    late_logged: Option<Instant>,
    late_suppressed: u64,
}

impl SwitchLog {
    async fn publish(&mut self, sw: &Switch, decided: Instant) -> anyhow::Result<()> {
        let text = match sw.kind {
            SwitchKind::Swap => format!("swap {} -> {} at seq {} ({})", sw.from, sw.to, sw.seq, sw.detail),
            SwitchKind::Failover => format!("fail-over {} -> {} at seq {}: {}", sw.from, sw.to, sw.seq, sw.detail),
            SwitchKind::Lost => format!("active estimator {} lost at seq {}, no active stream: {}", sw.from, sw.seq, sw.detail),
            SwitchKind::Start => format!("start-up: active {}", sw.to),
            _ => format!("late: {}", sw.detail),
        };
        match sw.kind {
            SwitchKind::Swap => tracing::info!(from = %sw.from, to = %sw.to, seq = sw.seq, "{text}"),
            SwitchKind::Failover => tracing::warn!(from = %sw.from, to = %sw.to, seq = sw.seq, "{text}"),
            SwitchKind::Lost => tracing::error!(from = %sw.from, seq = sw.seq, "{text}"),
            SwitchKind::Start => tracing::info!(active = %sw.to, "{text}"),
            _ => {
                if self.late_logged.is_some_and(|t| t.elapsed() < Duration::from_secs(1)) {
                    self.late_suppressed += 1;
                } else {
                    let more = std::mem::take(&mut self.late_suppressed);
                    tracing::warn!(active = %sw.from, seq = sw.seq, suppressed = more, "{text}");
                    self.late_logged = Some(Instant::now());
                }
                return Ok(());
            }
        }
        self.last = text;
        if matches!(sw.kind, SwitchKind::Swap | SwitchKind::Failover) {
            self.pending = Some((decided, sw.to.clone(), sw.kind, sw.seq));
        }
        self.events
            .put(&ActiveEstimator {
                time_ns: now_ns(),
                kind: sw.kind as i32,
                active: sw.to.clone(),
                previous: sw.from.clone(),
                seq: sw.seq,
                detail: sw.detail.clone(),
                standby: self.standby.clone(),
                mapper: self.mapper.clone(),
            })
            .await
    }

    /// A sample of `id` went out on the active stream.
    fn published(&mut self, id: &str) {
        if let Some((t0, to, kind, seq)) = &self.pending {
            if to == id {
                let us = t0.elapsed().as_secs_f64() * 1e6;
                tracing::info!(to = %to, seq, us, "{} took effect: first active sample {:.0} µs after the decision", if *kind == SwitchKind::Swap { "swap" } else { "fail-over" }, us);
                let v = if *kind == SwitchKind::Swap { &mut self.swap_us } else { &mut self.failover_us };
                if v.len() >= 1024 {
                    v.remove(0);
                }
                v.push(us);
                self.pending = None;
            }
        }
    }
}

fn p50_max(v: &[f64]) -> String {
    if v.is_empty() {
        return "-".into();
    }
    let mut s = v.to_vec();
    s.sort_by(|a, b| a.total_cmp(b));
    format!("{:.0}/{:.0}", s[(s.len() - 1) / 2], s[s.len() - 1])
}

fn detail(sel: &Selector, log: &SwitchLog, now_s: f64) -> String {
    let c = sel.counts();
    format!(
        "active={} standby={} next_seq={} swaps={} refused={} failovers={} losses={} late={} skipped={} swap_us(p50/max)={} failover_us(p50/max)={} last_switch=\"{}\" instances=[{}]",
        sel.active().unwrap_or("none"),
        if log.standby.is_empty() { "-".to_string() } else { log.standby.join(",") },
        sel.next_seq().map_or("-".to_string(), |n| n.to_string()),
        c.swaps,
        c.refused,
        c.failovers,
        c.losses,
        c.late,
        c.skipped,
        p50_max(&log.swap_us),
        p50_max(&log.failover_us),
        log.last,
        sel.summary(now_s)
    )
}

/// The wrench-mapper stage. It hosts the selector: the fail-over logic lives where all
/// estimators' outputs meet.
pub struct WrenchMapper {
    pub config: MapperConfig,
}

impl Stage for WrenchMapper {
    const NAME: &'static str = stage::WRENCH_MAPPER;
    const ABOUT: &'static str = "τ_ext → wrench at the tool (damped least squares or MAP); active on wrench, shadows on wrench/{id}";
    type Args = MapperArgs;
    const UNIQUE: bool = true;

    fn build(args: &MapperArgs, ctx: &StageContext) -> Result<Self, StageError> {
        Ok(WrenchMapper { config: args.config(ctx)? })
    }
    fn instance(&self) -> &str {
        &self.config.instance
    }
}

impl Service for WrenchMapper {
    async fn run(self, node: Node, shutdown: CancellationToken) -> anyhow::Result<()> {
        run(node, self.config, shutdown).await
    }
}

/// Runs the mapper until `shutdown`.
async fn run(node: Node, config: MapperConfig, shutdown: CancellationToken) -> anyhow::Result<()> {
    let (session, keys, status) = (&node.session, &node.keys, &node.status);
    let origin = Instant::now();
    let mono = move || origin.elapsed().as_secs_f64();
    let mut sel = Selector::new(config.selector.clone()).map_err(|e| anyhow::anyhow!("wrench-mapper: {e}"))?;
    let mut active_pub = Pub::declare(session, keys.wrench(), Qos::Data).await?;
    let mut shadows: HashMap<String, Pub> = HashMap::new();
    // One admission per estimator instance: each has its own sequence.
    let mut inboxes: HashMap<String, Inbox> = HashMap::new();
    let swap_key = keys.swap();
    // The loss of the active estimator stops the arm: on the safety path.
    let mut log = SwitchLog {
        mapper: config.instance.clone(),
        standby: config.selector.standby.clone(),
        events: Pub::declare(session, swap_key.clone(), Qos::Safety).await?,
        last: String::new(),
        pending: None,
        swap_us: Vec::new(),
        failover_us: Vec::new(),
        late_logged: None,
        late_suppressed: 0,
    };
    let queryable =
        session.declare_queryable(swap_key.clone()).await.map_err(|e| anyhow::anyhow!("declaring swap queryable {swap_key}: {e}"))?;
    let alive_prefix = keys.alive(stage::ESTIMATOR, "");
    // History: estimators that were up before the mapper are reported at once.
    let alive_sub = session
        .liveliness()
        .declare_subscriber(keys.alive(stage::ESTIMATOR, "*"))
        .history(true)
        .with(zenoh::handlers::FifoChannel::new(1024))
        .await
        .map_err(|e| anyhow::anyhow!("declaring liveliness subscriber {alive_prefix}*: {e}"))?;
    let sub = subscribe(session, keys.ext_torque_all()).await?;
    let _token = node.alive().await?;
    let prefix = keys.ext_torque("");
    tracing::info!(active = %config.selector.active, standby = ?config.selector.standby, "wrench mapper starting");
    log.publish(
        &Switch {
            kind: SwitchKind::Start,
            from: String::new(),
            to: config.selector.active.clone(),
            seq: 0,
            detail: "start-up".into(),
            at_s: 0.0,
        },
        Instant::now(),
    )
    .await?;
    log.pending = None;
    status.set_detail(detail(&sel, &log, mono()));

    // The deadline clock of the active estimator: a period of a 1 kHz graph.
    let mut tick = tokio::time::interval(Duration::from_millis(1));
    tick.set_missed_tick_behavior(tokio::time::MissedTickBehavior::Skip);
    let mut last_detail = Instant::now();

    loop {
        // Biased: liveliness and swap requests must not wait behind the data stream.
        let decided;
        tokio::select! {
            biased;
            _ = shutdown.cancelled() => break,
            s = alive_sub.recv_async() => {
                let Ok(s) = s else { break };
                decided = Instant::now();
                let key = s.key_expr().as_str();
                let Some(id) = key.strip_prefix(&alive_prefix) else {
                    status.reject("bad_liveliness_key", format!("unexpected liveliness key {key}"));
                    continue;
                };
                let alive = s.kind() == SampleKind::Put;
                tracing::info!(estimator = id, alive, "estimator liveliness");
                sel.on_liveliness(id, alive, mono());
            }
            q = queryable.recv_async() => {
                let Ok(q) = q else { break };
                decided = Instant::now();
                let id = q.payload().map(text).unwrap_or_default().trim().to_string();
                let result = if id.is_empty() {
                    Err("refused: no estimator id in the request (the query's payload)".to_string())
                } else {
                    sel.swap(&id, mono())
                };
                if let Err(e) = &result {
                    tracing::warn!(to = %id, "swap {e}");
                    status.error(format!("swap to {id} {e}"));
                }
                // The new instance's buffered samples go out before the reply.
                flush(&mut sel, &mut active_pub, &mut log, &config.instance).await?;
                let reply = match result {
                    Ok(SwapOutcome::Swapped { from, to, seq }) => q.reply(swap_key.clone(), format!("swapped {from} -> {to} at seq {seq}")).await,
                    Ok(SwapOutcome::AlreadyActive) => q.reply(swap_key.clone(), "already active".to_string()).await,
                    Err(e) => q.reply_err(e).await,
                };
                if let Err(e) = reply {
                    status.error(format!("replying on {swap_key}: {e}"));
                }
            }
            _ = tick.tick() => {
                decided = Instant::now();
                sel.tick(mono());
                if last_detail.elapsed() >= Duration::from_millis(100) {
                    last_detail = Instant::now();
                    status.set_detail(detail(&sel, &log, mono()));
                }
            }
            s = sub.recv_async() => {
                let Ok(s) = s else { break };
                decided = Instant::now();
                on_sample(&s, &prefix, &config, &mut sel, &mut inboxes, &mut shadows, &node, mono()).await?;
            }
        }
        flush(&mut sel, &mut active_pub, &mut log, &config.instance).await?;
        let switches = sel.take_switches();
        if !switches.is_empty() {
            for sw in &switches {
                log.publish(sw, decided).await?;
            }
            status.set_detail(detail(&sel, &log, mono()));
        }
    }
    Ok(())
}

/// Publishes what the active stream can carry now.
async fn flush(sel: &mut Selector, active_pub: &mut Pub, log: &mut SwitchLog, instance: &str) -> anyhow::Result<()> {
    while let Some(w) = sel.next_active() {
        // The mapper's stamp (pushed on arrival) gets the time it really went out.
        if let Some(st) = w.header.as_mut().and_then(|h| h.trace.last_mut()) {
            if st.stage == stage::WRENCH_MAPPER && st.instance == instance {
                st.sent_ns = now_ns();
            }
        }
        active_pub.put(&*w).await?;
        if log.pending.is_some() {
            log.published(&w.estimator_id);
        }
    }
    Ok(())
}

/// One ExternalTorque sample: admitted, checked, mapped, published as a shadow unless it
/// is the active one's, and handed to the selector. A refused sample is also a fault of
/// its instance (it keeps it from being swapped to for a while).
#[allow(clippy::too_many_arguments)]
async fn on_sample(
    s: &wrenchflow_bus::Received,
    prefix: &str,
    config: &MapperConfig,
    sel: &mut Selector,
    inboxes: &mut HashMap<String, Inbox>,
    shadows: &mut HashMap<String, Pub>,
    node: &Node,
    now_s: f64,
) -> anyhow::Result<()> {
    let status = &node.status;
    let received = now_ns();
    let key = s.key_expr().as_str();
    let id = key.strip_prefix(prefix).unwrap_or(key);
    // Looked up before inserting: `entry` would allocate the id's String on every sample.
    if !inboxes.contains_key(id) {
        inboxes.insert(id.to_string(), Inbox::new(status.clone()));
    }
    let Some(inbox) = inboxes.get_mut(id) else { return Ok(()) };
    let (ext, seq) = match inbox.admit_sample::<ExternalTorque>(s, received) {
        Ok(a) => (a.msg, a.seq),
        Err(r) => {
            sel.on_fault(id, r.message, now_s);
            return Ok(());
        }
    };
    if ext.estimator_id != id {
        let e = format!("{key}: sample claims estimator {:?}", ext.estimator_id);
        status.reject("malformed", e.clone());
        sel.on_fault(id, e, now_s);
        return Ok(());
    }
    let started = Instant::now();
    let mut w = match wrench_sample_with(&ext, false, &config.damping, config.prior.as_ref()) {
        Ok(w) => w,
        Err(e) => {
            let e = format!("{key} seq {seq}: {e}");
            status.reject("bad_input", e.clone());
            sel.on_fault(id, e, now_s);
            return Ok(());
        }
    };
    status.step_cost(started.elapsed().as_secs_f64());
    if let Some(h) = w.header.as_mut() {
        node.stamp(h, received);
    }
    if !sel.is_active(id) {
        if !shadows.contains_key(id) {
            let p = Pub::declare(&node.session, node.keys.wrench_shadow(id), Qos::Data).await?;
            shadows.insert(id.to_string(), p);
        }
        if let Some(p) = shadows.get_mut(id) {
            p.put(&w).await?;
        }
    }
    sel.on_sample(id, w, now_s);
    status.sample_out();
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A late active estimator holds the active stream back until the fail-over: the
    /// default bounds leave the safety monitor's staleness deadline most of its margin.
    #[test]
    fn default_fail_over_deadline_is_well_inside_the_safety_deadline() {
        let safety_ms = MonitorConfig::default().deadline_s * 1e3;
        let a = MapperArgs::default();
        assert_eq!((a.deadline_ms, a.deadline_samples), (20.0, 20));
        assert!(a.deadline_ms <= 0.5 * safety_ms, "{} ms vs the monitor's {safety_ms} ms", a.deadline_ms);
        // At 1 kHz the sample bound is the same time.
        assert!(a.deadline_samples as f64 <= 0.5 * safety_ms);
        // The binary's flags give the same defaults.
        let cli = <MapperArgs as clap::FromArgMatches>::from_arg_matches(
            &<MapperArgs as clap::Args>::augment_args(clap::Command::new("m")).get_matches_from(["m"]),
        )
        .unwrap();
        assert_eq!(cli, a);
        let c = a.config(&StageContext { robot: None, name: "ur5".into() }).unwrap();
        // One set of defaults: the library's are the binary's.
        assert_eq!(c.selector, SelectorConfig::new("momentum", &[]));
        assert_eq!((c.selector.deadline_s, c.selector.deadline_samples), (0.020, 20));
    }
}
