//! Behaviour of the built-in simulator (`wrenchflow_offline::sim`).

use nalgebra::{DMatrix, Vector3};
use wrenchflow_offline::drive::{DriveError, DriveSample, DriveSource};
use wrenchflow_offline::model::{forward_kinematics, frame_jacobian, frame_placement, gravity, Data, Robot};
use wrenchflow_offline::msg::TorqueSource;
use wrenchflow_offline::sim::scenario::BUILTIN;
use wrenchflow_offline::sim::{Load, PerJoint, Scenario, Simulator, TorqueSignal};

#[path = "common/count_alloc.rs"]
mod count_alloc;
use count_alloc::ALLOCS;

fn scenario(name: &str, edit: impl FnOnce(&mut Scenario)) -> Scenario {
    let mut sc = Scenario::load(name).unwrap();
    edit(&mut sc);
    sc
}

fn sim(sc: Scenario) -> Simulator {
    Simulator::from_scenario(sc).unwrap()
}

/// Runs until the sample time reaches `t` (exclusive); returns the last sample.
fn run_until(sim: &mut Simulator, t: f64, out: &mut DriveSample) {
    while sim.time() < t - 1e-9 {
        assert!(sim.next_sample(out).unwrap());
    }
}

fn quiet(sc: &mut Scenario) {
    sc.mismatch.enabled = false;
    sc.sensors.tau_noise = Some(PerJoint::All(0.0));
    sc.sensors.current_noise = Some(PerJoint::All(0.0));
    sc.sensors.encoder_counts = 0;
}

#[test]
fn every_builtin_scenario_builds_and_runs() {
    for (name, _) in BUILTIN {
        let sc = Scenario::load(name).unwrap_or_else(|e| panic!("{name}: {e}"));
        let mut s = Simulator::from_scenario(sc).unwrap_or_else(|e| panic!("{name}: {e}"));
        assert_eq!(s.kind(), "sim");
        assert!(s.has_truth());
        let mut out = DriveSample::default();
        for _ in 0..200 {
            assert!(s.next_sample(&mut out).unwrap(), "{name}");
        }
        assert_eq!(out.q.len(), s.n_joints());
        assert!(out.q.iter().chain(&out.qd).chain(&out.tau).all(|v| v.is_finite()), "{name}");
        let truth = out.truth.as_ref().unwrap();
        assert_eq!(truth.tau_ext.as_ref().unwrap().len(), s.n_joints());
    }
}

/// Unactuated, frictionless, no gravity: mechanical energy must be conserved up to the
/// integrator's error. Semi-implicit Euler keeps that error bounded (no secular drift:
/// the Panda's is 2.1e-3 after 1 s and 3.4e-3 after 10 s at h = 0.25 ms) and first-order
/// in h. So the test checks both: below 5e-3 at the default substep, and halving with h —
/// an error in any dynamics term would leave an h-independent residual instead.
#[test]
fn unactuated_arm_without_gravity_conserves_energy() {
    fn max_energy_error(name: &str, qd0: Vec<f64>, h: f64) -> f64 {
        let sc = scenario(name, |sc| {
            quiet(sc);
            sc.gravity = [0.0; 3];
            sc.frictionless = true;
            sc.drive.enabled = false;
            sc.preroll_s = 0.0;
            sc.substep_s = h;
            sc.initial_qd = Some(PerJoint::Each(qd0));
            sc.duration_s = Some(1.0);
        });
        let mut s = sim(sc);
        let e0 = s.energy();
        assert!(e0 > 0.1, "{name}: E0 = {e0}");
        let mut out = DriveSample::default();
        let mut max_rel: f64 = 0.0;
        while s.next_sample(&mut out).unwrap() {
            max_rel = max_rel.max(((s.energy() - e0) / e0).abs());
        }
        assert!((s.time() - 1.0).abs() < 1e-9);
        // The arm really moved.
        assert!(out.qd.iter().any(|v| v.abs() > 0.1));
        max_rel
    }
    for (name, qd0) in
        [("free_motion", vec![0.5, -0.4, 0.6, 0.8, -0.7, 1.0]), ("panda_free_motion", vec![0.5, -0.4, 0.6, 0.8, -0.7, 1.0, -0.6])]
    {
        let e1 = max_energy_error(name, qd0.clone(), 0.00025);
        let e2 = max_energy_error(name, qd0, 0.000125);
        println!("{name}: max relative energy error over 1 s: {e1:.2e} at h = 0.25 ms, {e2:.2e} at 0.125 ms");
        assert!(e1 < 5e-3, "{name}: relative energy error {e1:.3e}");
        assert!((1.6..2.4).contains(&(e1 / e2)), "{name}: not first order in h: {e1:.3e} vs {e2:.3e}");
    }
}

#[test]
fn position_loop_holds_home_under_gravity() {
    for name in ["constant_wrench", "panda_link_push"] {
        let sc = scenario(name, |sc| sc.loads.clear());
        let home = sc.trajectory.home.clone().unwrap();
        let mut s = sim(sc);
        let mut out = DriveSample::default();
        let mut max_err: f64 = 0.0;
        for _ in 0..3000 {
            s.next_sample(&mut out).unwrap();
            for i in 0..home.len() {
                max_err = max_err.max((out.q[i] - home[i]).abs());
            }
        }
        println!("{name}: max |q - home| over 3 s = {max_err:.2e} rad");
        // 5 % gravity mismatch over Kp ~ 1e-3 rad; pre-roll absorbs the start transient.
        assert!(max_err < 5e-3, "{name}: tracking error {max_err}");
        assert!(!s.saturated());
        assert_eq!(out.q_cmd, home);
    }
}

#[test]
fn command_is_tracked() {
    let mut s = sim(scenario("constant_wrench", |sc| sc.loads.clear()));
    let mut out = DriveSample::default();
    s.next_sample(&mut out).unwrap();
    let target: Vec<f64> = out.q.iter().enumerate().map(|(i, q)| q + 0.05 * (i as f64 + 1.0) / 6.0).collect();
    for _ in 0..2000 {
        s.command(&target, &[]).unwrap();
        s.next_sample(&mut out).unwrap();
    }
    for i in 0..6 {
        assert!((out.q[i] - target[i]).abs() < 5e-3, "joint {i}: {} vs {}", out.q[i], target[i]);
    }
    assert_eq!(out.q_cmd, target);
}

fn jacobian(robot: &Robot, frame: usize, q: &[f64]) -> DMatrix<f64> {
    let n = robot.model.nv;
    let mut data = Data::new(&robot.model);
    let mut j = DMatrix::zeros(6, n);
    frame_jacobian(&robot.model, &mut data, q, frame, &mut j);
    j
}

#[test]
fn truth_of_a_tool_wrench_is_jt_w() {
    let robot = Robot::load("ur5").unwrap();
    let mut s = sim(Scenario::load("constant_wrench").unwrap());
    let mut out = DriveSample::default();
    run_until(&mut s, 5.0, &mut out);
    let q = s.true_state().0.to_vec();
    s.next_sample(&mut out).unwrap();
    let truth = out.truth.as_ref().unwrap();
    let w = [10.0, -5.0, -20.0, 0.5, 0.0, 1.0];
    assert_eq!(truth.wrench.unwrap(), w);
    assert!(truth.contact);
    let jt = jacobian(&robot, robot.model.tool_frame, &q).transpose();
    let expect = &jt * nalgebra::DVector::from_row_slice(&w);
    for (i, t) in truth.tau_ext.as_ref().unwrap().iter().enumerate() {
        // The arm is at rest; the truth is the mean over the period.
        assert!((t - expect[i]).abs() < 1e-6 * (1.0 + expect[i].abs()), "joint {i}: {t} vs {}", expect[i]);
    }
    // Outside the window: nothing.
    run_until(&mut s, 9.0, &mut out);
    s.next_sample(&mut out).unwrap();
    let truth = out.truth.as_ref().unwrap();
    assert!(!truth.contact);
    assert!(truth.tau_ext.as_ref().unwrap().iter().all(|t| *t == 0.0));
}

#[test]
fn truth_of_a_link_push_is_jlinkt_f() {
    for (name, frame, f) in [("link_push", "forearm_link", [0.0, 30.0, 0.0]), ("panda_link_push", "panda_link4", [0.0, 20.0, 0.0])] {
        let sc = Scenario::load(name).unwrap();
        let robot = Robot::load(&sc.robot).unwrap();
        let mut s = sim(sc);
        let mut out = DriveSample::default();
        run_until(&mut s, 4.0, &mut out);
        let q = s.true_state().0.to_vec();
        s.next_sample(&mut out).unwrap();
        let truth = out.truth.as_ref().unwrap();
        assert!(truth.contact);
        // A link push is not a tool wrench.
        assert_eq!(truth.wrench.unwrap(), [0.0; 6]);
        let j = jacobian(&robot, robot.model.frame_id(frame).unwrap(), &q);
        let tau = truth.tau_ext.as_ref().unwrap();
        let mut nonzero = 0;
        for (i, t) in tau.iter().enumerate() {
            let e: f64 = (0..3).map(|r| j[(r, i)] * f[r]).sum();
            assert!((t - e).abs() < 1e-6 * (1.0 + e.abs()), "{name} joint {i}: {t} vs {e}");
            nonzero += (e.abs() > 1e-9) as usize;
        }
        // Only the joints up to the link feel it, and at least one does.
        assert!(nonzero >= 1);
        let link_joint = robot.model.frames[robot.model.frame_id(frame).unwrap()].parent_joint.unwrap();
        assert!(tau[link_joint + 1..].iter().all(|t| *t == 0.0), "{name}: {tau:?}");
    }
}

/// The estimator's view: at rest, M q̈ + C q̇ + g + τ_f = τ_motor + τ_ext gives
/// τ_measured − g_nominal = (g_true − g_nominal) − τ_ext.
#[test]
fn constant_wrench_shows_in_measured_torque_minus_model() {
    for mismatch in [false, true] {
        let sc = scenario("constant_wrench", |sc| sc.mismatch.enabled = mismatch);
        let robot = Robot::load("ur5").unwrap();
        let mut s = sim(sc);
        let n = 6;
        let mut out = DriveSample::default();
        run_until(&mut s, 5.0, &mut out);
        let mut data = Data::new(&robot.model);
        let mut tdata = Data::new(s.true_model());
        let (mut resid, mut ext, mut gerr) = (vec![0.0; n], vec![0.0; n], vec![0.0; n]);
        let m = 1000;
        for _ in 0..m {
            s.next_sample(&mut out).unwrap();
            let g = gravity(&robot.model, &mut data, &out.q).clone();
            let gt = gravity(s.true_model(), &mut tdata, &out.q);
            let te = out.truth.as_ref().unwrap().tau_ext.as_ref().unwrap();
            for i in 0..n {
                resid[i] += (out.tau[i] - g[i]) / m as f64;
                ext[i] += te[i] / m as f64;
                gerr[i] += (gt[i] - g[i]) / m as f64;
            }
        }
        for i in 0..n {
            // Mean of 1000 samples of σ ≤ 0.05 noise: 3σ/√1000 ≈ 0.005.
            let lhs = resid[i] + ext[i];
            assert!((lhs - gerr[i]).abs() < 0.01, "mismatch {mismatch} joint {i}: {lhs} vs g error {}", gerr[i]);
            if !mismatch {
                assert!(gerr[i].abs() < 1e-12);
            }
        }
        println!("mismatch {mismatch}: tau_meas - g_nom = {resid:.3?}, -tau_ext = {:.3?}", ext.iter().map(|e| -e).collect::<Vec<_>>());
    }
}

#[test]
fn contact_plane_force_is_stiffness_times_depth_and_friction_opposes_sliding() {
    let sc = Scenario::load("contact").unwrap();
    let Load::ContactPlane { home_offset, stiffness, friction, .. } = sc.loads[0].clone() else { panic!() };
    let (k, mu, off) = (stiffness, friction, home_offset.unwrap());
    let home = sc.trajectory.home.clone().unwrap();
    let mut s = sim(sc);
    let plane_z = {
        let model = s.true_model().clone();
        let mut d = Data::new(&model);
        forward_kinematics(&model, &mut d, &home);
        frame_placement(&model, &d, model.tool_frame).0[2] + off[2]
    };
    let mut out = DriveSample::default();
    // At rest (the sliding ramps in over 2 s): normal force = k · depth.
    run_until(&mut s, 0.3, &mut out);
    let z = s.true_tool_position()[2];
    s.next_sample(&mut out).unwrap();
    let w = out.truth.as_ref().unwrap().wrench.unwrap();
    let depth = plane_z - z;
    println!("at rest: depth {:.3} mm, Fz {:.2} N, k·d {:.2} N", depth * 1e3, w[2], k * depth);
    assert!(depth > 0.0 && out.truth.as_ref().unwrap().contact);
    assert!((w[2] - k * depth).abs() < 0.01 * k * depth + 0.05, "Fz {} vs k·d {}", w[2], k * depth);
    assert!(w[3..].iter().all(|m| *m == 0.0));
    // Sliding fast (pan velocity peaks at zero crossings of the sine, t = 5 s): the
    // tangential force is μ F_n against the tool velocity.
    run_until(&mut s, 5.0, &mut out);
    s.next_sample(&mut out).unwrap();
    let w = out.truth.as_ref().unwrap().wrench.unwrap();
    let ft = (w[0] * w[0] + w[1] * w[1]).sqrt();
    println!("sliding: Fn {:.2} N, |Ft| {:.2} N", w[2], ft);
    assert!(w[2] > 1.0);
    assert!((ft / w[2] - mu).abs() < 0.02 * mu, "|Ft|/Fn = {}", ft / w[2]);
    // The pan joint moves the tool; friction resists, so τ_ext on it opposes q̇.
    let tau1 = out.truth.as_ref().unwrap().tau_ext.as_ref().unwrap()[0];
    assert!(tau1 * s.true_state().1[0] < 0.0);
}

#[test]
fn payload_truth_is_its_weight_at_rest() {
    let sc = scenario("payload", |sc| sc.trajectory.amplitude = PerJoint::All(0.0));
    let (m, com) = match &sc.loads[0] {
        Load::Payload { mass, com, .. } => (*mass, *com),
        _ => panic!(),
    };
    let robot = Robot::load("ur5").unwrap();
    let mut s = sim(sc);
    let mut out = DriveSample::default();
    run_until(&mut s, 1.0, &mut out);
    let q = s.true_state().0.to_vec();
    s.next_sample(&mut out).unwrap();
    let truth = out.truth.as_ref().unwrap();
    let w = truth.wrench.unwrap();
    let mut d = Data::new(&robot.model);
    forward_kinematics(&robot.model, &mut d, &q);
    let (_, rot) = frame_placement(&robot.model, &d, robot.model.tool_frame);
    let f = Vector3::new(0.0, 0.0, -9.81 * m);
    let mom = (rot * Vector3::from(com)).cross(&f);
    let expect = [f[0], f[1], f[2], mom[0], mom[1], mom[2]];
    for i in 0..6 {
        assert!((w[i] - expect[i]).abs() < 0.02, "component {i}: {} vs {}", w[i], expect[i]);
    }
    let jt = jacobian(&robot, robot.model.tool_frame, &q).transpose();
    let e = &jt * nalgebra::DVector::from_row_slice(&expect);
    for (i, t) in truth.tau_ext.as_ref().unwrap().iter().enumerate() {
        assert!((t - e[i]).abs() < 0.02, "joint {i}: {t} vs {}", e[i]);
    }
    assert!(truth.contact);
}

#[test]
fn collision_pulse_is_a_half_sine_of_the_stated_peak() {
    let mut s = sim(Scenario::load("collision").unwrap());
    let mut out = DriveSample::default();
    run_until(&mut s, 1.9, &mut out);
    let mut peak: f64 = 0.0;
    let mut n_contact = 0;
    while s.time() < 2.1 {
        s.next_sample(&mut out).unwrap();
        let w = out.truth.as_ref().unwrap().wrench.unwrap();
        peak = peak.max(w[0]);
        assert!(w[1].abs() < 1e-12 && w[2].abs() < 1e-12);
        n_contact += out.truth.as_ref().unwrap().contact as usize;
    }
    // 60 N over 50 ms: 50 samples in contact; the 1 ms mean at the crest is within 0.1 %.
    assert!((peak - 60.0).abs() < 0.1, "peak {peak}");
    assert_eq!(n_contact, 50);
}

#[test]
fn hold_freezes_motion_and_ignores_commands() {
    let mut s = sim(Scenario::load("free_motion").unwrap());
    let mut out = DriveSample::default();
    run_until(&mut s, 3.0, &mut out);
    s.set_hold(true);
    assert!(s.holding());
    s.next_sample(&mut out).unwrap();
    let held = out.q_cmd.clone();
    let far: Vec<f64> = held.iter().map(|q| q + 0.5).collect();
    for _ in 0..1500 {
        s.command(&far, &[]).unwrap();
        s.next_sample(&mut out).unwrap();
        assert_eq!(out.q_cmd, held);
        assert!(out.qd_cmd.iter().all(|v| *v == 0.0));
    }
    // Stopped: the arm settled at the held position.
    for i in 0..6 {
        assert!((out.q[i] - held[i]).abs() < 5e-3, "joint {i}");
        assert!(s.true_state().1[i].abs() < 1e-2, "joint {i} still moving");
    }
    // Released: commands move it again.
    s.set_hold(false);
    s.command(&far, &[]).unwrap();
    s.next_sample(&mut out).unwrap();
    assert_eq!(out.q_cmd, far);
}

#[test]
fn bad_commands_are_errors() {
    let mut s = sim(Scenario::load("free_motion").unwrap());
    let ok = [0.0; 6];
    let checks: [(&[f64], &[f64]); 5] = [
        (&[0.0; 5], &[]),
        (&[0.0, 0.0, f64::NAN, 0.0, 0.0, 0.0], &[]),
        (&ok, &[0.0; 7]),
        (&ok, &[0.0, 0.0, 0.0, f64::INFINITY, 0.0, 0.0]),
        (&[], &[]),
    ];
    for (q, qd) in checks {
        match s.command(q, qd) {
            Err(DriveError::Command(msg)) => assert!(!msg.is_empty()),
            other => panic!("{q:?} {qd:?}: {other:?}"),
        }
    }
    // A rejected command leaves the scenario in charge.
    assert_eq!(s.target_mode(), wrenchflow_offline::sim::TargetMode::Trajectory);
    s.command(&ok, &[0.0; 6]).unwrap();
}

#[test]
fn deterministic_for_a_seed() {
    let run = |seed: u64| {
        let mut s = sim(scenario("collision", |sc| {
            sc.seed = seed;
            sc.duration_s = Some(2.5);
        }));
        let mut out = DriveSample::default();
        let mut all = Vec::new();
        while s.next_sample(&mut out).unwrap() {
            all.push(out.clone());
        }
        (all, s.true_params().clone())
    };
    let (a, pa) = run(9);
    let (b, pb) = run(9);
    assert_eq!(a.len(), 2500);
    assert_eq!(a, b);
    assert_eq!(pa, pb);
    let (c, pc) = run(10);
    assert_ne!(a, c);
    assert_ne!(pa.mass_factors, pc.mass_factors);
    // Mismatch within its stated bounds.
    assert!(pa.mass_factors.iter().all(|f| (f - 1.0).abs() <= 0.05 && *f != 1.0));
}

#[test]
fn rewind_replays_the_same_samples() {
    let mut s = sim(scenario("sinusoid", |sc| sc.duration_s = Some(0.5)));
    let mut out = DriveSample::default();
    let mut first = Vec::new();
    while s.next_sample(&mut out).unwrap() {
        first.push(out.clone());
    }
    assert!(!s.next_sample(&mut out).unwrap());
    s.rewind().unwrap();
    let mut second = Vec::new();
    while s.next_sample(&mut out).unwrap() {
        second.push(out.clone());
    }
    assert_eq!(first, second);
}

#[test]
fn finite_duration_ends_and_samples_are_periodic() {
    let mut s = sim(scenario("free_motion", |sc| sc.duration_s = Some(0.05)));
    let mut out = DriveSample::default();
    let mut k = 0;
    while s.next_sample(&mut out).unwrap() {
        assert!((out.t - k as f64 * 0.001).abs() < 1e-12);
        k += 1;
    }
    assert_eq!(k, 50);
    assert!(!s.next_sample(&mut out).unwrap());
    // Forever when no duration is given.
    let mut s = sim(scenario("free_motion", |sc| sc.duration_s = None));
    for _ in 0..100 {
        assert!(s.next_sample(&mut out).unwrap());
    }
}

#[test]
fn sensors_quantise_difference_and_add_noise() {
    let mut s = sim(Scenario::load("free_motion").unwrap());
    let res = 2.0 * std::f64::consts::PI / (1u64 << 20) as f64;
    let mut out = DriveSample::default();
    let mut prev: Option<Vec<f64>> = None;
    let mut noise = 0.0;
    let mut n = 0;
    for _ in 0..2000 {
        s.next_sample(&mut out).unwrap();
        for (i, q) in out.q.iter().enumerate() {
            assert!(((q / res) - (q / res).round()).abs() < 1e-6, "q not on the encoder grid");
            if let Some(p) = &prev {
                // qd = backward difference of the quantised q.
                assert!((out.qd[i] - (q - p[i]) / 0.001).abs() < 1e-9);
            }
            noise += (out.tau[i] - s.motor_torque()[i]).powi(2);
            n += 1;
        }
        prev = Some(out.q.clone());
    }
    // Mean of 0.05² (×3) and 0.02² (×3).
    let rms = (noise / n as f64).sqrt();
    let expect = ((3.0 * 0.05f64.powi(2) + 3.0 * 0.02f64.powi(2)) / 6.0).sqrt();
    assert!((rms - expect).abs() < 0.05 * expect, "torque noise rms {rms} vs {expect}");
    assert_eq!(out.torque_source, TorqueSource::JointTorque);
    assert_eq!(out.current.len(), 6);
}

#[test]
fn motor_current_signal() {
    let sc = scenario("free_motion", |sc| {
        sc.torque_signal = TorqueSignal::MotorCurrent;
        sc.mismatch.drive_gain_scale = 0.03;
    });
    let robot = Robot::load("ur5").unwrap();
    let mut s = sim(sc);
    let mut out = DriveSample::default();
    for _ in 0..500 {
        s.next_sample(&mut out).unwrap();
    }
    assert_eq!(out.torque_source, TorqueSource::MotorCurrent);
    let p = s.true_params().clone();
    for i in 0..6 {
        let g = robot.config.joints[i].drive_gain;
        assert!((out.tau[i] - g * out.current[i]).abs() < 1e-9);
        // Nominal gain × current = τ_motor × (nominal / true gain) + noise.
        let expect = s.motor_torque()[i] * g / p.drive_gain[i];
        assert!((out.tau[i] - expect).abs() < 0.3, "joint {i}: {} vs {expect}", out.tau[i]);
    }
}

#[test]
fn scenario_errors_name_the_file_and_field() {
    let base = BUILTIN.iter().find(|(n, _)| *n == "link_push").unwrap().1;
    let e = Scenario::parse(&format!("{base}\nbogus_field = 1\n"), "my.toml").unwrap_err().to_string();
    assert!(e.contains("my.toml") && e.contains("bogus_field"), "{e}");
    let e = Scenario::parse(&base.replace("force = [0.0, 30.0, 0.0]", "force = [0.0, 30.0]"), "my.toml").unwrap_err().to_string();
    assert!(e.contains("my.toml") && e.contains("force"), "{e}");
    let e = Scenario::parse(&base.replace("end_s = 6.0", "end_s = 1.0"), "my.toml").unwrap_err().to_string();
    assert!(e.contains("loads[0]") && e.contains("end_s"), "{e}");
    // Robot-dependent: an unknown frame, a wrong-length home.
    let sc = Scenario::parse(&base.replace("\"forearm_link\"", "\"elbow_of_nowhere\""), "my.toml").unwrap();
    let e = Simulator::from_scenario(sc).err().unwrap().to_string();
    assert!(e.contains("elbow_of_nowhere") && e.contains("loads[0]"), "{e}");
    let mut sc = Scenario::load("link_push").unwrap();
    sc.trajectory.home = Some(vec![0.0; 5]);
    let e = Simulator::from_scenario(sc).err().unwrap().to_string();
    assert!(e.contains("trajectory.home"), "{e}");
    let e = Scenario::load("no_such_scenario").unwrap_err().to_string();
    assert!(e.contains("no_such_scenario") && e.contains("free_motion"), "{e}");
    let e = Scenario::parse(&base.replace("substep_s", "x").replace("seed = 7", "seed = 7\nsubstep_s = 0.0003"), "s.toml");
    assert!(e.unwrap_err().to_string().contains("substep_s"));
}

#[test]
fn stepping_does_not_allocate() {
    for name in ["contact", "payload", "collision", "link_push", "sinusoid"] {
        let mut s = sim(Scenario::load(name).unwrap());
        let mut out = DriveSample::default();
        s.next_sample(&mut out).unwrap();
        let cmd = out.q.clone();
        let before = ALLOCS.with(|c| c.get());
        for _ in 0..3000 {
            s.next_sample(&mut out).unwrap();
        }
        s.command(&cmd, &[]).unwrap();
        for _ in 0..100 {
            s.next_sample(&mut out).unwrap();
        }
        let after = ALLOCS.with(|c| c.get());
        assert_eq!(after - before, 0, "{name}: {} allocations while stepping", after - before);
    }
}

#[test]
fn ten_seconds_of_every_ur5_scenario_run() {
    // Not timed here (see benches/sim.rs); checks nothing diverges or saturates over a
    // whole run.
    for name in ["free_motion", "collision", "contact", "payload"] {
        let mut s = sim(Scenario::load(name).unwrap());
        let mut out = DriveSample::default();
        let mut k = 0;
        let mut sat = 0;
        while s.next_sample(&mut out).unwrap() {
            k += 1;
            sat += s.saturated() as usize;
        }
        assert_eq!(k as u64, s.scenario().n_samples().unwrap());
        assert_eq!(sat, 0, "{name}: saturated {sat} periods");
    }
}
