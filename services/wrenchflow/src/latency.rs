//! `wrenchflow bench latency`: the graph's latency against bare Zenoh, in one run on this
//! machine. Every round runs, one after the other, (a) the graph as processes as `up`
//! starts them, (b) a bare relay chain — processes that only copy a payload, stamp it and
//! put it on — with the graph's topology, message sizes (those the graph run just put on
//! the wire) and QoS, and (c) the graph as threads of this process (`up --in-process`).
//! The samples at the ends of the chains (the monitor's safety state, the controller's
//! joint command) carry a trace of (received, sent) stamps per stage: per hop, per stage
//! and end to end from the drive sample to the safety decision and to the command.
//!
//! The rounds alternate because this VM's latency comes in bursts: a comparison is made
//! within a round, and the table gives each mode's median and best over the rounds.

use std::collections::BTreeMap;
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use prost::Message;
use serde_json::{json, Value};
use wrenchflow_bus::{CancellationToken, Pub, Qos, ZenohArgs};
use wrenchflow_core::keys::stage;
use wrenchflow_core::keys::Keys;
use wrenchflow_core::msg::{Header, JointCommand, SafetyState};
use wrenchflow_core::time::now_ns;

use crate::graph::{Graph, Health, Running};
use crate::soak::{parse_cpu_ticks, soak_scenario};
use crate::up::UpArgs;
use wrenchflow_core::sync::lock;

#[derive(clap::ValueEnum, Clone, Copy, Debug, PartialEq, Eq, PartialOrd, Ord)]
pub enum Mode {
    /// The graph's stages as processes (what `up` starts).
    Process,
    /// Relay processes with the graph's topology, sizes and QoS: the floor.
    Bare,
    /// The graph's stages as threads of this process on one session.
    InProcess,
}

impl Mode {
    fn name(self) -> &'static str {
        match self {
            Mode::Process => "process",
            Mode::Bare => "bare",
            Mode::InProcess => "in-process",
        }
    }
}

#[derive(clap::Args, Debug, Clone)]
pub struct LatencyArgs {
    /// The source's rate, Hz.
    #[arg(long, default_value_t = 1000.0)]
    pub rate: f64,
    /// Seconds each mode runs in a round (after --warmup).
    #[arg(long, default_value_t = 10.0)]
    pub duration: f64,
    /// Rounds; each runs every mode once.
    #[arg(long, default_value_t = 3)]
    pub rounds: usize,
    /// The modes of a round, in order [default: process,bare,in-process]; bare needs a
    /// graph mode before it (its message sizes are the graph's).
    #[arg(long, value_enum, value_delimiter = ',')]
    pub modes: Vec<Mode>,
    /// The simulator scenario the source runs (its period set from --rate).
    #[arg(long, default_value = "contact")]
    pub scenario: String,
    /// Seconds at the start of each run left out (links coming up, filters warming up).
    #[arg(long, default_value_t = 1.0)]
    pub warmup: f64,
    /// The hub's loopback TCP port; the stages' and the relays' follow it.
    #[arg(long, default_value_t = 17847)]
    pub port: u16,
    /// The report as JSON (one object) instead of the table.
    #[arg(long)]
    pub json: bool,
}

/// `bench relay`: one link of the bare chain (run by `bench latency`, not by hand).
#[derive(clap::Args, Debug, Clone)]
pub struct RelayArgs {
    #[command(flatten)]
    pub zenoh: ZenohArgs,
    /// The key to take samples from; none: the chain's source.
    #[arg(long)]
    pub from: Option<String>,
    /// The key to put them on.
    #[arg(long)]
    pub to: String,
    /// The payload size put on, bytes (the graph's message at this hop).
    #[arg(long)]
    pub size: usize,
    /// This relay's stamp slot in the payload (the source's is 0).
    #[arg(long)]
    pub slot: usize,
    /// The QoS of what it puts (data, or heartbeat as the monitor's state).
    #[arg(long, value_enum, default_value_t = Qos::Data)]
    pub qos: Qos,
    /// Source only: the rate, Hz.
    #[arg(long)]
    pub rate: Option<f64>,
    /// Source only: how many samples.
    #[arg(long)]
    pub count: Option<u64>,
    /// Source only: liveliness tokens to wait for before the first sample.
    #[arg(long = "wait-for")]
    pub wait_for: Vec<String>,
    /// The liveliness token this relay declares once subscribed.
    #[arg(long)]
    pub token: Option<String>,
}

/// Where the relay chain lives on the wire.
const RELAY_ROBOT: &str = "latency-bench";
/// The chain's stamp slots: seq, then (received, sent) per slot.
const SLOTS: usize = 6;
const STAMPS_LEN: usize = 8 + 16 * SLOTS;

/// Writes `slot`'s stamps into a relay payload (grown to hold them).
pub fn put_stamps(buf: &mut Vec<u8>, slot: usize, received_ns: u64, sent_ns: u64) {
    if buf.len() < STAMPS_LEN {
        buf.resize(STAMPS_LEN, 0);
    }
    let at = 8 + 16 * slot;
    buf[at..at + 8].copy_from_slice(&received_ns.to_le_bytes());
    buf[at + 8..at + 16].copy_from_slice(&sent_ns.to_le_bytes());
}

/// The seq and the stamps of a relay payload, slot by slot (0: not passed).
pub fn read_stamps(buf: &[u8]) -> Option<(u64, [(u64, u64); SLOTS])> {
    if buf.len() < STAMPS_LEN {
        return None;
    }
    let u = |at: usize| u64::from_le_bytes(buf[at..at + 8].try_into().unwrap_or_default());
    let mut s = [(0, 0); SLOTS];
    for (k, v) in s.iter_mut().enumerate() {
        *v = (u(8 + 16 * k), u(16 + 16 * k));
    }
    Some((u(0), s))
}

/// One link of the bare chain: take, copy, stamp, put — or, as the source, put `count`
/// samples at `rate`, paced as the drive bridge paces (the same timer).
pub async fn relay(args: &RelayArgs, shutdown: CancellationToken) -> anyhow::Result<()> {
    let session = wrenchflow_bus::open_session(&args.zenoh).await?;
    let mut out = Pub::declare(&session, args.to.clone(), args.qos).await?;
    if args.slot >= SLOTS {
        anyhow::bail!("--slot {}: at most {}", args.slot, SLOTS - 1);
    }
    match &args.from {
        Some(from) => {
            let sub = wrenchflow_bus::subscribe(&session, from.clone()).await?;
            let _token = match &args.token {
                Some(t) => Some(session.liveliness().declare_token(t.clone()).await.map_err(|e| anyhow::anyhow!("token {t}: {e}"))?),
                None => None,
            };
            loop {
                let s = tokio::select! { _ = shutdown.cancelled() => break, s = sub.recv_async() => s };
                let Ok(s) = s else { break };
                let received = now_ns();
                let mut buf = s.payload().to_bytes().into_owned();
                buf.resize(args.size.max(STAMPS_LEN), 0);
                put_stamps(&mut buf, args.slot, received, now_ns());
                out.put_bytes(buf).await?;
            }
        }
        None => {
            let (Some(rate), Some(count)) = (args.rate, args.count) else { anyhow::bail!("the source needs --rate and --count") };
            wrenchflow_drive_bridge::wait_for_tokens(&session, &args.wait_for, Duration::from_secs(20)).await?;
            // As the bridge: subscriptions travel with the tokens; a short settle covers routing.
            tokio::time::sleep(Duration::from_millis(200)).await;
            let start = Instant::now();
            for seq in 1..=count {
                let due = start + Duration::from_secs_f64((seq - 1) as f64 / rate);
                if due > Instant::now() {
                    tokio::select! { _ = shutdown.cancelled() => break, _ = tokio::time::sleep_until(due.into()) => {} }
                }
                let mut buf = vec![0u8; args.size.max(STAMPS_LEN)];
                buf[..8].copy_from_slice(&seq.to_le_bytes());
                let t = now_ns();
                put_stamps(&mut buf, 0, t, t);
                out.put_bytes(buf).await?;
            }
        }
    }
    Ok(())
}

// ---------------------------------------------------------------------------------------
// Statistics

/// p50, p99, p99.9 and max of a set of values (µs), and how many.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct Percentiles {
    pub n: usize,
    pub p50: f64,
    pub p99: f64,
    pub p999: f64,
    pub max: f64,
}

/// Nearest-rank percentiles.
pub fn percentiles(values: &[f64]) -> Percentiles {
    if values.is_empty() {
        return Percentiles::default();
    }
    let mut v = values.to_vec();
    v.sort_by(f64::total_cmp);
    let at = |p: f64| v[((p * v.len() as f64).ceil() as usize).clamp(1, v.len()) - 1];
    Percentiles { n: v.len(), p50: at(0.50), p99: at(0.99), p999: at(0.999), max: v[v.len() - 1] }
}

fn median(mut v: Vec<f64>) -> f64 {
    if v.is_empty() {
        return f64::NAN;
    }
    v.sort_by(f64::total_cmp);
    let n = v.len();
    if n % 2 == 1 {
        v[n / 2]
    } else {
        0.5 * (v[n / 2 - 1] + v[n / 2])
    }
}

/// One trace as (stage, received_ns, sent_ns) in chain order.
/// A sample's path: (stage, received, sent) per hop, names borrowed from the sample.
type Trace<'a> = Vec<(&'a str, u64, u64)>;

/// One series of a run, found without formatting its name: the collector runs beside
/// the graph (in one process with it in the in-process mode), and a name built per sample
/// would be allocations the graph pays for.
#[derive(Clone, Copy)]
enum Metric<'a> {
    Hop(&'a str, &'a str),
    Step(&'a str),
    EndToEnd(&'static str),
    ToMapper,
}

impl Metric<'_> {
    fn is(&self, name: &str) -> bool {
        let rest = |prefix: &str, word: &str| name.strip_prefix(prefix).and_then(|r| r.strip_prefix(word));
        match *self {
            Metric::Hop(a, b) => rest("hop ", a).and_then(|r| r.strip_prefix('→')) == Some(b),
            Metric::Step(a) => rest("step ", a) == Some(""),
            Metric::EndToEnd(end) => rest("end to end: drive sample → ", end) == Some(""),
            Metric::ToMapper => name == TO_MAPPER,
        }
    }
    fn name(&self) -> String {
        match self {
            Metric::Hop(a, b) => format!("hop {a}→{b}"),
            Metric::Step(a) => format!("step {a}"),
            Metric::EndToEnd(end) => format!("end to end: drive sample → {end}"),
            Metric::ToMapper => TO_MAPPER.to_string(),
        }
    }
}

const TO_MAPPER: &str = "drive sample → mapper received (3 hops)";

/// What one run of one mode collected: values per metric, µs.
#[derive(Default)]
struct Collected {
    /// A few dozen series at most: a linear search beats hashing a formatted name.
    values: Vec<(String, Vec<f64>)>,
    /// The distinct seqs seen at each end.
    seqs: BTreeMap<&'static str, std::collections::BTreeSet<u64>>,
}

impl Collected {
    fn push(&mut self, m: Metric, v: f64) {
        match self.values.iter_mut().find(|(k, _)| m.is(k)) {
            Some((_, series)) => series.push(v),
            None => self.values.push((m.name(), vec![v])),
        }
    }

    /// The series of a metric by name.
    #[cfg(test)]
    fn series(&self, name: &str) -> Option<&[f64]> {
        self.values.iter().find(|(k, _)| k == name).map(|(_, v)| v.as_slice())
    }

    /// A trace ending in the safety decision ("decision") or the joint command ("command").
    fn add(&mut self, end: &'static str, seq: u64, trace: &Trace) {
        let Some(first) = trace.first() else { return };
        let us = |a: u64, b: u64| b.saturating_sub(a) as f64 / 1e3;
        for w in trace.windows(2) {
            self.push(Metric::Hop(w[0].0, w[1].0), us(w[0].2, w[1].1));
        }
        for s in &trace[1..] {
            self.push(Metric::Step(s.0), us(s.1, s.2));
        }
        let last = &trace[trace.len() - 1];
        self.push(Metric::EndToEnd(end), us(first.2, last.2));
        if end == "decision" {
            if let Some(m) = trace.iter().find(|s| s.0 == stage::WRENCH_MAPPER) {
                self.push(Metric::ToMapper, us(first.2, m.1));
            }
        }
        self.seqs.entry(end).or_default().insert(seq);
    }
}

fn graph_trace(h: &Header) -> Trace<'_> {
    h.trace.iter().map(|s| (s.stage.as_str(), s.received_ns, s.sent_ns)).collect()
}

/// Collects the traces of the samples on `key` as the chain's `end`.
async fn end_subscriber<M: Message + Default + 'static>(
    session: &zenoh::Session,
    key: String,
    g: Arc<Mutex<Gather>>,
    end: &'static str,
    header: fn(M) -> Option<Header>,
) -> anyhow::Result<zenoh::pubsub::Subscriber<()>> {
    session
        .declare_subscriber(key.clone())
        .callback(move |s| {
            let Some(h) = M::decode(&*s.payload().to_bytes()).ok().and_then(header) else { return };
            // A state no sample caused (the monitor's heartbeat) carries its stamp alone.
            if h.trace.len() < 2 {
                return;
            }
            let mut g = lock(&g);
            if g.counts(h.stamp_ns) {
                g.collected.add(end, h.seq, &graph_trace(&h));
            }
        })
        .await
        .map_err(|e| anyhow::anyhow!("subscribing to {key}: {e}"))
}

/// The relay chain's stages, slot by slot, named as the graph's so the tables line up.
const CHAIN: [&str; 5] = [stage::DRIVE_BRIDGE, stage::DYNAMICS, stage::ESTIMATOR, stage::WRENCH_MAPPER, stage::SAFETY_MONITOR];

fn relay_trace<'a>(stamps: &[(u64, u64); SLOTS], end_slot: usize, end_name: &'a str) -> Trace<'a> {
    let mut t: Trace = (0..4).map(|k| (CHAIN[k], stamps[k].0, stamps[k].1)).collect();
    t.push((end_name, stamps[end_slot].0, stamps[end_slot].1));
    t
}

/// A mode's run in one round: its metrics, CPU per process and what was put on the wire.
#[derive(Debug, Clone, Default)]
pub struct RunReport {
    pub mode: String,
    pub round: usize,
    pub metrics: BTreeMap<String, Percentiles>,
    /// % of one core over the measured window, per process (in-process: this one).
    pub cpu: BTreeMap<String, f64>,
    /// Distinct seqs seen at each end, and how many are missing between the first and the last.
    pub ends: BTreeMap<String, (u64, u64)>,
}

/// The whole bench.
#[derive(Debug, Clone, Default)]
pub struct LatencyReport {
    pub rate: f64,
    pub duration_s: f64,
    pub rounds: usize,
    pub sizes: BTreeMap<String, usize>,
    pub runs: Vec<RunReport>,
}

impl LatencyReport {
    fn modes(&self) -> Vec<String> {
        let mut m: Vec<String> = Vec::new();
        for r in &self.runs {
            if !m.contains(&r.mode) {
                m.push(r.mode.clone());
            }
        }
        m
    }

    /// A metric's percentile over the rounds of a mode: (median, best).
    fn over_rounds(&self, mode: &str, metric: &str, p: fn(&Percentiles) -> f64) -> (f64, f64) {
        let v: Vec<f64> = self.runs.iter().filter(|r| r.mode == mode).filter_map(|r| r.metrics.get(metric)).map(p).collect();
        let best = v.iter().copied().fold(f64::NAN, f64::min);
        (median(v), best)
    }

    /// A mode's end-to-end p99 over the bare chain's in the same round, median over rounds.
    pub fn ratio_to_bare(&self, mode: &str, metric: &str) -> f64 {
        let v: Vec<f64> = (0..self.rounds)
            .filter_map(|k| {
                let get =
                    |m: &str| self.runs.iter().find(|r| r.round == k && r.mode == m).and_then(|r| r.metrics.get(metric)).map(|p| p.p99);
                Some(get(mode)? / get("bare")?)
            })
            .collect();
        median(v)
    }

    fn metric_names(&self) -> Vec<String> {
        let mut names: Vec<String> = self.runs.iter().flat_map(|r| r.metrics.keys().cloned()).collect();
        names.sort_by_key(|n| (!n.starts_with("end to end"), !n.starts_with("drive sample"), !n.starts_with("hop"), n.clone()));
        names.dedup();
        names
    }

    pub fn to_json(&self) -> Value {
        let runs: Vec<Value> = self
            .runs
            .iter()
            .map(|r| {
                json!({
                    "mode": r.mode, "round": r.round,
                    "metrics": r.metrics.iter().map(|(k, p)| (k.clone(), json!({"n": p.n, "p50_us": p.p50, "p99_us": p.p99, "p99_9_us": p.p999, "max_us": p.max}))).collect::<serde_json::Map<_, _>>(),
                    "cpu_percent": r.cpu,
                    "ends": r.ends.iter().map(|(k, (n, gaps))| (k.clone(), json!({"samples": n, "seq_gaps": gaps}))).collect::<serde_json::Map<_, _>>(),
                })
            })
            .collect();
        let summary: serde_json::Map<String, Value> = self
            .modes()
            .iter()
            .map(|m| {
                let metrics: serde_json::Map<String, Value> = self
                    .metric_names()
                    .iter()
                    .map(|k| {
                        let (p50, p50_best) = self.over_rounds(m, k, |p| p.p50);
                        let (p99, p99_best) = self.over_rounds(m, k, |p| p.p99);
                        let ratio = if m == "bare" { 1.0 } else { self.ratio_to_bare(m, k) };
                        (
                            k.clone(),
                            json!({"p50_us_median": nan_null(p50), "p50_us_best": nan_null(p50_best),
                                   "p99_us_median": nan_null(p99), "p99_us_best": nan_null(p99_best),
                                   "p99_over_bare": nan_null(ratio)}),
                        )
                    })
                    .collect();
                (m.clone(), Value::Object(metrics))
            })
            .collect();
        json!({"rate_hz": self.rate, "duration_s": self.duration_s, "rounds": self.rounds, "message_sizes": self.sizes, "summary": summary, "runs": runs})
    }
}

fn nan_null(x: f64) -> Value {
    if x.is_finite() {
        json!(x)
    } else {
        Value::Null
    }
}

impl std::fmt::Display for LatencyReport {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        writeln!(
            f,
            "latency at {} Hz, {} round(s) × {} s per mode, µs: the median over the rounds (best in brackets); \
             ×bare: p99 over the bare chain's in the same round (median)",
            self.rate, self.rounds, self.duration_s
        )?;
        writeln!(
            f,
            "message sizes on the wire (bytes): {}",
            self.sizes.iter().map(|(k, v)| format!("{k} {v}")).collect::<Vec<_>>().join(", ")
        )?;
        writeln!(f, "{:<44} {:<10} {:>16} {:>16} {:>9} {:>9} {:>7}", "metric", "mode", "p50", "p99", "p99.9", "max", "×bare")?;
        for k in self.metric_names() {
            for m in self.modes() {
                if !self.runs.iter().any(|r| r.mode == m && r.metrics.contains_key(&k)) {
                    continue;
                }
                let (p50, p50b) = self.over_rounds(&m, &k, |p| p.p50);
                let (p99, p99b) = self.over_rounds(&m, &k, |p| p.p99);
                let (p999, _) = self.over_rounds(&m, &k, |p| p.p999);
                let (max, _) = self.over_rounds(&m, &k, |p| p.max);
                let ratio = if m == "bare" { String::new() } else { format!("{:.2}", self.ratio_to_bare(&m, &k)) };
                writeln!(
                    f,
                    "{:<44} {:<10} {:>16} {:>16} {:>9.1} {:>9.1} {:>7}",
                    k,
                    m,
                    format!("{p50:.1} ({p50b:.1})"),
                    format!("{p99:.1} ({p99b:.1})"),
                    p999,
                    max,
                    ratio
                )?;
            }
        }
        writeln!(f, "CPU, % of one core (median over rounds):")?;
        for m in self.modes() {
            let mut procs: Vec<String> = self.runs.iter().filter(|r| r.mode == m).flat_map(|r| r.cpu.keys().cloned()).collect();
            procs.sort();
            procs.dedup();
            let line: Vec<String> = procs
                .iter()
                .map(|p| {
                    format!("{p} {:.1}", median(self.runs.iter().filter(|r| r.mode == m).filter_map(|r| r.cpu.get(p).copied()).collect()))
                })
                .collect();
            writeln!(f, "  {m:<10} {}", line.join(", "))?;
        }
        writeln!(f, "samples at the ends (seq gaps), per run:")?;
        for r in &self.runs {
            let ends: Vec<String> = r.ends.iter().map(|(k, (n, g))| format!("{k} {n} ({g})")).collect();
            writeln!(f, "  round {} {:<10} {}", r.round + 1, r.mode, ends.join(", "))?;
        }
        Ok(())
    }
}

// ---------------------------------------------------------------------------------------
// The runs

fn cpu_ticks(pid: u32) -> Option<u64> {
    parse_cpu_ticks(&std::fs::read_to_string(format!("/proc/{pid}/stat")).ok()?)
}

/// CPU time of processes over the measured window: read at every poll, so a process that
/// ends first (the source) keeps its last reading.
#[derive(Default)]
struct CpuWindow {
    first: BTreeMap<String, (Instant, u64)>,
    last: BTreeMap<String, (Instant, u64)>,
}

impl CpuWindow {
    fn sample(&mut self, procs: &[(String, u32)]) {
        let now = Instant::now();
        for (name, pid) in procs {
            if let Some(t) = cpu_ticks(*pid) {
                self.first.entry(name.clone()).or_insert((now, t));
                self.last.insert(name.clone(), (now, t));
            }
        }
    }

    /// % of one core per process (100 clock ticks a second, as soak's).
    fn percent(&self) -> BTreeMap<String, f64> {
        self.last
            .iter()
            .filter_map(|(name, (t, ticks))| {
                let (t0, ticks0) = self.first.get(name)?;
                let dt = t.duration_since(*t0).as_secs_f64();
                (dt > 0.5).then(|| (name.clone(), ticks.saturating_sub(*ticks0) as f64 / 100.0 / dt * 100.0))
            })
            .collect()
    }
}

/// What the bench's subscribers gather during a run.
#[derive(Default)]
struct Gather {
    collected: Collected,
    /// The source stamp of the first sample seen; the warm-up counts from it.
    first_ns: Option<u64>,
    warmup_ns: u64,
    sizes: BTreeMap<String, usize>,
}

impl Gather {
    fn new(warmup_s: f64) -> Self {
        Gather { warmup_ns: (warmup_s * 1e9) as u64, ..Default::default() }
    }
    /// Whether a sample stamped `stamp_ns` is past the warm-up.
    fn counts(&mut self, stamp_ns: u64) -> bool {
        let first = *self.first_ns.get_or_insert(stamp_ns);
        stamp_ns >= first + self.warmup_ns
    }
    /// Whether the warm-up is over now.
    fn measuring(&self) -> bool {
        self.first_ns.is_some_and(|f| now_ns() >= f + self.warmup_ns)
    }
}

/// Waits one poll of a run (processes, the warm-up's end); false once interrupted.
async fn tick(shutdown: &CancellationToken) -> bool {
    tokio::select! {
        _ = shutdown.cancelled() => false,
        _ = tokio::time::sleep(Duration::from_millis(50)) => true,
    }
}

/// Waits until no liveliness token of `keyexpr` is left (the previous run's stages gone).
async fn wait_gone(session: &zenoh::Session, keyexpr: &str) -> anyhow::Result<()> {
    let until = Instant::now() + Duration::from_secs(20);
    while !wrenchflow_bus::alive_tokens(session, keyexpr, Duration::from_millis(300)).await?.is_empty() {
        if Instant::now() > until {
            anyhow::bail!("the previous run's stages are still alive after 20 s ({keyexpr})");
        }
        tokio::time::sleep(Duration::from_millis(100)).await;
    }
    Ok(())
}

async fn run_graph(
    graph: &Graph,
    session: &zenoh::Session,
    in_process: bool,
    args: &LatencyArgs,
    probe_sizes: bool,
    shutdown: &CancellationToken,
) -> anyhow::Result<(Collected, BTreeMap<String, f64>, BTreeMap<String, usize>)> {
    let keys = Keys::new(&graph.wire_name()?);
    wait_gone(session, &keys.alive_all()).await?;
    let g = Arc::new(Mutex::new(Gather::new(args.warmup)));
    let _state = end_subscriber::<SafetyState>(session, keys.safety_state(), g.clone(), "decision", |m| m.header).await?;
    let _cmd = end_subscriber::<JointCommand>(session, keys.cmd_joint(), g.clone(), "command", |m| m.header).await?;
    // The sizes of what the stages put on the wire, for the bare chain: taken in the
    // warm-up only (a subscriber more is load more), then undeclared.
    let mut probes = Vec::new();
    if probe_sizes {
        for (name, key) in [
            ("joint_state", keys.joint_state()),
            ("model", keys.model()),
            ("ext_torque", keys.ext_torque_all()),
            ("wrench", keys.wrench()),
            ("safety_state", keys.safety_state()),
        ] {
            let g = g.clone();
            probes.push(
                session
                    .declare_subscriber(key.clone())
                    .callback(move |s| {
                        let mut g = lock(&g);
                        if !g.measuring() {
                            let n = s.payload().len();
                            let e = g.sizes.entry(name.to_string()).or_insert(0);
                            *e = (*e).max(n);
                        }
                    })
                    .await
                    .map_err(|e| anyhow::anyhow!("subscribing to {key}: {e}"))?,
            );
        }
    }
    let mut running = Running::start(graph, session, &[], in_process, &[])?;
    let own = std::process::id();
    let mut cpu = CpuWindow::default();
    while tick(shutdown).await {
        if lock(&g).measuring() {
            probes.clear();
            let mut procs = running.pids();
            if in_process {
                procs.push(("this process".into(), own));
            }
            cpu.sample(&procs);
        }
        match running.poll() {
            Health::SourceFinished { ok: true, .. } => break,
            Health::SourceFinished { ok: false, detail } => anyhow::bail!("the drive bridge failed: {detail}"),
            Health::Crashed { stage, detail } => anyhow::bail!("stage {stage} exited during the run: {detail}"),
            Health::Up => {}
        }
    }
    // Let the last samples arrive.
    tokio::time::sleep(Duration::from_millis(200)).await;
    running.shutdown();
    drop(probes);
    let mut gg = lock(&g);
    Ok((std::mem::take(&mut gg.collected), cpu.percent(), std::mem::take(&mut gg.sizes)))
}

struct Relays(Vec<(String, std::process::Child)>);

impl Drop for Relays {
    fn drop(&mut self) {
        for (_, c) in &mut self.0 {
            let _ = c.kill();
            let _ = c.wait();
        }
    }
}

async fn run_bare(
    session: &zenoh::Session,
    hub: &str,
    args: &LatencyArgs,
    sizes: &BTreeMap<String, usize>,
    with_controller: bool,
    shutdown: &CancellationToken,
) -> anyhow::Result<(Collected, BTreeMap<String, f64>)> {
    let keys = Keys::new(RELAY_ROBOT);
    wait_gone(session, &keys.alive_all()).await?;
    let key = |k: &str| format!("wf/{RELAY_ROBOT}/relay/{k}");
    let size = |k: &str| sizes.get(k).copied().unwrap_or(0);
    // (name, from, to, size, slot, qos): the graph's chain, the mapper's output taken by
    // both the monitor and the controller.
    let mut links = vec![
        (stage::DYNAMICS, "joint_state", "model", size("model"), 1, Qos::Data),
        (stage::ESTIMATOR, "model", "ext_torque", size("ext_torque"), 2, Qos::Data),
        (stage::WRENCH_MAPPER, "ext_torque", "wrench", size("wrench"), 3, Qos::Data),
        (stage::SAFETY_MONITOR, "wrench", "decision", size("safety_state"), 4, Qos::Heartbeat),
    ];
    if with_controller {
        links.push((stage::FORCE_CONTROLLER, "wrench", "command", size("wrench"), 5, Qos::Data));
    }
    let exe = std::env::current_exe().map_err(|e| anyhow::anyhow!("this executable: {e}"))?;
    let spawn = |name: &str, k: usize, extra: Vec<String>| -> anyhow::Result<(String, std::process::Child)> {
        let z = ZenohArgs::loopback(&[format!("tcp/127.0.0.1:{}", args.port as usize + 20 + k)], &[hub.to_string()]);
        let mut argv = vec!["bench".to_string(), "relay".to_string()];
        argv.extend(z.to_cli()?);
        argv.extend(extra);
        let child = std::process::Command::new(&exe)
            .args(&argv)
            .stdin(std::process::Stdio::null())
            .spawn()
            .map_err(|e| anyhow::anyhow!("starting relay {name}: {e}"))?;
        Ok((name.to_string(), child))
    };
    let g = Arc::new(Mutex::new(Gather::new(args.warmup)));
    let mut subs = Vec::new();
    for (end, slot, name) in [("decision", 4, stage::SAFETY_MONITOR), ("command", 5, stage::FORCE_CONTROLLER)] {
        let g = g.clone();
        subs.push(
            session
                .declare_subscriber(key(end))
                .callback(move |s| {
                    let Some((seq, st)) = read_stamps(&s.payload().to_bytes()) else { return };
                    let mut g = lock(&g);
                    if g.counts(st[0].1) {
                        g.collected.add(end, seq, &relay_trace(&st, slot, name));
                    }
                })
                .await
                .map_err(|e| anyhow::anyhow!("subscribing to {}: {e}", key(end)))?,
        );
    }
    let mut relays = Relays(Vec::new());
    let mut tokens = Vec::new();
    for (k, (name, from, to, sz, slot, qos)) in links.iter().enumerate() {
        let token = keys.alive("relay", name);
        tokens.push(token.clone());
        relays.0.push(spawn(
            name,
            k + 1,
            vec![
                "--from".into(),
                key(from),
                "--to".into(),
                key(to),
                "--size".into(),
                sz.to_string(),
                "--slot".into(),
                slot.to_string(),
                "--qos".into(),
                clap::ValueEnum::to_possible_value(qos).map(|v| v.get_name().to_string()).unwrap_or_default(),
                "--token".into(),
                token,
            ],
        )?);
    }
    let count = ((args.duration + args.warmup) * args.rate).round() as u64;
    let mut src = vec![
        "--to".into(),
        key("joint_state"),
        "--size".into(),
        size("joint_state").to_string(),
        "--slot".into(),
        "0".into(),
        "--rate".into(),
        args.rate.to_string(),
        "--count".into(),
        count.to_string(),
    ];
    for t in &tokens {
        src.extend(["--wait-for".to_string(), t.clone()]);
    }
    relays.0.insert(0, spawn(stage::DRIVE_BRIDGE, 0, src)?);
    let mut cpu = CpuWindow::default();
    while tick(shutdown).await {
        if lock(&g).measuring() {
            let procs: Vec<(String, u32)> = relays.0.iter().map(|(n, c)| (format!("relay {n}"), c.id())).collect();
            cpu.sample(&procs);
        }
        if let Some(s) = relays.0[0].1.try_wait().map_err(|e| anyhow::anyhow!("the relay source: {e}"))? {
            if !s.success() {
                anyhow::bail!("the relay source failed: {s}");
            }
            break;
        }
        if let Some((name, s)) = relays.0[1..].iter_mut().find_map(|(n, c)| c.try_wait().ok().flatten().map(|s| (n.clone(), s))) {
            anyhow::bail!("relay {name} exited during the run: {s}");
        }
    }
    tokio::time::sleep(Duration::from_millis(200)).await;
    drop(relays);
    drop(subs);
    let mut gg = lock(&g);
    Ok((std::mem::take(&mut gg.collected), cpu.percent()))
}

fn run_report(mode: Mode, round: usize, c: Collected, cpu: BTreeMap<String, f64>) -> RunReport {
    RunReport {
        mode: mode.name().to_string(),
        round,
        metrics: c.values.iter().map(|(k, v)| (k.clone(), percentiles(v))).collect(),
        cpu,
        ends: c
            .seqs
            .iter()
            .map(|(k, s)| {
                let n = s.len() as u64;
                let span = match (s.first(), s.last()) {
                    (Some(lo), Some(hi)) => hi - lo + 1,
                    _ => 0,
                };
                (k.to_string(), (n, span - n))
            })
            .collect(),
    }
}

/// Runs the bench: `rounds` × the modes, one after the other.
pub async fn latency(args: &LatencyArgs, shutdown: CancellationToken) -> anyhow::Result<LatencyReport> {
    if !(args.rate.is_finite() && args.rate > 0.0) {
        anyhow::bail!("--rate {}: must be a positive number of Hz", args.rate);
    }
    if !(args.duration.is_finite() && args.duration > 0.0 && args.warmup.is_finite() && args.warmup >= 0.0) {
        anyhow::bail!("--duration {} / --warmup {}: must be positive / not negative", args.duration, args.warmup);
    }
    let modes = if args.modes.is_empty() { vec![Mode::Process, Mode::Bare, Mode::InProcess] } else { args.modes.clone() };
    if let Some(b) = modes.iter().position(|m| *m == Mode::Bare) {
        if !modes[..b].iter().any(|m| *m != Mode::Bare) {
            anyhow::bail!("--modes: bare needs a graph mode (process or in-process) before it: its message sizes are the graph's");
        }
    }
    let dir = std::env::temp_dir().join(format!("wrenchflow-latency-{}", std::process::id()));
    std::fs::create_dir_all(&dir).map_err(|e| anyhow::anyhow!("{}: {e}", dir.display()))?;
    let total = args.duration + args.warmup;
    let sc = soak_scenario(&args.scenario, args.rate, total)?;
    let sc_path = dir.join(format!("{}.toml", sc.name));
    std::fs::write(&sc_path, toml::to_string(&sc).map_err(|e| anyhow::anyhow!("scenario as TOML: {e}"))?)
        .map_err(|e| anyhow::anyhow!("{}: {e}", sc_path.display()))?;
    let up = UpArgs {
        robot: wrenchflow_bus::RobotArgs { robot: Some(sc.robot.clone()), ..Default::default() },
        sim: Some(sc_path.display().to_string()),
        rate: Some(args.rate),
        port: Some(args.port),
        ..Default::default()
    };
    let mut graph = up.graph()?;
    graph.drive_bridge.duration = Some(total);
    // As graphs/demo.toml and the fault campaign: the pressing is intended contact, so
    // the collision threshold sits above the first contact's overshoot of the default 35 N
    // (a stop would end the commands that are measured).
    graph.safety_monitor.force_limit = Some(60.0);
    if let Some(fc) = graph.force_controller.as_mut() {
        fc.setpoint = vec![20.0];
    }
    let with_controller = graph.force_controller.is_some();
    let session = wrenchflow_bus::open_session(&graph.hub_args()).await?;
    let mut report = LatencyReport { rate: args.rate, duration_s: args.duration, rounds: args.rounds, ..Default::default() };
    for round in 0..args.rounds {
        for &mode in &modes {
            if shutdown.is_cancelled() {
                anyhow::bail!("interrupted");
            }
            tracing::info!("round {} of {}: {}", round + 1, args.rounds, mode.name());
            let (c, cpu) = match mode {
                Mode::Process | Mode::InProcess => {
                    let probe = report.sizes.is_empty();
                    let (c, cpu, sizes) = run_graph(&graph, &session, mode == Mode::InProcess, args, probe, &shutdown).await?;
                    if probe {
                        report.sizes = sizes;
                    }
                    (c, cpu)
                }
                Mode::Bare => run_bare(&session, &graph.hub_endpoint(), args, &report.sizes, with_controller, &shutdown).await?,
            };
            report.runs.push(run_report(mode, round, c, cpu));
        }
    }
    let _ = std::fs::remove_dir_all(&dir);
    Ok(report)
}

#[cfg(test)]
mod tests {
    use super::*;

    const E2E: &str = "end to end: drive sample → decision";

    #[test]
    fn stamps_round_trip_in_a_padded_payload() {
        let mut buf = vec![0u8; 40];
        buf[..8].copy_from_slice(&7u64.to_le_bytes());
        put_stamps(&mut buf, 0, 10, 10);
        put_stamps(&mut buf, 3, 40, 55);
        assert!(buf.len() >= STAMPS_LEN);
        let (seq, s) = read_stamps(&buf).unwrap();
        assert_eq!((seq, s[0], s[3], s[1]), (7, (10, 10), (40, 55), (0, 0)));
        assert!(read_stamps(&buf[..STAMPS_LEN - 1]).is_none(), "a short payload is refused");
    }

    #[test]
    fn nearest_rank_percentiles() {
        let v: Vec<f64> = (1..=1000).map(f64::from).collect();
        let p = percentiles(&v);
        assert_eq!((p.n, p.p50, p.p99, p.p999, p.max), (1000, 500.0, 990.0, 999.0, 1000.0));
        assert_eq!(percentiles(&[]), Percentiles::default());
        assert_eq!(percentiles(&[3.0]).p99, 3.0);
    }

    #[test]
    fn a_trace_gives_hops_steps_and_end_to_end() {
        let t: Trace = vec![
            ("drive-bridge", 1_000, 1_000),
            ("dynamics", 1_100, 1_130),
            ("estimator", 1_200, 1_210),
            ("wrench-mapper", 1_300, 1_305),
            ("safety-monitor", 1_400, 1_402),
        ];
        let mut c = Collected::default();
        c.add("decision", 5, &t);
        c.add("decision", 7, &t);
        let v = |k: &str| c.series(k).unwrap_or_else(|| panic!("no series {k}"))[0];
        assert_eq!(v("hop drive-bridge→dynamics"), 0.1);
        assert_eq!(v("step dynamics"), 0.03);
        assert_eq!(v("hop wrench-mapper→safety-monitor"), 0.095);
        assert_eq!(v(E2E), 0.402);
        assert_eq!(v(TO_MAPPER), 0.3);
        assert_eq!(c.values.len(), 10, "4 hops, 4 steps, end to end, to the mapper");
        let r = run_report(Mode::Process, 0, c, BTreeMap::new());
        assert_eq!(r.ends["decision"], (2, 1), "two samples, seq 6 missing");
    }

    #[test]
    fn the_ratio_is_taken_within_a_round() {
        let run = |mode: &str, round, p99| RunReport {
            mode: mode.into(),
            round,
            metrics: [(E2E.to_string(), Percentiles { n: 1, p50: p99, p99, p999: p99, max: p99 })].into(),
            ..Default::default()
        };
        let r = LatencyReport {
            rounds: 3,
            runs: vec![
                run("bare", 0, 100.0),
                run("process", 0, 150.0),
                run("bare", 1, 200.0),
                run("process", 1, 220.0),
                run("bare", 2, 100.0),
                run("process", 2, 120.0),
            ],
            ..Default::default()
        };
        // Round ratios 1.5, 1.1, 1.2: their median, not the ratio of the medians (150/100).
        assert!((r.ratio_to_bare("process", E2E) - 1.2).abs() < 1e-12);
        assert_eq!(r.over_rounds("process", E2E, |p| p.p99), (150.0, 120.0));
        let text = r.to_string();
        assert!(text.contains("1.20"), "{text}");
    }
}
