//! Fuzzing entry points: every parser and decoder a user or the network can feed, each as
//! `fn(&[u8]) -> Result<(), String>` over the same library functions the services and
//! tools call. The cargo-fuzz targets (`fuzz/fuzz_targets/`) and the bounded corpus replay
//! of `cargo test` (`tests/fuzz_corpus.rs` of this crate and of wrenchflow-offline) both
//! call these, so what CI replays is exactly what the fuzzer explored.
//!
//! An entry must never panic, never run unbounded and never allocate in proportion to a
//! number it read rather than to its input's size; a refused input is an `Err` with a
//! message. Stream entries (`wire_*`) read a sequence of length-delimited protobuf frames
//! and carry the receiving stage's state from one frame to the next, as a live stage does.
//!
//! [`mutate`], [`run_case`] and [`CappedAlloc`] are the pieces of the bounded replay.

use std::alloc::{GlobalAlloc, Layout, System};
use std::cell::Cell;
use std::sync::OnceLock;

use prost::Message;
use rand::Rng;
use rand_chacha::ChaCha8Rng;

use crate::control::{ControllerConfig, HybridController};
use crate::drive::HoldLogic;
use crate::estimator::ekf::{Ekf, EkfNoise};
use crate::estimator::kalman::{KalmanFilter, KalmanVariant};
use crate::estimator::kalman_calibration::KalmanCalibration;
use crate::estimator::svr::SvrEstimator;
use crate::estimator::{Estimator, EstimatorInput, EstimatorOutput};
use crate::learn::gbt::GbtModel;
use crate::learn::svr::SvrModel;
use crate::mapping::{self, DampingConfig, WrenchPrior};
use crate::model::params::{self, Params};
use crate::model::{crba, rnea, tool_jacobian, Data, Robot};
use crate::msg::{self, Headed, MessageName};
use crate::safety::{JointTorqueRule, MonitorConfig, Now, SafetyMonitor};
use crate::seq::{SeqCheck, SeqTracker};
use crate::stage::{DynamicsStage, DynamicsStageArgs, EstimatorStage, EstimatorStageArgs, Stage, StageContext, Step};

/// A fuzzing entry point.
pub type Entry = fn(&[u8]) -> Result<(), String>;

/// Every entry of this crate, by target name (= `fuzz/fuzz_targets/<name>.rs` and
/// `fuzz/corpus/<name>/`).
pub const TARGETS: &[(&str, Entry)] = &[
    ("wire_joint_state", wire_joint_state),
    ("wire_model_sample", wire_model_sample),
    ("wire_ext_torque", wire_ext_torque),
    ("wire_wrench", wire_wrench),
    ("wire_control", wire_control),
    ("urdf", urdf),
    ("robot_toml", robot_toml),
    ("params", params),
    ("kalman_calibration", kalman_calibration),
    ("ekf_calibration", ekf_calibration),
    ("gbt_model", gbt_model),
    ("svr_model", svr_model),
];

/// Runs `entry` as a fuzz target does: a refusal must say why.
pub fn run(entry: Entry, data: &[u8]) {
    if let Err(e) = entry(data) {
        assert!(!e.trim().is_empty(), "an input was refused with an empty error message");
    }
}

/// Most frames a stream entry reads: the cost of a case stays bounded by it.
pub const MAX_FRAMES: usize = 64;

/// The length-delimited frames of a stream input (protobuf's `encode_length_delimited`).
/// A length past the end takes the rest, so a cut frame still reaches the decoder.
pub fn frames(mut data: &[u8]) -> Vec<&[u8]> {
    let mut out = Vec::new();
    while !data.is_empty() && out.len() < MAX_FRAMES {
        let Ok(len) = prost::decode_length_delimiter(data) else {
            out.push(data);
            break;
        };
        data = &data[prost::length_delimiter_len(len).min(data.len())..];
        let take = len.min(data.len());
        out.push(&data[..take]);
        data = &data[take..];
    }
    out
}

/// Frames for a stream entry's seed: each message length-delimited, one after the other.
pub fn encode_frames<M: Message>(msgs: &[M]) -> Vec<u8> {
    msgs.iter().flat_map(|m| m.encode_length_delimited_to_vec()).collect()
}

/// The first refusal of a stream (a live stage counts it and goes on with the next frame).
#[derive(Default)]
struct Refusals(Option<String>);

impl Refusals {
    fn note(&mut self, r: Result<(), String>) {
        if let Err(e) = r {
            assert!(!e.trim().is_empty(), "a frame was refused with an empty error message");
            self.0.get_or_insert(e);
        }
    }
    fn result(self) -> Result<(), String> {
        self.0.map_or(Ok(()), Err)
    }
}

/// The bus' admission (`wrenchflow_bus::Inbox::admit`: decode, a header required, a stale
/// seq dropped) without its status counters; the bus crate itself needs Zenoh.
#[derive(Default)]
struct Admission {
    seq: SeqTracker,
}

impl Admission {
    fn admit<M: Message + Default + Headed + MessageName>(&mut self, key: &str, payload: &[u8]) -> Result<M, String> {
        let msg = M::decode(payload).map_err(|e| format!("malformed sample on {key}: {e}"))?;
        let Some(header) = msg.header() else {
            return Err(format!("{key}: {} without header", M::NAME));
        };
        if self.seq.check(header.seq) == SeqCheck::Stale {
            return Err(format!("{key}: seq {} is not after {}", header.seq, self.seq.last().unwrap_or(0)));
        }
        Ok(msg)
    }
}

/// A preset, parsed once per process.
pub fn preset(name: &str) -> &'static Robot {
    static UR5: OnceLock<Robot> = OnceLock::new();
    static PANDA: OnceLock<Robot> = OnceLock::new();
    let cell = if name == "panda" { &PANDA } else { &UR5 };
    cell.get_or_init(|| Robot::load(name).expect("a built-in preset loads"))
}

fn context(robot: &Robot) -> StageContext {
    StageContext { robot: Some(robot.clone()), name: "fuzz".into() }
}

fn monitor(robot: &Robot) -> SafetyMonitor {
    let limits: Vec<f64> = robot.config.joints.iter().map(|j| j.torque_limit.unwrap_or(100.0)).collect();
    let config = MonitorConfig { joint_torque: JointTorqueRule::from_torque_limits(&limits, 0.9, 0.01), ..MonitorConfig::default() };
    SafetyMonitor::new(config, Now::new(0.0, 0)).expect("the fuzz monitor's configuration is valid")
}

/// The monotonic clock of frame `k` at the nominal 1 kHz.
fn now(k: usize) -> Now {
    Now::new(k as f64 * 1e-3, k as u64 * 1_000_000)
}

/// JointState frames into the data path of the graph: the dynamics stage, the default
/// estimator, the wrench mapping and the safety monitor (what the drive bridge's peers do).
pub fn wire_joint_state(data: &[u8]) -> Result<(), String> {
    let robot = preset("ur5");
    let ctx = context(robot);
    let mut dynamics = DynamicsStage::build(&DynamicsStageArgs::default(), &ctx).expect("the default dynamics stage builds");
    let mut estimator = EstimatorStage::build(&EstimatorStageArgs::default(), &ctx).expect("the default estimator builds");
    let mut mon = monitor(robot);
    let mut admission = Admission::default();
    let mut refusals = Refusals::default();
    for (k, frame) in frames(data).into_iter().enumerate() {
        refusals.note((|| {
            let js: msg::JointState = admission.admit("wf/fuzz/joint_state", frame)?;
            let ms = dynamics.step(js).map_err(|r| r.message)?;
            let ext = estimator.step(ms).map_err(|r| r.message)?;
            let w = mapping::wrench_sample(&ext, true, &DampingConfig::default())?;
            mon.on_wrench(&w, now(k));
            Ok(())
        })());
    }
    refusals.result()
}

/// ModelSample frames into the estimator stage; the first byte picks the algorithm.
pub fn wire_model_sample(data: &[u8]) -> Result<(), String> {
    const ALGOS: &[&str] = &["direct", "momentum", "ckf", "akf", "ekf"];
    let Some((&pick, data)) = data.split_first() else {
        return Err("empty input".into());
    };
    let robot = preset("ur5");
    let mut args = EstimatorStageArgs::default();
    args.estimator.estimator = ALGOS[pick as usize % ALGOS.len()].to_string();
    let mut estimator = EstimatorStage::build(&args, &context(robot)).expect("every registry algorithm builds with defaults");
    let mut admission = Admission::default();
    let mut refusals = Refusals::default();
    for frame in frames(data) {
        refusals.note((|| {
            let ms: msg::ModelSample = admission.admit("wf/fuzz/model", frame)?;
            estimator.step(ms).map(drop).map_err(|r| r.message)
        })());
    }
    refusals.result()
}

/// ExternalTorque frames into the wrench mapper's checks and mapping (the first byte's
/// low bit: with the MAP prior) and the safety monitor's joint-torque rule.
pub fn wire_ext_torque(data: &[u8]) -> Result<(), String> {
    let Some((&pick, data)) = data.split_first() else {
        return Err("empty input".into());
    };
    let robot = preset("ur5");
    let prior = (pick & 1 == 1).then(|| WrenchPrior::new(vec![1.0; robot.n()], 30.0, 3.0).expect("a valid prior"));
    let mut mon = monitor(robot);
    let mut admission = Admission::default();
    let mut refusals = Refusals::default();
    for (k, frame) in frames(data).into_iter().enumerate() {
        refusals.note((|| {
            let ext: msg::ExternalTorque = admission.admit("wf/fuzz/ext_torque/x", frame)?;
            let w = mapping::wrench_sample_with(&ext, true, &DampingConfig::default(), prior.as_ref())?;
            // The mapped wrench names the active estimator, whose torques the monitor judges.
            mon.on_wrench(&w, now(k));
            mon.on_ext_torque(&ext, now(k));
            Ok(())
        })());
    }
    refusals.result()
}

/// Wrench frames into the safety monitor (it decodes without admission, a malformed
/// sample is an event of its own) and the force controller (behind the admission).
pub fn wire_wrench(data: &[u8]) -> Result<(), String> {
    let robot = preset("ur5");
    let mut mon = monitor(robot);
    let mut ctrl = HybridController::new(robot, ControllerConfig::default()).expect("the default controller builds");
    let mut admission = Admission::default();
    let mut refusals = Refusals::default();
    for (k, frame) in frames(data).into_iter().enumerate() {
        let key = "wf/fuzz/wrench";
        match msg::Wrench::decode(frame) {
            Ok(w) => {
                let _ = mon.on_wrench(&w, now(k));
            }
            Err(e) => {
                let _ = mon.on_malformed(key, &e.to_string(), true, now(k));
            }
        }
        mon.tick(now(k));
        refusals.note((|| {
            let w: msg::Wrench = admission.admit(key, frame)?;
            ctrl.check_safety_state(k as f64 * 1e-3);
            ctrl.step_wrench(&w).map(drop).map_err(|e| e.to_string())
        })());
    }
    refusals.result()
}

/// The control and safety messages, one per frame, its first byte saying which: safety
/// state, stop order, stop ack, joint command, active estimator, status, a key expression,
/// truth. Each goes where its receiver takes it (drive bridge, monitor, controller).
pub fn wire_control(data: &[u8]) -> Result<(), String> {
    let robot = preset("ur5");
    let n = robot.n();
    let mut mon = monitor(robot);
    let mut ctrl = HybridController::new(robot, ControllerConfig::default()).expect("the default controller builds");
    let mut hold = HoldLogic::new(Some(0.1), 0.0);
    let mut refusals = Refusals::default();
    let malformed = |what: &str, e: prost::DecodeError| format!("malformed {what}: {e}");
    for (k, frame) in frames(data).into_iter().enumerate() {
        let Some((&kind, payload)) = frame.split_first() else { continue };
        let t = k as f64 * 1e-3;
        refusals.note((|| {
            match kind % 8 {
                0 => {
                    let s = msg::SafetyState::decode(payload).map_err(|e| malformed("SafetyState", e))?;
                    ctrl.on_safety_state(&s, t);
                    hold.on_safety_state(Some(&s), t);
                }
                1 => match msg::StopCommand::decode(payload) {
                    Ok(c) => {
                        let _ = hold.on_stop(&c);
                    }
                    Err(e) => {
                        // The drive bridge takes an unreadable order for a stop.
                        hold.on_unreadable_stop();
                        return Err(malformed("StopCommand", e));
                    }
                },
                2 => {
                    let _ = mon.on_ack(&msg::StopAck::decode(payload).map_err(|e| malformed("StopAck", e))?);
                }
                3 => {
                    // The drive bridge's checks before a command reaches the drive.
                    let c = msg::JointCommand::decode(payload).map_err(|e| malformed("JointCommand", e))?;
                    msg::check_len("JointCommand.q", &c.q, n).and_then(|_| msg::check_finite("JointCommand.q", &c.q))?;
                    if !c.qd.is_empty() {
                        msg::check_len("JointCommand.qd", &c.qd, n).and_then(|_| msg::check_finite("JointCommand.qd", &c.qd))?;
                    }
                    let qd = if c.qd.is_empty() { vec![0.0; n] } else { c.qd };
                    hold.on_command(c.q, qd);
                    let _ = hold.poll(t);
                }
                4 => {
                    let a = msg::ActiveEstimator::decode(payload).map_err(|e| malformed("ActiveEstimator", e))?;
                    let _ = mon.on_active_estimator(&a, now(k));
                }
                5 => {
                    msg::Status::decode(payload).map_err(|e| malformed("Status", e))?;
                }
                6 => {
                    let key = std::str::from_utf8(payload).map_err(|e| format!("key expression is not UTF-8: {e}"))?;
                    crate::keys::schema_for_key(key);
                    for chunk in key.split('/') {
                        crate::keys::check_name(chunk)?;
                    }
                }
                _ => {
                    msg::Truth::decode(payload).map_err(|e| malformed("Truth", e))?;
                }
            }
            Ok(())
        })());
    }
    refusals.result()
}

fn text<'a>(data: &'a [u8], file: &str) -> Result<&'a str, String> {
    std::str::from_utf8(data).map_err(|e| format!("{file}: not UTF-8: {e}"))
}

/// What a tool does right after loading a robot: the dynamics at a pose.
fn exercise(robot: &Robot) {
    let model = &robot.model;
    let n = model.nv;
    let mut data = Data::new(model);
    let q: Vec<f64> = (0..n).map(|i| 0.1 * i as f64).collect();
    let qd = vec![0.5; n];
    let mut out = vec![0.0; n];
    let _ = rnea(model, &mut data, &q, &qd, &qd);
    let _ = crba(model, &mut data, &q);
    let mut jac = nalgebra::DMatrix::zeros(6, n);
    tool_jacobian(model, &mut data, &q, &mut jac);
    robot.friction_torques(&qd, &mut out);
    robot.current_to_torque(&qd, &mut out);
}

/// `--urdf PATH --tool-frame NAME`: the first line is the tool frame, the rest the URDF.
pub fn urdf(data: &[u8]) -> Result<(), String> {
    let text = text(data, "robot.urdf")?;
    let (tool, xml) = text.split_once('\n').unwrap_or(("tool0", text));
    let robot = Robot::from_urdf_str(xml, tool.trim(), "fuzz", "robot.urdf").map_err(|e| e.to_string())?;
    exercise(&robot);
    Ok(())
}

/// `--robot FILE.toml`; its URDF resolves to the built-in ones (no file is read).
pub fn robot_toml(data: &[u8]) -> Result<(), String> {
    let robot = Robot::from_toml_str(text(data, "robot.toml")?, "robot.toml", None).map_err(|e| e.to_string())?;
    exercise(&robot);
    Ok(())
}

/// `--params FILE`: parsed, then applied onto both presets; refused when neither takes it.
pub fn params(data: &[u8]) -> Result<(), String> {
    let p = Params::from_toml_str(text(data, "params.toml")?, "params.toml")?;
    let mut refusal = None;
    for name in ["ur5", "panda"] {
        let mut robot = preset(name).clone();
        match params::apply(&mut robot, &p) {
            Ok(()) => {
                exercise(&robot);
                refusal = Some(None);
            }
            Err(e) => {
                refusal.get_or_insert(Some(e));
            }
        }
    }
    refusal.flatten().map_or(Ok(()), Err)
}

/// A few steps of an estimator on a plausible input of `n` joints.
fn step_estimator(est: &mut dyn Estimator, n: usize, q_cmd: bool) {
    let q: Vec<f64> = (0..n).map(|i| 0.1 * i as f64).collect();
    let v = vec![0.2; n];
    let mut mass = vec![0.0; n * n];
    for i in 0..n {
        mass[i * n + i] = 1.0;
    }
    let jac: Vec<f64> = (0..6 * n).map(|i| if i % (n + 1) == 0 { 1.0 } else { 0.1 }).collect();
    let mut out = EstimatorOutput::new(n);
    for k in 0..5 {
        let input = EstimatorInput {
            t: k as f64 * 1e-3,
            q: &q,
            qd: &v,
            tau: &v,
            tau_model: &v,
            gravity: &v,
            tau_friction: &v,
            momentum: &v,
            beta: &v,
            mass: &mass,
            jacobian: &jac,
            qdd_lag: 0.0,
            q_cmd: if q_cmd { &q } else { &[] },
        };
        if est.check_input(&input).is_ok() {
            est.step(&input, &mut out);
        }
    }
}

/// Joint counts a calibration or model may build a filter for here: the filters' state is
/// O(n²), and a file may claim any count its vectors match.
const MAX_FUZZ_JOINTS: usize = 16;

/// `--estimator ckf|akf --calibration FILE` (`wrenchflow calibrate`'s output).
pub fn kalman_calibration(data: &[u8]) -> Result<(), String> {
    let c = KalmanCalibration::from_toml_str(text(data, "kalman.toml")?, "kalman.toml")?;
    for j in 0..c.joints.min(MAX_FUZZ_JOINTS) {
        for t in [0, 1, 2, 7, 1000, usize::MAX] {
            c.wma_var_at(j, t);
        }
    }
    let n = if c.joints <= MAX_FUZZ_JOINTS { c.joints } else { 6 };
    for variant in [KalmanVariant::Classical, KalmanVariant::Adaptive] {
        for integrate in [false, true] {
            let mut f = KalmanFilter::new(variant, n, c.sample_hz, Some(c.clone()), integrate)?;
            step_estimator(&mut f, n, false);
        }
    }
    Ok(())
}

/// `--estimator ekf --calibration FILE` (its `[ekf]` section).
pub fn ekf_calibration(data: &[u8]) -> Result<(), String> {
    let (n, rate) = (6, 125.0);
    let noise = EkfNoise::from_toml_str(text(data, "ekf.toml")?, "ekf.toml", n, rate)?;
    let mut f = Ekf::new(n, noise, rate)?;
    step_estimator(&mut f, n, false);
    Ok(())
}

/// `--model gbt --gbt-model FILE`: wrenchflow's format or an XGBoost JSON model.
pub fn gbt_model(data: &[u8]) -> Result<(), String> {
    let m = GbtModel::from_json_str("model.json", text(data, "model.json")?)?;
    if m.n_inputs <= 4096 {
        let x: Vec<f64> = (0..m.n_inputs).map(|i| i as f64 * 0.25 - 1.0).collect();
        let mut out = vec![0.0; m.n_outputs()];
        m.predict_into(&x, &mut out);
        let nan = vec![f64::NAN; m.n_inputs];
        m.predict_into(&nan, &mut out);
    }
    // On the UR5 when it fits it (12 inputs, 6 outputs), as `--model gbt|rnea+gbt` runs it.
    let robot = preset("ur5");
    let n = robot.n();
    if m.n_inputs == 2 * n && m.n_outputs() == n {
        use crate::dynamics::{DynamicsModel, DynamicsTerms, LearnedDynamics, LearnedMode};
        let mode = if m.target == crate::learn::gbt::Target::Torque { LearnedMode::Full } else { LearnedMode::Residual };
        let mut d = LearnedDynamics::new(robot, m, mode, "model.json")?;
        let mut out = DynamicsTerms::new(n);
        let q = vec![0.3; n];
        d.compute(&q, &q, &q, &mut out);
    }
    Ok(())
}

/// `--estimator svr --model FILE` (`wrenchflow train svr`'s output).
pub fn svr_model(data: &[u8]) -> Result<(), String> {
    let m = SvrModel::from_json(text(data, "svr.json")?).map_err(|e| format!("svr.json: {e}"))?;
    let n = m.n_joints();
    let mut est = SvrEstimator::from_model(n, &m)?;
    if n <= MAX_FUZZ_JOINTS {
        step_estimator(&mut est, n, true);
    }
    Ok(())
}

// ---------------------------------------------------------------------------------------
// The bounded replay of `cargo test`.

/// Tokens a mutation writes into text: the numbers and delimiters validation is about.
const TEXT_TOKENS: &[&str] = &[
    "nan",
    "NaN",
    "inf",
    "-inf",
    "1e309",
    "-1e308",
    "1e308",
    "1e-320",
    "-0.0",
    "0",
    "-1",
    "4294967296",
    "9223372036854775807",
    "18446744073709551615",
    "99999999999999999999999",
    "\"\"",
    "[]",
    "{}",
    "[[",
    "]]",
    "<",
    "/>",
    "\n",
    ",",
    "=",
    "\"x\"",
    "#",
    "\r\n",
    "\u{feff}",
];

/// Byte strings a mutation writes into binary input: protobuf varints claiming huge
/// lengths or values, and the little-endian doubles NaN, ∞ and ±MAX.
const BINARY_TOKENS: &[&[u8]] = &[
    &[0xff, 0xff, 0xff, 0xff, 0xff, 0xff, 0xff, 0xff, 0xff, 0x01],
    &[0x0a, 0xff, 0xff, 0xff, 0xff, 0x0f],
    &[0x12, 0xff, 0xff, 0xff, 0x7f],
    &[0x0a, 0x80, 0x80, 0x80, 0x80, 0x10],
    &[0, 0, 0, 0, 0, 0, 0xf8, 0x7f],
    &[0, 0, 0, 0, 0, 0, 0xf0, 0x7f],
    &[0xff, 0xff, 0xff, 0xff, 0xff, 0xff, 0xef, 0xff],
    &[0xff, 0xff, 0xff, 0xff, 0xff, 0xff, 0xff, 0xff],
    &[0x00],
    &[0x80],
];

/// Largest mutated case, bytes.
pub const MAX_CASE_LEN: usize = 1 << 20;

/// One to four random mutations of `input` (bit flips, interesting bytes, truncation,
/// deletion, duplication, splicing with `other`, tokens inserted or replacing a number).
pub fn mutate(rng: &mut ChaCha8Rng, input: &[u8], other: &[u8]) -> Vec<u8> {
    let mut v = input.to_vec();
    for _ in 0..rng.gen_range(1..=4) {
        let len = v.len();
        let at = |rng: &mut ChaCha8Rng| if len == 0 { 0 } else { rng.gen_range(0..=len) };
        match rng.gen_range(0..10) {
            0 if len > 0 => {
                let i = rng.gen_range(0..len);
                v[i] ^= 1 << rng.gen_range(0..8);
            }
            1 if len > 0 => {
                let i = rng.gen_range(0..len);
                v[i] = [0, 0xff, 0x7f, 0x80, b'"', b'\n', b'[', b'=', b'<', b'-'][rng.gen_range(0..10)];
            }
            2 => v.truncate(at(rng)),
            3 if len > 0 => {
                let a = rng.gen_range(0..len);
                let b = (a + rng.gen_range(1..=64)).min(len);
                v.drain(a..b);
            }
            4 if len > 0 => {
                let a = rng.gen_range(0..len);
                let b = (a + rng.gen_range(1..=256)).min(len);
                let chunk = v[a..b].to_vec();
                let i = at(rng);
                v.splice(i..i, chunk);
            }
            5 => {
                let cut = at(rng);
                let from = if other.is_empty() { 0 } else { rng.gen_range(0..other.len()) };
                v.truncate(cut);
                v.extend_from_slice(&other[from..]);
            }
            6 | 7 => {
                let token = TEXT_TOKENS[rng.gen_range(0..TEXT_TOKENS.len())].as_bytes();
                // Replace a number where there is one: that is where the checks are.
                let starts: Vec<usize> =
                    (0..len).filter(|&i| v[i].is_ascii_digit() && (i == 0 || !v[i - 1].is_ascii_alphanumeric())).collect();
                if !starts.is_empty() && rng.gen_bool(0.7) {
                    let a = starts[rng.gen_range(0..starts.len())];
                    let b = (a..len).find(|&i| !matches!(v[i], b'0'..=b'9' | b'.' | b'e' | b'E' | b'-' | b'+')).unwrap_or(len);
                    v.splice(a..b, token.iter().copied());
                } else {
                    let i = at(rng);
                    v.splice(i..i, token.iter().copied());
                }
            }
            _ => {
                let token = BINARY_TOKENS[rng.gen_range(0..BINARY_TOKENS.len())];
                let i = at(rng);
                if rng.gen_bool(0.5) && i + token.len() <= len {
                    v[i..i + token.len()].copy_from_slice(token);
                } else {
                    v.splice(i..i, token.iter().copied());
                }
            }
        }
    }
    v.truncate(MAX_CASE_LEN);
    v
}

/// Runs one case, turning a panic into an `Err` with its message; `Ok` holds the entry's
/// own result. A refusal without a message is reported as a failure too.
pub fn run_case(entry: Entry, data: &[u8]) -> Result<Result<(), String>, String> {
    let r = std::panic::catch_unwind(|| entry(data)).map_err(|p| {
        p.downcast_ref::<String>().cloned().or_else(|| p.downcast_ref::<&str>().map(|s| s.to_string())).unwrap_or_else(|| "panic".into())
    })?;
    match r {
        Err(e) if e.trim().is_empty() => Err("refused with an empty error message".into()),
        r => Ok(r),
    }
}

/// Largest single allocation [`CappedAlloc`] lets through: far above anything a parser
/// needs for a file of a few MB, far below a length read from the input.
pub const MAX_ALLOCATION: usize = 512 << 20;

thread_local! {
    /// What the current thread is running, for the allocator's report (fixed size: the
    /// allocator must not allocate).
    static CASE: Cell<[u8; 120]> = const { Cell::new([0; 120]) };
}

/// Names the case the current thread runs, for [`CappedAlloc`]'s report.
pub fn set_case_label(label: &str) {
    let mut buf = [0u8; 120];
    let b = label.as_bytes();
    let k = b.len().min(buf.len());
    buf[..k].copy_from_slice(&b[..k]);
    CASE.with(|c| c.set(buf));
}

/// A global allocator for the replay tests: an allocation above [`MAX_ALLOCATION`] prints
/// the case that asked for it and fails (the process aborts, as on an out-of-memory), so an
/// allocation sized from a number in the input is caught before it takes the machine.
pub struct CappedAlloc;

unsafe impl GlobalAlloc for CappedAlloc {
    unsafe fn alloc(&self, l: Layout) -> *mut u8 {
        if l.size() > MAX_ALLOCATION {
            report_huge(l.size());
            return std::ptr::null_mut();
        }
        System.alloc(l)
    }
    unsafe fn dealloc(&self, p: *mut u8, l: Layout) {
        System.dealloc(p, l)
    }
    unsafe fn alloc_zeroed(&self, l: Layout) -> *mut u8 {
        if l.size() > MAX_ALLOCATION {
            report_huge(l.size());
            return std::ptr::null_mut();
        }
        System.alloc_zeroed(l)
    }
    unsafe fn realloc(&self, p: *mut u8, l: Layout, n: usize) -> *mut u8 {
        if n > MAX_ALLOCATION {
            report_huge(n);
            return std::ptr::null_mut();
        }
        System.realloc(p, l, n)
    }
}

fn report_huge(size: usize) {
    use std::io::Write as _;
    let label = CASE.try_with(|c| c.get()).unwrap_or([0; 120]);
    let end = label.iter().position(|&b| b == 0).unwrap_or(label.len());
    let mut err = std::io::stderr().lock();
    let _ = err.write_all(b"fuzz replay: an allocation of ");
    let mut digits = [0u8; 20];
    let mut i = digits.len();
    let mut s = size;
    loop {
        i -= 1;
        digits[i] = b'0' + (s % 10) as u8;
        s /= 10;
        if s == 0 {
            break;
        }
    }
    let _ = err.write_all(&digits[i..]);
    let _ = err.write_all(b" bytes, in case ");
    let _ = err.write_all(&label[..end]);
    let _ = err.write_all(b"\n");
}

/// What replaying one target did.
#[derive(Debug, Clone, PartialEq)]
pub struct ReplayStats {
    pub corpus_files: usize,
    pub mutated_cases: usize,
    /// Cases the entry refused (an error with a message: the expected outcome of most).
    pub refused: usize,
    pub slowest_s: f64,
}

/// Longest a single case may take in a debug build before it counts as a hang, s.
pub const MAX_CASE_S: f64 = 10.0;

/// Replays every file of `corpus_dir` through `entry`, then `cases` mutations of them
/// (seeded by the target's name, so a failure reproduces). A panic, a refusal without a
/// message or a case slower than [`MAX_CASE_S`] fails: the input is written under
/// `failures_dir` and the error names it.
pub fn replay(
    name: &str,
    entry: Entry,
    corpus_dir: &std::path::Path,
    cases: usize,
    failures_dir: &std::path::Path,
) -> Result<ReplayStats, String> {
    use rand::SeedableRng;
    let mut files: Vec<_> = std::fs::read_dir(corpus_dir)
        .map_err(|e| format!("{}: {e}", corpus_dir.display()))?
        .filter_map(|e| e.ok().map(|e| e.path()))
        .filter(|p| p.is_file())
        .collect();
    files.sort();
    let seeds: Vec<(String, Vec<u8>)> = files
        .iter()
        .map(|p| std::fs::read(p).map(|b| (p.file_name().unwrap_or_default().to_string_lossy().into_owned(), b)))
        .collect::<Result<_, _>>()
        .map_err(|e| format!("{}: {e}", corpus_dir.display()))?;
    if seeds.is_empty() {
        return Err(format!("{}: no corpus files", corpus_dir.display()));
    }
    let mut stats = ReplayStats { corpus_files: seeds.len(), mutated_cases: cases, refused: 0, slowest_s: 0.0 };
    // Inputs an entry accepted: mutations of them stack, reaching past the first checks.
    let mut accepted: Vec<Vec<u8>> = Vec::new();
    // An abort (an allocation over the cap) cannot save its input: with this set, every case
    // is written before it runs, so the last one is the culprit.
    let keep_last = std::env::var_os("WRENCHFLOW_FUZZ_KEEP_LAST").is_some();
    let mut one = |label: String, data: &[u8], accepted: &mut Vec<Vec<u8>>| -> Result<(), String> {
        set_case_label(&format!("{name}: {label}"));
        if keep_last {
            let _ = std::fs::create_dir_all(failures_dir);
            let _ = std::fs::write(failures_dir.join(format!("{name}-last")), data);
        }
        let t0 = std::time::Instant::now();
        let r = run_case(entry, data);
        let dt = t0.elapsed().as_secs_f64();
        stats.slowest_s = stats.slowest_s.max(dt);
        let failure = match r {
            Ok(Ok(())) => {
                if accepted.len() < 64 {
                    accepted.push(data.to_vec());
                } else {
                    accepted[data.len() % 64] = data.to_vec();
                }
                None
            }
            Ok(Err(_)) => {
                stats.refused += 1;
                None
            }
            Err(panic) => Some(format!("panicked: {panic}")),
        }
        .or_else(|| (dt > MAX_CASE_S).then(|| format!("took {dt:.1} s (limit {MAX_CASE_S} s)")));
        match failure {
            None => Ok(()),
            Some(what) => {
                let _ = std::fs::create_dir_all(failures_dir);
                let file = failures_dir.join(format!("{name}-{}", label.replace(['/', ' ', ':'], "_")));
                let saved = match std::fs::write(&file, data) {
                    Ok(()) => format!("input saved as {}", file.display()),
                    Err(e) => format!("input not saved ({}: {e})", file.display()),
                };
                Err(format!("{name}: {label} {what}; {saved}"))
            }
        }
    };
    for (file, data) in &seeds {
        one(format!("corpus {file}"), data, &mut accepted)?;
    }
    let seed = name.bytes().fold(0xcbf2_9ce4_8422_2325u64, |h, b| (h ^ b as u64).wrapping_mul(0x100_0000_01b3));
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    for i in 0..cases {
        let base = match rng.gen_range(0..2) {
            0 if !accepted.is_empty() => accepted[rng.gen_range(0..accepted.len())].clone(),
            _ => seeds[rng.gen_range(0..seeds.len())].1.clone(),
        };
        let other = &seeds[rng.gen_range(0..seeds.len())].1;
        let case = mutate(&mut rng, &base, other);
        one(format!("mutation {i}"), &case, &mut accepted)?;
    }
    Ok(stats)
}
