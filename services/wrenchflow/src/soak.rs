//! `wrenchflow bench soak`: the graph as processes, the simulator at a given rate and the
//! recorder on everything, for minutes — then the bars: no joint state lost between the
//! bridge and the MCAP file, the active wrench stream's holes explained by the stages'
//! counters, every process's resident memory flat after the first minute, the nominal
//! rate held, no protective stop. A bench, not a test: it takes as long as it says.
//!
//! The pure parts (VmRSS and CPU parsing, growth, the contiguity check, the scenario at a
//! rate, reading a large MCAP in bounded memory) are functions with unit tests; the run
//! itself is [`soak`].

use std::collections::BTreeMap;
use std::fmt;
use std::io::Read;
use std::path::{Path, PathBuf};
use std::time::{Duration, Instant};

use prost::Message;
use wrenchflow_bus::{CancellationToken, ZenohArgs};
use wrenchflow_core::keys::Keys;
use wrenchflow_core::msg::{JointState, SafetyMode, SafetyState, Status, StopCause, Wrench};
use wrenchflow_core::stage::Stage;
use wrenchflow_offline::recording::{read_messages_from_slice, ChannelInfo, RecordedMessage};
use wrenchflow_offline::sim::Scenario;

use crate::graph::{Graph, Health, Running, StageSpec};
use crate::up::UpArgs;
use wrenchflow_core::sync::lock;

/// How the recorder process joins the graph.
#[derive(clap::ValueEnum, Clone, Copy, Debug, PartialEq, Eq)]
pub enum RecorderLink {
    /// A loopback peer like the stages (what `wrenchflow up` prints): every stage links to
    /// it directly and blocks rather than drops for it.
    Peer,
    /// A client of the hub (as in the deployment): the hub drops what it cannot forward.
    Client,
}

#[derive(clap::Args, Debug, Clone)]
pub struct SoakArgs {
    /// The simulator's publish rate, Hz (its scenario's period is 1/rate).
    #[arg(long, default_value_t = 4000.0)]
    pub rate: f64,
    /// How long the source publishes, minutes.
    #[arg(long, default_value_t = 10.0)]
    pub minutes: f64,
    /// The scenario the soak's is made from (its period and duration replaced).
    #[arg(long, default_value = "free_motion")]
    pub scenario: String,
    /// Estimator instances, ALGO[:ID] (repeatable) [default: momentum].
    #[arg(long = "estimator", value_name = "ALGO[:ID]")]
    pub estimators: Vec<String>,
    /// The hub's loopback TCP port; the stages' and the recorder's follow it.
    #[arg(long, default_value_t = 17747)]
    pub port: u16,
    /// Directory for the scenario, the recording and the `top` snapshot [default:
    /// $TMPDIR/wrenchflow-soak].
    #[arg(short = 'o', long, value_name = "DIR")]
    pub output: Option<PathBuf>,
    /// How the recorder connects.
    #[arg(long, value_enum, default_value = "peer")]
    pub recorder: RecorderLink,
    /// Seconds between two samples of every process's memory and CPU.
    #[arg(long, default_value_t = 10.0)]
    pub sample_s: f64,
    /// The memory baseline: the sample this many seconds into the run (at most half the run).
    #[arg(long, default_value_t = 60.0)]
    pub baseline_s: f64,
    /// Bar: resident-memory growth from the baseline to the end, % (every process).
    #[arg(long, default_value_t = 5.0)]
    pub max_growth: f64,
    /// Bar: the achieved rate as a share of the nominal one, %.
    #[arg(long, default_value_t = 99.0)]
    pub min_rate: f64,
    /// Delete the recording after reading it back (~0.8 kB per sample: 2 GB for 10 min at 4 kHz).
    #[arg(long)]
    pub delete_recording: bool,
    /// The safety monitor's `--max-age-ms` (0: off, to measure losses and memory alone on
    /// a machine whose graph cannot hold that latency at --rate) [default: the monitor's].
    #[arg(long, value_name = "MS")]
    pub max_age_ms: Option<f64>,
    /// The recorder's `--split-mb`: parts of this size bound its index memory (0: one file).
    #[arg(long, value_name = "MB", default_value_t = 256.0)]
    pub split_mb: f64,
}

/// The files of the soak's recording: its parts when it was split.
fn recording_files(base: &Path) -> Vec<PathBuf> {
    let parts = crate::record::parts(base);
    if parts.is_empty() {
        vec![base.to_path_buf()]
    } else {
        parts
    }
}

// ---------------------------------------------------------------------------------------
// The pure parts

/// `VmRSS` of a `/proc/<pid>/status` text, kB (absent for a zombie).
pub fn parse_vm_rss_kb(status: &str) -> Option<u64> {
    status.lines().find_map(|l| l.strip_prefix("VmRSS:")).and_then(|v| v.split_whitespace().next()).and_then(|n| n.parse().ok())
}

/// utime + stime of a `/proc/<pid>/stat` text, clock ticks. The fields are counted after
/// the command name's closing parenthesis (the name may hold spaces and parentheses).
pub fn parse_cpu_ticks(stat: &str) -> Option<u64> {
    let rest = &stat[stat.rfind(')')? + 1..];
    let f: Vec<&str> = rest.split_whitespace().collect();
    // After ")": state is field 3, so utime (14) and stime (15) are at 11 and 12.
    Some(f.get(11)?.parse::<u64>().ok()? + f.get(12)?.parse::<u64>().ok()?)
}

/// Growth from `base` to `end`, % of `base`.
pub fn growth_percent(base: u64, end: u64) -> f64 {
    if base == 0 {
        return if end == 0 { 0.0 } else { f64::INFINITY };
    }
    (end as f64 - base as f64) / base as f64 * 100.0
}

/// How a stream's sequence numbers cover `1..=n`.
#[derive(Debug, Clone, Default, PartialEq, Eq)]
pub struct Contiguity {
    pub n: u64,
    /// Messages seen.
    pub received: u64,
    /// Distinct seqs in `1..=n`.
    pub distinct: u64,
    /// Seqs of `1..=n` never seen.
    pub missing: u64,
    pub duplicates: u64,
    /// Arrivals with a seq lower than the one before.
    pub out_of_order: u64,
    /// Seqs outside `1..=n`.
    pub outside: u64,
    /// The first few missing ranges, inclusive.
    pub holes: Vec<(u64, u64)>,
}

impl Contiguity {
    pub fn is_complete(&self) -> bool {
        self.missing == 0 && self.duplicates == 0 && self.out_of_order == 0 && self.outside == 0
    }
}

/// Checks that `seqs` (in arrival order) are exactly `1..=n`, each once, in order.
pub fn contiguity(seqs: &[u64], n: u64) -> Contiguity {
    let mut c = Contiguity { n, received: seqs.len() as u64, ..Default::default() };
    c.out_of_order = seqs.windows(2).filter(|w| w[1] < w[0]).count() as u64;
    let mut s: Vec<u64> = seqs.iter().copied().filter(|&q| (1..=n).contains(&q)).collect();
    c.outside = c.received - s.len() as u64;
    s.sort_unstable();
    let before = s.len();
    s.dedup();
    c.duplicates = (before - s.len()) as u64;
    c.distinct = s.len() as u64;
    c.missing = n - c.distinct;
    let mut expect = 1;
    for &q in s.iter().chain(std::iter::once(&(n + 1))) {
        if q > expect && c.holes.len() < 8 {
            c.holes.push((expect, q - 1));
        }
        expect = q + 1;
    }
    c
}

/// `base` (a shipped name or a path) publishing at `rate` for `duration_s`: period 1/rate,
/// a physics substep of at most the base's that divides the period.
pub fn soak_scenario(base: &str, rate: f64, duration_s: f64) -> anyhow::Result<Scenario> {
    if !(rate.is_finite() && rate > 0.0) {
        anyhow::bail!("--rate {rate}: must be a positive number of Hz");
    }
    let mut sc = Scenario::load(base).map_err(|e| anyhow::anyhow!("{e}"))?;
    let period = 1.0 / rate;
    let steps = (period / sc.substep_s.min(period) - 1e-9).ceil().max(1.0);
    sc.name = format!("{}_soak_{}hz", sc.name, rate);
    sc.description = format!("{} — at {rate} Hz for the soak bench", sc.description);
    sc.period_s = period;
    sc.substep_s = period / steps;
    // Longer than the run: the bridge's --duration ends it.
    sc.duration_s = Some(duration_s + 60.0);
    sc.validate().map_err(|e| anyhow::anyhow!("soak scenario from {base}: {e}"))?;
    Ok(sc)
}

/// The MCAP file's magic (the `mcap` crate's `MAGIC`).
const MCAP_MAGIC: &[u8; 8] = b"\x89MCAP0\r\n";
const OP_SCHEMA: u8 = 0x03;
const OP_CHANNEL: u8 = 0x04;
const OP_MESSAGE: u8 = 0x05;
const OP_CHUNK: u8 = 0x06;
const OP_DATA_END: u8 = 0x0F;

/// What [`for_each_message`] saw of the file.
#[derive(Debug, Clone, Default, PartialEq, Eq)]
pub struct StreamReport {
    pub messages: u64,
    pub chunks: u64,
    /// The data section ended with its data-end record (a cleanly finished recording).
    pub complete: bool,
    /// Why reading stopped early, if it did (a cut-off tail).
    pub stopped_because: Option<String>,
}

fn put_str(out: &mut Vec<u8>, s: &str) {
    out.extend((s.len() as u32).to_le_bytes());
    out.extend(s.as_bytes());
}

/// Top-level channel records for channels declared in an earlier batch (schema 0: a batch
/// dispatches by topic; the schema names do not carry over).
fn channel_records(channels: &[ChannelInfo]) -> Vec<u8> {
    let mut out = Vec::new();
    for c in channels {
        let mut body = Vec::new();
        body.extend(c.id.to_le_bytes());
        body.extend(0u16.to_le_bytes());
        put_str(&mut body, &c.topic);
        put_str(&mut body, &c.message_encoding);
        body.extend(0u32.to_le_bytes());
        out.push(OP_CHANNEL);
        out.extend((body.len() as u64).to_le_bytes());
        out.extend(body);
    }
    out
}

/// Every message of an MCAP file, in file order, through `f` — in bounded memory: the
/// file is read a batch of top-level records at a time (about `batch_bytes`), each batch
/// handed to the project's reader with the channels declared before it. A recording of
/// 10 minutes at 4 kHz holds ~15 M messages, too many to hold at once.
pub fn for_each_message(path: &Path, batch_bytes: usize, mut f: impl FnMut(&RecordedMessage)) -> anyhow::Result<StreamReport> {
    let name = path.display().to_string();
    let file = std::fs::File::open(path).map_err(|e| anyhow::anyhow!("{name}: {e}"))?;
    let mut r = std::io::BufReader::with_capacity(1 << 20, file);
    let mut magic = [0u8; 8];
    r.read_exact(&mut magic).map_err(|e| anyhow::anyhow!("{name}: {e}"))?;
    if &magic != MCAP_MAGIC {
        anyhow::bail!("{name}: not an MCAP file");
    }
    let mut report = StreamReport::default();
    let mut channels: Vec<ChannelInfo> = Vec::new();
    let mut batch: Vec<u8> = Vec::new();
    let mut run = |batch: &mut Vec<u8>, channels: &mut Vec<ChannelInfo>, report: &mut StreamReport| -> anyhow::Result<()> {
        if batch.is_empty() {
            return Ok(());
        }
        let mut slice = MCAP_MAGIC.to_vec();
        slice.extend(channel_records(channels));
        slice.append(batch);
        let (msgs, rep) = read_messages_from_slice(&name, &slice).map_err(|e| anyhow::anyhow!("{e}"))?;
        if let Some(why) = rep.stopped_because.as_ref().filter(|w| !w.contains("before its data-end record")) {
            anyhow::bail!("{name}: {why}");
        }
        for m in &msgs {
            f(m);
        }
        report.messages += msgs.len() as u64;
        report.chunks += rep.chunks as u64;
        *channels = rep.channels;
        Ok(())
    };
    loop {
        let mut head = [0u8; 9];
        match r.read_exact(&mut head) {
            Ok(()) => {}
            Err(e) if e.kind() == std::io::ErrorKind::UnexpectedEof => {
                report.stopped_because = Some("the file ends before its data-end record".into());
                break;
            }
            Err(e) => anyhow::bail!("{name}: {e}"),
        }
        let (op, len) = (head[0], u64::from_le_bytes(head[1..9].try_into().expect("8 bytes")));
        if op == OP_DATA_END {
            report.complete = true;
            break;
        }
        let mut body = vec![0u8; len as usize];
        if let Err(e) = r.read_exact(&mut body) {
            if e.kind() == std::io::ErrorKind::UnexpectedEof {
                report.stopped_because = Some(format!("a record (0x{op:02x}, {len} bytes) is cut short"));
                break;
            }
            anyhow::bail!("{name}: {e}");
        }
        if matches!(op, OP_SCHEMA | OP_CHANNEL | OP_MESSAGE | OP_CHUNK) {
            batch.extend(head);
            batch.extend(body);
        }
        if batch.len() >= batch_bytes {
            run(&mut batch, &mut channels, &mut report)?;
        }
    }
    run(&mut batch, &mut channels, &mut report)?;
    Ok(report)
}

// ---------------------------------------------------------------------------------------
// The run

/// One process's memory and CPU at one time.
#[derive(Debug, Clone, Copy)]
struct Sample {
    t_s: f64,
    rss_kb: u64,
    cpu_ticks: u64,
}

/// Linux's USER_HZ, the unit of /proc/<pid>/stat's times (100 on every common kernel).
const TICKS_PER_S: f64 = 100.0;

fn read_proc(pid: u32) -> Option<(u64, u64)> {
    let status = std::fs::read_to_string(format!("/proc/{pid}/status")).ok()?;
    let stat = std::fs::read_to_string(format!("/proc/{pid}/stat")).ok()?;
    Some((parse_vm_rss_kb(&status)?, parse_cpu_ticks(&stat)?))
}

fn loadavg() -> String {
    std::fs::read_to_string("/proc/loadavg").map(|s| s.split_whitespace().take(3).collect::<Vec<_>>().join(" ")).unwrap_or_default()
}

/// One process's row of the table.
#[derive(Debug, Clone)]
pub struct ProcessRow {
    pub name: String,
    pub pid: u32,
    pub base_t_s: f64,
    pub base_kb: u64,
    pub end_t_s: f64,
    pub end_kb: u64,
    pub peak_kb: u64,
    /// CPU from the first sample to the last, % of one core.
    pub cpu_percent: f64,
}

impl ProcessRow {
    pub fn growth(&self) -> f64 {
        growth_percent(self.base_kb, self.end_kb)
    }
}

fn rows(series: &[(String, u32, Vec<Sample>)], baseline_s: f64) -> Vec<ProcessRow> {
    series
        .iter()
        .filter_map(|(name, pid, v)| {
            let (first, last) = (v.first()?, v.last()?);
            let base = v.iter().find(|s| s.t_s >= baseline_s).unwrap_or(last);
            let dt = last.t_s - first.t_s;
            Some(ProcessRow {
                name: name.clone(),
                pid: *pid,
                base_t_s: base.t_s,
                base_kb: base.rss_kb,
                end_t_s: last.t_s,
                end_kb: last.rss_kb,
                peak_kb: v.iter().map(|s| s.rss_kb).max().unwrap_or(0),
                cpu_percent: if dt > 0.0 { (last.cpu_ticks - first.cpu_ticks) as f64 / TICKS_PER_S / dt * 100.0 } else { 0.0 },
            })
        })
        .collect()
}

/// Every stage's status, by `stage/instance`.
async fn statuses(session: &zenoh::Session, keys: &Keys) -> BTreeMap<String, Status> {
    let mut out = BTreeMap::new();
    let Ok(replies) = session.get(keys.status_all()).timeout(Duration::from_secs(2)).await else { return out };
    while let Ok(r) = replies.recv_async().await {
        if let Ok(s) = r.result() {
            if let Ok(st) = Status::decode(&*s.payload().to_bytes()) {
                out.insert(format!("{}/{}", st.stage, st.instance), st);
            }
        }
    }
    out
}

/// `SourceEnd.last_seq` (field 2) of `wf/{robot}/source/end`, decoded by field number.
#[derive(Clone, PartialEq, prost::Message)]
struct SourceEndSeq {
    #[prost(uint64, tag = "2")]
    last_seq: u64,
}

/// What the recording says.
#[derive(Debug, Clone, Default)]
pub struct Readback {
    pub stream: StreamReport,
    pub bytes: u64,
    pub per_topic: BTreeMap<String, u64>,
    pub joint_state_seqs: Vec<u64>,
    pub wrench_seqs: Vec<u64>,
    /// The bridge's own count: `source/end`'s last seq, else its last recorded status.
    pub source_last_seq: Option<u64>,
    pub bridge_status_out: Option<u64>,
    /// Wall-clock stamps of the first and last joint state, ns.
    pub js_first_ns: u64,
    pub js_last_ns: u64,
    pub js_last_log_ns: u64,
    /// When the wrench mapper sent the last active wrench (its trace stamp), ns.
    pub wrench_last_sent_ns: u64,
    pub holding_samples: u64,
    /// The first joint state that says the drive holds.
    pub first_holding_seq: Option<u64>,
    /// Protective stops, by stop id: (cause, detail).
    pub stops: Stops,
}

/// Protective stops by stop id: (cause, detail).
pub type Stops = BTreeMap<u64, (String, String)>;

/// The stop a safety state reports, if it reports one that is not an orderly end (the
/// source finished, the bridge or the monitor shut down).
pub fn protective_stop(s: &SafetyState) -> Option<(u64, String, String)> {
    if s.mode != SafetyMode::ProtectiveStop as i32 {
        return None;
    }
    let ev = s.last_event.clone().unwrap_or_default();
    let cause = StopCause::try_from(ev.cause).map(|c| c.as_str_name().to_string()).unwrap_or_else(|_| ev.cause.to_string());
    if cause.ends_with("SOURCE_FINISHED") || cause.ends_with("SHUTDOWN") {
        return None;
    }
    Some((s.stop_id, cause, ev.detail))
}

/// Reads the recording back (its files in order): every topic counted, the joint-state
/// and active-wrench seqs, the bridge's count, the protective stops.
pub fn read_back(files: &[PathBuf], robot: &str) -> anyhow::Result<Readback> {
    let keys = Keys::new(robot);
    let (js_key, w_key) = (keys.joint_state(), keys.wrench());
    let safety_keys = [keys.safety_state(), keys.safety_events()];
    let end_key = format!("wf/{robot}/source/end");
    let bridge_status = format!("wf/{robot}/status/{}/", wrenchflow_drive_bridge::DriveBridge::NAME);
    let mut rb = Readback::default();
    rb.stream.complete = true;
    for path in files {
        rb.bytes += std::fs::metadata(path).map(|m| m.len()).unwrap_or(0);
        let part = read_part(path, &mut rb, &js_key, &w_key, &safety_keys, &end_key, &bridge_status)?;
        rb.stream.messages += part.messages;
        rb.stream.chunks += part.chunks;
        rb.stream.complete &= part.complete;
        if rb.stream.stopped_because.is_none() {
            rb.stream.stopped_because = part.stopped_because.map(|w| format!("{}: {w}", path.display()));
        }
    }
    Ok(rb)
}

fn read_part(
    path: &Path,
    rb: &mut Readback,
    js_key: &str,
    w_key: &str,
    safety_keys: &[String; 2],
    end_key: &str,
    bridge_status: &str,
) -> anyhow::Result<StreamReport> {
    for_each_message(path, 64 << 20, |m| {
        match rb.per_topic.get_mut(&m.topic) {
            Some(n) => *n += 1,
            None => {
                rb.per_topic.insert(m.topic.clone(), 1);
            }
        }
        if m.topic == js_key {
            if let Ok(js) = JointState::decode(&*m.payload) {
                let h = js.header.unwrap_or_default();
                rb.joint_state_seqs.push(h.seq);
                if rb.js_first_ns == 0 {
                    rb.js_first_ns = h.stamp_ns;
                }
                rb.js_last_ns = h.stamp_ns;
                rb.js_last_log_ns = m.log_time_ns;
                if js.holding {
                    rb.holding_samples += 1;
                    rb.first_holding_seq.get_or_insert(h.seq);
                }
            }
        } else if m.topic == w_key {
            if let Ok(w) = Wrench::decode(&*m.payload) {
                let h = w.header.unwrap_or_default();
                rb.wrench_seqs.push(h.seq);
                let sent = h.trace.last().map(|s| s.sent_ns).unwrap_or(m.log_time_ns);
                rb.wrench_last_sent_ns = rb.wrench_last_sent_ns.max(sent);
            }
        } else if safety_keys.contains(&m.topic) {
            if let Some((id, cause, detail)) = SafetyState::decode(&*m.payload).ok().as_ref().and_then(protective_stop) {
                rb.stops.entry(id).or_insert((cause, detail));
            }
        } else if m.topic == end_key {
            if let Ok(e) = SourceEndSeq::decode(&*m.payload) {
                rb.source_last_seq = Some(e.last_seq);
            }
        } else if m.topic.starts_with(bridge_status) {
            if let Ok(st) = Status::decode(&*m.payload) {
                rb.bridge_status_out = Some(rb.bridge_status_out.unwrap_or(0).max(st.samples_out));
            }
        }
    })
}

/// A stage's counters at the end.
#[derive(Debug, Clone)]
pub struct StageRow {
    pub name: String,
    pub samples_in: u64,
    pub samples_out: u64,
    pub rejects: Vec<(String, u64)>,
    pub step_mean_us: f64,
    pub step_max_us: f64,
}

/// One recorded stream against what its publisher says it sent.
#[derive(Debug, Clone)]
pub struct StreamRow {
    pub topic: String,
    /// The publisher's count (the bridge's last seq; a stage's samples out).
    pub published: u64,
    pub recorded: u64,
}

impl StreamRow {
    pub fn lost(&self) -> u64 {
        self.published.saturating_sub(self.recorded)
    }
}

/// Everything the soak measured.
#[derive(Debug, Clone, Default)]
pub struct SoakReport {
    pub rate: f64,
    pub duration_s: f64,
    pub recorder: String,
    pub recording: PathBuf,
    pub max_growth: f64,
    pub min_rate: f64,
    pub load_start: String,
    pub load_end: String,
    pub processes: Vec<ProcessRow>,
    pub stages: Vec<StageRow>,
    pub expected: u64,
    /// What the bridge published (its own count: `source/end`).
    pub published: u64,
    pub joint_state: Contiguity,
    pub streams: Vec<StreamRow>,
    pub wrench: Contiguity,
    /// Active-stream samples the chain's counters account for (in − out of dynamics, the
    /// active estimator and the mapper).
    pub wrench_explained: u64,
    /// Samples one stage of the chain sent that the next never counted in.
    pub transport_lost: u64,
    /// First joint state published → last one, s.
    pub source_wall_s: f64,
    /// The bridge's publishing rate over `source_wall_s`.
    pub source_hz: f64,
    /// First joint state published → last active wrench sent, s.
    pub wall_s: f64,
    /// The graph's rate end to end: the bridge's samples over `wall_s` (a graph that
    /// falls behind finishes late).
    pub achieved_hz: f64,
    /// Last joint state published → last active wrench sent, s (the backlog at the end).
    pub tail_lag_s: f64,
    pub holding_samples: u64,
    pub first_holding_seq: Option<u64>,
    pub stops: Stops,
    pub recording_bytes: u64,
    /// Files the recording was split into.
    pub recording_files: usize,
    pub recording_messages: u64,
    pub recording_complete: bool,
    /// What went wrong outside the bars (a crash, an interrupt, a recorder that failed).
    pub faults: Vec<String>,
    pub top: Option<PathBuf>,
    /// The snapshot's summary and busiest processes.
    pub top_head: Vec<String>,
}

impl SoakReport {
    pub fn rss_ok(&self) -> bool {
        !self.processes.is_empty() && self.processes.iter().all(|p| p.growth() < self.max_growth)
    }
    pub fn rate_ok(&self) -> bool {
        self.achieved_hz >= self.rate * self.min_rate / 100.0
    }
    /// Every joint state the bridge published is in the file once, in order, and no
    /// recorded stream has fewer samples than its publisher sent.
    pub fn lossless(&self) -> bool {
        self.published > 0
            && self.published == self.expected
            && self.joint_state.is_complete()
            && self.streams.iter().all(|s| s.lost() == 0)
    }
    pub fn wrench_ok(&self) -> bool {
        self.wrench.duplicates == 0
            && self.wrench.out_of_order == 0
            && self.wrench.outside == 0
            && self.wrench.missing <= self.wrench_explained
            && self.transport_lost == 0
    }
    /// No protective stop, and the drive never held (the bridge holds by itself when the
    /// monitor's heartbeat is late).
    pub fn stops_ok(&self) -> bool {
        self.stops.is_empty() && self.holding_samples == 0
    }
    pub fn passed(&self) -> bool {
        self.faults.is_empty() && self.lossless() && self.wrench_ok() && self.rss_ok() && self.rate_ok() && self.stops_ok()
    }
}

fn mb(kb: u64) -> f64 {
    kb as f64 / 1024.0
}

fn verdict(ok: bool) -> &'static str {
    if ok {
        "pass"
    } else {
        "FAIL"
    }
}

impl fmt::Display for SoakReport {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        writeln!(
            f,
            "soak: {} Hz nominal for {:.0} s, recorder as {}; load average {} at the start, {} at the end",
            self.rate, self.duration_s, self.recorder, self.load_start, self.load_end
        )?;
        writeln!(
            f,
            "{:<24} {:>7} {:>10} {:>10} {:>9} {:>9} {:>7}  < {}%",
            "process", "pid", "RSS@base", "RSS end", "growth", "peak", "cpu", self.max_growth
        )?;
        for p in &self.processes {
            writeln!(
                f,
                "{:<24} {:>7} {:>7.1} MB {:>7.1} MB {:>8.2}% {:>6.1} MB {:>6.1}%  {}   (base at {:.0} s, end at {:.0} s)",
                p.name,
                p.pid,
                mb(p.base_kb),
                mb(p.end_kb),
                p.growth(),
                mb(p.peak_kb),
                p.cpu_percent,
                verdict(p.growth() < self.max_growth),
                p.base_t_s,
                p.end_t_s
            )?;
        }
        writeln!(f, "{:<24} {:>10} {:>10} {:>10} {:>10}  rejects", "stage (status at end)", "in", "out", "step µs", "max µs")?;
        for s in &self.stages {
            let rej = if s.rejects.is_empty() {
                "-".to_string()
            } else {
                s.rejects.iter().map(|(c, n)| format!("{c}={n}")).collect::<Vec<_>>().join(" ")
            };
            writeln!(
                f,
                "{:<24} {:>10} {:>10} {:>10.1} {:>10.0}  {rej}",
                s.name, s.samples_in, s.samples_out, s.step_mean_us, s.step_max_us
            )?;
        }
        writeln!(f, "{:<32} {:>10} {:>10} {:>10}", "stream", "published", "recorded", "lost")?;
        for s in &self.streams {
            writeln!(f, "{:<32} {:>10} {:>10} {:>10}", s.topic, s.published, s.recorded, s.lost())?;
        }
        let js = &self.joint_state;
        writeln!(
            f,
            "joint_state: expected {} (rate × duration), published {} (the bridge's source/end), recorded {} distinct of 1..{}: lost {}, duplicates {}, out of order {}, outside {}; every stream complete: {}  {}",
            self.expected,
            self.published,
            js.distinct,
            js.n,
            js.missing,
            js.duplicates,
            js.out_of_order,
            js.outside,
            self.streams.iter().all(|s| s.lost() == 0),
            verdict(self.lossless())
        )?;
        if !js.holes.is_empty() {
            writeln!(f, "  joint_state holes: {:?}", js.holes)?;
        }
        let w = &self.wrench;
        writeln!(
            f,
            "active wrench: {} distinct seqs recorded, holes {} (the chain's counters explain {}; lost between stages {}), duplicates {}, out of order {}  {}",
            w.distinct,
            w.missing,
            self.wrench_explained,
            self.transport_lost,
            w.duplicates,
            w.out_of_order,
            verdict(self.wrench_ok())
        )?;
        if !w.holes.is_empty() {
            writeln!(f, "  wrench holes: {:?}", w.holes)?;
        }
        writeln!(
            f,
            "rate: {} samples from the first joint state to the last active wrench in {:.1} s = {:.1} Hz achieved, {:.1} % of {} Hz (bar ≥ {} %)  {}",
            self.published,
            self.wall_s,
            self.achieved_hz,
            self.achieved_hz / self.rate * 100.0,
            self.rate,
            self.min_rate,
            verdict(self.rate_ok()),
        )?;
        writeln!(
            f,
            "  the bridge published at {:.1} Hz ({:.1} s); the active wrench ended {:.2} s after the last joint state",
            self.source_hz, self.source_wall_s, self.tail_lag_s
        )?;
        writeln!(
            f,
            "protective stops: {}; joint states with the drive holding: {}{}  {}",
            self.stops.len(),
            self.holding_samples,
            self.first_holding_seq.map(|s| format!(" (from seq {s})")).unwrap_or_default(),
            verdict(self.stops_ok())
        )?;
        for (id, (cause, detail)) in self.stops.iter().take(5) {
            writeln!(f, "  stop {id}: {cause}: {detail}")?;
        }
        writeln!(
            f,
            "recording: {} ({} file{}, {:.2} GB, {} messages, {}complete)",
            self.recording.display(),
            self.recording_files,
            if self.recording_files == 1 { "" } else { "s" },
            self.recording_bytes as f64 / 1e9,
            self.recording_messages,
            if self.recording_complete { "" } else { "NOT " }
        )?;
        if let Some(t) = &self.top {
            writeln!(f, "top at mid-run ({}):", t.display())?;
            for l in &self.top_head {
                writeln!(f, "  {l}")?;
            }
        }
        for e in &self.faults {
            writeln!(f, "fault: {e}")?;
        }
        write!(f, "result: {}", if self.passed() { "PASS" } else { "FAIL" })
    }
}

/// The recorder process, killed if the soak ends early.
struct RecorderProc(std::process::Child);

impl Drop for RecorderProc {
    fn drop(&mut self) {
        if let Ok(None) = self.0.try_wait() {
            let _ = self.0.kill();
            let _ = self.0.wait();
        }
    }
}

fn signal(pid: u32, sig: &str) {
    let _ = std::process::Command::new("kill").args([&format!("-{sig}"), &pid.to_string()]).stderr(std::process::Stdio::null()).status();
}

/// What the launcher hears itself (low-rate keys, so a recorder that loses them does not
/// hide them): the bridge's end and the monitor's events.
#[derive(Default)]
struct Heard {
    source_last_seq: Option<u64>,
    stops: Stops,
}

/// `top`'s summary lines and its ten busiest processes.
fn top_head(text: &str) -> Vec<String> {
    let lines: Vec<&str> = text.lines().collect();
    let header = lines.iter().position(|l| l.trim_start().starts_with("PID")).unwrap_or(lines.len());
    lines[..header.min(3)].iter().chain(lines.iter().skip(header).take(11)).map(|l| l.trim_end().to_string()).collect()
}

/// Runs the soak: the graph as processes with the simulator at `args.rate`, the recorder,
/// memory and CPU sampled every `sample_s`; then the recording read back.
pub async fn soak(args: &SoakArgs, shutdown: CancellationToken) -> anyhow::Result<SoakReport> {
    let duration_s = args.minutes * 60.0;
    if !(duration_s.is_finite() && duration_s > 0.0) {
        anyhow::bail!("--minutes {}: must be positive", args.minutes);
    }
    let out_dir = args.output.clone().unwrap_or_else(|| std::env::temp_dir().join("wrenchflow-soak"));
    std::fs::create_dir_all(&out_dir).map_err(|e| anyhow::anyhow!("{}: {e}", out_dir.display()))?;
    let stamp = wrenchflow_core::time::now_ns() / 1_000_000;
    let sc = soak_scenario(&args.scenario, args.rate, duration_s)?;
    let sc_path = out_dir.join(format!("{}.toml", sc.name));
    let sc_text = toml::to_string(&sc).map_err(|e| anyhow::anyhow!("scenario as TOML: {e}"))?;
    std::fs::write(&sc_path, format!("# Written by `wrenchflow bench soak` from `{}`.\n{sc_text}", args.scenario))
        .map_err(|e| anyhow::anyhow!("{}: {e}", sc_path.display()))?;

    let up = UpArgs {
        robot: wrenchflow_bus::RobotArgs { robot: Some(sc.robot.clone()), ..Default::default() },
        sim: Some(sc_path.display().to_string()),
        estimators: args.estimators.clone(),
        rate: Some(args.rate),
        no_controller: true,
        port: Some(args.port),
        ..Default::default()
    };
    let mut graph: Graph = up.graph()?;
    graph.drive_bridge.duration = Some(duration_s);
    if args.max_age_ms.is_some() {
        graph.safety_monitor.max_age_ms = args.max_age_ms;
    }
    let wire = graph.wire_name()?;
    let keys = Keys::new(&wire);
    let n_stages = graph.stages(&[])?.len();
    let recording =
        std::fs::canonicalize(&out_dir).unwrap_or_else(|_| out_dir.clone()).join(format!("{wire}-soak-{}hz-{stamp}.mcap", args.rate));

    let mut report = SoakReport {
        rate: args.rate,
        duration_s,
        recorder: format!("{:?}", args.recorder).to_lowercase(),
        recording: recording.clone(),
        max_growth: args.max_growth,
        min_rate: args.min_rate,
        load_start: loadavg(),
        expected: (duration_s * args.rate).round() as u64,
        ..Default::default()
    };

    let session = wrenchflow_bus::open_session(&graph.hub_args()).await?;
    let heard = std::sync::Arc::new(std::sync::Mutex::new(Heard::default()));
    let h = heard.clone();
    let _end_sub = session
        .declare_subscriber(format!("wf/{wire}/source/end"))
        .callback(move |s| {
            if let Ok(e) = SourceEndSeq::decode(&*s.payload().to_bytes()) {
                lock(&h).source_last_seq = Some(e.last_seq);
            }
        })
        .await
        .map_err(|e| anyhow::anyhow!("subscribing to source/end: {e}"))?;
    let h = heard.clone();
    let _events_sub = session
        .declare_subscriber(keys.safety_events())
        .callback(move |s| {
            if let Some((id, cause, detail)) = SafetyState::decode(&*s.payload().to_bytes()).ok().as_ref().and_then(protective_stop) {
                lock(&h).stops.entry(id).or_insert((cause, detail));
            }
        })
        .await
        .map_err(|e| anyhow::anyhow!("subscribing to safety/events: {e}"))?;

    // The recorder first: the bridge waits for its token, so it records from seq 1.
    let rec_zenoh = match args.recorder {
        RecorderLink::Peer => {
            ZenohArgs::loopback(&[format!("tcp/127.0.0.1:{}", args.port as usize + 1 + n_stages)], &[graph.hub_endpoint()])
        }
        RecorderLink::Client => ZenohArgs {
            mode: Some(wrenchflow_bus::args::Mode::Client),
            connect: vec![graph.hub_endpoint()],
            no_multicast_scouting: true,
            ..Default::default()
        },
    };
    let mut rec_argv = vec!["record".to_string()];
    rec_argv.extend(rec_zenoh.to_cli()?);
    rec_argv.extend(["--name".into(), wire.clone(), "--flush-ms".into(), "200".into(), "-o".into(), recording.display().to_string()]);
    rec_argv.extend(["--split-mb".into(), args.split_mb.to_string()]);
    let exe = std::env::current_exe().map_err(|e| anyhow::anyhow!("this executable: {e}"))?;
    let mut recorder = RecorderProc(
        std::process::Command::new(&exe)
            .args(&rec_argv)
            .stdin(std::process::Stdio::null())
            .spawn()
            .map_err(|e| anyhow::anyhow!("starting the recorder {}: {e}", exe.display()))?,
    );
    let rec_pid = recorder.0.id();

    let t0 = Instant::now();
    let mut running = Running::start(&graph, &session, &[keys.alive("recorder", "*")], false, &[])?;
    let own_pid = std::process::id();
    outln!("soak: {} Hz for {duration_s:.0} s; recording to {}", args.rate, recording.display());
    for (name, pid) in running.pids() {
        outln!("  {name:<24} pid {pid}");
    }
    outln!("  {:<24} pid {rec_pid}", "recorder");
    outln!("  {:<24} pid {own_pid}", "launcher (hub)");

    // Every process ever seen, with its samples.
    let mut series: Vec<(String, u32, Vec<Sample>)> = Vec::new();
    let mut take = |running: &Running, t_s: f64| {
        let mut procs = running.pids();
        procs.push(("recorder".into(), rec_pid));
        procs.push(("launcher (hub)".into(), own_pid));
        let mut line = format!("  t={t_s:>5.0}s RSS MB:");
        for (name, pid) in procs {
            let Some((rss_kb, cpu_ticks)) = read_proc(pid) else { continue };
            let k = match series.iter().position(|(n, p, _)| *n == name && *p == pid) {
                Some(k) => k,
                None => {
                    series.push((name.clone(), pid, Vec::new()));
                    series.len() - 1
                }
            };
            series[k].2.push(Sample { t_s, rss_kb, cpu_ticks });
            line.push_str(&format!(" {}={:.1}", name.split('/').next().unwrap_or(&name), mb(rss_kb)));
        }
        line
    };

    let sample_every = Duration::from_secs_f64(args.sample_s.max(0.5));
    let mut next_sample = t0;
    let hard_end = t0 + Duration::from_secs_f64(duration_s * 2.0 + 120.0);
    let mut top_taken = false;
    let mut source_done = false;
    loop {
        tokio::select! {
            _ = shutdown.cancelled() => {
                report.faults.push("interrupted".into());
                break;
            }
            _ = tokio::time::sleep(Duration::from_millis(200)) => {}
        }
        let now = Instant::now();
        let t_s = now.duration_since(t0).as_secs_f64();
        match running.poll() {
            Health::Up => {}
            Health::SourceFinished { ok, detail } => {
                if !ok {
                    report.faults.push(format!("the drive bridge failed: {detail}"));
                }
                source_done = true;
            }
            Health::Crashed { stage, detail } => {
                report.faults.push(format!("stage {stage} exited: {detail}"));
                break;
            }
        }
        if let Ok(Some(s)) = recorder.0.try_wait() {
            report.faults.push(format!("the recorder exited during the run: {s}"));
            break;
        }
        // Not once more at the source's end: the orderly stop and the drain that follow it
        // allocate, and the bar is about memory while the graph runs.
        if now >= next_sample && !source_done {
            let line = take(&running, t_s);
            let st = statuses(&session, &keys).await;
            let out: Vec<String> = st.iter().map(|(k, s)| format!("{}={}", k.split('/').next().unwrap_or(k), s.samples_out)).collect();
            outln!("{line} | out: {}", out.join(" "));
            next_sample += sample_every;
        }
        if !top_taken && t_s >= duration_s / 2.0 {
            top_taken = true;
            if let Ok(o) = std::process::Command::new("top").args(["-b", "-n", "1", "-w", "200"]).output() {
                let p = out_dir.join(format!("top-{stamp}.txt"));
                report.top_head = top_head(&String::from_utf8_lossy(&o.stdout));
                if std::fs::write(&p, &o.stdout).is_ok() {
                    report.top = Some(p);
                }
            }
        }
        if source_done {
            break;
        }
        if now > hard_end {
            report.faults.push(format!("the source had not finished after {:.0} s", t_s));
            break;
        }
    }
    report.load_end = loadavg();

    // Drain: the stages until the mapper's count stands still, then the recorder until its
    // file stops growing (it flushes every 200 ms while anything arrives).
    // A stage busy with a backlog may not answer its status query: the graph has drained
    // when every stage answers with the same counts three times running and the file
    // grows by no more than the heartbeats and statuses (a backlogged recorder writes MB/s).
    let mapper = wrenchflow_wrench_mapper::WrenchMapper::NAME;
    let expected: Vec<String> = graph.stages(&[])?.iter().filter(|s| !matches!(s, StageSpec::DriveBridge(_))).map(|s| s.name()).collect();
    let drain_end = Instant::now() + Duration::from_secs(180);
    let (mut last, mut last_size, mut still) = (None, u64::MAX, 0);
    let mut end_status = BTreeMap::new();
    while source_done && still < 3 {
        if Instant::now() > drain_end {
            report.faults.push("the graph had not drained 180 s after the source's end".into());
            break;
        }
        tokio::time::sleep(Duration::from_millis(500)).await;
        let st = statuses(&session, &keys).await;
        let all = expected.iter().all(|n| st.contains_key(n));
        let counts: Vec<(u64, u64)> =
            expected.iter().map(|n| st.get(n).map(|s| (s.samples_in, s.samples_out)).unwrap_or_default()).collect();
        let size: u64 = recording_files(&recording).iter().map(|f| std::fs::metadata(f).map(|m| m.len()).unwrap_or(0)).sum();
        let quiet = size.saturating_sub(last_size) < 64 * 1024;
        still = if all && quiet && last.as_ref() == Some(&counts) { still + 1 } else { 0 };
        (last, last_size) = (Some(counts), size);
        if all {
            end_status = st;
        }
    }
    if !source_done {
        end_status = statuses(&session, &keys).await;
    }
    running.shutdown();
    signal(rec_pid, "INT");
    let rec_end = Instant::now() + Duration::from_secs(120);
    loop {
        match recorder.0.try_wait() {
            Ok(Some(s)) => {
                if !s.success() {
                    report.faults.push(format!("the recorder ended with {s}"));
                }
                break;
            }
            Ok(None) if Instant::now() < rec_end => tokio::time::sleep(Duration::from_millis(100)).await,
            _ => {
                report.faults.push("the recorder did not stop within 120 s of SIGINT; killed".into());
                break;
            }
        }
    }
    drop(recorder);
    drop(_end_sub);
    drop(_events_sub);
    drop(session);

    report.processes = rows(&series, args.baseline_s.min(duration_s / 2.0));
    report.stages = end_status
        .iter()
        .map(|(k, s)| StageRow {
            name: k.clone(),
            samples_in: s.samples_in,
            samples_out: s.samples_out,
            rejects: s.rejects.iter().map(|r| (r.cause.clone(), r.count)).collect(),
            step_mean_us: s.step_cost_mean_us,
            step_max_us: s.step_cost_max_us,
        })
        .collect();

    outln!("reading {} back …", recording.display());
    let files = recording_files(&recording);
    let rb = read_back(&files, &wire)?;
    let heard = std::mem::take(&mut *lock(&heard));
    let max_seq = rb.joint_state_seqs.iter().copied().max().unwrap_or(0);
    report.published = match heard.source_last_seq.or(rb.source_last_seq) {
        Some(n) => n,
        None => {
            report.faults.push("the bridge's source/end was not heard: its count is its last status (or the last seq)".into());
            rb.bridge_status_out.unwrap_or(0).max(max_seq)
        }
    };
    report.joint_state = contiguity(&rb.joint_state_seqs, report.published);
    report.wrench = contiguity(&rb.wrench_seqs, report.published);
    // Each stream against its publisher's count.
    let recorded = |t: &str| rb.per_topic.get(t).copied().unwrap_or(0);
    report.streams.push(StreamRow { topic: keys.joint_state(), published: report.published, recorded: recorded(&keys.joint_state()) });
    if recorded(&keys.truth()) > 0 {
        report.streams.push(StreamRow { topic: keys.truth(), published: report.published, recorded: recorded(&keys.truth()) });
    }
    let active = graph.wrench_mapper.active.clone();
    let find = |prefix: &str| end_status.iter().find(|(k, _)| k.starts_with(prefix)).map(|(_, s)| s.clone());
    let dynamics = format!("{}/", wrenchflow_core::stage::DynamicsStage::NAME);
    let monitor = format!("{}/", wrenchflow_safety_monitor::SafetyMonitorStage::NAME);
    if let Some(s) = find(&dynamics) {
        report.streams.push(StreamRow { topic: keys.model(), published: s.samples_out, recorded: recorded(&keys.model()) });
    }
    for e in &graph.estimators {
        if let Some(s) = find(&format!("{}/{}", wrenchflow_core::stage::EstimatorStage::NAME, e.id())) {
            let t = keys.ext_torque(&e.id());
            report.streams.push(StreamRow { published: s.samples_out, recorded: recorded(&t), topic: t });
        }
    }
    // No row for the active wrench: the mapper counts every sample it maps, also those it
    // holds back with no active estimator; its seqs are checked against 1..N instead.
    if let Some(s) = find(&monitor) {
        // One state per wrench sample, and heartbeats besides.
        report.streams.push(StreamRow { topic: keys.safety_state(), published: s.samples_out, recorded: recorded(&keys.safety_state()) });
    }
    // The chain to the active stream: what each stage took in and did not send on, and
    // what one sent that the next never counted in.
    let chain = [dynamics, format!("{}/{active}", wrenchflow_core::stage::EstimatorStage::NAME), format!("{mapper}/")];
    let mut upstream = report.published;
    for prefix in &chain {
        let Some(s) = find(prefix) else {
            report.faults.push(format!("no status from {prefix}* at the end"));
            continue;
        };
        report.wrench_explained += s.samples_in.saturating_sub(s.samples_out);
        report.transport_lost += upstream.saturating_sub(s.samples_in);
        upstream = s.samples_out;
    }
    let hz = |n: u64, s: f64| if s > 0.0 { n.saturating_sub(1) as f64 / s } else { 0.0 };
    report.source_wall_s = rb.js_last_ns.saturating_sub(rb.js_first_ns) as f64 / 1e9;
    report.source_hz = hz(rb.joint_state_seqs.len() as u64, report.source_wall_s);
    report.wall_s = rb.wrench_last_sent_ns.max(rb.js_last_ns).saturating_sub(rb.js_first_ns) as f64 / 1e9;
    report.achieved_hz = hz(report.published, report.wall_s);
    report.tail_lag_s = rb.wrench_last_sent_ns.saturating_sub(rb.js_last_ns) as f64 / 1e9;
    report.holding_samples = rb.holding_samples;
    report.first_holding_seq = rb.first_holding_seq;
    report.stops = heard.stops;
    for (id, v) in rb.stops {
        report.stops.entry(id).or_insert(v);
    }
    report.recording_bytes = rb.bytes;
    report.recording_files = files.len();
    report.recording_messages = rb.stream.messages;
    report.recording_complete = rb.stream.complete;
    if !rb.stream.complete {
        report.faults.push(format!("the recording is not complete: {}", rb.stream.stopped_because.unwrap_or_default()));
    }
    if args.delete_recording {
        for f in &files {
            let _ = std::fs::remove_file(f);
        }
    }
    Ok(report)
}

#[cfg(test)]
mod tests {
    use super::*;
    use wrenchflow_offline::recording::{read_messages, Recorder, RecorderOptions};

    #[test]
    fn parses_vm_rss_and_cpu_ticks() {
        let status = "Name:\tdynamics\nVmPeak:\t  123456 kB\nVmRSS:\t   20480 kB\nRssAnon:\t 1 kB\n";
        assert_eq!(parse_vm_rss_kb(status), Some(20480));
        assert_eq!(parse_vm_rss_kb("Name:\tzombie\nState:\tZ (zombie)\n"), None);
        // comm with spaces and a parenthesis; utime 1500, stime 250.
        let stat = "4242 (tokio (rt) x) S 1 4242 4242 0 -1 4194560 900 0 0 0 1500 250 0 0 20 0 9 0 123 456 789";
        assert_eq!(parse_cpu_ticks(stat), Some(1750));
        assert_eq!(parse_cpu_ticks("garbage"), None);
    }

    #[test]
    fn growth_is_relative_to_the_baseline() {
        assert_eq!(growth_percent(100, 104), 4.0);
        assert_eq!(growth_percent(200, 190), -5.0);
        assert_eq!(growth_percent(0, 0), 0.0);
        assert!(growth_percent(0, 1).is_infinite());
        let s = |t_s: f64, rss_kb: u64, cpu_ticks: u64| Sample { t_s, rss_kb, cpu_ticks };
        let series = vec![("p".to_string(), 7, vec![s(0.0, 50, 0), s(30.0, 90, 100), s(60.0, 100, 200), s(120.0, 103, 400)])];
        let r = &rows(&series, 60.0)[0];
        assert_eq!((r.base_kb, r.end_kb, r.peak_kb), (100, 103, 103));
        assert!((r.growth() - 3.0).abs() < 1e-12);
        assert!((r.cpu_percent - 400.0 / 100.0 / 120.0 * 100.0).abs() < 1e-9);
    }

    #[test]
    fn contiguity_names_every_kind_of_hole() {
        assert!(contiguity(&[1, 2, 3, 4], 4).is_complete());
        let c = contiguity(&[1, 2, 5, 4, 4, 9, 0], 7);
        assert_eq!((c.received, c.distinct, c.missing, c.duplicates, c.out_of_order, c.outside), (7, 4, 3, 1, 2, 2));
        assert_eq!(c.holes, vec![(3, 3), (6, 7)]);
        let empty = contiguity(&[], 3);
        assert_eq!((empty.missing, empty.holes.clone()), (3, vec![(1, 3)]));
        assert!(contiguity(&[], 0).is_complete());
    }

    #[test]
    fn a_protective_stop_is_not_an_orderly_end() {
        use wrenchflow_core::msg::SafetyEvent;
        let state = |mode: SafetyMode, cause: StopCause| SafetyState {
            mode: mode as i32,
            stop_id: 3,
            last_event: Some(SafetyEvent { cause: cause as i32, detail: "why".into(), ..Default::default() }),
            ..Default::default()
        };
        assert_eq!(
            protective_stop(&state(SafetyMode::ProtectiveStop, StopCause::StaleInput)),
            Some((3, "STOP_CAUSE_STALE_INPUT".to_string(), "why".to_string()))
        );
        assert_eq!(protective_stop(&state(SafetyMode::Running, StopCause::StaleInput)), None);
        let mut orderly = state(SafetyMode::ProtectiveStop, StopCause::StaleInput);
        for c in [12, 13] {
            // STOP_CAUSE_SOURCE_FINISHED, STOP_CAUSE_SHUTDOWN
            orderly.last_event.as_mut().unwrap().cause = c;
            if StopCause::try_from(c).is_ok() {
                assert_eq!(protective_stop(&orderly), None, "{c}");
            }
        }
    }

    #[test]
    fn top_head_keeps_the_summary_and_the_busiest() {
        let mut text = "top - 22:17:29 up\nTasks: 119\n%Cpu(s): 82.8 us\nMiB Mem\nMiB Swap\n\n  PID USER COMMAND\n".to_string();
        for k in 0..20 {
            text.push_str(&format!("  {k} root rustc\n"));
        }
        let h = top_head(&text);
        assert_eq!(h.len(), 3 + 11);
        assert!(h[0].starts_with("top -") && h[3].trim_start().starts_with("PID") && h[13].trim_start().starts_with("9 "));
    }

    #[test]
    fn the_scenario_publishes_at_the_rate_and_reads_back() {
        for rate in [4000.0, 1000.0, 3000.0, 10000.0] {
            let sc = soak_scenario("free_motion", rate, 600.0).unwrap();
            assert!((1.0 / sc.period_s - rate).abs() < 1e-6 * rate, "{rate}");
            assert!(sc.substep_s <= 0.00025 + 1e-15 && sc.substep_s <= sc.period_s, "{rate}: {}", sc.substep_s);
            assert!(sc.duration_s.unwrap() > 600.0);
            let back = Scenario::parse(&toml::to_string(&sc).unwrap(), "soak").unwrap();
            assert_eq!(back, sc);
        }
        assert!(soak_scenario("free_motion", 0.0, 1.0).is_err());
    }

    #[test]
    fn streaming_read_equals_the_whole_file_read() {
        let dir = std::env::temp_dir().join(format!("wf-soak-mcap-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let path = dir.join("t.mcap");
        let opts = RecorderOptions { chunk_size_bytes: 2000, ..RecorderOptions::default() };
        let mut rec = Recorder::create(&path, opts).unwrap();
        for seq in 1..=500u64 {
            let js = JointState { header: Some(wrenchflow_core::msg::Header::source("r", seq, seq, 0.0)), ..Default::default() };
            rec.write_message("wf/r/joint_state", seq, seq, &js).unwrap();
            // A channel first seen late, in a later batch than the first.
            if seq > 300 {
                rec.write_message("wf/r/late", seq, seq, &js).unwrap();
            }
        }
        rec.finish().unwrap();
        let (all, _) = read_messages(&path).unwrap();
        let mut streamed = Vec::new();
        let rep =
            for_each_message(&path, 4096, |m| streamed.push((m.topic.clone(), m.sequence, m.log_time_ns, m.payload.clone()))).unwrap();
        let whole: Vec<_> = all.iter().map(|m| (m.topic.clone(), m.sequence, m.log_time_ns, m.payload.clone())).collect();
        assert_eq!(streamed, whole);
        assert!(rep.complete && rep.chunks > 10, "{rep:?}");
        assert_eq!(rep.messages, 700);
        let _ = std::fs::remove_dir_all(&dir);
    }
}
