//! drive-bridge: the only stage that talks to the arm (or a replay / the simulator).
//! Publishes JointState (and Truth when the source knows it) with contiguous sequence
//! numbers, applies JointCommands, and holds position on a protective stop — including
//! the stop it raises itself when the safety monitor's heartbeat stops.

mod args;
pub use args::BridgeArgs;

use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use wrenchflow_bus::{declare_alive, decode, subscribe, CancellationToken, Pub, Qos, StatusHandle, StatusReporter};
use wrenchflow_core::drive::{DriveSample, DriveSource};
use wrenchflow_core::keys::{stage, Keys};
use wrenchflow_core::msg::{self, Header, JointCommand, SafetyMode, SafetyState, StopAck, StopCommand};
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

/// Safety-side state shared between the subscriber tasks and the publishing loop.
#[derive(Default)]
struct Shared {
    /// Latest command not yet applied.
    command: Option<(Vec<f64>, Vec<f64>)>,
    /// Stop id currently latched by the monitor (0: none).
    stop_id: u64,
    stop_ordered: bool,
    /// Acks owed to the monitor.
    pending_ack: Option<u64>,
    last_heartbeat: Option<Instant>,
    monitor_seen: bool,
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

/// Runs the bridge until the source ends (and `looping` is off) or `shutdown`.
pub async fn run(
    session: Session,
    config: DriveBridgeConfig,
    mut source: Box<dyn DriveSource>,
    shutdown: CancellationToken,
) -> anyhow::Result<DriveBridgeReport> {
    let keys = Keys::new(&config.robot);
    let n = source.n_joints();
    let status = StatusHandle::new(&config.robot, stage::DRIVE_BRIDGE, &config.instance);
    status.set_detail(format!("source={} joints={n} truth={}", source.kind(), source.has_truth()));
    let reporter = StatusReporter::spawn(
        &session,
        keys.status(stage::DRIVE_BRIDGE, &config.instance),
        status.clone(),
        Duration::from_millis(500),
        shutdown.clone(),
    )
    .await?;
    let _token = declare_alive(&session, &keys, stage::DRIVE_BRIDGE, &config.instance).await?;

    let mut js_pub = Pub::declare(&session, keys.joint_state(), Qos::Data).await?;
    let mut truth_pub = Pub::declare(&session, keys.truth(), Qos::Data).await?;
    let mut ack_pub = Pub::declare(&session, keys.safety_ack(), Qos::Safety).await?;

    let shared = Arc::new(Mutex::new(Shared::default()));

    // Commands: validated here (length, finite) so a bad one is counted, never applied.
    let cmd_sub = subscribe(&session, keys.cmd_joint()).await?;
    {
        let shared = shared.clone();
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
                        lock(&shared).command = Some((c.q, qd));
                    }
                }
            }
        });
    }

    // Stop orders: latch the hold, owe an ack. A reset (stop=false) releases it.
    let stop_sub = subscribe(&session, keys.safety_stop()).await?;
    {
        let shared = shared.clone();
        let status = status.clone();
        let shutdown = shutdown.clone();
        tokio::spawn(async move {
            loop {
                let s = tokio::select! { _ = shutdown.cancelled() => break, s = stop_sub.recv_async() => s };
                let Ok(s) = s else { break };
                match decode::<StopCommand>(s.key_expr().as_str(), &s.payload().to_bytes()) {
                    Err(e) => {
                        // A stop order we cannot read is treated as a stop: fail safe.
                        status.reject("malformed", e);
                        let mut g = lock(&shared);
                        g.stop_ordered = true;
                    }
                    Ok(c) => {
                        let mut g = lock(&shared);
                        if c.stop {
                            if g.stop_id != c.stop_id || !g.stop_ordered {
                                tracing::warn!(stop_id = c.stop_id, detail = %c.detail, "protective stop ordered");
                            }
                            g.stop_ordered = true;
                            g.stop_id = c.stop_id;
                            g.pending_ack = Some(c.stop_id);
                        } else if c.stop_id >= g.stop_id {
                            if g.stop_ordered {
                                tracing::info!(stop_id = c.stop_id, "protective stop reset");
                            }
                            g.stop_ordered = false;
                            g.stop_id = c.stop_id;
                            g.pending_ack = Some(c.stop_id);
                        }
                    }
                }
            }
        });
    }

    // The monitor's heartbeat is its SafetyState stream.
    let state_sub = subscribe(&session, keys.safety_state()).await?;
    {
        let shared = shared.clone();
        let shutdown = shutdown.clone();
        tokio::spawn(async move {
            loop {
                let s = tokio::select! { _ = shutdown.cancelled() => break, s = state_sub.recv_async() => s };
                let Ok(s) = s else { break };
                let mut g = lock(&shared);
                g.last_heartbeat = Some(Instant::now());
                g.monitor_seen = true;
                if let Ok(st) = <SafetyState as prost::Message>::decode(&*s.payload().to_bytes()) {
                    if st.mode == SafetyMode::ProtectiveStop as i32 && !g.stop_ordered {
                        g.stop_ordered = true;
                        g.stop_id = st.stop_id;
                        g.pending_ack = Some(st.stop_id);
                    }
                }
            }
        });
    }

    if !config.wait_for.is_empty() {
        tokio::select! {
            _ = shutdown.cancelled() => return Ok(DriveBridgeReport::default()),
            r = wait_for_tokens(&session, &config.wait_for, config.wait_timeout) => r?,
        }
        // Subscriptions travel with the tokens; a short settle covers routing.
        tokio::time::sleep(Duration::from_millis(200)).await;
    }

    let mut sample = DriveSample::with_joints(n);
    let mut seq: u64 = 0;
    let mut published: u64 = 0;
    let mut holding = false;
    let mut self_stopped = false;
    let start_wall = Instant::now();
    let started = Instant::now();
    let mut t0: Option<f64> = None;
    let mut t_offset = 0.0; // keeps the pacing time increasing across loops
    let mut last_rel = 0.0;

    loop {
        if shutdown.is_cancelled() {
            break;
        }
        // Safety first: decide hold before stepping the source.
        let (cmd, want_hold, ack) = {
            let mut g = lock(&shared);
            let monitor_dead = match config.monitor_timeout {
                None => false,
                Some(to) => match g.last_heartbeat {
                    // Before the monitor has ever spoken, give it the same grace period
                    // from start; after that, a silence longer than the timeout stops.
                    None => started.elapsed() > to,
                    Some(t) => t.elapsed() > to,
                },
            };
            if monitor_dead && !self_stopped {
                tracing::error!("safety monitor heartbeat lost: holding position");
                status.error("safety monitor heartbeat lost");
            }
            self_stopped = monitor_dead;
            (g.command.take(), g.stop_ordered || monitor_dead, g.pending_ack.take())
        };
        if want_hold != holding {
            source.set_hold(want_hold);
            holding = want_hold;
        }
        if let Some((q, qd)) = cmd {
            if !holding {
                if let Err(e) = source.command(&q, &qd) {
                    status.reject("bad_command", e.to_string());
                }
            }
        }

        match source.next_sample(&mut sample) {
            Ok(true) => {}
            Ok(false) => {
                if config.looping {
                    source.rewind()?;
                    t_offset = last_rel + source.period();
                    t0 = None;
                    continue;
                }
                break;
            }
            Err(e) => {
                status.error(e.to_string());
                return Err(anyhow::anyhow!("drive source: {e}"));
            }
        }

        // Pace against the source's time base.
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
        if let Pacing::Realtime { speed } = config.pacing {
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
        let mut header = Header::source(&config.robot, seq, stamp, t_src);
        header.push_stamp(stage::DRIVE_BRIDGE, &config.instance, stamp, now_ns());
        if source.has_truth() {
            if let Some(t) = sample.to_truth(header.clone()) {
                truth_pub.put(&t).await?;
            }
        }
        let js = sample.to_joint_state(header, holding);
        js_pub.put(&js).await?;
        published += 1;
        status.sample_out();
        if let Some(stop_id) = ack {
            ack_pub.put(&StopAck { stop_id, holding, time_ns: now_ns() }).await?;
        }
    }
    // Let the last samples drain to slow subscribers before the session goes.
    tokio::time::sleep(Duration::from_millis(100)).await;
    reporter.abort();
    Ok(DriveBridgeReport { samples: published, last_seq: seq })
}

fn lock(s: &Mutex<Shared>) -> std::sync::MutexGuard<'_, Shared> {
    // A poisoned lock means a subscriber task panicked; the state is still valid flags.
    s.lock().unwrap_or_else(|e| e.into_inner())
}
