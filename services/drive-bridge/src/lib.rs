//! drive-bridge: the only stage that talks to the arm (or a replay / the simulator).
//! Publishes JointState (and Truth when the source knows it) with contiguous sequence
//! numbers, applies JointCommands, and holds position on a protective stop — including
//! the stop it raises itself when the safety monitor's heartbeat stops.

mod args;
pub use args::BridgeArgs;

use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use wrenchflow_bus::StatusHandle;
use wrenchflow_bus::{decode, subscribe, CancellationToken, Node, Pub, Qos, Service};
use wrenchflow_core::drive::{DriveError, DriveSample, DriveSource, DriveStopper, HoldLogic, StopChange};
use wrenchflow_core::keys::stage;
use wrenchflow_core::msg::{self, Header, JointCommand, SafetyEvent, SafetyState, SourceEnd, StopAck, StopCause, StopCommand};
use wrenchflow_core::stage::{Stage, StageContext, StageError};
use wrenchflow_core::sync::lock;
use wrenchflow_core::time::now_ns;
use zenoh::Session;

/// Pacing of the published stream.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Pacing {
    /// At the source's own time base (replay: the recorded `t`), divided by `speed`.
    Realtime { speed: f64 },
    /// As fast as the subscribers take it (back-pressure, never drops).
    AsFastAsPossible,
}

pub struct DriveBridgeConfig {
    pub robot: String,
    pub instance: String,
    pub pacing: Pacing,
    /// Start again at the end of a finite source (sequence numbers keep counting).
    pub looping: bool,
    /// Stop by itself when no SafetyState arrives for this long. `None` disables the
    /// watchdog (only for graphs without a safety monitor, e.g. recording a replay).
    pub monitor_timeout: Option<Duration>,
    /// Liveliness tokens (key expressions) that must be present before publishing
    /// starts, so no early sample is lost to a subscriber that is not up yet.
    pub wait_for: Vec<String>,
    /// How long to wait for them before giving up.
    pub wait_timeout: Duration,
    /// Stop after this much source time, s (None: at the source's end).
    pub duration: Option<f64>,
}

/// What a finished run published.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct DriveBridgeReport {
    pub samples: u64,
    pub last_seq: u64,
}

/// Waits until every liveliness key expression has at least one token alive.
pub async fn wait_for_tokens(session: &Session, keys: &[String], timeout: Duration) -> anyhow::Result<()> {
    let deadline = Instant::now() + timeout;
    for key in keys {
        loop {
            let replies = session
                .liveliness()
                .get(key.clone())
                .timeout(Duration::from_millis(500))
                .await
                .map_err(|e| anyhow::anyhow!("liveliness query {key}: {e}"))?;
            let mut found = false;
            while let Ok(r) = replies.recv_async().await {
                if r.result().is_ok() {
                    found = true;
                }
            }
            if found {
                break;
            }
            if Instant::now() > deadline {
                anyhow::bail!("timed out after {:?} waiting for liveliness token {key}", timeout);
            }
            tokio::time::sleep(Duration::from_millis(50)).await;
        }
    }
    Ok(())
}

/// The drive-bridge stage: a source (replay, simulator, drive) and how it is paced.
pub struct DriveBridge {
    pub config: DriveBridgeConfig,
    pub source: Box<dyn DriveSource>,
}

impl Stage for DriveBridge {
    const NAME: &'static str = stage::DRIVE_BRIDGE;
    const ABOUT: &'static str = "Publishes joint states from a replay, the simulator or a drive; applies commands; holds on a stop";
    type Args = BridgeArgs;
    const UNIQUE: bool = true;

    fn build(args: &BridgeArgs, ctx: &StageContext) -> Result<Self, StageError> {
        let (config, source) = args.build(ctx.robot(Self::NAME)?, &ctx.name).map_err(StageError::invalid)?;
        Ok(DriveBridge { config, source })
    }
    fn instance(&self) -> &str {
        &self.config.instance
    }
    fn detail(&self) -> String {
        format!("source={} joints={} truth={}", self.source.kind(), self.source.n_joints(), self.source.has_truth())
    }
}

impl Service for DriveBridge {
    async fn run(self, node: Node, shutdown: CancellationToken) -> anyhow::Result<()> {
        let report = bridge(node, self.config, self.source, shutdown).await?;
        tracing::info!(samples = report.samples, last_seq = report.last_seq, "drive-bridge done");
        Ok(())
    }
}

/// One wording for a change of the hold, whether the monitor's stop order made it or its
/// state, which can arrive first (`via_state`).
fn log_change(change: StopChange, stop_id: u64, orderly: bool, detail: &str, via_state: bool) {
    let via = if via_state { " (seen first in the monitor's state)" } else { "" };
    match change {
        StopChange::Stopped if orderly => tracing::info!(stop_id, detail, "holding: {detail}{via}"),
        StopChange::Stopped => tracing::warn!(stop_id, detail, "protective stop ordered{via}"),
        StopChange::Reset => tracing::info!(stop_id, "protective stop reset{via}"),
        StopChange::Late => {
            tracing::info!(stop_id, "holding until the monitor's next state: a stopped state of stop {stop_id} came after its reset")
        }
        StopChange::Unchanged => {}
    }
}

/// Stops the arm through the drive's own stop path at once (off the async workers: it
/// writes to sockets), and logs how long after the monitor's decision the command left.
async fn stop_arm(stopper: Arc<dyn DriveStopper>, why: String, decided_ns: Option<u64>, status: StatusHandle) {
    let r = tokio::task::spawn_blocking(move || {
        let r = stopper.stop(&why);
        (r, now_ns())
    })
    .await;
    match r {
        Ok((Ok(sent), at)) => match decided_ns.filter(|&d| d > 0 && d <= at) {
            Some(d) => {
                let ms = (at - d) as f64 * 1e-6;
                tracing::info!(after_decision_ms = ms, "arm stopped through its controller {ms:.2} ms after the monitor's decision: {sent}")
            }
            None => tracing::info!("arm stopped through its controller: {sent}"),
        },
        Ok((Err(e), _)) => {
            tracing::error!("stopping the arm through its controller: {e}");
            status.error(format!("stopping the arm: {e}"));
        }
        Err(e) => status.error(format!("stopping the arm: {e}")),
    }
}

/// Runs `f` on the source: on a blocking thread for a live drive, in place otherwise.
async fn on_source<R: Send + 'static>(
    live: bool,
    mut source: Box<dyn DriveSource>,
    mut sample: DriveSample,
    f: impl FnOnce(&mut dyn DriveSource, &mut DriveSample) -> R + Send + 'static,
) -> anyhow::Result<(Box<dyn DriveSource>, DriveSample, R)> {
    if !live {
        let r = f(source.as_mut(), &mut sample);
        return Ok((source, sample, r));
    }
    tokio::task::spawn_blocking(move || {
        let r = f(source.as_mut(), &mut sample);
        (source, sample, r)
    })
    .await
    .map_err(|e| anyhow::anyhow!("drive source: {e}"))
}

/// Latches a drive fault; the report to the monitor when this latched it (once per latch:
/// a fault that goes on is not repeated, one that is still there after a reset is).
fn drive_fault(hold: &Mutex<HoldLogic>, why: &str, seq: u64) -> Option<SafetyEvent> {
    lock(hold).on_drive_fault().then(|| SafetyEvent {
        time_ns: now_ns(),
        cause: StopCause::DriveFault as i32,
        detail: why.to_string(),
        values: Vec::new(),
        seq,
        stop_id: 0,
    })
}

/// Runs the bridge until the source ends (and `looping` is off) or `shutdown`.
async fn bridge(
    node: Node,
    config: DriveBridgeConfig,
    mut source: Box<dyn DriveSource>,
    shutdown: CancellationToken,
) -> anyhow::Result<DriveBridgeReport> {
    let (session, keys, status) = (&node.session, &node.keys, &node.status);
    let n = source.n_joints();
    let _token = node.alive().await?;

    let mut js_pub = Pub::declare(session, keys.joint_state(), Qos::Data).await?;
    let mut truth_pub = Pub::declare(session, keys.truth(), Qos::Data).await?;
    let mut ack_pub = Pub::declare(session, keys.safety_ack(), Qos::Safety).await?;
    let mut end_pub = Pub::declare(session, keys.source_end(), Qos::Safety).await?;

    let origin = Instant::now();
    let mono = move || origin.elapsed().as_secs_f64();
    let hold = Arc::new(Mutex::new(HoldLogic::new(config.monitor_timeout.map(|t| t.as_secs_f64()), mono())));

    // Commands: validated here (length, finite) so a bad one is counted, never applied.
    let cmd_sub = subscribe(session, keys.cmd_joint()).await?;
    {
        let hold = hold.clone();
        let status = status.clone();
        let shutdown = shutdown.clone();
        tokio::spawn(async move {
            loop {
                let s = tokio::select! { _ = shutdown.cancelled() => break, s = cmd_sub.recv_async() => s };
                let Ok(s) = s else { break };
                let key = s.key_expr().to_string();
                match decode::<JointCommand>(&key, &s.payload().to_bytes()) {
                    Err(e) => status.reject("malformed", e),
                    Ok(c) => {
                        if let Err(e) = msg::check_len("JointCommand.q", &c.q, n)
                            .and_then(|_| msg::check_finite("JointCommand.q", &c.q))
                            .and_then(|_| {
                                if c.qd.is_empty() {
                                    Ok(())
                                } else {
                                    msg::check_len("JointCommand.qd", &c.qd, n).and_then(|_| msg::check_finite("JointCommand.qd", &c.qd))
                                }
                            })
                        {
                            status.reject("bad_command", format!("{key}: {e}"));
                            continue;
                        }
                        let qd = if c.qd.is_empty() { vec![0.0; n] } else { c.qd };
                        lock(&hold).on_command(c.q, qd);
                    }
                }
            }
        });
    }

    // A live drive's own stop path, taken from the tasks below the moment a stop latches.
    let stopper = source.stopper();
    // Stop orders: latch the hold, owe an ack. A reset (stop=false) releases it.
    let stop_sub = subscribe(session, keys.safety_stop()).await?;
    {
        let hold = hold.clone();
        let status = status.clone();
        let shutdown = shutdown.clone();
        let stopper = stopper.clone();
        tokio::spawn(async move {
            loop {
                let s = tokio::select! { _ = shutdown.cancelled() => break, s = stop_sub.recv_async() => s };
                let Ok(s) = s else { break };
                match decode::<StopCommand>(s.key_expr().as_str(), &s.payload().to_bytes()) {
                    Err(e) => {
                        status.reject("malformed", e);
                        lock(&hold).on_unreadable_stop();
                        if let Some(st) = &stopper {
                            stop_arm(st.clone(), "an unreadable stop order".into(), None, status.clone()).await;
                        }
                    }
                    Ok(c) => {
                        let change = lock(&hold).on_stop(&c);
                        log_change(change, c.stop_id, wrenchflow_core::safety::is_orderly_end(c.cause()), &c.detail, false);
                        if let (StopChange::Stopped, Some(st)) = (change, &stopper) {
                            let why = format!("wrenchflow stop {}: {}", c.stop_id, c.detail);
                            stop_arm(st.clone(), why, Some(c.time_ns), status.clone()).await;
                        }
                    }
                }
            }
        });
    }

    // The monitor's heartbeat is its SafetyState stream.
    let state_sub = subscribe(session, keys.safety_state()).await?;
    {
        let hold = hold.clone();
        let status = status.clone();
        let shutdown = shutdown.clone();
        let stopper = stopper.clone();
        tokio::spawn(async move {
            loop {
                let s = tokio::select! { _ = shutdown.cancelled() => break, s = state_sub.recv_async() => s };
                let Ok(s) = s else { break };
                // An unreadable state is still the monitor speaking (a heartbeat); it is named
                // and counted, and cannot latch or release a stop.
                let st =
                    decode::<SafetyState>(s.key_expr().as_str(), &s.payload().to_bytes()).map_err(|e| status.reject("malformed", e)).ok();
                let latched_now = {
                    let mut h = lock(&hold);
                    let before = h.latched();
                    let change = h.on_safety_state(st.as_ref(), mono());
                    if let Some(st) = &st {
                        // The order of this stop, arriving after its state, changes nothing
                        // and logs nothing.
                        let ev = st.last_event.as_ref();
                        let orderly = ev.is_some_and(|e| wrenchflow_core::safety::is_orderly_end(e.cause()));
                        log_change(change, st.stop_id, orderly, ev.map_or("", |e| e.detail.as_str()), true);
                    }
                    !before && h.latched()
                };
                if let (true, Some(stopper), Some(st)) = (latched_now, &stopper, &st) {
                    let why = format!("wrenchflow stop {} (the monitor's state)", st.stop_id);
                    stop_arm(stopper.clone(), why, st.last_event.as_ref().map(|e| e.time_ns), status.clone()).await;
                }
            }
        });
    }

    if !config.wait_for.is_empty() {
        tokio::select! {
            _ = shutdown.cancelled() => return Ok(DriveBridgeReport::default()),
            r = wait_for_tokens(session, &config.wait_for, config.wait_timeout) => r?,
        }
        // Subscriptions travel with the tokens; a short settle covers routing.
        tokio::time::sleep(Duration::from_millis(200)).await;
    }

    let mut fault_pub = Pub::declare(session, keys.drive_fault(), Qos::Safety).await?;
    let live = source.live();
    let mut sample = DriveSample::with_joints(n);
    let mut seq: u64 = 0;
    let mut published: u64 = 0;
    let mut holding = false;
    let start_wall = Instant::now();
    let mut t0: Option<f64> = None;
    // Keeps the pacing time increasing across loops and reconnects.
    let mut t_offset = 0.0;
    // +1 per loop and per recovery of a live drive: the next stages forget their state at
    // the wrap. A run of its own from the start (the wall clock's ms), so a restarted
    // bridge, counting from seq 1 again, is a new run to the stages and not a stream of
    // old samples.
    let mut epoch: u32 = (now_ns() / 1_000_000) as u32;
    let mut last_rel = 0.0;
    // A live drive's fault in progress (its text), and whether the controller holds.
    let mut faulted: Option<String> = None;
    let mut controller_hold: Option<String> = None;
    // The ack the monitor is owed, kept over steps that publish no sample.
    let mut owed_ack: Option<u64> = None;

    loop {
        if shutdown.is_cancelled() {
            break;
        }
        // Safety first: decide hold before stepping the source.
        let d = lock(&hold).poll(mono());
        if d.heartbeat_lost_now {
            tracing::error!("safety monitor heartbeat lost: holding position");
            status.error("safety monitor heartbeat lost");
        }
        let (hold_now, command) = (d.hold, d.command);
        if d.ack.is_some() {
            owed_ack = d.ack;
        }
        // One step of the source: hold, command, next sample. A live drive's calls block on
        // its sockets (the next package, a stop), so they run off the async workers; a
        // shutdown waits for the step (at most the drive's deadline or connect timeout).
        let was_holding = holding;
        let (src, smp, (cmd_err, step)) = on_source(live, source, sample, move |src, smp| {
            if hold_now != was_holding {
                src.set_hold(hold_now);
            }
            let cmd_err = command.and_then(|(q, qd)| src.command(&q, &qd).err());
            (cmd_err, src.next_sample(smp))
        })
        .await?;
        (source, sample) = (src, smp);
        holding = hold_now;
        if let Some(e) = cmd_err {
            status.reject("bad_command", e.to_string());
        }
        match step {
            Ok(true) => {}
            Ok(false) => {
                if config.looping {
                    source.rewind()?;
                    epoch = epoch.wrapping_add(1);
                    t_offset = last_rel + source.period();
                    t0 = None;
                    continue;
                }
                break;
            }
            Err(DriveError::Fault(why)) => {
                status.reject("drive_fault", why.clone());
                if faulted.as_deref() != Some(why.as_str()) {
                    tracing::error!("drive fault: {why}: holding");
                }
                let ev = drive_fault(&hold, &why, seq);
                if let Some(ev) = ev {
                    status.error(format!("drive fault: {why}"));
                    fault_pub.put(&ev).await?;
                }
                // No sample to carry it: the bridge holds from the fault on, say so now.
                if let Some(stop_id) = owed_ack.take() {
                    ack_pub.put(&StopAck { stop_id, holding: true, time_ns: now_ns() }).await?;
                }
                faulted = Some(why);
                continue;
            }
            Err(e) => {
                status.error(e.to_string());
                return Err(anyhow::anyhow!("drive source: {e}"));
            }
        }
        if let Some(why) = faulted.take() {
            // The drive is back: a new run for the stages (its clock may have restarted).
            tracing::info!(epoch = epoch.wrapping_add(1), "drive back after \"{why}\"; held until a reset");
            epoch = epoch.wrapping_add(1);
            // The stream's time goes on from where it stopped, so --duration counts the
            // samples delivered, whatever the controller's clock did meanwhile.
            t_offset = last_rel + source.period();
            t0 = None;
        }
        if sample.drive_hold != controller_hold {
            match &sample.drive_hold {
                Some(why) => tracing::warn!("the controller holds: {why}"),
                None => tracing::info!("the controller runs again; held until a reset"),
            }
            controller_hold.clone_from(&sample.drive_hold);
        }
        if let Some(why) = &sample.drive_hold {
            if let Some(ev) = drive_fault(&hold, why, seq + 1) {
                status.error(format!("drive fault: {why}"));
                fault_pub.put(&ev).await?;
            }
        }

        // Pace against the source's time base (a live drive paces itself).
        let t_src = sample.t;
        let t_rel = match t0 {
            None => {
                t0 = Some(t_src);
                t_offset
            }
            Some(t0) => t_src - t0 + t_offset,
        };
        last_rel = t_rel;
        if let Some(d) = config.duration {
            // Half a period of slack so a 10 s run at 1 kHz gives exactly 10 000 samples.
            if t_rel > d - 0.5 * source.period() {
                break;
            }
        }
        if let (Pacing::Realtime { speed }, false) = (config.pacing, live) {
            let due = start_wall + Duration::from_secs_f64((t_rel / speed.max(1e-9)).max(0.0));
            let now = Instant::now();
            if due > now {
                tokio::select! {
                    _ = shutdown.cancelled() => break,
                    _ = tokio::time::sleep_until(due.into()) => {}
                }
            }
        }

        seq += 1;
        let stamp = now_ns();
        let mut header = Header::source(&config.robot, seq, stamp, t_src).with_epoch(epoch);
        node.stamp(&mut header, stamp);
        if source.has_truth() {
            if let Some(t) = sample.to_truth(header.clone()) {
                truth_pub.put(&t).await?;
            }
        }
        let js = sample.to_joint_state(header, holding);
        js_pub.put(&js).await?;
        published += 1;
        status.sample_out();
        if let Some(stop_id) = owed_ack.take() {
            ack_pub.put(&StopAck { stop_id, holding, time_ns: now_ns() }).await?;
        }
    }
    // An orderly end: the drive holds, and the monitor is told why the stream stops, so
    // neither the silence nor the stages leaving after it read as a fault.
    source.set_hold(true);
    let (cause, detail) = if shutdown.is_cancelled() {
        (StopCause::Shutdown, format!("drive bridge shut down after {published} samples"))
    } else {
        (StopCause::SourceFinished, format!("{} source finished after {published} samples", source.kind()))
    };
    tracing::info!(last_seq = seq, epoch, "{detail}: holding position");
    let end = SourceEnd { robot: config.robot.clone(), last_seq: seq, epoch, cause: cause as i32, detail, time_ns: now_ns() };
    end_pub.put(&end).await?;
    // Let the last samples drain to slow subscribers before the session goes.
    tokio::time::sleep(Duration::from_millis(100)).await;
    Ok(DriveBridgeReport { samples: published, last_seq: seq })
}
