//! Identification: recovers known parameters from data simulated with the project's own
//! model, fits a real UR5 excerpt to a stated residual, and the params file round-trips.
use std::path::PathBuf;

use wrenchflow_offline::identify::{self, IdentifyOptions, JointIdent, Params, Recording};
use wrenchflow_offline::model::{self, Data, Friction, Payload, Robot};

/// A 60 s, 125 Hz multi-sine trajectory through the robot with known gains, friction and
/// payload; currents = torque / gain + noise.
fn simulate(truth: &Robot, noise_a: f64, seed: u64) -> Recording {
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
        let mut fric = vec![0.0; n];
        truth.friction_torques(&qdk, &mut fric);
        t.push(tk);
        for j in 0..n {
            let tau = data.tau[j] + fric[j];
            cur.push(tau / truth.config.joints[j].drive_gain + noise_a * (rng.gen::<f64>() * 2.0 - 1.0) * 3f64.sqrt());
            q.push(qk[j]);
            qd.push(qdk[j]);
        }
    }
    Recording { name: format!("sim{seed}"), n, t, q, qd, current: cur, is_torque: false, lines: Vec::new() }
}

fn truth_robot() -> Robot {
    let mut r = Robot::load("ur5").unwrap();
    let gains = [9.0, 10.5, 11.0, 9.5, 12.0, 11.0];
    let fr = [
        (3.0, 3.5, 4.0, 3.0),
        (5.0, 4.0, 6.0, 7.0),
        (3.0, 2.5, 2.0, 3.0),
        (1.5, 1.2, 1.0, 0.8),
        (1.0, 1.4, 0.6, 0.9),
        (0.8, 0.6, 0.5, 0.4),
    ];
    for (j, jp) in r.config.joints.iter_mut().enumerate() {
        jp.drive_gain = gains[j];
        let (cp, cn, vp, vn) = fr[j];
        jp.friction = Friction { coulomb_pos: cp, coulomb_neg: cn, viscous_pos: vp, viscous_neg: vn, ..Default::default() };
    }
    r.config.payload = Some(Payload { mass: 1.5, com: [0.01, -0.02, 0.05], inertia: [[0.0; 3]; 3] });
    r.rebuild_model().unwrap();
    r
}

/// The truth of the body-fit tests: no payload, the wrist 30 % lighter than the URDF.
fn lighter_wrist_truth() -> Robot {
    let mut truth = truth_robot();
    truth.config.payload = None;
    truth.rebuild_model().unwrap();
    truth.model = truth.model.with_scaled_link_masses(&[1.0, 1.0, 1.0, 0.7, 0.7, 0.7]).unwrap();
    truth
}

/// The plain URDF as the prior, with the truth's drive gains (known, fixed in the fit).
fn urdf_prior_with_gains_of(truth: &Robot) -> Robot {
    let mut prior = Robot::load("ur5").unwrap();
    for (jp, jt) in prior.config.joints.iter_mut().zip(&truth.config.joints) {
        jp.drive_gain = jt.drive_gain;
    }
    prior.rebuild_model().unwrap();
    prior
}

#[test]
fn recovers_simulated_gains_friction_and_payload() {
    let truth = truth_robot();
    // 20 mA of current noise (the real UR5's wrist current noise is of that order).
    let recs = [simulate(&truth, 0.02, 1), simulate(&truth, 0.02, 2)];
    let prior = Robot::load("ur5").unwrap(); // nominal gains, no friction, no payload
    let opts = IdentifyOptions::default();
    let rep = identify::identify_recordings(&prior, &recs, &opts).unwrap();
    println!("{rep}");
    for (j, (got, want)) in rep.params.joints.iter().zip(&truth.config.joints).enumerate() {
        let rel = (got.drive_gain - want.drive_gain).abs() / want.drive_gain;
        assert!(rel < 0.01, "joint {} gain {} vs {}", j + 1, got.drive_gain, want.drive_gain);
        let (g, w) = (&got.friction, &want.friction);
        for (name, a, b) in [
            ("Fc+", g.coulomb_pos, w.coulomb_pos),
            ("Fc-", g.coulomb_neg, w.coulomb_neg),
            ("Fv+", g.viscous_pos, w.viscous_pos),
            ("Fv-", g.viscous_neg, w.viscous_neg),
        ] {
            assert!((a - b).abs() < 0.1 + 0.05 * b, "joint {} {name} {a} vs {b}", j + 1);
        }
    }
    let p = rep.params.payload.unwrap();
    assert!((p.mass - 1.5).abs() < 0.05, "payload mass {}", p.mass);
    for (a, b) in p.com.iter().zip([0.01, -0.02, 0.05]) {
        assert!((a - b).abs() < 0.01, "payload com {:?}", p.com);
    }
    // Gain × current reproduces the torque to about the injected noise.
    for (j, r) in rep.joints.iter().enumerate() {
        assert!(r.rms < 0.05 * truth.config.joints[j].drive_gain, "joint {} residual {}", j + 1, r.rms);
        assert!(r.r2 > 0.99, "joint {} R² {}", j + 1, r.r2);
    }
}

#[test]
fn bodies_fit_with_known_gains_reduces_a_wrong_model_to_the_noise() {
    // Truth: the URDF with the wrist 30 % lighter; the prior is the plain URDF. With the
    // gains known, fitting the bodies' inertial parameters must explain the torques.
    let truth = lighter_wrist_truth();
    let recs = [simulate(&truth, 0.02, 3)];
    let prior = urdf_prior_with_gains_of(&truth);
    let opts = IdentifyOptions {
        fixed_gains: (0..6).collect(),
        fit_payload: false,
        fit_bodies: true,
        body_prior: identify::BodyPrior { mass: 0.5, h: 0.1, inertia: 1.0 },
        ..Default::default()
    };
    let rep = identify::identify_recordings(&prior, &recs, &opts).unwrap();
    println!("{rep}");
    for (j, (r, p)) in rep.joints.iter().zip(&rep.prior).enumerate() {
        let k = truth.config.joints[j].drive_gain;
        assert!(r.rms < 0.06 * k, "joint {} residual {} (prior model {})", j + 1, r.rms, p.rms);
    }
    assert!(rep.prior[1].rms > 3.0 * rep.joints[1].rms, "the wrong prior should fit clearly worse: {:?}", rep.prior[1]);
}

fn fixture(name: &str) -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("tests/fixtures/identify").join(name)
}

#[test]
fn real_ur5_excerpt_fits_within_stated_residual() {
    // Gains at the controller's own (ur5.toml), friction fitted on the URDF rigid body.
    // Measured when written: RMS 1.2 / 3.9 / 1.7 / 1.1 / 0.33 / 0.43 N·m on the moving
    // samples; the bounds leave ~30 % headroom. Joints 2 and 3 are the ones the URDF's
    // inertias and the missing rotor inertia (~2 kg·m², see ur5_ntnu_params.toml) limit.
    let robot = Robot::load("ur5").unwrap();
    let opts = IdentifyOptions { fixed_gains: (0..6).collect(), fit_payload: false, ..Default::default() };
    let rep = identify::identify(&robot, &[fixture("ur5_ntnu_movement_no8_excerpt.csv")], &opts).unwrap();
    println!("{rep}");
    let bound = [1.6, 5.0, 2.3, 1.5, 0.5, 0.6];
    for (j, r) in rep.joints.iter().enumerate() {
        assert!(r.n > 300, "joint {} used only {} samples", j + 1, r.n);
        assert!(r.rms < bound[j], "joint {} RMS {} >= {}", j + 1, r.rms, bound[j]);
        assert!(r.rms < rep.prior[j].rms, "joint {}: fit {} not better than the prior {}", j + 1, r.rms, rep.prior[j].rms);
    }
}

#[test]
fn params_round_trip_and_apply_checks_joint_count() {
    let robot = Robot::load("ur5").unwrap();
    let mut p = Params::from_robot(&robot);
    p.joints[0].drive_gain = 7.25;
    p.joints[2].friction.coulomb_neg = 1.5;
    p.joints[3].armature = Some(0.3);
    p.torque_lag_s = Some(0.007);
    p.payload = Some(Payload { mass: 0.4, com: [0.0, 0.0, 0.03], inertia: [[0.0; 3]; 3] });
    p.bodies = robot.model.inertias.iter().map(identify::BodyIdent::from_inertia).collect();
    p.bodies[5].mass = 0.25;
    let dir = std::env::temp_dir().join(format!("wf-identify-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let path = dir.join("params.toml");
    p.save_with_header(&path, "test params\nsecond line").unwrap();
    let back = Params::load(&path).unwrap();
    assert_eq!(back, p);

    let mut r = robot.clone();
    identify::apply(&mut r, &back).unwrap();
    assert_eq!(r.config.joints[0].drive_gain, 7.25);
    assert_eq!(r.config.joints[2].friction.coulomb_neg, 1.5);
    assert_eq!(r.config.torque_lag_s, 0.007);
    assert_eq!(Params::from_robot(&r).torque_lag_s, Some(0.007));
    // Body 6 carries its identified mass plus the payload.
    assert!((r.model.inertias[5].mass - 0.65).abs() < 1e-12, "{}", r.model.inertias[5].mass);

    let mut short = back.clone();
    short.joints.pop();
    let err = identify::apply(&mut r.clone(), &short).unwrap_err();
    assert!(err.contains("5 joints") && err.contains("has 6"), "{err}");
    let mut wrong = back.clone();
    wrong.joints[1] = JointIdent { name: Some("elbow_joint".into()), ..wrong.joints[1].clone() };
    assert!(identify::apply(&mut r.clone(), &wrong).unwrap_err().contains("shoulder_lift_joint"));
    let mut late = back.clone();
    late.torque_lag_s = Some(0.5);
    assert!(identify::apply(&mut r.clone(), &late).unwrap_err().contains("torque_lag_s"));
    let mut bad = back;
    bad.joints[0].drive_gain = f64::NAN;
    assert!(identify::apply(&mut r, &bad).is_err());

    std::fs::write(&path, "joints = 3\n").unwrap();
    let err = Params::load(&path).unwrap_err();
    assert!(err.contains("params.toml"), "{err}");
    std::fs::remove_dir_all(&dir).ok();
}

/// Params carry the drive timing they were identified under, and an absent field means
/// the default for both the lag and the velocity timing, whatever the robot file says.
#[test]
fn params_set_the_drive_timing_they_were_identified_under() {
    use wrenchflow_offline::model::VelocityTiming;
    let mut robot = Robot::load("ur5").unwrap();
    robot.config.velocity_timing = VelocityTiming::AtSample;
    robot.config.torque_lag_s = 0.004;
    // Written by identify for this robot: both carried explicitly, both applied back.
    let p = Params::from_robot(&robot);
    assert_eq!((p.torque_lag_s, p.velocity_timing), (Some(0.004), Some(VelocityTiming::AtSample)));
    let mut r = Robot::load("ur5").unwrap();
    identify::apply(&mut r, &p).unwrap();
    assert_eq!((r.config.torque_lag_s, r.config.velocity_timing), (0.004, VelocityTiming::AtSample));
    // Identified under the defaults (neither written): applied onto a robot that says
    // otherwise, the defaults.
    let plain = Params { torque_lag_s: None, velocity_timing: None, ..p };
    let mut r = robot.clone();
    identify::apply(&mut r, &plain).unwrap();
    assert_eq!((r.config.torque_lag_s, r.config.velocity_timing), (0.0, VelocityTiming::default()));
    assert_ne!(VelocityTiming::default(), VelocityTiming::AtSample);
}

#[test]
fn bad_inputs_are_errors_naming_the_file_and_line() {
    let robot = Robot::load("ur5").unwrap();
    let opts = IdentifyOptions::default();
    let dir = std::env::temp_dir().join(format!("wf-identify-bad-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let header = "t,q_1,q_2,q_3,q_4,q_5,q_6,qd_1,qd_2,qd_3,qd_4,qd_5,qd_6,i_1,i_2,i_3,i_4,i_5,i_6\n";
    let row = |t: f64| format!("{t},0,0,0,0,0,0,0,0,0,0,0,0,0,0,0,0,0,0\n");
    let path = dir.join("back.csv");
    std::fs::write(&path, format!("{header}{}{}{}", row(0.0), row(0.008), row(0.004))).unwrap();
    let err = identify::identify(&robot, std::slice::from_ref(&path), &opts).unwrap_err();
    assert!(err.contains("back.csv:4"), "{err}");
    std::fs::write(&path, format!("{header}{}0.008,x,0,0,0,0,0,0,0,0,0,0,0,0,0,0,0,0,0\n", row(0.0))).unwrap();
    let err = identify::identify(&robot, std::slice::from_ref(&path), &opts).unwrap_err();
    assert!(err.contains("back.csv:3") && err.contains("q_1"), "{err}");
    // A standing arm: nothing to fit, an error and no panic.
    let still: String = (0..500).map(|k| row(k as f64 * 0.008)).collect();
    std::fs::write(&path, format!("{header}{still}")).unwrap();
    let err = identify::identify(&robot, &[path], &opts).unwrap_err();
    assert!(err.contains("joint 1"), "{err}");
    assert!(identify::identify(&robot, &[], &opts).is_err());
    assert!(identify::identify(&robot, &[dir.join("missing.csv")], &opts).unwrap_err().contains("missing.csv"));
    std::fs::remove_dir_all(&dir).ok();
}

/// Smallest eigenvalue of M(q) over `qs` (rows of n joint angles).
fn min_mass_eigenvalue(robot: &Robot, qs: impl Iterator<Item = Vec<f64>>) -> f64 {
    let mut data = Data::new(&robot.model);
    let mut lo = f64::INFINITY;
    for q in qs {
        let m = model::crba(&robot.model, &mut data, &q).clone();
        lo = lo.min(m.symmetric_eigenvalues().min());
    }
    lo
}

#[test]
fn armature_is_recovered_and_the_body_fit_is_physically_consistent() {
    // Truth: the URDF with the wrist 30 % lighter plus a rotor inertia on every joint. An
    // unconstrained body fit is free to trade the rotor inertia against inconsistent link
    // inertias; the refit must come out consistent (pseudo-inertia PD for every body, so
    // M(q) PD everywhere) and still explain the torques, with the armature ≥ 0 recovered
    // on the joints where it is not confounded with a body (wrist 1–3: the rotor of joint
    // 1 and 2 turns like the body's own inertia about that axis).
    let mut truth = lighter_wrist_truth();
    let arm = [1.5, 1.3, 1.9, 0.3, 0.13, 0.2];
    truth.model.armature = arm.to_vec();
    let recs = [simulate(&truth, 0.02, 5)];
    let prior = urdf_prior_with_gains_of(&truth);
    let opts = IdentifyOptions {
        fixed_gains: (0..6).collect(),
        fit_payload: false,
        fit_bodies: true,
        fit_armature: true,
        body_prior: identify::BodyPrior { mass: 0.5, h: 0.1, inertia: 1.0 },
        ..Default::default()
    };
    let rep = identify::identify_recordings(&prior, &recs, &opts).unwrap();
    println!("{rep}");
    for (k, b) in rep.params.bodies.iter().enumerate() {
        identify::consistent::check_body(k, &b.to_inertia()).unwrap();
    }
    for (j, (r, p)) in rep.joints.iter().zip(&rep.prior).enumerate() {
        let k = truth.config.joints[j].drive_gain;
        assert!(r.rms < 0.06 * k, "joint {} residual {} (prior model {})", j + 1, r.rms, p.rms);
    }
    for j in 3..6 {
        let a = rep.params.joints[j].armature.unwrap();
        assert!((a - arm[j]).abs() < 0.25 * arm[j] + 0.02, "joint {} armature {a} vs {}", j + 1, arm[j]);
    }
    let mut fitted = prior.clone();
    identify::apply(&mut fitted, &rep.params).unwrap();
    let lo = min_mass_eigenvalue(&fitted, recs[0].q.chunks(6).map(|c| c.to_vec()));
    assert!(lo > 0.05, "M(q) smallest eigenvalue {lo}");
}

#[test]
fn shipped_ur5_params_are_physically_consistent_with_m_positive_definite() {
    // services/core/robots/ur5_ntnu_params.toml: every body a possible mass distribution,
    // armature > 0, and M(q) positive definite on every row of both real-arm fixtures and
    // on 20 000 pseudo-random poses (consistency implies it for every pose; this checks the
    // whole path from the file to the model).
    let mut robot = Robot::load("ur5").unwrap();
    let path = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../core/robots/ur5_ntnu_params.toml");
    let params = Params::load(&path).unwrap();
    assert_eq!(params.bodies.len(), 6);
    for (k, b) in params.bodies.iter().enumerate() {
        identify::consistent::check_body(k, &b.to_inertia()).unwrap();
    }
    for (j, jp) in params.joints.iter().enumerate() {
        assert!(jp.armature.is_some_and(|a| a > 0.0), "joint {} armature {:?}", j + 1, jp.armature);
    }
    identify::apply(&mut robot, &params).unwrap();
    let mut rows = Vec::new();
    for f in [
        fixture("ur5_ntnu_movement_no8_excerpt.csv"),
        PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("tests/fixtures/eval/ur5_standstill_forcesensor_fx.csv"),
    ] {
        let rec = Recording::from_csv(&f, 6).unwrap();
        assert!(rec.q.len() >= 6 * 1000, "{}: {} rows", f.display(), rec.q.len() / 6);
        rows.extend(rec.q.chunks(6).map(|c| c.to_vec()));
    }
    // Every row of every real recording too, where the data set is at hand (the public
    // shared/data next to the repository, or $WRENCHFLOW_UR5_DATA).
    let data_dir = std::env::var_os("WRENCHFLOW_UR5_DATA")
        .map(PathBuf::from)
        .unwrap_or_else(|| PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../../../shared/data/ur5-ntnu"));
    if let Ok(dir) = std::fs::read_dir(&data_dir) {
        let mut files: Vec<PathBuf> =
            dir.filter_map(|e| e.ok().map(|e| e.path())).filter(|p| p.extension().is_some_and(|x| x == "csv")).collect();
        files.sort();
        for f in &files {
            let rec = Recording::from_csv(f, 6).unwrap();
            let lo = min_mass_eigenvalue(&robot, rec.q.chunks(6).map(|c| c.to_vec()));
            println!("{}: {} rows, M(q) smallest eigenvalue {lo:.4}", f.display(), rec.q.len() / 6);
            assert!(lo > 0.05, "{}: M(q) smallest eigenvalue {lo}", f.display());
        }
    } else {
        println!("{}: not found, real recordings not checked (fixtures only)", data_dir.display());
    }
    let lo_rows = min_mass_eigenvalue(&robot, rows.into_iter());
    let mut s: u64 = 0x9E37_79B9_7F4A_7C15;
    let mut next = move || {
        s ^= s << 13;
        s ^= s >> 7;
        s ^= s << 17;
        (s >> 11) as f64 / (1u64 << 53) as f64 * 2.0 * std::f64::consts::PI - std::f64::consts::PI
    };
    let lo_rand = min_mass_eigenvalue(&robot, (0..20_000).map(|_| (0..6).map(|_| next()).collect()));
    println!("M(q) smallest eigenvalue: fixtures {lo_rows:.4}, random poses {lo_rand:.4} kg·m²");
    assert!(lo_rows > 0.05 && lo_rand > 0.05, "M(q) smallest eigenvalue {lo_rows} / {lo_rand}");
}
