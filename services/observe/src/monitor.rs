//! `wrenchflow monitor`: watch a running graph from anywhere on the Zenoh network — the
//! safety state, the active and shadow estimators with their disagreement, the wrench and
//! the per-stage latency from the header traces. A refreshing text view for people,
//! `--json` (one object per active sample) for scripts.
//!
//! [`Watch`] is the state both this view and the web dashboard (`dashboard.rs`) are built
//! on; [`Feed`] merges the few streams it needs into one queue; [`wrenchflow_bus::swap::request`] is the
//! client side of the mapper's swap query.

use std::collections::{BTreeMap, BTreeSet, VecDeque};
use std::io::{IsTerminal, Write};
use std::time::{Duration, Instant};

use prost::Message;
use serde_json::{json, Value};
use wrenchflow_bus::CancellationToken;
use wrenchflow_core::keys::Keys;
use wrenchflow_core::msg::{SafetyEvent, SafetyMode, SafetyState, Status, StopCause, Truth, Wrench};
use wrenchflow_core::time::now_ns;
use zenoh::sample::SampleKind;
use zenoh::Session;

/// How many recent samples the seq-matching rings and the latency windows keep: 2 s at
/// 1 kHz, enough to pair an active and a shadow sample of the same seq whatever order
/// they arrive in.
const RING: usize = 2048;
/// Recent safety events kept for display.
const EVENTS: usize = 50;

/// Finds the one robot with a running graph from its liveliness tokens
/// (`wf/{robot}/alive/**`), waiting up to `wait` for the first token to be seen.
pub async fn discover_robot(session: &Session, wait: Duration) -> anyhow::Result<String> {
    let deadline = Instant::now() + wait;
    loop {
        let replies = session
            .liveliness()
            .get("wf/*/alive/**")
            .timeout(Duration::from_millis(500))
            .await
            .map_err(|e| anyhow::anyhow!("querying liveliness tokens wf/*/alive/**: {e}"))?;
        let mut robots = BTreeSet::new();
        while let Ok(reply) = replies.recv_async().await {
            if let Ok(s) = reply.result() {
                if let Some(r) = s.key_expr().as_str().split('/').nth(1) {
                    robots.insert(r.to_string());
                }
            }
        }
        match robots.len() {
            1 => return Ok(robots.into_iter().next().unwrap_or_default()),
            0 if Instant::now() < deadline => tokio::time::sleep(Duration::from_millis(200)).await,
            0 => anyhow::bail!(
                "no running wrenchflow graph found (no liveliness token on wf/*/alive/**); \
                 check the Zenoh endpoint (-e) or pass --robot"
            ),
            _ => anyhow::bail!("several robots are running ({}); pick one with --robot", robots.into_iter().collect::<Vec<_>>().join(", ")),
        }
    }
}

/// One decoded input of the watch, tagged by the stream it came from.
pub enum Input {
    Active(Wrench, u64),
    Shadow(String, Wrench),
    Truth(Truth),
    Safety(SafetyState),
    Event(SafetyState),
    Status(Status),
    Alive(String, bool),
    /// A sample that did not decode: key and error.
    Malformed(String, String),
}

/// The subscriptions of a watch, merged into one queue in arrival order. Zenoh's
/// callbacks push into a bounded channel; a consumer that falls far behind loses samples
/// (counted in `dropped`) instead of growing without bound — this is a monitor, not the
/// control path.
pub struct Feed {
    rx: tokio::sync::mpsc::Receiver<Input>,
    dropped: std::sync::Arc<std::sync::atomic::AtomicU64>,
    _subs: Vec<zenoh::pubsub::Subscriber<()>>,
}

impl Feed {
    pub async fn open(session: &Session, keys: &Keys) -> anyhow::Result<Feed> {
        let (tx, rx) = tokio::sync::mpsc::channel::<Input>(1 << 16);
        let dropped = std::sync::Arc::new(std::sync::atomic::AtomicU64::new(0));
        let shadow_prefix = keys.wrench_shadow("");
        let alive_prefix = keys.alive("", "");
        let alive_prefix = alive_prefix.trim_end_matches('/').to_string() + "/";
        let mut subs = Vec::new();
        type Parse = Box<dyn Fn(&str, &[u8]) -> Result<Input, String> + Send + Sync>;
        let streams: Vec<(String, Parse)> = vec![
            (keys.wrench(), Box::new(|k, b| Ok(Input::Active(dec::<Wrench>(k, b)?, now_ns())))),
            (
                keys.wrench_shadow("*"),
                Box::new(move |k, b| {
                    let id = k.strip_prefix(&shadow_prefix).unwrap_or(k).to_string();
                    Ok(Input::Shadow(id, dec::<Wrench>(k, b)?))
                }),
            ),
            (keys.truth(), Box::new(|k, b| Ok(Input::Truth(dec::<Truth>(k, b)?)))),
            (keys.safety_state(), Box::new(|k, b| Ok(Input::Safety(dec::<SafetyState>(k, b)?)))),
            (keys.safety_events(), Box::new(|k, b| Ok(Input::Event(dec::<SafetyState>(k, b)?)))),
            (keys.status_all(), Box::new(|k, b| Ok(Input::Status(dec::<Status>(k, b)?)))),
        ];
        for (key, parse) in streams {
            let tx = tx.clone();
            let dropped = dropped.clone();
            let sub = session
                .declare_subscriber(key.clone())
                .callback(move |s| {
                    let k = s.key_expr().as_str();
                    let input = match parse(k, &s.payload().to_bytes()) {
                        Ok(i) => i,
                        Err(e) => Input::Malformed(k.to_string(), e),
                    };
                    if tx.try_send(input).is_err() {
                        dropped.fetch_add(1, std::sync::atomic::Ordering::Relaxed);
                    }
                })
                .await
                .map_err(|e| anyhow::anyhow!("declaring subscriber on {key}: {e}"))?;
            subs.push(sub);
        }
        let alive_key = keys.alive_all();
        let sub = session
            .liveliness()
            .declare_subscriber(alive_key.clone())
            .history(true)
            .callback(move |s| {
                let k = s.key_expr().as_str();
                let who = k.strip_prefix(&alive_prefix).unwrap_or(k).to_string();
                let _ = tx.try_send(Input::Alive(who, s.kind() == SampleKind::Put));
            })
            .await
            .map_err(|e| anyhow::anyhow!("declaring liveliness subscriber on {alive_key}: {e}"))?;
        subs.push(sub);
        Ok(Feed { rx, dropped, _subs: subs })
    }

    pub async fn recv(&mut self) -> Option<Input> {
        self.rx.recv().await
    }

    pub fn try_recv(&mut self) -> Option<Input> {
        self.rx.try_recv().ok()
    }

    pub fn dropped(&self) -> u64 {
        self.dropped.load(std::sync::atomic::Ordering::Relaxed)
    }
}

fn dec<M: Message + Default>(key: &str, b: &[u8]) -> Result<M, String> {
    wrenchflow_bus::decode::<M>(key, b)
}

/// A ring of recent values with percentiles.
#[derive(Default, Clone)]
pub struct Window {
    v: VecDeque<f64>,
}

impl Window {
    pub fn push(&mut self, x: f64) {
        if self.v.len() == RING {
            self.v.pop_front();
        }
        self.v.push_back(x);
    }
    pub fn len(&self) -> usize {
        self.v.len()
    }
    pub fn is_empty(&self) -> bool {
        self.v.is_empty()
    }
    /// (p50, p99, max); zeros when empty.
    pub fn stats(&self) -> (f64, f64, f64) {
        if self.v.is_empty() {
            return (0.0, 0.0, 0.0);
        }
        let mut s: Vec<f64> = self.v.iter().copied().collect();
        s.sort_by(|a, b| a.total_cmp(b));
        let p = |q: f64| s[((s.len() - 1) as f64 * q).round() as usize];
        (p(0.5), p(0.99), s[s.len() - 1])
    }
    pub fn values(&self) -> impl Iterator<Item = f64> + '_ {
        self.v.iter().copied()
    }
}

/// Recent (seq, wrench) pairs of one stream, for pairing samples of the same seq.
#[derive(Default)]
struct SeqRing(VecDeque<(u64, [f64; 6])>);

impl SeqRing {
    fn push(&mut self, seq: u64, w: [f64; 6]) {
        if self.0.len() == RING {
            self.0.pop_front();
        }
        self.0.push_back((seq, w));
    }
    /// Searches from the newest end: the partner of a fresh sample is almost always
    /// among the last few.
    fn get(&self, seq: u64) -> Option<[f64; 6]> {
        self.0.iter().rev().find(|(s, _)| *s == seq).map(|(_, w)| *w)
    }
}

fn six(v: &[f64]) -> [f64; 6] {
    let mut w = [f64::NAN; 6];
    for (o, x) in w.iter_mut().zip(v) {
        *o = *x;
    }
    w
}

/// |ΔF|: the norm of the force difference (the first three components).
fn force_delta(a: &[f64; 6], b: &[f64; 6]) -> f64 {
    ((a[0] - b[0]).powi(2) + (a[1] - b[1]).powi(2) + (a[2] - b[2]).powi(2)).sqrt()
}

/// What the watch knows of one estimator instance.
#[derive(Default)]
pub struct EstimatorView {
    pub algorithm: String,
    /// The last sample came on the active stream.
    pub active: bool,
    pub warmed_up: bool,
    pub last: Option<Wrench>,
    pub last_seen: Option<Instant>,
    /// |ΔF| to the active estimator at the same seq, latest and over the recent window.
    pub disagreement: Option<f64>,
    pub disagreement_window: Window,
    ring: SeqRing,
}

/// The monitor's state, fed by [`Feed`] inputs.
#[derive(Default)]
pub struct Watch {
    pub robot: String,
    /// Active-stream samples seen, and the seq bookkeeping across them.
    pub samples: u64,
    pub last_seq: Option<u64>,
    pub missing: u64,
    pub repeated: u64,
    pub active_id: Option<String>,
    /// (seq, from, to) of every change of the estimator on the active stream.
    pub switches: Vec<(u64, String, String)>,
    pub active: Option<Wrench>,
    active_ring: SeqRing,
    pub estimators: BTreeMap<String, EstimatorView>,
    pub truth: Option<Truth>,
    truth_ring: SeqRing,
    pub safety: Option<SafetyState>,
    pub events: VecDeque<SafetyEvent>,
    pub status: BTreeMap<String, Status>,
    pub alive: BTreeSet<String>,
    /// Per stage (`stage/instance`): time inside the stage (sent − received), µs.
    pub stage_latency: BTreeMap<String, Window>,
    /// Per stage: time from the source stamp to the stage's send, µs.
    pub since_source: BTreeMap<String, Window>,
    /// Source stamp → arrival here, µs.
    pub end_to_end: Window,
    pub malformed: u64,
    pub last_error: String,
    started: Option<Instant>,
    rate_mark: Option<(Instant, u64)>,
    pub rate_hz: f64,
}

impl Watch {
    pub fn new(robot: &str) -> Self {
        Watch { robot: robot.to_string(), ..Default::default() }
    }

    /// Applies one input; returns true when it was an active-stream sample.
    pub fn apply(&mut self, input: Input) -> bool {
        match input {
            Input::Active(w, arrival) => {
                self.on_active(w, arrival);
                return true;
            }
            Input::Shadow(id, w) => self.on_shadow(id, w),
            Input::Truth(t) => {
                if let Some(h) = &t.header {
                    if t.has_wrench {
                        self.truth_ring.push(h.seq, six(&t.wrench));
                    }
                }
                self.truth = Some(t);
            }
            Input::Safety(s) => self.safety = Some(s),
            Input::Event(s) => {
                if let Some(e) = s.last_event.clone() {
                    if self.events.len() == EVENTS {
                        self.events.pop_front();
                    }
                    self.events.push_back(e);
                }
                self.safety = Some(s);
            }
            Input::Status(s) => {
                self.status.insert(format!("{}/{}", s.stage, s.instance), s);
            }
            Input::Alive(who, up) => {
                if up {
                    self.alive.insert(who);
                } else {
                    self.alive.remove(&who);
                }
            }
            Input::Malformed(key, e) => {
                self.malformed += 1;
                self.last_error = format!("{key}: {e}");
            }
        }
        false
    }

    fn on_active(&mut self, w: Wrench, arrival_ns: u64) {
        let now = Instant::now();
        self.started.get_or_insert(now);
        let seq = w.header.as_ref().map_or(0, |h| h.seq);
        if let Some(last) = self.last_seq {
            if seq == last {
                self.repeated += 1;
            } else if seq > last + 1 {
                self.missing += seq - last - 1;
            }
        }
        self.last_seq = Some(self.last_seq.map_or(seq, |l| l.max(seq)));
        self.samples += 1;
        match self.rate_mark {
            None => self.rate_mark = Some((now, self.samples)),
            Some((t0, n0)) if now.duration_since(t0) >= Duration::from_secs(1) => {
                self.rate_hz = (self.samples - n0) as f64 / now.duration_since(t0).as_secs_f64();
                self.rate_mark = Some((now, self.samples));
            }
            _ => {}
        }
        if let Some(prev) = &self.active_id {
            if *prev != w.estimator_id {
                self.switches.push((seq, prev.clone(), w.estimator_id.clone()));
            }
        }
        self.active_id = Some(w.estimator_id.clone());
        if let Some(h) = &w.header {
            for s in &h.trace {
                let key = format!("{}/{}", s.stage, s.instance);
                self.stage_latency.entry(key.clone()).or_default().push(s.sent_ns.saturating_sub(s.received_ns) as f64 / 1e3);
                if h.stamp_ns > 0 {
                    self.since_source.entry(key).or_default().push(s.sent_ns.saturating_sub(h.stamp_ns) as f64 / 1e3);
                }
            }
            if h.stamp_ns > 0 {
                self.end_to_end.push(arrival_ns.saturating_sub(h.stamp_ns) as f64 / 1e3);
            }
        }
        let wv = six(&w.wrench);
        self.active_ring.push(seq, wv);
        let active_id = w.estimator_id.clone();
        for (id, e) in self.estimators.iter_mut() {
            if *id == active_id {
                continue;
            }
            e.active = false;
            if let Some(sw) = e.ring.get(seq) {
                let d = force_delta(&wv, &sw);
                e.disagreement = Some(d);
                e.disagreement_window.push(d);
            }
        }
        let e = self.estimators.entry(active_id).or_default();
        e.active = true;
        e.algorithm = w.algorithm.clone();
        e.warmed_up = w.warmed_up;
        e.last_seen = Some(now);
        e.disagreement = None;
        e.ring.push(seq, wv);
        e.last = Some(w.clone());
        self.active = Some(w);
    }

    fn on_shadow(&mut self, id: String, w: Wrench) {
        let seq = w.header.as_ref().map_or(0, |h| h.seq);
        let wv = six(&w.wrench);
        let partner = self.active_ring.get(seq);
        let e = self.estimators.entry(id).or_default();
        e.active = false;
        e.algorithm = w.algorithm.clone();
        e.warmed_up = w.warmed_up;
        e.last_seen = Some(Instant::now());
        e.ring.push(seq, wv);
        if let Some(a) = partner {
            let d = force_delta(&a, &wv);
            e.disagreement = Some(d);
            e.disagreement_window.push(d);
        }
        e.last = Some(w);
    }

    /// Truth wrench at the seq of the latest active sample, when the source has one.
    pub fn truth_at_active(&self) -> Option<[f64; 6]> {
        let seq = self.active.as_ref()?.header.as_ref()?.seq;
        self.truth_ring.get(seq)
    }

    /// Whether an estimator's liveliness token is up.
    pub fn is_alive(&self, id: &str) -> bool {
        self.alive.contains(&format!("estimator/{id}"))
    }

    /// Every estimator the watch knows: from wrench streams, status and liveliness.
    pub fn estimator_ids(&self) -> BTreeSet<String> {
        let mut ids: BTreeSet<String> = self.estimators.keys().cloned().collect();
        for who in self.alive.iter().chain(self.status.keys()) {
            if let Some(id) = who.strip_prefix("estimator/") {
                ids.insert(id.to_string());
            }
        }
        ids
    }

    /// The safety mode as a word.
    pub fn safety_mode(&self) -> &'static str {
        match self.safety.as_ref().map(|s| s.mode()) {
            Some(SafetyMode::Running) => "RUNNING",
            Some(SafetyMode::ProtectiveStop) => "PROTECTIVE_STOP",
            Some(SafetyMode::Unspecified) => "UNSPECIFIED",
            None => "UNKNOWN",
        }
    }

    /// One JSON object for an active sample (`--json`): seq, estimator, wrench, τ_ext,
    /// safety state and the stage stamps.
    pub fn sample_json(&self, w: &Wrench, arrival_ns: u64) -> Value {
        let h = w.header.clone().unwrap_or_default();
        json!({
            "robot": h.robot,
            "seq": h.seq,
            "stamp_ns": h.stamp_ns,
            "source_time": h.source_time,
            "received_ns": arrival_ns,
            "estimator": w.estimator_id,
            "algorithm": w.algorithm,
            "active": w.active,
            "warmed_up": w.warmed_up,
            "wrench": w.wrench,
            "tau_ext": w.tau_ext,
            "condition_number": finite_or_null(w.condition_number),
            "safety": self.safety_json(),
            "stamps": h.trace.iter().map(|s| json!({
                "stage": s.stage, "instance": s.instance, "received_ns": s.received_ns, "sent_ns": s.sent_ns,
            })).collect::<Vec<_>>(),
        })
    }

    pub fn safety_json(&self) -> Value {
        match &self.safety {
            None => Value::Null,
            Some(s) => json!({
                "mode": self.safety_mode(),
                "stop_id": s.stop_id,
                "acknowledged": s.acknowledged,
                "force_norm": finite_or_null(s.force_norm),
                "force_limit": finite_or_null(s.force_limit),
                "region": s.region,
                "last_event": s.last_event.as_ref().map(event_json),
            }),
        }
    }

    /// The text view.
    pub fn render(&self, dropped: u64) -> String {
        use std::fmt::Write as _;
        let mut o = String::new();
        let _ = writeln!(
            o,
            "wrenchflow monitor — robot {}   samples {}   seq {}   {:.0} Hz   missing {}   repeated {}{}",
            self.robot,
            self.samples,
            self.last_seq.map_or("-".to_string(), |s| s.to_string()),
            self.rate_hz,
            self.missing,
            self.repeated,
            if dropped > 0 { format!("   (monitor dropped {dropped})") } else { String::new() }
        );
        let _ = write!(o, "safety: {}", self.safety_mode());
        if let Some(s) = &self.safety {
            let _ = write!(o, "   |F| {:.1} N / limit {:.1} N", s.force_norm, s.force_limit);
            if !s.region.is_empty() {
                let _ = write!(o, " ({})", s.region);
            }
            let _ = write!(o, "   stop_id {}{}", s.stop_id, if s.acknowledged { " acknowledged" } else { "" });
        }
        o.push('\n');
        if let Some((seq, from, to)) = self.switches.last() {
            let _ = writeln!(o, "last swap: {from} -> {to} at seq {seq} ({} swaps seen)", self.switches.len());
        }
        let _ = writeln!(o, "\nestimators               algo        state    |F| N     |ΔF| N (p50/p99 vs active)");
        for id in self.estimator_ids() {
            let e = self.estimators.get(&id);
            let active = e.is_some_and(|e| e.active);
            let f = e.and_then(|e| e.last.as_ref()).map(|w| {
                let w = six(&w.wrench);
                (w[0] * w[0] + w[1] * w[1] + w[2] * w[2]).sqrt()
            });
            let state = match (self.is_alive(&id), e.is_some_and(|e| e.warmed_up)) {
                (false, _) => "lost",
                (true, false) => "warming",
                (true, true) => "ready",
            };
            let dis = match e {
                Some(e) if !active && !e.disagreement_window.is_empty() => {
                    let (p50, p99, _) = e.disagreement_window.stats();
                    format!("{:8.3}  ({p50:.3}/{p99:.3})", e.disagreement.unwrap_or(f64::NAN))
                }
                _ if active => "(active)".to_string(),
                _ => "-".to_string(),
            };
            let _ = writeln!(
                o,
                "  {} {:<20}  {:<10}  {:<7}  {:>8}  {}",
                if active { "*" } else { " " },
                id,
                e.map_or("", |e| e.algorithm.as_str()),
                state,
                f.map_or("-".to_string(), |f| format!("{f:.2}")),
                dis
            );
        }
        if let Some(w) = &self.active {
            let _ = writeln!(o, "\nwrench ({}):   {}", w.estimator_id, fmt_wrench(&w.wrench));
            if let Some(t) = self.truth_at_active() {
                let _ = writeln!(o, "truth:{}   {}", " ".repeat(w.estimator_id.len() + 3), fmt_wrench(&t));
            }
            let tau: Vec<String> = w.tau_ext.iter().map(|x| format!("{x:8.3}")).collect();
            let _ = writeln!(o, "tau_ext N·m:  {}", tau.join(" "));
        } else {
            let _ = writeln!(o, "\n(no sample on wf/{}/wrench yet)", self.robot);
        }
        let _ = writeln!(o, "\nlatency µs (active stream)   in stage p50    p99    since source p50    p99");
        for (stage, w) in &self.stage_latency {
            let (a50, a99, _) = w.stats();
            let (s50, s99, _) = self.since_source.get(stage).map_or((0.0, 0.0, 0.0), |w| w.stats());
            let _ = writeln!(o, "  {stage:<26} {a50:>12.0} {a99:>6.0} {s50:>19.0} {s99:>6.0}");
        }
        let (e50, e99, emax) = self.end_to_end.stats();
        let _ = writeln!(o, "  {:<26} {:>12} {:>6} {e50:>19.0} {e99:>6.0}   max {emax:.0}", "end to end (here)", "", "");
        if !self.events.is_empty() {
            let _ = writeln!(o, "\nsafety events (latest last)");
            for e in self.events.iter().rev().take(5).collect::<Vec<_>>().into_iter().rev() {
                let _ = writeln!(o, "  seq {:>8}  {:<22} {}", e.seq, cause_name(e.cause()), e.detail);
            }
        }
        let stages: Vec<&String> = self.alive.iter().collect();
        let _ = writeln!(o, "\nalive: {}", stages.iter().map(|s| s.as_str()).collect::<Vec<_>>().join("  "));
        if self.malformed > 0 {
            let _ = writeln!(o, "malformed samples: {} (last: {})", self.malformed, self.last_error);
        }
        o
    }
}

fn fmt_wrench(w: &[f64]) -> String {
    let names = ["fx", "fy", "fz", "mx", "my", "mz"];
    names.iter().zip(w).map(|(n, x)| format!("{n} {x:8.2}")).collect::<Vec<_>>().join("  ")
}

/// JSON has no NaN/∞: such values go out as null.
pub fn finite_or_null(x: f64) -> Value {
    if x.is_finite() {
        json!(x)
    } else {
        Value::Null
    }
}

pub fn cause_name(c: StopCause) -> &'static str {
    c.as_str_name().strip_prefix("STOP_CAUSE_").unwrap_or(c.as_str_name())
}

pub fn event_json(e: &SafetyEvent) -> Value {
    json!({
        "time_ns": e.time_ns,
        "cause": cause_name(e.cause()),
        "detail": e.detail,
        "values": e.values.iter().map(|v| finite_or_null(*v)).collect::<Vec<_>>(),
        "seq": e.seq,
        "stop_id": e.stop_id,
    })
}

/// Options of `wrenchflow monitor`.
#[derive(Debug, Clone)]
pub struct MonitorOptions {
    /// None: discover the one running robot.
    pub robot: Option<String>,
    pub json: bool,
    /// Stop after this many active samples.
    pub count: Option<u64>,
    pub duration: Option<Duration>,
    /// Text view refresh period.
    pub refresh: Duration,
}

/// Runs the monitor until `shutdown`, `count` samples or `duration`.
pub async fn monitor(session: Session, opts: MonitorOptions, shutdown: CancellationToken) -> anyhow::Result<()> {
    let robot = match &opts.robot {
        Some(r) => r.clone(),
        None => discover_robot(&session, Duration::from_secs(5)).await?,
    };
    let keys = Keys::new(&robot);
    let mut feed = Feed::open(&session, &keys).await?;
    let mut watch = Watch::new(&robot);
    let deadline = opts.duration.map(|d| tokio::time::Instant::now() + d);
    let mut tick = tokio::time::interval(opts.refresh.max(Duration::from_millis(20)));
    let tty = std::io::stdout().is_terminal();
    let mut out = std::io::BufWriter::new(std::io::stdout().lock());
    let mut emitted = 0u64;
    loop {
        tokio::select! {
            _ = shutdown.cancelled() => break,
            _ = async { match deadline { Some(d) => tokio::time::sleep_until(d).await, None => std::future::pending().await } } => break,
            _ = tick.tick(), if !opts.json => {
                let view = watch.render(feed.dropped());
                // A terminal gets the view redrawn in place; a pipe gets one view per refresh.
                if tty {
                    write!(out, "\x1b[H\x1b[2J{view}")?;
                } else {
                    writeln!(out, "{view}----")?;
                }
                out.flush()?;
            }
            input = feed.recv() => {
                let Some(input) = input else { break };
                let sample = match &input {
                    Input::Active(w, t) if opts.json => Some((w.clone(), *t)),
                    _ => None,
                };
                let active = watch.apply(input);
                if active {
                    emitted += 1;
                    if let Some((w, t)) = sample {
                        // A closed pipe (`| head`) ends the monitor quietly.
                        if writeln!(out, "{}", watch.sample_json(&w, t)).is_err() {
                            break;
                        }
                        // Flush when the queue is drained, so a reader sees samples live
                        // without a write per sample at 1 kHz.
                        if feed.rx.is_empty() && out.flush().is_err() {
                            break;
                        }
                    }
                    if opts.count.is_some_and(|n| emitted >= n) {
                        break;
                    }
                }
            }
        }
    }
    if !opts.json {
        let view = watch.render(feed.dropped());
        let _ = writeln!(out, "{view}");
    }
    let _ = out.flush();
    Ok(())
}
