//! Fuzzing entry points of the offline tools' readers (see `wrenchflow_core::fuzz` for the
//! contract and the wire and model-file entries): the simulator's scenarios, CSV and MCAP
//! recordings as `replay` reads them, `wrenchflow model`'s CSV and `eval`'s inputs.

use std::path::Path;

use crate::drive::{DriveSample, DriveSource, ReplayOptions, ReplaySource};
use crate::eval::csv::Table;
use crate::eval::{self, EvalOptions};
use crate::recording;
use crate::sim::{Scenario, Simulator};

pub use wrenchflow_core::fuzz::{preset, run, Entry};

/// Every entry of this crate, by target name (= `fuzz/fuzz_targets/<name>.rs` and
/// `fuzz/corpus/<name>/`).
pub const TARGETS: &[(&str, Entry)] =
    &[("scenario", scenario), ("replay_csv", replay_csv), ("model_csv", model_csv), ("eval", eval), ("mcap", mcap)];

/// Samples a replay or the simulator is stepped for.
const MAX_SAMPLES: usize = 256;

fn text<'a>(data: &'a [u8], file: &str) -> Result<&'a str, String> {
    std::str::from_utf8(data).map_err(|e| format!("{file}: not UTF-8: {e}"))
}

/// Reads up to `max` samples, as the drive bridge publishes them.
fn drain(src: &mut dyn DriveSource, max: usize) -> Result<(), String> {
    let mut out = DriveSample::default();
    for _ in 0..max {
        if !src.next_sample(&mut out).map_err(|e| e.to_string())? {
            break;
        }
    }
    Ok(())
}

/// Runs `f` with each option set: accepted when one of them takes the input, else the
/// first refusal.
fn either(options: [ReplayOptions; 2], mut f: impl FnMut(ReplayOptions) -> Result<(), String>) -> Result<(), String> {
    let (mut accepted, mut first) = (false, None);
    for opts in options {
        match f(opts) {
            Ok(()) => accepted = true,
            Err(e) => {
                first.get_or_insert(e);
            }
        }
    }
    first.filter(|_| !accepted).map_or(Ok(()), Err)
}

/// `--scenario FILE`: parsed, then the simulator built (pre-roll included) on the preset it
/// names (the other preset otherwise, so no file is read) and stepped.
pub fn scenario(data: &[u8]) -> Result<(), String> {
    let sc = Scenario::parse(text(data, "scenario.toml")?, "scenario.toml").map_err(|e| e.to_string())?;
    let robot = preset(if sc.robot == "panda" { "panda" } else { "ur5" });
    let mut sim = Simulator::new(robot, sc).map_err(|e| e.to_string())?;
    drain(&mut sim, 20)
}

/// `--input FILE.csv` of `replay`/`estimate`: with no robot, and with the UR5's (gains, joints).
pub fn replay_csv(data: &[u8]) -> Result<(), String> {
    either([ReplayOptions::default(), ReplayOptions::for_robot(preset("ur5"), "ur5")], |opts| {
        let mut src = ReplaySource::from_csv_bytes("recording.csv", data, opts).map_err(|e| e.to_string())?;
        drain(&mut src, MAX_SAMPLES)
    })
}

/// `wrenchflow model --input FILE.csv` on the UR5.
pub fn model_csv(data: &[u8]) -> Result<(), String> {
    crate::model_csv::run_model_csv_io(preset("ur5"), "input.csv", data, "output.csv", || Ok(std::io::sink()))
        .map(drop)
        .map_err(|e| e.to_string())
}

/// Separates the parts of an `eval` input: recording CSV, estimate CSV, sidecar JSON.
pub const EVAL_SEPARATOR: &str = "\n#--\n";

/// `wrenchflow eval`: the recording, the estimate (the recording again when absent) and the
/// sidecar (optional), split at [`EVAL_SEPARATOR`], scored with the CLI's defaults.
pub fn eval(data: &[u8]) -> Result<(), String> {
    let text = text(data, "eval input")?;
    let mut parts = text.splitn(3, EVAL_SEPARATOR);
    let rec_text = parts.next().unwrap_or("");
    let est_text = parts.next().unwrap_or(rec_text);
    let (rec_path, est_path, sidecar_path) = (Path::new("recording.csv"), Path::new("estimate.csv"), Path::new("recording.json"));
    let rec = Table::from_reader(rec_path, rec_text.as_bytes(), eval::input_wanted).map_err(|e| e.to_string())?;
    let est = Table::from_reader(est_path, est_text.as_bytes(), eval::estimate_wanted).map_err(|e| e.to_string())?;
    let sidecar = parts.next().map(|s| eval::events::parse_sidecar(sidecar_path, s)).transpose().map_err(|e| e.to_string())?;
    eval::evaluate_tables(&rec, &est, sidecar.as_ref().map(|s| (sidecar_path, s)), &EvalOptions::default()).map_err(|e| e.to_string())?;
    Ok(())
}

/// `--input FILE.mcap`: the recording read as `replay` reads it, with no robot and as the UR5.
pub fn mcap(data: &[u8]) -> Result<(), String> {
    let (messages, _report) = recording::read_messages_from_slice("recording.mcap", data).map_err(|e| e.to_string())?;
    either([ReplayOptions::default(), ReplayOptions::for_robot(preset("ur5"), "ur5")], |opts| {
        let mut src = ReplaySource::from_recorded("recording.mcap", &messages, &opts).map_err(|e| e.to_string())?;
        drain(&mut src, MAX_SAMPLES)
    })
}
