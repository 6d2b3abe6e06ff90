//! `wrenchflow ur-replay`: a recording served as a Universal Robots controller — RTDE on
//! `--port` (30004) and the dashboard server on `--dashboard-port` (29999) — for the tests
//! and for users without an arm. Each RTDE client that starts a stream gets the recording
//! from its first row at the recording's own rate (its `t`), decimated to the frequency it
//! asked for; the connection closes after the last row. What clients say (dashboard
//! commands, changes of the input registers, set-ups) is printed, one line each with the
//! wall-clock time it arrived (`t_ns=`), and changes what the "controller" reports
//! (`stop` → runtime_state STOPPED, `pause` → PAUSED; `input_bit_register_64` set → a
//! protective stop, as the shipped `deploy/ur/wrenchflow.urscript` does on an arm).

use std::path::{Path, PathBuf};
use std::sync::{Arc, Mutex};
use std::time::Duration;

use tokio::io::{AsyncBufReadExt, AsyncReadExt, AsyncWriteExt, BufReader};
use tokio::net::{TcpListener, TcpStream};
use wrenchflow_bus::CancellationToken;
use wrenchflow_core::sync::lock;
use wrenchflow_offline::drive::csv_table::{family_indices, family_names, CsvTable};
use wrenchflow_rtde::session::{ClientEvent, ControllerSession, ControllerVersion};
use wrenchflow_rtde::{Value, VarType};

#[derive(clap::Args, Debug, Clone)]
pub struct UrReplayArgs {
    /// The recording: a CSV with the columns of ../shared/data/README.md, 6 joints.
    pub input: PathBuf,
    /// The RTDE port.
    #[arg(long, default_value_t = wrenchflow_rtde::RTDE_PORT)]
    pub port: u16,
    /// The dashboard server's port.
    #[arg(long, default_value_t = wrenchflow_rtde::DASHBOARD_PORT)]
    pub dashboard_port: u16,
    /// The address to listen on.
    #[arg(long, default_value = "127.0.0.1")]
    pub host: String,
    /// Start again from the first row at the end instead of closing the stream.
    #[arg(long = "loop")]
    pub looping: bool,
    /// The controller stops the arm by itself (safety mode PROTECTIVE_STOP) this many
    /// seconds into a client's stream, as a UR does on a collision it detects.
    #[arg(long, value_name = "SECONDS")]
    pub protective_stop_at: Option<f64>,
}

/// UR's runtime states (RTDE `runtime_state`).
const RUNTIME_STOPPED: u32 = 1;
const RUNTIME_PLAYING: u32 = 2;
const RUNTIME_PAUSED: u32 = 4;
/// The input bit the shipped URScript turns into a protective stop.
const STOP_BIT: &str = wrenchflow_rtde::drive::STOP_BIT;
/// `robot_mode` RUNNING, `safety_mode` NORMAL and PROTECTIVE_STOP.
const ROBOT_MODE_RUNNING: i32 = 7;
const SAFETY_NORMAL: i32 = 1;
const SAFETY_PROTECTIVE_STOP: i32 = 3;

/// The recording, as the controller's variables: each a column block of `rows × width`.
pub struct UrRecording {
    name: String,
    t: Vec<f64>,
    vars: Vec<(&'static str, usize, Vec<f64>)>,
}

/// Where each variable comes from: a joint family (`q` → q_1..q_6) or six named columns.
const FAMILIES: &[(&str, &str)] = &[
    ("actual_q", "q"),
    ("actual_qd", "qd"),
    ("actual_current", "i"),
    ("target_q", "q_target"),
    ("target_qd", "qd_target"),
    ("target_qdd", "qdd_target"),
    ("target_current", "i_target"),
    ("target_moment", "tau_target"),
];
const VECTORS: &[(&str, [&str; 6])] = &[
    ("actual_TCP_force", ["vendor_fx", "vendor_fy", "vendor_fz", "vendor_mx", "vendor_my", "vendor_mz"]),
    ("actual_TCP_pose", ["tcp_x", "tcp_y", "tcp_z", "tcp_rx", "tcp_ry", "tcp_rz"]),
];

impl UrRecording {
    pub fn read(path: &Path) -> anyhow::Result<UrRecording> {
        let table = CsvTable::read(path).map_err(|e| anyhow::anyhow!("{e}"))?;
        Self::from_table(&table)
    }

    fn from_table(table: &CsvTable) -> anyhow::Result<UrRecording> {
        let name = table.name().to_string();
        let q = family_indices(table.columns(), "q");
        if q.last() != Some(&6) || q.len() != 6 {
            anyhow::bail!("{name}: a UR has 6 joints; the file's q family is {q:?}");
        }
        let mut groups: Vec<(&'static str, Vec<String>)> = vec![("t", vec!["t".to_string()])];
        for (var, prefix) in FAMILIES {
            let names = family_names(prefix, 6);
            if names.iter().all(|c| table.has(c)) {
                groups.push((var, names));
            }
        }
        for (var, cols) in VECTORS {
            if cols.iter().all(|c| table.has(c)) {
                groups.push((var, cols.iter().map(|c| c.to_string()).collect()));
            }
        }
        let refs: Vec<&[String]> = groups.iter().map(|(_, g)| g.as_slice()).collect();
        let mut blocks = table.numeric_groups(&refs).map_err(|e| anyhow::anyhow!("{e}"))?.into_iter();
        let t = blocks.next().unwrap_or_default();
        // Playback indexes the first row: a header alone is no recording.
        if t.is_empty() {
            anyhow::bail!("{name}: no data rows");
        }
        for w in t.windows(2) {
            if w[1] <= w[0] {
                anyhow::bail!("{name}: column \"t\": {} does not increase (previous row has {})", w[1], w[0]);
            }
        }
        let vars = groups.iter().skip(1).zip(blocks).map(|((var, g), v)| (*var, g.len(), v)).collect();
        Ok(UrRecording { name, t, vars })
    }

    pub fn rows(&self) -> usize {
        self.t.len()
    }

    /// The recording's mean sample rate, Hz.
    pub fn rate(&self) -> f64 {
        match (self.t.first(), self.t.last()) {
            (Some(a), Some(b)) if self.t.len() > 1 => (self.t.len() - 1) as f64 / (b - a),
            _ => 125.0,
        }
    }

    /// One pass of the recording on its clock, s (a loop's start follows its last row by
    /// one period).
    pub fn span(&self) -> f64 {
        match (self.t.first(), self.t.last()) {
            (Some(a), Some(b)) => b - a + 1.0 / self.rate(),
            _ => 0.0,
        }
    }

    /// The controller this recording looks like: CB3 for ≤ 125 Hz, e-Series above.
    pub fn version(&self) -> ControllerVersion {
        if self.rate() <= 126.0 {
            ControllerVersion { major: 3, minor: 15, bugfix: 0, build: 0 }
        } else {
            ControllerVersion { major: 5, minor: 11, bugfix: 0, build: 0 }
        }
    }

    fn vector(&self, var: &str, row: usize) -> Option<[f64; 6]> {
        let (_, w, v) = self.vars.iter().find(|(n, _, _)| *n == var)?;
        let s = v.get(row * w..row * w + 6)?;
        Some(std::array::from_fn(|k| s[k]))
    }

    /// Variable `name` of `row`, as the controller would send it.
    fn value(&self, row: usize, name: &str, ty: VarType, state: &ControllerState) -> Option<Value> {
        match (name, ty) {
            // The recording's own clock (a UR log's `t` is the controller's timestamp), so a
            // run over RTDE and a replay of the file carry the same source times.
            ("timestamp", VarType::Double) => Some(Value::Double(self.t[row] + state.clock_offset)),
            ("robot_mode", VarType::Int32) => Some(Value::Int32(ROBOT_MODE_RUNNING)),
            ("safety_mode", VarType::Int32) | ("safety_status", VarType::Int32) => Some(Value::Int32(state.safety_mode)),
            ("runtime_state", VarType::Uint32) => Some(Value::Uint32(state.runtime_state)),
            ("speed_scaling", VarType::Double) | ("target_speed_fraction", VarType::Double) => Some(Value::Double(1.0)),
            (_, VarType::Vector6d) => self.vector(name, row).map(Value::Vector6d),
            _ => None,
        }
    }
}

/// What the clients changed: shared by every connection.
#[derive(Debug, Clone)]
struct ControllerState {
    runtime_state: u32,
    safety_mode: i32,
    /// Added to the recorded `t` so a looped stream's timestamps keep increasing.
    clock_offset: f64,
}

fn now_ns() -> u64 {
    wrenchflow_core::time::now_ns()
}

/// Serves `rec` until `shutdown`. Prints the addresses once listening.
pub async fn serve(args: &UrReplayArgs, shutdown: CancellationToken) -> anyhow::Result<()> {
    let rec = Arc::new(UrRecording::read(&args.input)?);
    let state = Arc::new(Mutex::new(ControllerState { runtime_state: RUNTIME_PLAYING, safety_mode: SAFETY_NORMAL, clock_offset: 0.0 }));
    let rtde = TcpListener::bind((args.host.as_str(), args.port))
        .await
        .map_err(|e| anyhow::anyhow!("ur-replay: listening on {}:{}: {e}", args.host, args.port))?;
    let dash = TcpListener::bind((args.host.as_str(), args.dashboard_port))
        .await
        .map_err(|e| anyhow::anyhow!("ur-replay: listening on {}:{}: {e}", args.host, args.dashboard_port))?;
    let v = rec.version();
    crate::outln!(
        "ur-replay: {} ({} rows at {:.1} Hz) as a UR controller {}.{}: RTDE on {}, dashboard on {}",
        rec.name,
        rec.rows(),
        rec.rate(),
        v.major,
        v.minor,
        rtde.local_addr()?,
        dash.local_addr()?
    );
    loop {
        tokio::select! {
            _ = shutdown.cancelled() => break,
            c = rtde.accept() => {
                let (sock, peer) = c?;
                let (rec, state, sd, looping, pstop) = (rec.clone(), state.clone(), shutdown.clone(), args.looping, args.protective_stop_at);
                tokio::spawn(async move {
                    let why = match rtde_client(sock, &rec, &state, looping, pstop, sd).await {
                        Ok(()) => "done".to_string(),
                        Err(e) => e.to_string(),
                    };
                    crate::outln!("ur-replay: rtde {peer}: closed ({why})");
                });
            }
            c = dash.accept() => {
                let (sock, peer) = c?;
                let state = state.clone();
                tokio::spawn(async move {
                    if let Err(e) = dashboard_client(sock, &state).await {
                        crate::outln!("ur-replay: dashboard {peer}: {e}");
                    }
                });
            }
        }
    }
    Ok(())
}

/// One RTDE connection: the handshake through `ControllerSession`, then the rows.
async fn rtde_client(
    mut sock: TcpStream,
    rec: &UrRecording,
    state: &Mutex<ControllerState>,
    looping: bool,
    protective_stop_at: Option<f64>,
    shutdown: CancellationToken,
) -> anyhow::Result<()> {
    sock.set_nodelay(true)?;
    let mut session = ControllerSession::new(rec.version());
    let mut inputs: Vec<(String, Value)> = Vec::new();
    let mut loops = 0u32;
    let mut protective_stop_at = protective_stop_at;
    let mut buf = vec![0u8; 8192];
    // Playback: the row, and when the stream (re)started on the recording's clock.
    let mut row = 0usize;
    let mut started: Option<tokio::time::Instant> = None;
    let mut every = 1usize;
    loop {
        let next_due = started.map(|s| s + Duration::from_secs_f64(rec.t[row] - rec.t[0]));
        tokio::select! {
            _ = shutdown.cancelled() => return Ok(()),
            n = sock.read(&mut buf) => {
                let n = n?;
                if n == 0 {
                    return Ok(());
                }
                let out = session.receive(&buf[..n])?;
                sock.write_all(&out).await?;
                for e in session.take_events() {
                    report(&e, state, &mut inputs);
                }
                match (session.streaming(), started) {
                    (true, None) => {
                        let f = session.output().map_or(rec.rate(), |(_, f)| *f);
                        every = (rec.rate() / f).round().max(1.0) as usize;
                        started = Some(tokio::time::Instant::now());
                        row = 0;
                    }
                    (false, Some(_)) => started = None,
                    _ => {}
                }
            }
            _ = async { tokio::time::sleep_until(next_due.unwrap_or_else(tokio::time::Instant::now)).await }, if next_due.is_some() => {
                let since_start = rec.t[row] - rec.t[0] + loops as f64 * rec.span();
                if protective_stop_at.is_some_and(|at| since_start >= at) {
                    // Once per connection: after an unlock the stream goes on.
                    protective_stop_at = None;
                    lock(state).safety_mode = SAFETY_PROTECTIVE_STOP;
                    crate::outln!("ur-replay: protective stop (--protective-stop-at) t_ns={}", now_ns());
                }
                let mut st = lock(state).clone();
                st.clock_offset = loops as f64 * rec.span();
                if let Some(pkg) = session.data_package(|name, ty| rec.value(row, name, ty, &st))? {
                    sock.write_all(&pkg).await?;
                }
                row += every;
                if row >= rec.rows() {
                    if !looping {
                        return Ok(());
                    }
                    row = 0;
                    loops += 1;
                    started = Some(tokio::time::Instant::now());
                }
            }
        }
    }
}

/// Prints what a client did and applies what changes the controller's state; `inputs`
/// holds the client's last input values (only changes are printed).
fn report(e: &ClientEvent, state: &Mutex<ControllerState>, inputs: &mut Vec<(String, Value)>) {
    match e {
        ClientEvent::Input { values, .. } => {
            let changed: Vec<String> =
                values.iter().filter(|(n, v)| !inputs.iter().any(|(m, w)| m == n && w == v)).map(|(n, v)| format!("{n}={v:?}")).collect();
            for (n, v) in values {
                match inputs.iter_mut().find(|(m, _)| m == n) {
                    Some(slot) => slot.1 = v.clone(),
                    None => inputs.push((n.clone(), v.clone())),
                }
                // What the shipped URScript does with the stop bit: a protective stop.
                if n == STOP_BIT && *v == Value::Bool(true) {
                    lock(state).safety_mode = SAFETY_PROTECTIVE_STOP;
                }
            }
            if !changed.is_empty() {
                crate::outln!("ur-replay: rtde input {} t_ns={}", changed.join(" "), now_ns());
            }
        }
        ClientEvent::Outputs { frequency, names } => crate::outln!("ur-replay: rtde outputs at {frequency} Hz: {}", names.join(",")),
        ClientEvent::Inputs { names } => crate::outln!("ur-replay: rtde inputs: {}", names.join(",")),
        ClientEvent::Start => {
            lock(state).runtime_state = RUNTIME_PLAYING;
            crate::outln!("ur-replay: rtde start");
        }
        ClientEvent::Pause => crate::outln!("ur-replay: rtde pause"),
        ClientEvent::Text(t) => crate::outln!("ur-replay: rtde text {t:?}"),
        ClientEvent::ProtocolVersion(v) => crate::outln!("ur-replay: rtde protocol version {v}"),
    }
}

/// The dashboard server's line protocol: a greeting, then one reply line per command.
async fn dashboard_client(sock: TcpStream, state: &Mutex<ControllerState>) -> anyhow::Result<()> {
    let (r, mut w) = sock.into_split();
    w.write_all(b"Connected: Universal Robots Dashboard Server\n").await?;
    let mut lines = BufReader::new(r).lines();
    while let Some(line) = lines.next_line().await? {
        let cmd = line.trim();
        crate::outln!("ur-replay: dashboard {cmd:?} t_ns={}", now_ns());
        let reply = dashboard_reply(cmd, &mut lock(state));
        w.write_all(format!("{reply}\n").as_bytes()).await?;
        if cmd == "quit" {
            break;
        }
    }
    Ok(())
}

fn dashboard_reply(cmd: &str, st: &mut ControllerState) -> String {
    let runtime = match st.runtime_state {
        RUNTIME_PLAYING => "PLAYING",
        RUNTIME_PAUSED => "PAUSED",
        _ => "STOPPED",
    };
    match cmd {
        "stop" => {
            st.runtime_state = RUNTIME_STOPPED;
            "Stopped".into()
        }
        "pause" => {
            st.runtime_state = RUNTIME_PAUSED;
            "Pausing program".into()
        }
        "play" => {
            st.runtime_state = RUNTIME_PLAYING;
            "Starting program".into()
        }
        "unlock protective stop" => {
            st.safety_mode = SAFETY_NORMAL;
            "Protective stop releasing".into()
        }
        "robotmode" => "Robotmode: RUNNING".into(),
        "safetymode" => format!("Safetymode: {}", if st.safety_mode == SAFETY_PROTECTIVE_STOP { "PROTECTIVE_STOP" } else { "NORMAL" }),
        "safetystatus" => format!("Safetystatus: {}", if st.safety_mode == SAFETY_PROTECTIVE_STOP { "PROTECTIVE_STOP" } else { "NORMAL" }),
        "programState" => format!("{runtime} wrenchflow.urp"),
        "running" => format!("Program running: {}", st.runtime_state == RUNTIME_PLAYING),
        "is in remote control" => "true".into(),
        "PolyscopeVersion" => "URSoftware 5.11.0 (wrenchflow ur-replay)".into(),
        "quit" => "Disconnected".into(),
        other => format!("could not understand: '{other}'"),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn recording() -> UrRecording {
        let mut csv = String::from("t");
        for p in ["q", "qd", "i"] {
            for k in 1..=6 {
                csv.push_str(&format!(",{p}_{k}"));
            }
        }
        csv.push_str(",vendor_fx,vendor_fy,vendor_fz,vendor_mx,vendor_my,vendor_mz\n");
        for r in 0..4 {
            let t = 10.0 + r as f64 * 0.008;
            csv.push_str(&format!("{t}"));
            for k in 0..18 {
                csv.push_str(&format!(",{}", r * 100 + k));
            }
            csv.push_str(",1,2,3,4,5,6\n");
        }
        UrRecording::from_table(&CsvTable::parse("rec.csv", csv.as_bytes()).unwrap()).unwrap()
    }

    #[test]
    fn the_recording_maps_onto_the_controllers_variables() {
        let rec = recording();
        let st = ControllerState { runtime_state: RUNTIME_PLAYING, safety_mode: SAFETY_NORMAL, clock_offset: 0.0 };
        assert_eq!(rec.rows(), 4);
        assert!((rec.rate() - 125.0).abs() < 1e-9);
        assert_eq!(rec.version().major, 3, "125 Hz: a CB3");
        assert_eq!(rec.value(1, "timestamp", VarType::Double, &st), Some(Value::Double(10.008)));
        assert_eq!(rec.value(2, "actual_q", VarType::Vector6d, &st), Some(Value::Vector6d([200.0, 201.0, 202.0, 203.0, 204.0, 205.0])));
        assert_eq!(
            rec.value(2, "actual_current", VarType::Vector6d, &st),
            Some(Value::Vector6d([212.0, 213.0, 214.0, 215.0, 216.0, 217.0]))
        );
        assert_eq!(rec.value(0, "actual_TCP_force", VarType::Vector6d, &st), Some(Value::Vector6d([1.0, 2.0, 3.0, 4.0, 5.0, 6.0])));
        assert_eq!(rec.value(0, "target_q", VarType::Vector6d, &st), None, "not recorded: the session sends zeros");
        assert_eq!(rec.value(0, "runtime_state", VarType::Uint32, &st), Some(Value::Uint32(RUNTIME_PLAYING)));
    }

    #[test]
    fn a_recording_that_is_not_a_ur_is_refused() {
        let t = CsvTable::parse("seven.csv", b"t,q_1,q_2,q_3,q_4,q_5,q_6,q_7\n0,0,0,0,0,0,0,0\n").unwrap();
        let e = UrRecording::from_table(&t).err().unwrap().to_string();
        assert!(e.contains("a UR has 6 joints"), "{e}");
        let t = CsvTable::parse("empty.csv", b"t,q_1,q_2,q_3,q_4,q_5,q_6\n").unwrap();
        let e = UrRecording::from_table(&t).err().unwrap().to_string();
        assert_eq!(e, "empty.csv: no data rows");
    }

    #[test]
    fn dashboard_commands_change_what_the_controller_reports() {
        let mut st = ControllerState { runtime_state: RUNTIME_PLAYING, safety_mode: SAFETY_PROTECTIVE_STOP, clock_offset: 0.0 };
        assert_eq!(dashboard_reply("stop", &mut st), "Stopped");
        assert_eq!(st.runtime_state, RUNTIME_STOPPED);
        assert_eq!(dashboard_reply("programState", &mut st), "STOPPED wrenchflow.urp");
        assert_eq!(dashboard_reply("safetystatus", &mut st), "Safetystatus: PROTECTIVE_STOP");
        assert_eq!(dashboard_reply("unlock protective stop", &mut st), "Protective stop releasing");
        assert_eq!(dashboard_reply("safetymode", &mut st), "Safetymode: NORMAL");
        assert_eq!(dashboard_reply("pause", &mut st), "Pausing program");
        assert_eq!(dashboard_reply("fly", &mut st), "could not understand: 'fly'");
    }
}
