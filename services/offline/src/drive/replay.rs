//! Replay of recorded joint states: the CSV recordings of `shared/data/` (named columns,
//! see its README.md) and the project's own MCAP recordings.
//!
//! The whole file is read and validated when it is opened, so a broken file fails before
//! the drive bridge publishes anything; `next_sample` then only copies numbers.

use std::collections::HashMap;
use std::path::Path;

use prost::Message as _;

use super::csv_table::{family_indices, family_names, CsvTable};
use super::{DriveError, DriveSample, DriveSource};
use crate::msg::{self, MessageName, TorqueSource};
use crate::recording;

/// How to read a recording.
#[derive(Debug, Clone, Default)]
pub struct ReplayOptions {
    /// Current → torque gain per joint (N·m/A), needed when a CSV has motor currents
    /// (`i_*`) and no joint torques (`tau_*`).
    pub drive_gains: Option<Vec<f64>>,
    /// The robot model's joint count; a file with another count is refused.
    pub expected_joints: Option<usize>,
    /// MCAP only: the robot whose `wf/{robot}/joint_state` to replay. `None` takes the
    /// only one in the file.
    pub robot: Option<String>,
    /// CSV only: the drive's torque lags its positions by this much, s; q, q̇ and the
    /// commanded q, q̇ are delayed to match (`align::delay`). MCAP recordings hold the drive
    /// bridge's output, already aligned, and ignore it.
    pub torque_lag_s: f64,
}

impl ReplayOptions {
    /// What the robot's configuration says about its drives: gains, joint count, torque lag.
    pub fn for_robot(robot: &crate::model::Robot, wire_name: &str) -> Self {
        ReplayOptions {
            drive_gains: Some(robot.config.joints.iter().map(|j| j.drive_gain).collect()),
            expected_joints: Some(robot.model.nv),
            robot: Some(wire_name.to_string()),
            torque_lag_s: robot.config.torque_lag_s,
        }
    }
}

/// Ground truth of every sample, row-major.
#[derive(Debug, Clone, Default)]
struct TruthTrack {
    /// Per sample: whether a truth exists (MCAP samples may lack their Truth message).
    present: Vec<bool>,
    has_wrench: Vec<bool>,
    wrench: Vec<f64>,
    has_tau_ext: Vec<bool>,
    tau_ext: Vec<f64>,
    contact: Vec<bool>,
}

/// A recording held in memory, replayed sample by sample.
#[derive(Debug, Clone)]
pub struct ReplaySource {
    name: String,
    n: usize,
    t: Vec<f64>,
    q: Vec<f64>,
    qd: Vec<f64>,
    tau: Vec<f64>,
    /// Empty when the recording has no such signal.
    current: Vec<f64>,
    q_cmd: Vec<f64>,
    qd_cmd: Vec<f64>,
    torque_source: Vec<TorqueSource>,
    truth: Option<TruthTrack>,
    /// The controller's own wrench estimate, 6 per row (`vendor_*`), else empty.
    vendor: Vec<f64>,
    period: f64,
    cursor: usize,
    holding: bool,
}

impl ReplaySource {
    /// Opens a CSV or MCAP recording: MCAP when the file starts with the MCAP magic (or,
    /// if it cannot be read, when its name ends in `.mcap`), CSV otherwise.
    pub fn open(path: impl AsRef<Path>, opts: ReplayOptions) -> Result<Self, DriveError> {
        let path = path.as_ref();
        let by_name = path.extension().is_some_and(|e| e.eq_ignore_ascii_case("mcap"));
        if recording::is_mcap(path) || (by_name && !path.exists()) {
            Self::open_mcap(path, opts)
        } else {
            Self::open_csv(path, opts)
        }
    }

    /// Opens a CSV recording with named columns (`shared/data/README.md`).
    pub fn open_csv(path: impl AsRef<Path>, opts: ReplayOptions) -> Result<Self, DriveError> {
        let table = CsvTable::read(path.as_ref())?;
        Self::from_table(&table, &opts)
    }

    /// Parses CSV text already in memory; `name` stands for the file in error messages.
    pub fn from_csv_bytes(name: &str, bytes: &[u8], opts: ReplayOptions) -> Result<Self, DriveError> {
        let table = CsvTable::parse(name, bytes)?;
        Self::from_table(&table, &opts)
    }

    fn from_table(table: &CsvTable, opts: &ReplayOptions) -> Result<Self, DriveError> {
        let name = table.name();
        let input = |msg: String| DriveError::Input(format!("{name}: {msg}"));
        if !table.has("t") {
            return Err(input("missing column \"t\"".to_string()));
        }
        let cols = table.columns();

        // The joint count comes from the q family, which must be q_1..q_n.
        let q_idx = family_indices(cols, "q");
        let n = match q_idx.last() {
            None => return Err(input("missing column \"q_1\" (no joint positions)".to_string())),
            Some(&max) => max as usize,
        };
        check_family(name, "q", &q_idx, n)?;
        if let Some(expected) = opts.expected_joints {
            if expected != n {
                return Err(input(format!("the file has {n} joints (q_1..q_{n}) but the robot model has {expected}")));
            }
        }
        // Every other family, when present, must be complete and of the same length.
        let family = |prefix: &str| -> Result<bool, DriveError> {
            let idx = family_indices(cols, prefix);
            if idx.is_empty() {
                return Ok(false);
            }
            check_family(name, prefix, &idx, n)?;
            Ok(true)
        };
        let has_qd = family("qd")?;
        let has_tau = family("tau")?;
        let has_i = family("i")?;
        let has_q_target = family("q_target")?;
        let has_qd_target = family("qd_target")?;
        let has_tau_ext = family("tau_ext")?;
        const FEXT: [&str; 6] = ["fext_fx", "fext_fy", "fext_fz", "fext_mx", "fext_my", "fext_mz"];
        let fext_present = FEXT.iter().filter(|c| table.has(c)).count();
        let has_fext = match fext_present {
            0 => false,
            6 => true,
            _ => {
                let missing = FEXT.iter().find(|c| !table.has(c)).expect("some are missing");
                return Err(input(format!("missing column \"{missing}\" (the true wrench needs all six fext_fx..fext_mz)")));
            }
        };
        let has_contact = table.has("contact");
        const VENDOR: [&str; 6] = ["vendor_fx", "vendor_fy", "vendor_fz", "vendor_mx", "vendor_my", "vendor_mz"];
        let has_vendor = match VENDOR.iter().filter(|c| table.has(c)).count() {
            0 => false,
            6 => true,
            _ => {
                let missing = VENDOR.iter().find(|c| !table.has(c)).expect("some are missing");
                return Err(input(format!("missing column \"{missing}\" (the controller's wrench needs all six vendor_fx..vendor_mz)")));
            }
        };

        let gains = if !has_tau && has_i {
            match &opts.drive_gains {
                None => {
                    return Err(input(format!(
                        "the file has motor currents (i_1..i_{n}) and no joint torques (tau_*): drive gains are needed"
                    )))
                }
                Some(g) if g.len() != n => return Err(input(format!("{} drive gains given for {n} joints (i_1..i_{n})", g.len()))),
                Some(g) => {
                    if let Some(j) = g.iter().position(|v| !v.is_finite()) {
                        return Err(input(format!("drive gain of joint {} is not finite ({})", j + 1, g[j])));
                    }
                    Some(g.clone())
                }
            }
        } else {
            None
        };

        // Parse every needed column in one pass (first bad cell in file order).
        let none: Vec<String> = Vec::new();
        let t_col = vec!["t".to_string()];
        let pick = |present: bool, prefix: &str| if present { family_names(prefix, n) } else { Vec::new() };
        let groups_owned = [
            t_col,
            family_names("q", n),
            pick(has_qd, "qd"),
            pick(has_tau, "tau"),
            pick(has_i, "i"),
            pick(has_q_target, "q_target"),
            pick(has_qd_target, "qd_target"),
            if has_fext { FEXT.iter().map(|s| s.to_string()).collect() } else { none.clone() },
            pick(has_tau_ext, "tau_ext"),
            if has_contact { vec!["contact".to_string()] } else { none.clone() },
            if has_vendor { VENDOR.iter().map(|s| s.to_string()).collect() } else { none },
        ];
        let groups: Vec<&[String]> = groups_owned.iter().map(|g| g.as_slice()).collect();
        let mut data = table.numeric_groups(&groups)?.into_iter();
        let mut next = || data.next().unwrap_or_default();
        let (t, q, qd, tau, current, q_cmd, qd_cmd, wrench, tau_ext, contact, vendor) =
            (next(), next(), next(), next(), next(), next(), next(), next(), next(), next(), next());

        let rows = table.rows();
        if rows < 2 {
            return Err(input(format!("{rows} data rows: a replay needs at least 2 samples (the period comes from t)")));
        }
        for r in 1..rows {
            if t[r] <= t[r - 1] {
                return Err(table.error_at(r, "t", &format!("{} does not increase (previous row has {})", t[r], t[r - 1])));
            }
        }

        // qd: as recorded, else a backward difference of q over t (first row 0).
        let qd = if has_qd { qd } else { backward_difference(&t, &q, n) };
        super::align::check_lag(opts.torque_lag_s).map_err(input)?;
        let lag = opts.torque_lag_s;
        let (q, qd, q_cmd, qd_cmd) = if lag > 0.0 {
            let d = |x: &[f64]| super::align::delay(&t, x, n, lag);
            (d(&q), d(&qd), d(&q_cmd), d(&qd_cmd))
        } else {
            (q, qd, q_cmd, qd_cmd)
        };
        let (tau, torque_source) = if has_tau {
            (tau, TorqueSource::JointTorque)
        } else if let Some(g) = &gains {
            let tau = current.iter().enumerate().map(|(k, i)| i * g[k % n]).collect();
            (tau, TorqueSource::MotorCurrent)
        } else {
            (vec![0.0; rows * n], TorqueSource::None)
        };

        let truth = (has_fext || has_tau_ext || has_contact).then(|| TruthTrack {
            present: vec![true; rows],
            has_wrench: vec![has_fext; rows],
            wrench,
            has_tau_ext: vec![has_tau_ext; rows],
            tau_ext,
            contact: if has_contact { contact.iter().map(|&c| c != 0.0).collect() } else { vec![false; rows] },
        });

        Ok(ReplaySource {
            name: name.to_string(),
            n,
            period: median_dt(&t),
            t,
            q,
            qd,
            tau,
            current,
            q_cmd,
            qd_cmd,
            torque_source: vec![torque_source; rows],
            truth,
            vendor,
            cursor: 0,
            holding: false,
        })
    }

    /// Opens one of the project's MCAP recordings: the JointState messages of
    /// `wf/{robot}/joint_state`, each with the Truth of `wf/{robot}/truth` that has the same
    /// `header.seq`. A recording cut short (killed recorder) replays up to its last complete
    /// chunk. The sample time is `header.source_time`.
    pub fn open_mcap(path: impl AsRef<Path>, opts: ReplayOptions) -> Result<Self, DriveError> {
        let path = path.as_ref();
        let name = path.display().to_string();
        let (messages, _report) = recording::read_messages(path).map_err(|e| match e {
            recording::RecordingError::Io { path, source } => DriveError::Io { path, source },
            other => DriveError::Input(other.to_string()),
        })?;
        Self::from_recorded(&name, &messages, &opts)
    }

    /// Builds a replay from messages read out of a recording; `name` stands for the file.
    pub fn from_recorded(name: &str, messages: &[recording::RecordedMessage], opts: &ReplayOptions) -> Result<Self, DriveError> {
        let input = |msg: String| DriveError::Input(format!("{name}: {msg}"));
        let robot = match &opts.robot {
            Some(r) => r.clone(),
            None => {
                let mut robots: Vec<&str> =
                    messages.iter().filter_map(|m| m.topic.strip_prefix("wf/")?.strip_suffix("/joint_state")).collect();
                robots.sort_unstable();
                robots.dedup();
                match robots.as_slice() {
                    [one] => one.to_string(),
                    [] => return Err(input("no wf/{robot}/joint_state messages".to_string())),
                    many => return Err(input(format!("joint states of several robots ({}): choose one", many.join(", ")))),
                }
            }
        };
        let keys = crate::keys::Keys::new(&robot);
        let (js_topic, truth_topic) = (keys.joint_state(), keys.truth());

        // Truths first, by sequence number.
        let mut truths: HashMap<u64, msg::Truth> = HashMap::new();
        for m in messages.iter().filter(|m| m.topic == truth_topic) {
            let at = format!("{truth_topic} message {}", m.sequence);
            if m.schema_name != msg::Truth::NAME {
                return Err(input(format!("{at}: schema {:?}, expected {}", m.schema_name, msg::Truth::NAME)));
            }
            let truth = msg::Truth::decode(m.payload.as_slice()).map_err(|e| input(format!("{at}: not a Truth: {e}")))?;
            let seq = truth.header.as_ref().map_or(0, |h| h.seq);
            truths.insert(seq, truth);
        }

        let mut src = ReplaySource {
            name: name.to_string(),
            n: 0,
            t: Vec::new(),
            q: Vec::new(),
            qd: Vec::new(),
            tau: Vec::new(),
            current: Vec::new(),
            q_cmd: Vec::new(),
            qd_cmd: Vec::new(),
            torque_source: Vec::new(),
            truth: None,
            vendor: Vec::new(),
            period: 0.0,
            cursor: 0,
            holding: false,
        };
        let mut track = TruthTrack::default();
        let mut any_truth = false;
        // Whether the optional signals are present, fixed by the first sample.
        let mut shape: Option<(bool, bool, bool)> = None;
        for m in messages.iter().filter(|m| m.topic == js_topic) {
            let mut at = format!("{js_topic} message {}", m.sequence);
            if m.schema_name != msg::JointState::NAME {
                return Err(input(format!("{at}: schema {:?}, expected {}", m.schema_name, msg::JointState::NAME)));
            }
            let js = msg::JointState::decode(m.payload.as_slice()).map_err(|e| input(format!("{at}: not a JointState: {e}")))?;
            let header = js.header.clone().unwrap_or_default();
            at = format!("{at} (seq {})", header.seq);
            let t = header.source_time;
            if !t.is_finite() {
                return Err(input(format!("{at}: header.source_time is not finite ({t})")));
            }
            if let Some(&prev) = src.t.last() {
                if t <= prev {
                    return Err(input(format!("{at}: source_time {t} does not increase (previous {prev})")));
                }
            }
            if src.t.is_empty() {
                src.n = js.q.len();
                if src.n == 0 {
                    return Err(input(format!("{at}: no joint positions")));
                }
                if let Some(expected) = opts.expected_joints {
                    if expected != src.n {
                        return Err(input(format!("the recording has {} joints but the robot model has {expected}", src.n)));
                    }
                }
            }
            let n = src.n;
            let field = |f: &str, v: &[f64], may_be_empty: bool| -> Result<bool, DriveError> {
                if v.is_empty() && may_be_empty {
                    return Ok(false);
                }
                msg::check_len(f, v, n).map_err(|e| input(format!("{at}: {e}")))?;
                msg::check_finite(f, v).map_err(|e| input(format!("{at}: {e}")))?;
                Ok(true)
            };
            field("q", &js.q, false)?;
            field("qd", &js.qd, false)?;
            let has_tau = field("tau", &js.tau, true)?;
            let this_shape = (field("current", &js.current, true)?, field("q_cmd", &js.q_cmd, true)?, field("qd_cmd", &js.qd_cmd, true)?);
            match shape {
                None => shape = Some(this_shape),
                Some(s) if s != this_shape => {
                    return Err(input(format!("{at}: current/q_cmd/qd_cmd present {this_shape:?}, earlier samples {s:?}")))
                }
                Some(_) => {}
            }
            src.t.push(t);
            src.q.extend_from_slice(&js.q);
            src.qd.extend_from_slice(&js.qd);
            if has_tau {
                src.tau.extend_from_slice(&js.tau);
            } else {
                src.tau.resize(src.tau.len() + n, 0.0);
            }
            src.current.extend_from_slice(&js.current);
            src.q_cmd.extend_from_slice(&js.q_cmd);
            src.qd_cmd.extend_from_slice(&js.qd_cmd);
            src.torque_source.push(js.torque_source());
            // The controller's wrench is shown, never used: kept only if every sample has it.
            if js.vendor_wrench.len() == 6 && js.vendor_wrench.iter().all(|v| v.is_finite()) {
                src.vendor.extend_from_slice(&js.vendor_wrench);
            }

            match truths.get(&header.seq) {
                Some(tr) => {
                    any_truth = true;
                    let tat = format!("{truth_topic} seq {}", header.seq);
                    track.present.push(true);
                    track.has_wrench.push(tr.has_wrench);
                    if tr.has_wrench {
                        msg::check_len("wrench", &tr.wrench, 6).map_err(|e| input(format!("{tat}: {e}")))?;
                        msg::check_finite("wrench", &tr.wrench).map_err(|e| input(format!("{tat}: {e}")))?;
                        track.wrench.extend_from_slice(&tr.wrench);
                    } else {
                        track.wrench.extend([0.0; 6]);
                    }
                    track.has_tau_ext.push(tr.has_tau_ext);
                    if tr.has_tau_ext {
                        msg::check_len("tau_ext", &tr.tau_ext, n).map_err(|e| input(format!("{tat}: {e}")))?;
                        msg::check_finite("tau_ext", &tr.tau_ext).map_err(|e| input(format!("{tat}: {e}")))?;
                        track.tau_ext.extend_from_slice(&tr.tau_ext);
                    } else {
                        track.tau_ext.resize(track.tau_ext.len() + n, 0.0);
                    }
                    track.contact.push(tr.contact);
                }
                None => {
                    track.present.push(false);
                    track.has_wrench.push(false);
                    track.wrench.extend([0.0; 6]);
                    track.has_tau_ext.push(false);
                    track.tau_ext.resize(track.tau_ext.len() + src.n, 0.0);
                    track.contact.push(false);
                }
            }
        }
        if src.t.len() < 2 {
            return Err(input(format!(
                "{} samples on {js_topic}: a replay needs at least 2 (the period comes from source_time)",
                src.t.len()
            )));
        }
        src.period = median_dt(&src.t);
        if src.vendor.len() != src.t.len() * 6 {
            src.vendor.clear();
        }
        src.truth = any_truth.then_some(track);
        Ok(src)
    }

    /// Number of samples.
    pub fn len(&self) -> usize {
        self.t.len()
    }
    pub fn is_empty(&self) -> bool {
        self.t.is_empty()
    }
    /// The recorded time of every sample, s: the bridge paces the replay by these.
    pub fn times(&self) -> &[f64] {
        &self.t
    }
    /// Index of the sample the next `next_sample` returns.
    pub fn position(&self) -> usize {
        self.cursor
    }
    /// The file, as named in messages.
    pub fn name(&self) -> &str {
        &self.name
    }
    /// The torque signal of the first sample (the whole file for a CSV).
    pub fn torque_source(&self) -> TorqueSource {
        self.torque_source.first().copied().unwrap_or(TorqueSource::None)
    }
    /// Whether a protective stop is being held (a replay cannot stop; it only records it).
    pub fn holding(&self) -> bool {
        self.holding
    }

    /// Copies sample `k` into `out`, reusing its buffers.
    fn fill(&self, k: usize, out: &mut DriveSample) {
        let n = self.n;
        let row = |v: &[f64]| -> std::ops::Range<usize> {
            if v.is_empty() {
                0..0
            } else {
                k * n..(k + 1) * n
            }
        };
        let copy = |dst: &mut Vec<f64>, src: &[f64]| {
            dst.clear();
            dst.extend_from_slice(&src[row(src)]);
        };
        out.t = self.t[k];
        copy(&mut out.q, &self.q);
        copy(&mut out.qd, &self.qd);
        copy(&mut out.tau, &self.tau);
        copy(&mut out.current, &self.current);
        copy(&mut out.q_cmd, &self.q_cmd);
        copy(&mut out.qd_cmd, &self.qd_cmd);
        out.torque_source = self.torque_source[k];
        out.vendor_wrench = (!self.vendor.is_empty()).then(|| std::array::from_fn(|j| self.vendor[k * 6 + j]));
        out.truth = match &self.truth {
            Some(tr) if tr.present[k] => {
                let mut ts = out.truth.take().unwrap_or_default();
                ts.wrench = tr.has_wrench[k].then(|| {
                    let mut w = [0.0; 6];
                    w.copy_from_slice(&tr.wrench[k * 6..(k + 1) * 6]);
                    w
                });
                if tr.has_tau_ext[k] {
                    let v = ts.tau_ext.get_or_insert_with(Vec::new);
                    v.clear();
                    v.extend_from_slice(&tr.tau_ext[k * n..(k + 1) * n]);
                } else {
                    ts.tau_ext = None;
                }
                ts.contact = tr.contact[k];
                Some(ts)
            }
            _ => None,
        };
    }
}

impl DriveSource for ReplaySource {
    fn kind(&self) -> &'static str {
        "replay"
    }
    fn n_joints(&self) -> usize {
        self.n
    }
    fn period(&self) -> f64 {
        self.period
    }
    fn has_truth(&self) -> bool {
        self.truth.is_some()
    }
    fn command(&mut self, _q: &[f64], _qd: &[f64]) -> Result<(), DriveError> {
        // A recording cannot be moved; commands are accepted and have no effect.
        Ok(())
    }
    fn set_hold(&mut self, hold: bool) {
        self.holding = hold;
    }
    fn next_sample(&mut self, out: &mut DriveSample) -> Result<bool, DriveError> {
        if self.cursor >= self.t.len() {
            return Ok(false);
        }
        self.fill(self.cursor, out);
        self.cursor += 1;
        Ok(true)
    }
    fn rewind(&mut self) -> Result<(), DriveError> {
        self.cursor = 0;
        Ok(())
    }
}

/// A family `prefix_1..prefix_n` must have exactly those members.
fn check_family(name: &str, prefix: &str, idx: &[u64], n: usize) -> Result<(), DriveError> {
    if idx.first() == Some(&0) {
        return Err(DriveError::Input(format!("{name}: column \"{prefix}_0\": column families are 1-based ({prefix}_1..{prefix}_{n})")));
    }
    for j in 1..=n as u64 {
        if idx.binary_search(&j).is_err() {
            return Err(DriveError::Input(format!("{name}: missing column \"{prefix}_{j}\"")));
        }
    }
    if let Some(&extra) = idx.iter().find(|&&j| j > n as u64) {
        return Err(DriveError::Input(format!("{name}: column \"{prefix}_{extra}\" but the file has {n} joints (q_1..q_{n})")));
    }
    Ok(())
}

/// Backward finite difference of row-major `q` (rows × n) over strictly increasing `t`;
/// the first row is 0.
fn backward_difference(t: &[f64], q: &[f64], n: usize) -> Vec<f64> {
    let mut qd = vec![0.0; q.len()];
    for r in 1..t.len() {
        let dt = t[r] - t[r - 1];
        for j in 0..n {
            qd[r * n + j] = (q[r * n + j] - q[(r - 1) * n + j]) / dt;
        }
    }
    qd
}

/// Median sample interval (robust to a few dropped or doubled samples).
fn median_dt(t: &[f64]) -> f64 {
    let mut dt: Vec<f64> = t.windows(2).map(|w| w[1] - w[0]).collect();
    if dt.is_empty() {
        return 0.0;
    }
    dt.sort_by(|a, b| a.total_cmp(b));
    let m = dt.len() / 2;
    if dt.len() % 2 == 1 {
        dt[m]
    } else {
        0.5 * (dt[m - 1] + dt[m])
    }
}
