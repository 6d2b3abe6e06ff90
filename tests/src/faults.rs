//! Helpers of the fault campaign (`tests/faults.rs`): every stage instance of a graph in a
//! network namespace of its own, all namespaces on one bridge (a "switch" namespace), the
//! test and its recorder in the root namespace on a veth to the same switch; the stages a
//! plain Zenoh peer mesh (no launcher, no hub), each with the command line the graph
//! structure gives it and its Zenoh flags pointed at the mesh. A link taken down cuts one
//! instance (or a group) off from all the others. Everything is removed on drop.

use std::collections::BTreeMap;
use std::fs::OpenOptions;
use std::io::Write as _;
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use prost::Message;
use wrenchflow_bus::ZenohArgs;
use wrenchflow_core::msg::{self, Headed, Header, JointState, SafetyState, Status};
use wrenchflow_core::time::now_ns;
use zenoh::sample::SampleKind;

/// The Zenoh port every node listens on (each node has an address of its own).
pub const PORT: u16 = 7447;
/// The recorder's port on the root namespace's address.
pub const RECORDER_PORT: u16 = 7448;

/// Runs `ip ARGS`; the error carries its stderr.
pub fn ip(args: &[&str]) -> Result<(), String> {
    let out = Command::new("ip").args(args).stdin(Stdio::null()).output().map_err(|e| format!("ip {}: {e}", args.join(" ")))?;
    if out.status.success() {
        Ok(())
    } else {
        Err(format!("ip {}: {}", args.join(" "), String::from_utf8_lossy(&out.stderr).trim()))
    }
}

/// The namespaces and links of one campaign, removed on drop (also when the test fails).
pub struct Net {
    /// `wf{pid}`: the prefix of every namespace and interface name.
    pub tag: String,
    /// `10.213.X`: the /24 of this test process.
    pub subnet: String,
    switch: String,
    nodes: Vec<String>,
    root_if: String,
}

impl Net {
    /// A switch namespace with a bridge, `n` node namespaces on it, and the root
    /// namespace's veth (addresses `.1`) on it. Unique names per test process (its pid).
    pub fn new(n: usize) -> Result<Net, String> {
        let pid = std::process::id();
        let tag = format!("wf{pid}");
        // A /24 no interface of this machine uses yet (parallel runs take different ones).
        let used =
            String::from_utf8_lossy(&Command::new("ip").args(["-br", "addr"]).output().map_err(|e| e.to_string())?.stdout).to_string();
        let x = (0..200).map(|i| 20 + (pid as usize + i) % 200).find(|x| !used.contains(&format!("10.213.{x}."))).ok_or("no free /24")?;
        let subnet = format!("10.213.{x}");
        let mut net = Net { tag: tag.clone(), subnet, switch: format!("{tag}sw"), nodes: Vec::new(), root_if: format!("{tag}r") };
        net.remove(); // what a killed earlier run of the same pid left
        ip(&["netns", "add", &net.switch])?;
        ip(&["-n", &net.switch, "link", "add", "br0", "type", "bridge"])?;
        ip(&["-n", &net.switch, "link", "set", "br0", "up"])?;
        ip(&["-n", &net.switch, "link", "set", "lo", "up"])?;
        // The root namespace's end.
        let peer = format!("{tag}R");
        ip(&["link", "add", &net.root_if, "type", "veth", "peer", "name", &peer])?;
        ip(&["link", "set", &peer, "netns", &net.switch])?;
        ip(&["-n", &net.switch, "link", "set", &peer, "master", "br0", "up"])?;
        ip(&["addr", "add", &format!("{}.1/24", net.subnet), "dev", &net.root_if])?;
        ip(&["link", "set", &net.root_if, "up"])?;
        for k in 0..n {
            let ns = format!("{tag}n{k}");
            ip(&["netns", "add", &ns])?;
            net.nodes.push(ns.clone());
            let (inner, outer) = (format!("{tag}a{k}"), format!("{tag}b{k}"));
            ip(&["link", "add", &inner, "type", "veth", "peer", "name", &outer])?;
            ip(&["link", "set", &inner, "netns", &ns])?;
            ip(&["link", "set", &outer, "netns", &net.switch])?;
            ip(&["-n", &net.switch, "link", "set", &outer, "master", "br0", "up"])?;
            ip(&["-n", &ns, "link", "set", "lo", "up"])?;
            ip(&["-n", &ns, "addr", "add", &format!("{}/24", net.addr(k)), "dev", &inner])?;
            ip(&["-n", &ns, "link", "set", &inner, "up"])?;
        }
        Ok(net)
    }

    pub fn ns(&self, k: usize) -> &str {
        &self.nodes[k]
    }

    /// Node `k`'s address.
    pub fn addr(&self, k: usize) -> String {
        format!("{}.{}", self.subnet, 10 + k)
    }

    /// The root namespace's address (the test's session and the recorder).
    pub fn root_addr(&self) -> String {
        format!("{}.1", self.subnet)
    }

    /// Takes node `k`'s link (its switch port) down (`up = false`) or up again.
    pub fn link(&self, k: usize, up: bool) -> Result<(), String> {
        ip(&["-n", &self.switch, "link", "set", &format!("{}b{k}", self.tag), if up { "up" } else { "down" }])
    }

    /// The root namespace's link (the test and the recorder) down or up.
    pub fn root_link(&self, up: bool) -> Result<(), String> {
        ip(&["-n", &self.switch, "link", "set", &format!("{}R", self.tag), if up { "up" } else { "down" }])
    }

    /// Several nodes' links (and the root's, with `root`) down or up at once: one `ip
    /// -batch`, so a group is cut in the same instant.
    pub fn links(&self, nodes: &[usize], root: bool, up: bool) -> Result<(), String> {
        use std::io::Write;
        let state = if up { "up" } else { "down" };
        let mut lines: Vec<String> = nodes.iter().map(|k| format!("link set {}b{k} {state}", self.tag)).collect();
        if root {
            lines.push(format!("link set {}R {state}", self.tag));
        }
        let mut child = Command::new("ip")
            .args(["-n", &self.switch, "-batch", "-"])
            .stdin(Stdio::piped())
            .stdout(Stdio::null())
            .stderr(Stdio::piped())
            .spawn()
            .map_err(|e| format!("ip -batch: {e}"))?;
        child.stdin.take().unwrap().write_all((lines.join("\n") + "\n").as_bytes()).map_err(|e| e.to_string())?;
        let out = child.wait_with_output().map_err(|e| e.to_string())?;
        if out.status.success() {
            Ok(())
        } else {
            Err(format!("ip -batch {lines:?}: {}", String::from_utf8_lossy(&out.stderr).trim()))
        }
    }

    fn remove(&self) {
        let _ = ip(&["netns", "del", &self.switch]);
        for ns in &self.nodes {
            let _ = ip(&["netns", "del", ns]);
        }
        for k in 0..64 {
            let ns = format!("{}n{k}", self.tag);
            if Path::new("/run/netns").join(&ns).exists() {
                let _ = ip(&["netns", "del", &ns]);
            }
        }
        let _ = ip(&["link", "del", &self.root_if]);
    }
}

impl Drop for Net {
    fn drop(&mut self) {
        self.remove();
    }
}

/// Whether this process may create network namespaces (root with iproute2).
pub fn netns_available() -> Result<(), String> {
    let probe = format!("wf{}probe", std::process::id());
    ip(&["netns", "add", &probe])?;
    ip(&["netns", "del", &probe])
}

/// One stage instance as its own process in its namespace: the graph's command line with
/// the mesh's Zenoh flags, stderr and stdout appended to its log file.
pub struct StageProc {
    /// `binary/id`, as the graph names it.
    pub instance: String,
    pub binary: String,
    /// Index in the graph's start order (its namespace and address).
    pub k: usize,
    pub argv: Vec<String>,
    pub ns: String,
    pub log: PathBuf,
    pub child: Option<Child>,
    pub starts: u32,
}

impl StageProc {
    pub fn spawn(&mut self) {
        let mut f = OpenOptions::new().create(true).append(true).open(&self.log).expect("stage log file");
        self.starts += 1;
        let _ =
            writeln!(f, "=== start {} at {} ns: ip netns exec {} {} {}", self.starts, now_ns(), self.ns, self.binary, self.argv.join(" "));
        let child = niced("ip")
            .args(["netns", "exec", &self.ns])
            .arg(crate::bin(&self.binary))
            .args(&self.argv)
            .stdin(Stdio::null())
            .stdout(f.try_clone().unwrap())
            .stderr(f)
            .env("RUST_LOG", std::env::var("RUST_LOG").unwrap_or_else(|_| "warn,zenoh=error".into()))
            .env("NO_COLOR", "1")
            .spawn()
            .unwrap_or_else(|e| panic!("spawning {}: {e}", self.instance));
        self.child = Some(child);
    }

    pub fn pid(&self) -> u32 {
        self.child.as_ref().expect("running").id()
    }

    /// SIGKILL; returns the wall time just before the signal and when the process was
    /// reaped (its sockets are closed by then).
    pub fn kill(&mut self) -> (u64, u64) {
        let mut c = self.child.take().expect("running");
        let t0 = now_ns();
        let _ = c.kill();
        let _ = c.wait();
        (t0, now_ns())
    }

    /// Sends `sig` (STOP, CONT, ...) with kill(1); returns the wall time when kill(1) has
    /// returned (the signal is delivered by then; kill(1)'s own start-up is not the
    /// fault's) and how long kill(1) took, ns.
    pub fn signal(&self, sig: &str) -> (u64, u64) {
        let pid = self.pid().to_string();
        let t = now_ns();
        let st = Command::new("kill").args([&format!("-{sig}"), &pid]).status().expect("kill(1)");
        assert!(st.success(), "kill -{sig} {pid} failed");
        let t0 = now_ns();
        (t0, t0 - t)
    }

    /// Whether the process has exited (and how).
    pub fn exited(&mut self) -> Option<String> {
        match self.child.as_mut()?.try_wait() {
            Ok(Some(s)) => Some(s.to_string()),
            _ => None,
        }
    }

    /// Stops the process: SIGCONT (a frozen one), SIGKILL.
    pub fn stop(&mut self) {
        if let Some(mut c) = self.child.take() {
            let _ = Command::new("kill").args(["-CONT", &c.id().to_string()]).stderr(Stdio::null()).status();
            let _ = c.kill();
            let _ = c.wait();
        }
    }
}

impl Drop for StageProc {
    fn drop(&mut self) {
        self.stop();
    }
}

/// `program` killed when the test process dies however it dies (`setpriv --pdeathsig`,
/// where util-linux has it: an orphaned stage would go on publishing), under `nice -n
/// $WRENCHFLOW_FAULTS_NICE` when that is set (e.g. -10: the graph's processes before a
/// shared machine's builds, as a deployment would give them priority). The same process
/// either way: nice, setpriv and `ip netns exec` exec in place.
pub fn niced(program: &str) -> Command {
    let mut argv: Vec<String> = Vec::new();
    if let Some(n) = std::env::var("WRENCHFLOW_FAULTS_NICE").ok().filter(|n| !n.trim().is_empty()) {
        argv.extend(["nice".into(), "-n".into(), n.trim().to_string()]);
    }
    if Path::new("/usr/bin/setpriv").exists() {
        argv.extend(["/usr/bin/setpriv".into(), "--pdeathsig".into(), "KILL".into()]);
    }
    argv.push(program.to_string());
    let mut c = Command::new(&argv[0]);
    c.args(&argv[1..]);
    c
}

/// Replaces the graph's own Zenoh flags at the head of a stage's command line (`graph`:
/// what `Graph::stage_zenoh` gives it) with `mesh`'s.
pub fn with_zenoh(argv: &[String], graph: &ZenohArgs, mesh: &ZenohArgs) -> Vec<String> {
    let head = graph.to_cli().expect("zenoh flags");
    assert!(argv.starts_with(&head), "the command line {argv:?} does not start with the graph's Zenoh flags {head:?}");
    let mut v = mesh.to_cli().expect("zenoh flags");
    v.extend(argv[head.len()..].iter().cloned());
    v
}

/// A peer of the mesh: listens on `own`, connects to every endpoint of `all` but its own.
pub fn mesh_peer(own: &str, all: &[String]) -> ZenohArgs {
    let connect: Vec<String> = all.iter().filter(|e| e.as_str() != own).cloned().collect();
    ZenohArgs::loopback(&[own.to_string()], &connect)
}

pub fn tcp(addr: &str, port: u16) -> String {
    format!("tcp/{addr}:{port}")
}

// ---------------------------------------------------------------------------------------
// Logs.

/// `YYYY-MM-DDTHH:MM:SS[.ffffff]Z` → ns since the epoch.
pub fn parse_rfc3339_ns(t: &str) -> Option<u64> {
    let t = t.strip_suffix('Z')?;
    let (date, time) = t.split_once('T')?;
    let d: Vec<i64> = date.split('-').map(|x| x.parse().ok()).collect::<Option<_>>()?;
    let (hms, frac) = time.split_once('.').unwrap_or((time, "0"));
    let h: Vec<i64> = hms.split(':').map(|x| x.parse().ok()).collect::<Option<_>>()?;
    if d.len() != 3 || h.len() != 3 {
        return None;
    }
    let (y, m) = if d[1] <= 2 { (d[0] - 1, d[1] + 9) } else { (d[0], d[1] - 3) };
    // Days from the civil date (H. Hinnant's algorithm).
    let era = y.div_euclid(400);
    let yoe = y - era * 400;
    let doy = (153 * m + 2) / 5 + d[2] - 1;
    let doe = yoe * 365 + yoe / 4 - yoe / 100 + doy;
    let days = era * 146097 + doe - 719468;
    let secs = days * 86400 + h[0] * 3600 + h[1] * 60 + h[2];
    let frac_ns: u64 = format!("{frac:0<9}").get(..9)?.parse().ok()?;
    Some(secs as u64 * 1_000_000_000 + frac_ns)
}

/// Without ANSI colour sequences.
pub fn strip_ansi(s: &str) -> String {
    let mut out = String::with_capacity(s.len());
    let mut it = s.chars().peekable();
    while let Some(c) = it.next() {
        if c == '\x1b' {
            for d in it.by_ref() {
                if d.is_ascii_alphabetic() {
                    break;
                }
            }
        } else {
            out.push(c);
        }
    }
    out
}

/// The first line of a log at or after `since_ns` containing one of `needles`: (its
/// tracing timestamp, the line).
pub fn log_line_after(log: &Path, since_ns: u64, needles: &[&str]) -> Option<(u64, String)> {
    let text = std::fs::read_to_string(log).ok()?;
    for line in text.lines() {
        let line = strip_ansi(line);
        let Some(stamp) = line.split_whitespace().next().and_then(parse_rfc3339_ns) else { continue };
        if stamp >= since_ns && needles.iter().any(|n| line.contains(n)) {
            return Some((stamp, line));
        }
    }
    None
}

/// Lines of a log at or after `since_ns` containing `needle` (at most `max`).
pub fn log_lines_after(log: &Path, since_ns: u64, needle: &str, max: usize) -> Vec<String> {
    let Ok(text) = std::fs::read_to_string(log) else { return Vec::new() };
    text.lines()
        .map(strip_ansi)
        .filter(|l| l.split_whitespace().next().and_then(parse_rfc3339_ns).is_some_and(|t| t >= since_ns) && l.contains(needle))
        .take(max)
        .collect()
}

// ---------------------------------------------------------------------------------------
// The test's own view of the graph.

/// A joint state as the test received it.
#[derive(Debug, Clone, Copy)]
pub struct Joint {
    pub recv_ns: u64,
    /// The bridge's own stamp (its publish time, wall clock of this machine).
    pub stamp_ns: u64,
    pub seq: u64,
    pub holding: bool,
}

/// A safety event (`safety/events`).
#[derive(Debug, Clone)]
pub struct Event {
    pub recv_ns: u64,
    pub time_ns: u64,
    pub cause: msg::StopCause,
    pub detail: String,
    pub stop_id: u64,
}

#[derive(Default)]
pub struct Seen {
    pub joints: Vec<Joint>,
    pub events: Vec<Event>,
    /// Liveliness token key → alive, and every change (ns, key, alive).
    pub alive: BTreeMap<String, bool>,
    pub alive_changes: Vec<(u64, String, bool)>,
    /// The last active wrench: arrival and estimator id.
    pub wrench_at: Option<Instant>,
    pub wrench_estimator: String,
    /// (arrival, arrival − the bridge's stamp) of the recent active wrenches, ns: how far
    /// the graph runs behind its source.
    pub wrench_lag: std::collections::VecDeque<(u64, u64)>,
    /// The safety monitor's last status: (arrival, its inputs' end-to-end latency p50 and
    /// p99 over its last 2048 samples, ms — queueing in the monitor included).
    pub monitor_lag: Option<(u64, f64, f64)>,
    /// The safety monitor's latch as its events tell it (a stop latches, a reset clears).
    pub latched: bool,
}

/// The test's session and what it keeps of the graph's streams.
pub struct Observer {
    pub session: zenoh::Session,
    pub wire: String,
    pub seen: Arc<Mutex<Seen>>,
    _subs: Vec<zenoh::pubsub::Subscriber<()>>,
    _token: zenoh::liveliness::LivelinessToken,
}

impl Observer {
    /// Opens the session and subscribes; declares the token `wf/{wire}/alive/observer/faults`
    /// the drive bridge waits for.
    pub async fn open(args: &ZenohArgs, wire: &str) -> Observer {
        let session = crate::session(args).await;
        let seen = Arc::new(Mutex::new(Seen::default()));
        let mut subs = Vec::new();
        let s = seen.clone();
        subs.push(
            session
                .declare_subscriber(format!("wf/{wire}/joint_state"))
                .callback(move |sample| {
                    let recv_ns = now_ns();
                    if let Ok(js) = JointState::decode(&*sample.payload().to_bytes()) {
                        let h = js.header.unwrap_or_default();
                        s.lock().unwrap().joints.push(Joint { recv_ns, stamp_ns: h.stamp_ns, seq: h.seq, holding: js.holding });
                    }
                })
                .await
                .unwrap(),
        );
        let s = seen.clone();
        subs.push(
            session
                .declare_subscriber(format!("wf/{wire}/safety/events"))
                .callback(move |sample| {
                    let recv_ns = now_ns();
                    if let Ok(st) = SafetyState::decode(&*sample.payload().to_bytes()) {
                        let e = st.last_event.unwrap_or_default();
                        let ev = Event { recv_ns, time_ns: e.time_ns, cause: e.cause(), detail: e.detail, stop_id: e.stop_id };
                        let mut g = s.lock().unwrap();
                        match ev.cause {
                            msg::StopCause::Reset => g.latched = false,
                            msg::StopCause::ResetRefused | msg::StopCause::Unspecified => {}
                            _ => g.latched = true,
                        }
                        g.events.push(ev);
                    }
                })
                .await
                .unwrap(),
        );
        let s = seen.clone();
        subs.push(
            session
                .declare_subscriber(format!("wf/{wire}/wrench"))
                .callback(move |sample| {
                    let recv_ns = now_ns();
                    let w = msg::Wrench::decode(&*sample.payload().to_bytes()).unwrap_or_default();
                    let stamp = w.header.as_ref().map_or(recv_ns, |h| h.stamp_ns);
                    let id = w.estimator_id;
                    let mut g = s.lock().unwrap();
                    g.wrench_at = Some(Instant::now());
                    if g.wrench_lag.len() >= 4096 {
                        g.wrench_lag.pop_front();
                    }
                    g.wrench_lag.push_back((recv_ns, recv_ns.saturating_sub(stamp)));
                    if g.wrench_estimator != id {
                        g.wrench_estimator = id;
                    }
                })
                .await
                .unwrap(),
        );
        let s = seen.clone();
        subs.push(
            session
                .declare_subscriber(format!("wf/{wire}/status/safety-monitor/*"))
                .callback(move |sample| {
                    if let Ok(st) = Status::decode(&*sample.payload().to_bytes()) {
                        if let Some(l) = st.latency.iter().find(|l| l.stage == "end_to_end") {
                            s.lock().unwrap().monitor_lag = Some((now_ns(), l.p50_us / 1e3, l.p99_us / 1e3));
                        }
                    }
                })
                .await
                .unwrap(),
        );
        let s = seen.clone();
        subs.push(
            session
                .liveliness()
                .declare_subscriber(format!("wf/{wire}/alive/**"))
                .history(true)
                .callback(move |sample| {
                    let alive = sample.kind() == SampleKind::Put;
                    let key = sample.key_expr().as_str().to_string();
                    let mut g = s.lock().unwrap();
                    g.alive.insert(key.clone(), alive);
                    g.alive_changes.push((now_ns(), key, alive));
                })
                .await
                .unwrap(),
        );
        let token = session.liveliness().declare_token(format!("wf/{wire}/alive/observer/faults")).await.unwrap();
        Observer { session, wire: wire.to_string(), seen, _subs: subs, _token: token }
    }

    /// When the observer saw token `wf/{wire}/alive/{stage}/{instance}` vanish at or after `t0_ns`.
    pub fn token_gone_after(&self, stage_instance: &str, t0_ns: u64) -> Option<u64> {
        let key = format!("wf/{}/alive/{stage_instance}", self.wire);
        let g = self.seen.lock().unwrap();
        g.alive_changes.iter().find(|(t, k, alive)| *t >= t0_ns && *k == key && !alive).map(|c| c.0)
    }

    /// Whether a token `wf/{wire}/alive/{stage}/{instance}` is alive.
    pub fn alive(&self, stage_instance: &str) -> bool {
        let key = format!("wf/{}/alive/{stage_instance}", self.wire);
        self.seen.lock().unwrap().alive.get(&key).copied().unwrap_or(false)
    }

    /// The last joint state received.
    pub fn last_joint(&self) -> Option<Joint> {
        self.seen.lock().unwrap().joints.last().copied()
    }

    /// The first joint state stamped at or after `t0_ns` that holds.
    pub fn first_hold_after(&self, t0_ns: u64) -> Option<Joint> {
        let g = self.seen.lock().unwrap();
        let from = g.joints.partition_point(|j| j.recv_ns < t0_ns);
        g.joints[from..].iter().find(|j| j.holding && j.stamp_ns >= t0_ns).copied()
    }

    /// The longest pause between joint states received in `[from_ns, to_ns]` (its ends
    /// count as arrivals), ms: how long the drive bridge's stream stalled.
    pub fn joint_gap_ms(&self, from_ns: u64, to_ns: u64) -> f64 {
        let g = self.seen.lock().unwrap();
        let a = g.joints.partition_point(|j| j.recv_ns < from_ns);
        let b = g.joints.partition_point(|j| j.recv_ns <= to_ns);
        let mut prev = from_ns;
        let mut gap = 0;
        for j in &g.joints[a..b] {
            gap = gap.max(j.recv_ns.saturating_sub(prev));
            prev = j.recv_ns;
        }
        gap.max(to_ns.saturating_sub(prev)) as f64 / 1e6
    }

    /// The first stop event (a stop cause, not a reset) the monitor raised at or after `t0_ns`.
    pub fn first_stop_after(&self, t0_ns: u64) -> Option<Event> {
        use msg::StopCause as C;
        let g = self.seen.lock().unwrap();
        g.events.iter().find(|e| e.time_ns >= t0_ns && !matches!(e.cause, C::Reset | C::ResetRefused | C::Unspecified)).cloned()
    }

    /// The graph runs clear: the monitor not latched (its events), the joint states and
    /// the active wrench arriving (the last within 100 ms, no pause over 100 ms in the last
    /// `for_ms`, which began after `after_ns`) and none of them holding.
    pub fn flowing(&self, for_ms: u64, after_ns: u64) -> bool {
        let g = self.seen.lock().unwrap();
        let now = now_ns();
        // A whole window after `after_ns` (the fault cleared): what arrived before cannot pass.
        if now.saturating_sub(after_ns) < for_ms * 1_000_000 {
            return false;
        }
        let Some(last) = g.joints.last() else { return false };
        let fresh = now.saturating_sub(last.recv_ns) < 100_000_000 && g.wrench_at.is_some_and(|t| t.elapsed() < Duration::from_millis(100));
        let since = now.saturating_sub(for_ms * 1_000_000);
        let from = g.joints.partition_point(|j| j.recv_ns < since);
        // The stream was there before the window began (not just started), without a
        // pause, and held in none of it.
        let window = &g.joints[from.saturating_sub(1)..];
        let dense = window.windows(2).all(|w| w[1].recv_ns.saturating_sub(w[0].recv_ns) < 100_000_000);
        !g.latched && fresh && from > 0 && dense && !last.holding && g.joints[from..].iter().all(|j| !j.holding)
    }

    /// Forgets the latch (a monitor that answered a reset with "not stopped").
    pub fn set_unlatched(&self) {
        self.seen.lock().unwrap().latched = false;
    }

    /// What `flowing` sees, for a message.
    pub fn flow_text(&self) -> String {
        let g = self.seen.lock().unwrap();
        let now = now_ns();
        format!(
            "latched {}, last joint state {} ms ago (holding {}), last wrench {} ms ago",
            g.latched,
            g.joints.last().map_or("-".into(), |j| format!("{:.0}", now.saturating_sub(j.recv_ns) as f64 / 1e6)),
            g.joints.last().is_some_and(|j| j.holding),
            g.wrench_at.map_or("-".into(), |t| format!("{:.0}", t.elapsed().as_secs_f64() * 1e3)),
        )
    }

    /// The largest lag of the active wrench behind the bridge's stamp over the last
    /// `window_ms`, ms (None: no wrench in the window).
    pub fn lag_max(&self, window_ms: u64) -> Option<f64> {
        let g = self.seen.lock().unwrap();
        let since = now_ns().saturating_sub(window_ms * 1_000_000);
        g.wrench_lag.iter().filter(|(t, _)| *t >= since).map(|(_, l)| *l as f64 / 1e6).reduce(f64::max)
    }

    /// The safety monitor's own input latency (p50, p99 ms over its last 2048 samples),
    /// from a status younger than `max_age_ms`.
    pub fn monitor_lag(&self, max_age_ms: u64) -> Option<(f64, f64)> {
        let g = self.seen.lock().unwrap();
        g.monitor_lag.filter(|(t, _, _)| now_ns().saturating_sub(*t) < max_age_ms * 1_000_000).map(|(_, p50, p99)| (p50, p99))
    }

    /// Asks the monitor for a reset: Ok(reply) when granted (or nothing was stopped),
    /// Err(why) when refused or unanswered.
    pub async fn reset(&self, reason: &str) -> Result<String, String> {
        let key = format!("wf/{}/safety/reset", self.wire);
        let replies =
            self.session.get(&key).payload(reason.to_string()).timeout(Duration::from_secs(2)).await.map_err(|e| e.to_string())?;
        match replies.recv_async().await {
            Ok(r) => match r.result() {
                Ok(s) => Ok(wrenchflow_bus::text(s.payload())),
                Err(e) => Err(wrenchflow_bus::text(e.payload())),
            },
            Err(_) => Err("no safety monitor answered".into()),
        }
    }

    /// Every stage's status, answered on query: `stage/instance` → status.
    pub async fn statuses(&self) -> BTreeMap<String, Status> {
        let mut v = BTreeMap::new();
        let Ok(replies) = self.session.get(format!("wf/{}/status/**", self.wire)).timeout(Duration::from_secs(1)).await else {
            return v;
        };
        while let Ok(r) = replies.recv_async().await {
            if let Ok(s) = r.result() {
                if let Ok(st) = Status::decode(&*s.payload().to_bytes()) {
                    v.insert(format!("{}/{}", st.stage, st.instance), st);
                }
            }
        }
        v
    }

    /// The last `n` samples on `wf/{wire}/{suffix}` (raw), waiting up to `timeout`.
    pub async fn tap(&self, suffix: &str, n: usize, timeout: Duration) -> Vec<(String, Vec<u8>)> {
        let sub = self.session.declare_subscriber(format!("wf/{}/{suffix}", self.wire)).await.unwrap();
        let mut v = Vec::new();
        let deadline = Instant::now() + timeout;
        while v.len() < n {
            let left = deadline.saturating_duration_since(Instant::now());
            match tokio::time::timeout(left, sub.recv_async()).await {
                Ok(Ok(s)) => v.push((s.key_expr().as_str().to_string(), s.payload().to_bytes().into_owned())),
                _ => break,
            }
        }
        // Keep only what came last.
        while let Ok(Some(s)) = sub.try_recv() {
            v.push((s.key_expr().as_str().to_string(), s.payload().to_bytes().into_owned()));
        }
        let k = v.len().saturating_sub(n);
        v.drain(..k);
        v
    }
}

/// Reject counts by cause of a status.
pub fn rejects(st: &Status) -> BTreeMap<String, u64> {
    st.rejects.iter().map(|r| (r.cause.clone(), r.count)).collect()
}

/// What changed in the reject counts between two status snapshots: `stage/instance: cause +n`.
pub fn reject_deltas(before: &BTreeMap<String, Status>, after: &BTreeMap<String, Status>) -> Vec<(String, String, u64)> {
    let mut v = Vec::new();
    for (name, st) in after {
        let b = before.get(name).map(rejects).unwrap_or_default();
        for (cause, n) in rejects(st) {
            let d = n.saturating_sub(b.get(&cause).copied().unwrap_or(0));
            if d > 0 {
                v.push((name.clone(), cause, d));
            }
        }
    }
    v
}

/// A `key=value` of a status detail (the safety monitor's `dropped=`, `gaps=`).
pub fn detail_value(st: &Status, key: &str) -> Option<u64> {
    st.detail.split_whitespace().find_map(|kv| kv.strip_prefix(&format!("{key}="))).and_then(|v| v.parse().ok())
}

/// Decodes a sample of a headed message type, lets `f` change its header, encodes it.
pub fn rewrite<M: Message + Default + Headed>(bytes: &[u8], f: &mut dyn FnMut(&mut Header)) -> Vec<u8> {
    let mut m = M::decode(bytes).expect("decodes");
    if let Some(h) = m.header_mut() {
        f(h);
    }
    m.encode_to_vec()
}

/// The header of a headed sample.
pub fn header_of<M: Message + Default + Headed>(bytes: &[u8]) -> Header {
    M::decode(bytes).ok().and_then(|m| m.header().cloned()).unwrap_or_default()
}

/// p50 and max of some values (sorted in place).
pub fn p50_max(v: &mut [f64]) -> Option<(f64, f64)> {
    if v.is_empty() {
        return None;
    }
    v.sort_by(|a, b| a.total_cmp(b));
    Some((v[(v.len() - 1) / 2], v[v.len() - 1]))
}
