//! Identification with the default options succeeds where a drive gain is not identifiable
//! (issue 16, item 5): that gain is held at the robot's value, said in a warning and in the
//! report, and the rest is refitted. Explicit `fixed_gains` take precedence.
use std::path::PathBuf;

use wrenchflow_offline::identify::{self, GainFallbackReason, IdentifyOptions, IdentifyReport, Params, Recording};
use wrenchflow_offline::model::{self, Data, Friction, Payload, Robot};

fn fixture(name: &str) -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("tests/fixtures/identify").join(name)
}

/// What every report with fallbacks must satisfy: the held gains are exactly the robot's,
/// each has its warning naming the joint and both values, and every gain is in its bounds.
fn check_fallbacks(robot: &Robot, rep: &IdentifyReport, opts: &IdentifyOptions) {
    for g in &rep.gain_fallbacks {
        let nominal = robot.config.joints[g.joint].drive_gain;
        assert_eq!(g.used, nominal);
        assert_eq!(rep.params.joints[g.joint].drive_gain, nominal, "joint {} not held at the robot's gain", g.joint + 1);
        assert!(rep.gain_std[g.joint].is_none());
        let line = g.to_string();
        assert!(rep.warnings.contains(&line), "no warning for joint {}: {:?}", g.joint + 1, rep.warnings);
        assert!(
            line.contains(&format!("joint {} ", g.joint + 1))
                && line.contains(&format!("{:.4}", g.unconstrained))
                && line.contains(&format!("{nominal}")),
            "{line}"
        );
        assert!(!opts.fixed_gains.contains(&g.joint), "joint {} fixed by the user reported as a fallback", g.joint + 1);
    }
    for (j, jp) in rep.params.joints.iter().enumerate() {
        let k0 = robot.config.joints[j].drive_gain;
        let k = jp.drive_gain;
        assert!(k.is_finite() && k >= k0 / opts.gain_bound - 1e-9 && k <= k0 * opts.gain_bound + 1e-9, "joint {} gain {k}", j + 1);
    }
}

#[test]
fn real_ur5_excerpt_identifies_with_default_options() {
    // Before the bounded gains this failed: "drive gain of joint 3 came out -14.76: not
    // identifiable from these recordings; fix it (fixed_gains)". The URDF's inertias are not
    // this arm's, so against them some gains have no positive value that fits.
    let robot = Robot::load("ur5").unwrap();
    let opts = IdentifyOptions::default();
    let rep = identify::identify(&robot, &[fixture("ur5_ntnu_movement_no8_excerpt.csv")], &opts).unwrap();
    println!("{rep}");
    assert!(!rep.gain_fallbacks.is_empty(), "expected a gain this excerpt cannot identify");
    check_fallbacks(&robot, &rep, &opts);
    // The rest was fitted, not held.
    let fitted: Vec<usize> = (0..6).filter(|j| rep.gain_fallbacks.iter().all(|g| g.joint != *j)).collect();
    assert!(!fitted.is_empty());
    for &j in &fitted {
        assert!(rep.gain_std[j].is_some(), "joint {} gain has no σ", j + 1);
        assert_ne!(rep.params.joints[j].drive_gain, robot.config.joints[j].drive_gain);
    }
    // Every residual finite and no worse than the robot as given.
    for (j, (r, p)) in rep.joints.iter().zip(&rep.prior).enumerate() {
        assert!(r.rms.is_finite() && r.rms <= p.rms * 1.001, "joint {}: RMS {} vs the prior's {}", j + 1, r.rms, p.rms);
    }
    // The params file round-trips through the parser.
    let path = std::env::temp_dir().join(format!("wrenchflow_identify_defaults_{}.toml", std::process::id()));
    rep.params.save_with_header(&path, &rep.warnings.join("\n")).unwrap();
    let back = Params::load(&path).unwrap();
    std::fs::remove_file(&path).ok();
    assert_eq!(
        back.joints.iter().map(|j| j.drive_gain).collect::<Vec<_>>(),
        rep.params.joints.iter().map(|j| j.drive_gain).collect::<Vec<_>>()
    );

    // Explicitly fixed gains take precedence: no fallback reported for them, robot's value.
    let first = rep.gain_fallbacks[0].joint;
    let user = IdentifyOptions { fixed_gains: vec![first], ..Default::default() };
    let rep2 = identify::identify(&robot, &[fixture("ur5_ntnu_movement_no8_excerpt.csv")], &user).unwrap();
    assert!(rep2.gain_fallbacks.iter().all(|g| g.joint != first));
    assert_eq!(rep2.params.joints[first].drive_gain, robot.config.joints[first].drive_gain);
    check_fallbacks(&robot, &rep2, &user);
}

/// 60 s, 125 Hz multi-sine through `truth` (the trajectory of tests/identify.rs);
/// currents = torque / `gain[j]` + uniform noise of σ `noise[j]` A. `gain` may differ from
/// the truth's (a drive that reports its current otherwise).
fn simulate(truth: &Robot, gain: &[f64], noise: &[f64], seed: u64) -> Recording {
    use rand::{Rng, SeedableRng};
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(seed);
    let n = truth.n();
    let fs = 125.0;
    let m = (60.0 * fs) as usize;
    let mut data = Data::new(&truth.model);
    let (mut t, mut q, mut qd, mut cur) = (Vec::new(), Vec::new(), Vec::new(), Vec::new());
    let base = [0.3, -1.2, 1.0, -1.3, 1.4, 0.2];
    let w: Vec<[f64; 3]> = (0..n).map(|j| [0.31 + 0.07 * j as f64, 0.53 + 0.05 * j as f64, 0.97 - 0.04 * j as f64]).collect();
    let amp = [0.9, 0.45, 0.6, 0.8, 0.8, 1.2];
    let mut fric = vec![0.0; n];
    for k in 0..m {
        let tk = k as f64 / fs;
        let (mut qk, mut qdk, mut qddk) = (vec![0.0; n], vec![0.0; n], vec![0.0; n]);
        for j in 0..n {
            qk[j] = base[j];
            for (h, &wh) in w[j].iter().enumerate() {
                let a = amp[j] / (h + 1) as f64;
                let ph = 0.7 * (j + h) as f64;
                qk[j] += a * (wh * tk + ph).sin();
                qdk[j] += a * wh * (wh * tk + ph).cos();
                qddk[j] -= a * wh * wh * (wh * tk + ph).sin();
            }
        }
        model::rnea(&truth.model, &mut data, &qk, &qdk, &qddk);
        truth.friction_torques(&qdk, &mut fric);
        t.push(tk);
        for j in 0..n {
            cur.push((data.tau[j] + fric[j]) / gain[j] + noise[j] * (rng.gen::<f64>() * 2.0 - 1.0) * 3f64.sqrt());
            q.push(qk[j]);
            qd.push(qdk[j]);
        }
    }
    Recording { name: format!("sim{seed}"), n, t, q, qd, current: cur, is_torque: false, lines: Vec::new() }
}

/// The robot file's UR5 with friction, a 1.5 kg payload and drive gains off the file's.
fn truth() -> (Robot, Vec<f64>) {
    let mut r = Robot::load("ur5").unwrap();
    let gains = vec![9.0, 10.5, 11.0, 9.5, 12.0, 11.0];
    for (j, jp) in r.config.joints.iter_mut().enumerate() {
        jp.drive_gain = gains[j];
        let c = if j < 3 { 4.0 } else { 1.2 };
        jp.friction = Friction { coulomb_pos: c, coulomb_neg: 0.9 * c, viscous_pos: c, viscous_neg: 1.1 * c, ..Default::default() };
    }
    r.config.payload = Some(Payload { mass: 1.5, com: [0.01, -0.02, 0.05], inertia: [[0.0; 3]; 3] });
    r.rebuild_model().unwrap();
    (r, gains)
}

#[test]
fn a_gain_with_no_positive_fit_is_held_and_the_others_are_fitted() {
    // Joint 4's drive reports its current with the opposite sign: no positive gain fits it
    // (before the bounded gains: an error), so it ends on its bound and is held; the others
    // are recovered. The payload is known (in the robot, not fitted), so no shared
    // parameter carries joint 4's misfit into the other joints.
    let (truth, gains) = truth();
    let mut reported = gains.clone();
    reported[3] = -gains[3];
    let noise = [0.02; 6];
    let recs = [simulate(&truth, &reported, &noise, 1), simulate(&truth, &reported, &noise, 2)];
    let mut prior = Robot::load("ur5").unwrap();
    prior.config.payload = truth.config.payload;
    prior.rebuild_model().unwrap();
    let opts = IdentifyOptions { fit_payload: false, ..Default::default() };
    let rep = identify::identify_recordings(&prior, &recs, &opts).unwrap();
    println!("{rep}");
    check_fallbacks(&prior, &rep, &opts);
    assert_eq!(rep.gain_fallbacks.len(), 1, "{:?}", rep.gain_fallbacks);
    let g = &rep.gain_fallbacks[0];
    assert_eq!(g.joint, 3);
    assert!(g.unconstrained < 0.0, "the data alone give {}", g.unconstrained);
    assert!(matches!(g.reason, GainFallbackReason::AtBound { .. }), "{:?}", g.reason);
    for j in [0, 1, 2, 4, 5] {
        let k = rep.params.joints[j].drive_gain;
        assert!((k - gains[j]).abs() < 0.01 * gains[j], "joint {} gain {k} vs {}", j + 1, gains[j]);
    }
}

#[test]
fn a_poorly_excited_gain_is_held_at_the_robots_value() {
    // Joint 6's current drowned in noise (1 A against a torque of about 0.1 A): its gain's
    // uncertainty is far above the limit, while the same recordings with a clean joint 6
    // identify every gain.
    let (truth, gains) = truth();
    let prior = Robot::load("ur5").unwrap();
    let opts = IdentifyOptions::default();
    let noisy = [0.02, 0.02, 0.02, 0.02, 0.02, 1.0];
    let rep =
        identify::identify_recordings(&prior, &[simulate(&truth, &gains, &noisy, 3), simulate(&truth, &gains, &noisy, 4)], &opts).unwrap();
    println!("{rep}");
    check_fallbacks(&prior, &rep, &opts);
    let held: Vec<usize> = rep.gain_fallbacks.iter().map(|g| g.joint).collect();
    assert_eq!(held, vec![5]);
    match rep.gain_fallbacks[0].reason {
        GainFallbackReason::Uncertain { rel_std, limit, .. } => assert!(rel_std > limit, "{rel_std} <= {limit}"),
        r => panic!("joint 6 held for {r:?}, not for its uncertainty"),
    }
    let clean = [0.02; 6];
    let clean =
        identify::identify_recordings(&prior, &[simulate(&truth, &gains, &clean, 3), simulate(&truth, &gains, &clean, 4)], &opts).unwrap();
    assert!(clean.gain_fallbacks.is_empty(), "{:?}", clean.gain_fallbacks);
    assert!((clean.params.joints[5].drive_gain - gains[5]).abs() < 0.02 * gains[5], "{}", clean.params.joints[5].drive_gain);
}
