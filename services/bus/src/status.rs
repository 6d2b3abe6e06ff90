//! The status every stage reports on `wf/{robot}/status/{stage}/{instance}`: counts in and
//! out, rejects by cause, last error, step cost and per-stage latency from the traces of
//! what it received. Published periodically and answered on query.

use std::collections::BTreeMap;
use std::sync::{Arc, Mutex};
use std::time::Duration;

use prost::Message;
use wrenchflow_core::msg::{Header, LatencyStat, RejectCount, Status};
use wrenchflow_core::time::now_ns;
use zenoh::Session;

use crate::CancellationToken;

const WINDOW: usize = 2048;

/// A ring of recent values for percentile estimates.
#[derive(Default)]
struct Ring {
    v: Vec<f64>,
    next: usize,
}

impl Ring {
    fn push(&mut self, x: f64) {
        if self.v.len() < WINDOW {
            self.v.push(x);
        } else {
            self.v[self.next] = x;
        }
        self.next = (self.next + 1) % WINDOW;
    }
    fn stats(&self) -> (f64, f64, f64) {
        if self.v.is_empty() {
            return (0.0, 0.0, 0.0);
        }
        let mut s = self.v.clone();
        s.sort_by(|a, b| a.total_cmp(b));
        let p = |q: f64| s[((s.len() - 1) as f64 * q).round() as usize];
        (p(0.5), p(0.99), s[s.len() - 1])
    }
}

#[derive(Default)]
struct Inner {
    samples_in: u64,
    samples_out: u64,
    rejects: BTreeMap<String, u64>,
    last_error: String,
    cost_sum_us: f64,
    cost_n: u64,
    cost_max_us: f64,
    latency: BTreeMap<String, Ring>,
    detail: String,
    /// Per cause: when its last log line was written, and the rejects not logged since.
    logged: BTreeMap<String, (std::time::Instant, u64)>,
}

/// A cause's rejects are logged at most this often (every one is counted): at 1 kHz a
/// line per reject would drown the log, and the first line names the cause already.
const REJECT_LOG_PERIOD: Duration = Duration::from_secs(1);

/// Cheap-to-clone handle the stage's hot loop updates.
#[derive(Clone)]
pub struct StatusHandle {
    robot: String,
    stage: String,
    instance: String,
    inner: Arc<Mutex<Inner>>,
}

impl StatusHandle {
    pub fn new(robot: &str, stage: &str, instance: &str) -> Self {
        StatusHandle { robot: robot.into(), stage: stage.into(), instance: instance.into(), inner: Arc::new(Mutex::new(Inner::default())) }
    }

    fn with<R>(&self, f: impl FnOnce(&mut Inner) -> R) -> R {
        // A poisoned lock only means another thread panicked mid-update of counters;
        // the counters are still the best we have.
        let mut g = self.inner.lock().unwrap_or_else(|e| e.into_inner());
        f(&mut g)
    }

    pub fn sample_in(&self) {
        self.with(|i| i.samples_in += 1);
    }
    pub fn sample_out(&self) {
        self.with(|i| i.samples_out += 1);
    }
    /// Counts a rejected input by cause and keeps the message as the last error.
    pub fn reject(&self, cause: &str, message: impl Into<String>) {
        let message = message.into();
        let now = std::time::Instant::now();
        let log = self.with(|i| {
            *i.rejects.entry(cause.to_string()).or_default() += 1;
            let log = match i.logged.get_mut(cause) {
                Some((at, quiet)) if now.duration_since(*at) < REJECT_LOG_PERIOD => {
                    *quiet += 1;
                    None
                }
                Some((at, quiet)) => {
                    let q = *quiet;
                    (*at, *quiet) = (now, 0);
                    Some(q)
                }
                None => {
                    i.logged.insert(cause.to_string(), (now, 0));
                    Some(0)
                }
            };
            i.last_error = message.clone();
            log
        });
        match log {
            Some(0) => tracing::warn!(stage = %self.stage, instance = %self.instance, cause, "{message}"),
            Some(q) => {
                tracing::warn!(stage = %self.stage, instance = %self.instance, cause, "{message} (and {q} more since the last line)")
            }
            None => {}
        }
    }
    pub fn error(&self, message: impl Into<String>) {
        let message = message.into();
        self.with(|i| i.last_error = message);
    }
    pub fn step_cost(&self, seconds: f64) {
        let us = seconds * 1e6;
        self.with(|i| {
            i.cost_sum_us += us;
            i.cost_n += 1;
            i.cost_max_us = i.cost_max_us.max(us);
        });
    }
    pub fn set_detail(&self, detail: impl Into<String>) {
        let d = detail.into();
        self.with(|i| i.detail = d);
    }
    /// Records the per-stage latencies of a received sample's trace, and the source →
    /// this stage latency under "end_to_end".
    pub fn observe_trace(&self, header: &Header, received_ns: u64) {
        self.with(|i| {
            for s in &header.trace {
                let dt = s.sent_ns.saturating_sub(s.received_ns) as f64 / 1e3;
                i.latency.entry(format!("{}/{}", s.stage, s.instance)).or_default().push(dt);
            }
            if header.stamp_ns > 0 {
                let e2e = received_ns.saturating_sub(header.stamp_ns) as f64 / 1e3;
                i.latency.entry("end_to_end".to_string()).or_default().push(e2e);
            }
        });
    }
    pub fn counts(&self) -> (u64, u64) {
        self.with(|i| (i.samples_in, i.samples_out))
    }
    pub fn rejects(&self) -> BTreeMap<String, u64> {
        self.with(|i| i.rejects.clone())
    }

    pub fn snapshot(&self) -> Status {
        self.with(|i| Status {
            robot: self.robot.clone(),
            stage: self.stage.clone(),
            instance: self.instance.clone(),
            time_ns: now_ns(),
            samples_in: i.samples_in,
            samples_out: i.samples_out,
            rejects: i.rejects.iter().map(|(c, n)| RejectCount { cause: c.clone(), count: *n }).collect(),
            last_error: i.last_error.clone(),
            step_cost_mean_us: if i.cost_n > 0 { i.cost_sum_us / i.cost_n as f64 } else { 0.0 },
            step_cost_max_us: i.cost_max_us,
            latency: i
                .latency
                .iter()
                .map(|(stage, r)| {
                    let (p50, p99, max) = r.stats();
                    LatencyStat { stage: stage.clone(), p50_us: p50, p99_us: p99, max_us: max }
                })
                .collect(),
            detail: i.detail.clone(),
        })
    }
}

/// Publishes a stage's status every `period` and answers queries on the same key.
pub struct StatusReporter;

impl StatusReporter {
    pub async fn spawn(
        session: &Session,
        key: String,
        handle: StatusHandle,
        period: Duration,
        shutdown: CancellationToken,
    ) -> anyhow::Result<tokio::task::JoinHandle<()>> {
        let queryable =
            session.declare_queryable(key.clone()).await.map_err(|e| anyhow::anyhow!("declaring status queryable {key}: {e}"))?;
        let publisher = session
            .declare_publisher(key.clone())
            .congestion_control(zenoh::qos::CongestionControl::Drop)
            .priority(zenoh::qos::Priority::Background)
            .await
            .map_err(|e| anyhow::anyhow!("declaring status publisher {key}: {e}"))?;
        Ok(tokio::spawn(async move {
            let mut tick = tokio::time::interval(period);
            loop {
                tokio::select! {
                    _ = shutdown.cancelled() => break,
                    _ = tick.tick() => {
                        let _ = publisher.put(handle.snapshot().encode_to_vec()).await;
                    }
                    q = queryable.recv_async() => {
                        let Ok(q) = q else { break };
                        let _ = q.reply(key.clone(), handle.snapshot().encode_to_vec()).await;
                    }
                }
            }
        }))
    }
}
