//! `identify --choose-timing`: what the drive's q̇ is (`VelocityTiming`) and how late its
//! torque is (`torque_lag_s`), chosen on the free-motion recordings being identified.
//!
//! Neither shows in the offline fit, which low-passes everything at a few hertz; both show
//! in the causal estimator, which integrates the torque against the momentum change (see
//! `wrenchflow_offline::drive::align`). So each candidate is judged by what it is for: the
//! parameters are identified with it, the default estimator (`momentum`, the stiction
//! dead-zone, the wrench mapping an identified robot gets) runs on the same recordings, and
//! the candidate whose wrench is smallest wins — the recordings have no contact, so every
//! newton is error. Two discrete choices and one delay, on thousands of samples: the
//! in-sample choice does not overfit the way a free parameter of the fit would.
//!
//! Two biases to know. A lag between two rows is a linear interpolation, which also
//! averages two rows of q̇: a noisy backward-difference q̇ is quieter for it, so
//! fractional lags score a little better than whole periods for that reason alone (shared
//! simulated UR5 free motion, 1 kHz, backward difference: 0.5 ms 0.226 N, 1.0 ms 0.233 N,
//! 1.25 ms 0.229 N, against 0.238 N at 0, a zig-zag no timing explains). And `at_sample`
//! also turns off the momentum observer's start reference (`estimator::momentum`), which
//! on that same file costs 0.036 N: there the sweep picks `at_sample` and 0.5 ms (0.196 N)
//! for a simulator whose q̇ is a backward difference, so on a file where the reference fit
//! loses, the timing choice is not clean. (`wrenchflow identify --urdf ur5_robot.urdf
//! --tool-frame tool0 --input sim-ur5/free_motion.csv --no-payload --choose-timing`.)
//! The NTNU UR5's q̇ is the controller's smooth estimate, and its scores are a single
//! smooth valley.

use std::path::PathBuf;

use wrenchflow_core::model::{Robot, VelocityTiming};
use wrenchflow_offline::identify::{self, IdentifyOptions, IdentifyReport, Recording};

use crate::estimate::{estimate_with, PipelineArgs};

/// One candidate's score on the recordings.
#[derive(Debug, Clone, PartialEq)]
pub struct TimingRow {
    pub timing: VelocityTiming,
    pub lag_s: f64,
    /// RMS of |F| (the estimated force at the tool) over every row of every recording, N.
    pub f_rms: f64,
    /// Collision events at the default rule (rising edges of `collision`): false stops.
    pub false_stops: usize,
}

pub struct TimingChoice {
    pub rows: Vec<TimingRow>,
    /// Index of the chosen row (smallest `f_rms`).
    pub best: usize,
    /// The identification with the chosen timing.
    pub report: IdentifyReport,
}

/// The default grid: 0 to 1.5 sample periods in eighths, for both velocity timings.
pub fn default_lags(period_s: f64) -> Vec<f64> {
    // Rounded to the microsecond so the params file carries a short, exact decimal.
    (0..=12).map(|k| (k as f64 * period_s / 8.0 * 1e6).round() / 1e6).collect()
}

/// Identifies `inputs` with every (timing, lag) candidate and keeps the best one.
/// `progress` sees each row as it is scored.
pub fn choose(
    robot: &Robot,
    wire_name: &str,
    inputs: &[PathBuf],
    opts: &IdentifyOptions,
    lags: &[f64],
    mut progress: impl FnMut(&TimingRow),
) -> anyhow::Result<TimingChoice> {
    anyhow::ensure!(!lags.is_empty(), "--choose-timing: no lag to try");
    anyhow::ensure!(!inputs.is_empty(), "--choose-timing: no input recordings");
    // Read once; each candidate's identification aligns its own copy by its lag.
    let recs: Vec<Recording> =
        inputs.iter().map(|p| Recording::from_csv(p, robot.n())).collect::<Result<_, _>>().map_err(|e| anyhow::anyhow!(e))?;
    let mut rows: Vec<TimingRow> = Vec::new();
    let mut best: Option<(usize, IdentifyReport)> = None;
    for timing in [VelocityTiming::BackwardDifference, VelocityTiming::AtSample] {
        for &lag in lags {
            let o = IdentifyOptions { torque_lag_s: Some(lag), velocity_timing: Some(timing), ..opts.clone() };
            let report = identify::identify_recordings(robot, &recs, &o).map_err(|e| anyhow::anyhow!("lag {lag} s, {timing:?}: {e}"))?;
            let mut r = robot.clone();
            identify::apply(&mut r, &report.params).map_err(|e| anyhow::anyhow!(e))?;
            let (mut ss, mut count, mut false_stops) = (0.0, 0usize, 0usize);
            for input in inputs {
                let out = estimate_with(&r, wire_name, &PipelineArgs::default(), input, |e, _| e)?;
                let mut prev = false;
                for row in &out.rows {
                    ss += row.wrench[..3].iter().map(|f| f * f).sum::<f64>();
                    false_stops += (row.collision && !prev) as usize;
                    prev = row.collision;
                }
                count += out.rows.len();
            }
            let row = TimingRow { timing, lag_s: lag, f_rms: (ss / count.max(1) as f64).sqrt(), false_stops };
            progress(&row);
            if best.as_ref().is_none_or(|(b, _)| row.f_rms < rows[*b].f_rms) {
                best = Some((rows.len(), report));
            }
            rows.push(row);
        }
    }
    let (best, report) = best.expect("at least one candidate");
    Ok(TimingChoice { rows, best, report })
}

#[cfg(test)]
mod tests {
    use super::*;
    use wrenchflow_core::drive::{DriveSample, DriveSource};
    use wrenchflow_offline::sim::{Scenario, Simulator};

    /// A simulated free-motion recording as CSV (t, q, qd, tau) whose torque column is the
    /// torque of `late` rows earlier: a drive whose torque lags by `late` periods.
    fn recording(seed: u64, late: usize) -> (Robot, PathBuf) {
        let mut sc = Scenario::load("free_motion").unwrap();
        sc.seed = seed;
        sc.duration_s = Some(6.0);
        sc.mismatch.enabled = false;
        // A UR-like 125 Hz log: a period's lag then costs what it costs on the real arm.
        sc.period_s = 0.008;
        let robot = Robot::load(&sc.robot).unwrap();
        let n = robot.model.nv;
        let mut sim = Simulator::from_scenario(sc).unwrap();
        let mut s = DriveSample::with_joints(n);
        // (t, q, q̇, τ) per sample.
        type Row = (f64, Vec<f64>, Vec<f64>, Vec<f64>);
        let mut rows: Vec<Row> = Vec::new();
        while sim.next_sample(&mut s).unwrap() {
            rows.push((s.t, s.q.clone(), s.qd.clone(), s.tau.clone()));
        }
        let col = |p: &str| (1..=n).map(|j| format!("{p}_{j}")).collect::<Vec<_>>().join(",");
        let mut csv = format!("t,{},{},{}\n", col("q"), col("qd"), col("tau"));
        for k in late..rows.len() {
            let join = |v: &[f64]| v.iter().map(|x| format!("{x:e}")).collect::<Vec<_>>().join(",");
            csv.push_str(&format!("{:e},{},{},{}\n", rows[k].0, join(&rows[k].1), join(&rows[k].2), join(&rows[k - late].3)));
        }
        let dir = std::env::temp_dir().join(format!("wf-timing-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let path = dir.join(format!("free_{seed}_{late}.csv"));
        std::fs::write(&path, csv).unwrap();
        (robot, path)
    }

    /// The simulator reports, at t_k, q_k, the backward difference q̇_k = (q_k − q_{k−1})/Δt
    /// and the torque it holds over [t_k, t_{k+1}]. So Δp_k (the change between the mean
    /// velocities over [t_{k−2}, t_{k−1}] and [t_{k−1}, t_k]) is the average of rows k−2
    /// and k−1's torques, half a period before the pairing the observer makes. With the
    /// torque column made one period late, the exact alignment is therefore half a period:
    /// a lag of Δt/2 with the backward difference, or ≈ 0 with the trapezoid (which is
    /// itself a half-period shift on even rows). The sweep must find that pairing, and it
    /// must pay against no correction.
    #[test]
    fn finds_the_pairing_of_a_torque_made_one_period_late_at_125_hz() {
        let (robot, path) = recording(3, 1);
        let period = 0.008;
        let lags: Vec<f64> = default_lags(period).into_iter().step_by(2).collect(); // 0, 2 … 12 ms
        let opts = IdentifyOptions { fit_payload: false, ..Default::default() };
        let mut seen = 0;
        let choice = choose(&robot, "sim", std::slice::from_ref(&path), &opts, &lags, |_| seen += 1).unwrap();
        assert_eq!(seen, 2 * lags.len());
        let best = &choice.rows[choice.best];
        let shift = best.lag_s + if best.timing == VelocityTiming::AtSample { period / 2.0 } else { 0.0 };
        assert!((shift - period / 2.0).abs() <= period / 4.0 + 1e-12, "chose {best:?}: {:?}", choice.rows);
        let none = &choice.rows[0];
        assert!(best.f_rms < 0.95 * none.f_rms, "the alignment should pay: {} vs {} N", best.f_rms, none.f_rms);
        // A full period too much costs more than none at all.
        let late = choice.rows.iter().find(|r| r.timing == VelocityTiming::BackwardDifference && (r.lag_s - 0.012).abs() < 1e-9).unwrap();
        assert!(late.f_rms > none.f_rms, "{late:?} vs {none:?}");
        assert_eq!(choice.report.params.torque_lag_s, (best.lag_s > 0.0).then_some(best.lag_s));
        std::fs::remove_file(&path).ok();
    }

    /// `identify --sigma-from-estimate`'s σ is the estimate's own RMS on the moving rows:
    /// checked against the same numbers taken by hand, and no moving row gives no σ.
    #[test]
    fn estimator_sigma_is_the_rms_of_tau_ext_where_the_joint_moves() {
        let (robot, path) = recording(5, 0);
        let sigma = crate::identify::estimator_sigma(&robot, "sim", std::slice::from_ref(&path), 0.05).unwrap();
        let out = estimate_with(&robot, "sim", &PipelineArgs::default(), &path, |e, _| e).unwrap();
        let mut src = crate::estimate::open_replay(&robot, "sim", &path).unwrap();
        let mut s = DriveSample::with_joints(robot.model.nv);
        let mut k = 0;
        let (mut ss, mut c) = (vec![0.0; robot.model.nv], vec![0usize; robot.model.nv]);
        while src.next_sample(&mut s).unwrap() {
            for j in 0..robot.model.nv {
                if s.qd[j].abs() >= 0.05 {
                    ss[j] += out.rows[k].tau_ext[j].powi(2);
                    c[j] += 1;
                }
            }
            k += 1;
        }
        for j in 0..robot.model.nv {
            let want = (ss[j] / c[j] as f64).sqrt();
            let got = sigma[j].expect("every joint moves in free_motion");
            assert!((got - want).abs() <= 1e-12 * want, "joint {}: {got} vs {want}", j + 1);
            assert!(got > 0.0 && got < 5.0, "joint {}: {got} N·m", j + 1);
        }
        assert!(crate::identify::estimator_sigma(&robot, "sim", std::slice::from_ref(&path), 1e9).unwrap().iter().all(|s| s.is_none()));
        std::fs::remove_file(&path).ok();
    }

    #[test]
    fn default_grid_is_eighths_of_a_period_to_one_and_a_half() {
        let g = default_lags(0.008);
        assert_eq!(g.len(), 13);
        assert_eq!(g[0], 0.0);
        assert_eq!(g[1], 0.001);
        assert_eq!(g[12], 0.012);
    }
}
