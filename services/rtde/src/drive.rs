//! A Universal Robots arm as a drive source: its RTDE stream mapped onto the samples a
//! replay of its log gives (`drive-bridge --rtde` ≡ `drive-bridge --replay` of the same
//! rows), its stop path (an RTDE input bit the shipped URScript turns into a protective
//! stop, and the dashboard server's `stop`), and `servoj` targets in input registers.
//!
//! The reading side belongs to the bridge's loop; the stop side ([`UrStopper`]) is shared
//! with the task that receives the safety monitor's orders, so a stop does not wait for
//! the next package.

use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use wrenchflow_core::drive::align::DelayLine;
use wrenchflow_core::drive::{DriveError, DriveSample, DriveSource, DriveStopper};
use wrenchflow_core::msg::TorqueSource;

use crate::client::{ClientError, InputWriter, RtdeClient};
use crate::dashboard::Dashboard;
use crate::recipe::Value;
use crate::session::ControllerVersion;
use wrenchflow_core::sync::lock;

/// What the bridge asks the controller to stream (the recipe; UR's names).
pub const OUTPUTS: [&str; 13] = [
    "timestamp",
    "actual_q",
    "actual_qd",
    "actual_current",
    "target_q",
    "target_qd",
    "target_current",
    "target_moment",
    "actual_TCP_force",
    "joint_temperatures",
    "robot_mode",
    "safety_mode",
    "runtime_state",
];
/// The input recipe `deploy/ur/wrenchflow.urscript` reads: the stop bit, the command
/// counter (0: no motion) and the `servoj` target.
pub const STOP_BIT: &str = "input_bit_register_64";
pub const COMMAND_COUNTER: &str = "input_int_register_24";
pub const TARGET_Q: [&str; 6] = [
    "input_double_register_24",
    "input_double_register_25",
    "input_double_register_26",
    "input_double_register_27",
    "input_double_register_28",
    "input_double_register_29",
];

/// UR's `robot_mode` RUNNING, `safety_mode` NORMAL / REDUCED, `runtime_state` PLAYING.
const ROBOT_MODE_RUNNING: i32 = 7;
const SAFETY_NORMAL: i32 = 1;
const SAFETY_REDUCED: i32 = 2;
const RUNTIME_PLAYING: u32 = 2;

#[derive(Debug, Clone)]
pub struct UrDriveConfig {
    /// `host:port` of RTDE.
    pub rtde: String,
    /// `host:port` of the dashboard server.
    pub dashboard: String,
    /// Stream frequency, Hz (None: the controller's maximum).
    pub frequency: Option<f64>,
    /// A package later than this is a fault (hold, report).
    pub deadline: Duration,
    /// Current → torque, N·m/A per joint (the robot file's `drive_gain`).
    pub drive_gains: Vec<f64>,
    /// The robot's `torque_lag_s` (`wrenchflow_core::drive::align`).
    pub torque_lag_s: f64,
    /// Position commands reach the controller only when the operator allowed them.
    pub allow_motion: bool,
}

/// The controller's state as the stop side writes it: the whole input recipe is one
/// package, so the stop bit and the latest target always travel together.
struct Inputs {
    writer: Option<InputWriter>,
    stop: bool,
    counter: i32,
    target: [f64; 6],
}

impl Inputs {
    fn send(&mut self) -> Result<(), ClientError> {
        let Some(w) = self.writer.as_mut() else { return Ok(()) };
        let mut v = Vec::with_capacity(8);
        v.push(Value::Bool(self.stop));
        v.push(Value::Int32(self.counter));
        v.extend(self.target.iter().map(|&q| Value::Double(q)));
        w.send(&v)
    }
}

/// The stop path of one arm: shared by the reading loop (which (re)connects) and the
/// bridge's stop-order task.
pub struct UrStopper {
    dashboard_addr: String,
    timeout: Duration,
    inputs: Mutex<Inputs>,
    dashboard: Mutex<Option<Dashboard>>,
}

impl UrStopper {
    fn dashboard<R>(&self, f: impl FnOnce(&mut Dashboard) -> Result<R, ClientError>) -> Result<R, ClientError> {
        let mut d = lock(&self.dashboard);
        if d.is_none() {
            *d = Some(Dashboard::connect(&self.dashboard_addr, self.timeout)?);
        }
        let r = f(d.as_mut().expect("connected above"));
        if r.is_err() {
            // The next call connects again.
            *d = None;
        }
        r
    }
}

impl DriveStopper for UrStopper {
    fn stop(&self, why: &str) -> Result<String, DriveError> {
        // The input bit first (one package on an open socket), then the dashboard: either
        // alone stops the arm, the bit within the script's next cycle.
        let bit = {
            let mut i = lock(&self.inputs);
            i.stop = true;
            i.counter = 0;
            if i.writer.is_none() {
                Err("no RTDE connection".to_string())
            } else {
                i.send().map_err(|e| e.to_string())
            }
        };
        // Its reply is read before the next command (`Dashboard::command`): the stop does
        // not wait a round trip.
        let dash = self.dashboard(|d| d.send("stop")).map_err(|e| e.to_string());
        let said = |r: &Result<(), String>, what: &str| match r {
            Ok(()) => what.to_string(),
            Err(e) => format!("{what} not sent ({e})"),
        };
        let sent = format!("{}, {} ({why})", said(&bit, &format!("{STOP_BIT}=true")), said(&dash, "dashboard stop"));
        if bit.is_err() && dash.is_err() {
            return Err(DriveError::Command(sent));
        }
        Ok(sent)
    }

    fn release(&self) -> Result<(), DriveError> {
        let mut i = lock(&self.inputs);
        i.stop = false;
        i.send().map_err(|e| DriveError::Command(e.to_string()))
    }
}

/// Where each variable of [`OUTPUTS`] sits in a data package.
struct Index {
    timestamp: usize,
    q: usize,
    qd: usize,
    current: usize,
    target_q: usize,
    target_qd: usize,
    tcp_force: usize,
    robot_mode: usize,
    safety_mode: usize,
    runtime_state: usize,
}

impl Index {
    fn of(client: &RtdeClient) -> Result<Index, String> {
        let r = client.output_recipe();
        let at = |name: &str| r.index(name).ok_or_else(|| format!("the output recipe lacks {name}"));
        Ok(Index {
            timestamp: at("timestamp")?,
            q: at("actual_q")?,
            qd: at("actual_qd")?,
            current: at("actual_current")?,
            target_q: at("target_q")?,
            target_qd: at("target_qd")?,
            tcp_force: at("actual_TCP_force")?,
            robot_mode: at("robot_mode")?,
            safety_mode: at("safety_mode")?,
            runtime_state: at("runtime_state")?,
        })
    }
}

/// How old a data package is when the bridge reads it: the controller's clock against the
/// bridge's, relative to the freshest package seen. A stalled reader (a slow host, a
/// descheduled bridge) finds packages queued in its socket that arrive at once, so no
/// read timeout catches them; their age does. The reference creeps up by `DRIFT` s/s so
/// the two clocks' drift (ppm) never adds up to a false fault over hours.
#[derive(Debug, Default)]
pub struct PackageAge {
    /// min over packages of (host time − controller time), s, with the creep applied.
    offset: Option<f64>,
    last_host: f64,
    last_t: Option<f64>,
}

impl PackageAge {
    /// 200 ppm: ten times a crystal's worst drift.
    const DRIFT: f64 = 2e-4;

    /// The package's age, s, read at `host` (s, monotonic) with controller time `t`; an
    /// error when the controller's time does not advance.
    pub fn age(&mut self, host: f64, t: f64) -> Result<f64, String> {
        if let Some(last) = self.last_t {
            if t <= last {
                return Err(format!("the controller's timestamp did not advance ({last:.4} s, then {t:.4} s)"));
            }
        }
        self.last_t = Some(t);
        let lag = host - t;
        let off = match self.offset {
            Some(o) => (o + Self::DRIFT * (host - self.last_host).max(0.0)).min(lag),
            None => lag,
        };
        self.offset = Some(off);
        self.last_host = host;
        Ok(lag - off)
    }

    /// A new stream (a new connection): the controller's clock may have restarted.
    pub fn reset(&mut self) {
        *self = PackageAge::default();
    }
}

/// The arm over RTDE.
pub struct UrDrive {
    cfg: UrDriveConfig,
    conn: Option<(RtdeClient, Index)>,
    stopper: Arc<UrStopper>,
    /// When to try to connect again after a failure.
    next_attempt: Instant,
    /// The last connection's failure, for the fault's text.
    last_error: Option<String>,
    /// q, q̇, target q, target q̇ delayed by the torque lag, as the replay does.
    delay: [DelayLine; 4],
    scratch: [Vec<f64>; 4],
    period: f64,
    holding: bool,
    version: Option<ControllerVersion>,
    age: PackageAge,
    /// The bridge's monotonic clock.
    epoch: Instant,
    /// The arm's position in the latest package (not delayed): commands are checked against it.
    actual_q: Option<[f64; 6]>,
}

/// The farthest a `servoj` target may lie from the arm's position, rad: a controller
/// cycle at a UR's top joint speed (3.15 rad/s) is 0.025 rad at 125 Hz; a target beyond
/// this is a bug or a stranger, never a step of the force controller.
pub const MAX_TARGET_STEP: f64 = 0.1;

/// Why the controller cannot move the arm now, from its own state (None: it can).
pub fn controller_hold(robot_mode: i32, safety_mode: i32, runtime_state: u32) -> Option<String> {
    if safety_mode != SAFETY_NORMAL && safety_mode != SAFETY_REDUCED {
        let name = match safety_mode {
            3 => "PROTECTIVE_STOP",
            4 => "RECOVERY",
            5 => "SAFEGUARD_STOP",
            6 => "SYSTEM_EMERGENCY_STOP",
            7 => "ROBOT_EMERGENCY_STOP",
            8 => "VIOLATION",
            9 => "FAULT",
            _ => "not NORMAL",
        };
        return Some(format!("the controller's safety mode is {name} ({safety_mode})"));
    }
    if robot_mode != ROBOT_MODE_RUNNING {
        return Some(format!("the controller's robot mode is {robot_mode}, not RUNNING (7)"));
    }
    if runtime_state != RUNTIME_PLAYING {
        let name = match runtime_state {
            0 => "STOPPING",
            1 => "STOPPED",
            3 => "PAUSING",
            4 => "PAUSED",
            5 => "RESUMING",
            _ => "not PLAYING",
        };
        return Some(format!("the program is {name} ({runtime_state})"));
    }
    None
}

impl UrDrive {
    /// Checks the controller answers (its version over RTDE; the dashboard) — one that
    /// cannot be reached at start is an error, later losses are faults the drive recovers
    /// from. The stream itself starts with the first `next_sample`: a controller drops a
    /// client that does not read.
    pub fn connect(cfg: UrDriveConfig) -> Result<UrDrive, DriveError> {
        if cfg.drive_gains.len() != 6 {
            return Err(DriveError::Input(format!("a UR has 6 joints; the robot file gives {} drive gains", cfg.drive_gains.len())));
        }
        wrenchflow_core::drive::check_lag(cfg.torque_lag_s).map_err(DriveError::Input)?;
        let stopper = Arc::new(UrStopper {
            dashboard_addr: cfg.dashboard.clone(),
            timeout: Duration::from_millis(500),
            inputs: Mutex::new(Inputs { writer: None, stop: false, counter: 0, target: [0.0; 6] }),
            dashboard: Mutex::new(None),
        });
        let lag = cfg.torque_lag_s;
        let mut d = UrDrive {
            cfg,
            conn: None,
            stopper,
            next_attempt: Instant::now(),
            last_error: None,
            delay: std::array::from_fn(|_| DelayLine::new(6, lag)),
            scratch: Default::default(),
            period: 0.008,
            holding: false,
            version: None,
            age: PackageAge::default(),
            epoch: Instant::now(),
            actual_q: None,
        };
        let v = RtdeClient::controller_version(&d.cfg.rtde, Duration::from_secs(2))
            .map_err(|e| DriveError::Input(format!("{e} (is the controller on and RTDE enabled? docs/ur.md)")))?;
        d.period = 1.0 / d.cfg.frequency.unwrap_or_else(|| v.max_frequency());
        d.version = Some(v);
        if let Err(e) = d.stopper.dashboard(|_| Ok(())) {
            tracing::warn!("{e}: the stop path has only the RTDE input bit until it answers");
        }
        Ok(d)
    }

    /// The controller's version, as it answered at start.
    pub fn version(&self) -> Option<ControllerVersion> {
        self.version
    }

    fn open(&mut self) -> Result<(), String> {
        let inputs: Vec<&str> = std::iter::once(STOP_BIT).chain(std::iter::once(COMMAND_COUNTER)).chain(TARGET_Q).collect();
        let client = RtdeClient::connect(
            &self.cfg.rtde,
            self.cfg.frequency,
            &OUTPUTS,
            &[&inputs],
            self.cfg.deadline.max(Duration::from_millis(200)),
        )
        .map_err(|e| e.detail())?;
        client.set_read_timeout(self.cfg.deadline).map_err(|e| e.detail())?;
        let index = Index::of(&client)?;
        let v = client.version();
        self.period = 1.0 / self.cfg.frequency.unwrap_or_else(|| v.max_frequency());
        {
            let mut i = lock(&self.stopper.inputs);
            i.writer = Some(client.input_writer(0).map_err(|e| e.detail())?);
            // A reconnect during a stop keeps the stop bit set.
            i.counter = 0;
            i.send().map_err(|e| e.detail())?;
        }
        tracing::info!(
            rtde = %self.cfg.rtde,
            controller = %format!("{}.{}.{}.{}", v.major, v.minor, v.bugfix, v.build),
            hz = 1.0 / self.period,
            "RTDE stream started"
        );
        for line in &mut self.delay {
            line.reset();
        }
        self.age.reset();
        self.conn = Some((client, index));
        Ok(())
    }

    fn lost(&mut self, why: String) -> DriveError {
        self.conn = None;
        self.actual_q = None;
        lock(&self.stopper.inputs).writer = None;
        self.next_attempt = Instant::now() + Duration::from_millis(200);
        let e = DriveError::Fault(format!("RTDE {}: {why}; reconnecting", self.cfg.rtde));
        self.last_error = Some(why);
        e
    }

    fn fill(&mut self, v: &[Value], out: &mut DriveSample) -> Result<(), String> {
        let ix = &self.conn.as_ref().expect("connected").1;
        let vec6 = |k: usize| v[k].as_vector6().ok_or_else(|| format!("variable {k} is not a VECTOR6D"));
        let t = v[ix.timestamp].as_f64().ok_or("timestamp is not a DOUBLE")?;
        let (q, qd, current, tq, tqd, force) =
            (vec6(ix.q)?, vec6(ix.qd)?, vec6(ix.current)?, vec6(ix.target_q)?, vec6(ix.target_qd)?, vec6(ix.tcp_force)?);
        let int = |k: usize| match v[k] {
            Value::Int32(x) => Some(x),
            Value::Uint32(x) => i32::try_from(x).ok(),
            _ => None,
        };
        let (robot_mode, safety_mode) = (int(ix.robot_mode).unwrap_or(-1), int(ix.safety_mode).unwrap_or(-1));
        let runtime_state = match v[ix.runtime_state] {
            Value::Uint32(x) => x,
            _ => u32::MAX,
        };
        out.t = t;
        self.actual_q = Some(q);
        for (k, x) in [q, qd, tq, tqd].iter().enumerate() {
            self.delay[k].push(t, x, &mut self.scratch[k]);
        }
        let [dq, dqd, dtq, dtqd] = &self.scratch;
        for (dst, src) in [(&mut out.q, dq), (&mut out.qd, dqd), (&mut out.q_cmd, dtq), (&mut out.qd_cmd, dtqd)] {
            dst.clear();
            dst.extend_from_slice(src);
        }
        out.current.clear();
        out.current.extend_from_slice(&current);
        out.tau.clear();
        out.tau.extend(current.iter().zip(&self.cfg.drive_gains).map(|(i, g)| i * g));
        out.torque_source = TorqueSource::MotorCurrent;
        out.truth = None;
        out.vendor_wrench = Some(force);
        out.drive_hold = controller_hold(robot_mode, safety_mode, runtime_state);
        Ok(())
    }
}

impl DriveSource for UrDrive {
    fn kind(&self) -> &'static str {
        "rtde"
    }
    fn n_joints(&self) -> usize {
        6
    }
    fn period(&self) -> f64 {
        self.period
    }
    fn has_truth(&self) -> bool {
        false
    }
    fn live(&self) -> bool {
        true
    }
    fn stopper(&self) -> Option<Arc<dyn DriveStopper>> {
        Some(self.stopper.clone())
    }

    fn command(&mut self, q: &[f64], _qd: &[f64]) -> Result<(), DriveError> {
        if !self.cfg.allow_motion {
            return Err(DriveError::Command("position commands are refused: the bridge was started without --allow-motion".into()));
        }
        if self.holding {
            return Ok(());
        }
        let mut i = lock(&self.stopper.inputs);
        if i.stop {
            return Ok(());
        }
        if q.len() != 6 {
            return Err(DriveError::Command(format!("{} joint positions for a UR's 6", q.len())));
        }
        let Some(actual) = self.actual_q else {
            return Err(DriveError::Command("a position command before the controller's first package".into()));
        };
        if let Some((j, d)) = q.iter().zip(&actual).map(|(t, a)| (t - a).abs()).enumerate().find(|(_, d)| !(*d <= MAX_TARGET_STEP)) {
            return Err(DriveError::Command(format!(
                "a servoj target {d:.3} rad from joint {}'s position (at most {MAX_TARGET_STEP} rad): refused",
                j + 1
            )));
        }
        i.target.copy_from_slice(q);
        // The script moves only while the counter advances (a stale target is not chased).
        i.counter = i.counter.wrapping_add(1).max(1);
        i.send().map_err(|e| DriveError::Command(e.to_string()))
    }

    fn set_hold(&mut self, hold: bool) {
        if hold == self.holding {
            return;
        }
        self.holding = hold;
        // The bridge's step path; the order task has usually stopped the arm already.
        if hold == lock(&self.stopper.inputs).stop {
            return;
        }
        let r = if hold { self.stopper.stop("drive bridge holds").map(|_| ()) } else { self.stopper.release() };
        if let Err(e) = r {
            tracing::error!("{}: {e}", if hold { "stopping the arm" } else { "releasing the stop" });
        }
    }

    fn next_sample(&mut self, out: &mut DriveSample) -> Result<bool, DriveError> {
        if self.conn.is_none() {
            let wait = self.next_attempt.saturating_duration_since(Instant::now());
            std::thread::sleep(wait);
            if let Err(e) = self.open() {
                return Err(self.lost(format!("connect failed: {e}")));
            }
        }
        let (client, _) = self.conn.as_mut().expect("connected");
        let values = match client.next_values() {
            Ok(v) => v,
            Err(ClientError::Io { source, .. })
                if matches!(source.kind(), std::io::ErrorKind::WouldBlock | std::io::ErrorKind::TimedOut) =>
            {
                // A late package: the stream may resume on the same connection.
                return Err(DriveError::Fault(format!(
                    "RTDE {}: no data package within the deadline ({:.0} ms)",
                    self.cfg.rtde,
                    self.cfg.deadline.as_secs_f64() * 1e3
                )));
            }
            Err(e) => return Err(self.lost(e.detail())),
        };
        let host = self.epoch.elapsed().as_secs_f64();
        for (level, text) in client.take_messages() {
            tracing::warn!(level = ?level, "controller: {text}");
        }
        if let Err(e) = self.fill(&values, out) {
            return Err(self.lost(format!("a data package does not fit the recipe: {e}")));
        }
        let rtde = &self.cfg.rtde;
        let age = self.age.age(host, out.t).map_err(|e| DriveError::Fault(format!("RTDE {rtde}: {e}")))?;
        if age > self.cfg.deadline.as_secs_f64() {
            // The sample is still delivered (nothing recorded is lost); the bridge holds.
            out.drive_hold = Some(format!(
                "RTDE {rtde}: a data package {:.0} ms old (deadline {:.0} ms): the bridge fell behind the stream",
                age * 1e3,
                self.cfg.deadline.as_secs_f64() * 1e3
            ));
        }
        Ok(true)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_package_read_late_is_old_and_the_clocks_drift_is_not() {
        let mut a = PackageAge::default();
        // A 125 Hz stream read on time, 3 ms after its controller time, the host's clock
        // 100 ppm fast: an hour of it is never older than a few ms.
        let mut worst: f64 = 0.0;
        for k in 0..450_000 {
            let t = 100.0 + k as f64 * 0.008;
            let host = 7.0 + (t - 100.0) * (1.0 + 1e-4) + 0.003 + if k % 7 == 0 { 0.0005 } else { 0.0 };
            worst = worst.max(a.age(host, t).unwrap());
        }
        assert!(worst < 0.002, "a drifting clock read on time aged {worst} s");
        // The reader stalls for 80 ms: the queued packages are read at once, the first 80 ms old.
        let t0 = 100.0 + 450_000.0 * 0.008;
        let host0 = 7.0 + (t0 - 100.0) * (1.0 + 1e-4) + 0.003;
        let age = a.age(host0 + 0.080, t0).unwrap();
        assert!((age - 0.080).abs() < 0.002, "{age}");
        assert!(a.age(host0 + 0.0801, t0 + 0.072).unwrap() < 0.01, "caught up");
    }

    #[test]
    fn a_controller_clock_that_does_not_advance_is_named() {
        let mut a = PackageAge::default();
        a.age(1.0, 5.0).unwrap();
        let e = a.age(1.008, 5.0).unwrap_err();
        assert!(e.contains("did not advance"), "{e}");
        a.reset();
        assert_eq!(a.age(2.0, 0.0).unwrap(), 0.0, "a new stream starts afresh");
    }

    #[test]
    fn the_controller_holds_unless_running_normal_and_playing() {
        assert_eq!(controller_hold(7, 1, 2), None);
        assert_eq!(controller_hold(7, 2, 2), None, "reduced mode moves");
        assert!(controller_hold(7, 3, 2).unwrap().contains("PROTECTIVE_STOP"));
        assert!(controller_hold(5, 1, 2).unwrap().contains("not RUNNING"));
        assert!(controller_hold(7, 1, 4).unwrap().contains("PAUSED"));
    }
}
