//! `wrenchflow identify`: the command around `wrenchflow_offline::identify` (and, with
//! `--choose-timing`, [`crate::timing`]).

use std::io::Write;
use std::path::PathBuf;

use wrenchflow_bus::RobotArgs;
use wrenchflow_core::drive::{DriveSample, DriveSource};
use wrenchflow_core::model::{friction, Robot, VelocityTiming};
use wrenchflow_offline::identify::{self, BodyPrior, IdentifyOptions};

use crate::estimate::{estimate_with, open_replay, PipelineArgs};
use crate::timing;

#[derive(clap::Args, Debug, Clone)]
pub struct IdentifyArgs {
    #[command(flatten)]
    pub robot: RobotArgs,
    /// Free-motion recordings (CSV).
    #[arg(long, num_args = 1.., required = true)]
    pub input: Vec<PathBuf>,
    /// Output params TOML (load it with --params on every command).
    #[arg(short = 'o', long)]
    pub output: PathBuf,
    /// Keep these joints' drive gains (1-based, comma-separated) at the robot's values.
    #[arg(long, value_delimiter = ',')]
    pub fix_gains: Vec<usize>,
    /// A fitted drive gain stays within [K₀ / B, K₀ · B] of the robot's K₀; one that ends
    /// on a bound is not identifiable from the recordings and is held at K₀ (a warning
    /// says so, and the params' header records it).
    #[arg(long, value_name = "B", default_value_t = 2.0)]
    pub gain_bound: f64,
    /// A fitted drive gain whose relative 1-σ is above this is not identifiable either and
    /// is held at the robot's value, like one on a bound. The σ is the larger of the
    /// noise's (poor excitation) and the spread of the same fit over the recordings (over
    /// quarters of the data with fewer than three): a wrong rigid-body model shows there.
    #[arg(long, value_name = "REL", default_value_t = identify::GAIN_MAX_REL_STD)]
    pub gain_max_std: f64,
    /// Do not fit a payload.
    #[arg(long)]
    pub no_payload: bool,
    /// Also fit the bodies' inertial parameters (regularised towards the URDF's).
    #[arg(long)]
    pub fit_bodies: bool,
    /// Prior std of the body parameters: mass (kg), m·c (kg·m), inertia (kg·m²).
    /// Three numbers, comma- or space-separated.
    #[arg(long, value_delimiter = ',', num_args = 1..=3)]
    pub body_prior: Vec<f64>,
    /// Zero-phase low-pass before differentiation, Hz.
    #[arg(long, default_value_t = 4.0)]
    pub filter_hz: f64,
    /// Also fit each joint's reflected rotor inertia (armature, kg·m², ≥ 0; the model
    /// adds it to M's diagonal).
    #[arg(long)]
    pub fit_armature: bool,
    /// Width of the Coulomb term's tanh(q̇ / v_s) transition, rad/s: the velocity band in
    /// which the friction goes from static to sliding (also the band over which the
    /// estimators' stiction dead-zone fades out).
    #[arg(long, default_value_t = friction::DEFAULT_VELOCITY_SCALE)]
    pub velocity_scale: f64,
    /// How late the drive's torque (current) is against its joint positions, s: the
    /// recordings are aligned by it before the fit, and it goes into the params, so
    /// every replay with them is aligned the same way [default: the robot's, 0 for
    /// the presets]. `scripts/ur5_sweep.sh --torque-lag ...` chose it for the UR5.
    #[arg(long, value_name = "SECONDS")]
    pub torque_lag: Option<f64>,
    /// What the recordings' joint velocity is: `backward-difference` (the mean over the
    /// last period, the simulator's) or `at-sample` (the controller's velocity at the
    /// sample time, the UR's); goes into the params for the momentum observer
    /// [default: the robot's, backward-difference for the presets].
    #[arg(long, value_name = "TIMING")]
    pub velocity_timing: Option<VelocityTiming>,
    /// How far a joint moves after leaving rest before its friction is the sliding
    /// model's, rad: the stiction dead-zone keeps part of its band over this distance
    /// (written into the params, not fitted; 0: none).
    #[arg(long, value_name = "RAD", default_value_t = 0.0)]
    pub breakaway_distance: f64,
    /// Choose --velocity-timing and --torque-lag here: identify with each timing and each
    /// lag from 0 to 1.5 sample periods (in eighths), run the default estimator on the same
    /// recordings and keep the candidate whose wrench is smallest (no contact: every newton
    /// is error). Takes 26 identifications; prints each candidate's score.
    #[arg(long, conflicts_with_all = ["torque_lag", "velocity_timing"])]
    pub choose_timing: bool,
    /// Store as each joint's `residual_sigma` (the MAP wrench mapping's Σ_τ) the RMS of the
    /// τ_ext the default estimator publishes on these recordings where the joint moves
    /// (|q̇| ≥ 0.03 rad/s), instead of the fit's residual: the error the mapping will
    /// actually see, with the causal estimator's noise and lag, not the 4 Hz fit's.
    #[arg(long)]
    pub sigma_from_estimate: bool,
}

impl IdentifyArgs {
    /// The fit's options, checked against the robot's joint count.
    pub fn options(&self, n: usize) -> anyhow::Result<IdentifyOptions> {
        let mut opts = IdentifyOptions {
            filter_hz: self.filter_hz,
            gain_bound: self.gain_bound,
            gain_max_rel_std: self.gain_max_std,
            fit_payload: !self.no_payload,
            fit_bodies: self.fit_bodies,
            fit_armature: self.fit_armature,
            velocity_scale: self.velocity_scale,
            torque_lag_s: self.torque_lag,
            velocity_timing: self.velocity_timing,
            breakaway_distance: self.breakaway_distance,
            ..Default::default()
        };
        for j in &self.fix_gains {
            if *j == 0 || *j > n {
                anyhow::bail!("--fix-gains {j}: joints are 1..={n}");
            }
            opts.fixed_gains.push(j - 1);
        }
        match self.body_prior.as_slice() {
            [] => {}
            [mass, h, inertia] => opts.body_prior = BodyPrior { mass: *mass, h: *h, inertia: *inertia },
            other => anyhow::bail!("--body-prior: 3 numbers (mass kg, m·c kg·m, inertia kg·m²), got {}", other.len()),
        }
        Ok(opts)
    }
}

pub fn run(args: &IdentifyArgs) -> anyhow::Result<()> {
    let robot = args.robot.load()?;
    let opts = args.options(robot.model.nv)?;
    let cmd: Vec<String> = std::env::args().collect();
    let mut header = format!("Produced by: {}\n", cmd.join(" "));
    let wire = args.robot.wire_name(&robot);
    let mut report = if args.choose_timing {
        // The grid follows the shortest median period (a log that drops rows has a longer one).
        let mut period = f64::INFINITY;
        for p in &args.input {
            period = period.min(open_replay(&robot, &wire, p)?.period());
        }
        anyhow::ensure!(period.is_finite(), "identify: no input recordings");
        let lags = timing::default_lags(period);
        outln!(
            "choosing the drive timing on the {} recordings: 2 velocity timings × {} lags ({} to {} s)",
            args.input.len(),
            lags.len(),
            lags[0],
            lags[lags.len() - 1]
        );
        let show = |r: &timing::TimingRow| {
            format!("{:<20} lag {:.6} s: |F| RMS {:.3} N, {} false stops", format!("{:?}", r.timing), r.lag_s, r.f_rms, r.false_stops)
        };
        let choice = timing::choose(&robot, &wire, &args.input, &opts, &lags, |r| outln!("  {}", show(r)))?;
        let best = &choice.rows[choice.best];
        outln!("chosen: {}", show(best));
        header.push_str(&format!(
            "--choose-timing chose {} (of {} candidates; with neither timing correction: {})\n",
            show(best),
            choice.rows.len(),
            show(&choice.rows[0])
        ));
        choice.report
    } else {
        identify::identify(&robot, &args.input, &opts).map_err(|e| anyhow::anyhow!(e))?
    };
    if args.sigma_from_estimate {
        let mut identified = robot.clone();
        identify::apply(&mut identified, &report.params).map_err(|e| anyhow::anyhow!(e))?;
        let sigma = estimator_sigma(&identified, &wire, &args.input, opts.min_speed)?;
        let fmt = |v: &[Option<f64>]| v.iter().map(|s| s.map_or("-".to_string(), |s| format!("{s:.3}"))).collect::<Vec<_>>().join(" ");
        let fit: Vec<Option<f64>> = report.params.joints.iter().map(|j| j.residual_sigma).collect();
        header.push_str(&format!("--sigma-from-estimate: residual_sigma {} N·m (the fit's residual: {})\n", fmt(&sigma), fmt(&fit)));
        outln!("residual_sigma from the default estimator's τ_ext where each joint moves: {} N·m (the fit's: {})", fmt(&sigma), fmt(&fit));
        for (j, s) in report.params.joints.iter_mut().zip(sigma) {
            j.residual_sigma = s;
        }
    }
    outln!("{report}");
    header.push_str(&gains_note(&report, &opts.fixed_gains));
    // On stderr too: the report may go to a log nobody reads, the fallback changes the result.
    for g in &report.gain_fallbacks {
        let _ = writeln!(std::io::stderr(), "warning: {g}");
    }
    report.params.save_with_header(&args.output, &header).map_err(|e| anyhow::anyhow!(e))?;
    outln!("wrote {}", args.output.display());
    Ok(())
}

/// The params header's account of the drive gains that were not fitted: held by the user,
/// or held at the robot's value because the recordings do not identify them.
fn gains_note(report: &identify::IdentifyReport, user_fixed: &[usize]) -> String {
    let mut note = String::new();
    if !user_fixed.is_empty() {
        let mut j: Vec<usize> = user_fixed.iter().map(|j| j + 1).collect();
        j.sort();
        j.dedup();
        let j: Vec<String> = j.iter().map(|j| j.to_string()).collect();
        note.push_str(&format!("drive gains of joints {} held at the robot's values (--fix-gains)\n", j.join(",")));
    }
    for g in &report.gain_fallbacks {
        note.push_str(&format!("gain fallback: {g}\n"));
    }
    note
}

/// Per joint, the RMS of the τ_ext the default estimator (`estimate`'s) publishes on the
/// `inputs` over the rows where that joint moves (|q̇_j| ≥ `min_speed`); `None` for a joint
/// that never does.
pub fn estimator_sigma(robot: &Robot, wire_name: &str, inputs: &[PathBuf], min_speed: f64) -> anyhow::Result<Vec<Option<f64>>> {
    let n = robot.model.nv;
    let (mut ss, mut count) = (vec![0.0; n], vec![0usize; n]);
    for input in inputs {
        // The q̇ of each sample, by seq (the pipeline numbers samples from 1).
        let mut src = open_replay(robot, wire_name, input)?;
        let mut sample = DriveSample::with_joints(n);
        let mut qd = Vec::with_capacity(src.len());
        while src.next_sample(&mut sample).map_err(|e| anyhow::anyhow!("{e}"))? {
            qd.push(sample.qd.clone());
        }
        let out = estimate_with(robot, wire_name, &PipelineArgs::default(), input, |e, _| e)?;
        for row in &out.rows {
            let Some(v) = (row.seq as usize).checked_sub(1).and_then(|k| qd.get(k)) else { continue };
            for j in 0..n {
                if v[j].abs() >= min_speed {
                    ss[j] += row.tau_ext[j] * row.tau_ext[j];
                    count[j] += 1;
                }
            }
        }
    }
    Ok(ss.iter().zip(&count).map(|(s, &c)| (c > 0 && *s > 0.0).then(|| (s / c as f64).sqrt())).collect())
}

#[cfg(test)]
mod tests {
    use clap::Parser;

    use super::*;

    #[derive(Parser)]
    struct Cli {
        #[command(flatten)]
        args: IdentifyArgs,
    }

    /// `wrenchflow identify` with its defaults on a real UR5 excerpt whose gains are not all
    /// identifiable (before: an error): it writes params whose header names every gain held
    /// at the robot's value, and which the params parser loads.
    #[test]
    fn defaults_write_params_that_record_the_held_gains() {
        let input = concat!(env!("CARGO_MANIFEST_DIR"), "/../offline/tests/fixtures/identify/ur5_ntnu_movement_no8_excerpt.csv");
        let out = std::env::temp_dir().join(format!("wrenchflow_identify_cli_{}.toml", std::process::id()));
        let cli = Cli::parse_from(["identify", "--robot", "ur5", "--input", input, "-o", out.to_str().unwrap()]);
        run(&cli.args).unwrap();
        let text = std::fs::read_to_string(&out).unwrap();
        let params = identify::Params::load(&out).unwrap();
        std::fs::remove_file(&out).ok();
        let robot = cli.args.robot.load().unwrap();
        let held: Vec<&str> = text.lines().filter(|l| l.starts_with("# gain fallback: ")).collect();
        assert!(!held.is_empty(), "{text}");
        for line in held {
            let j: usize = line.split("joint ").nth(1).and_then(|s| s.split(' ').next()).and_then(|s| s.parse().ok()).unwrap();
            let k0 = robot.config.joints[j - 1].drive_gain;
            assert_eq!(params.joints[j - 1].drive_gain, k0, "{line}");
            assert!(line.contains(&format!("nominal {k0} N·m/A")), "{line}");
        }
    }
}
