//! The SVR-PSO estimator of papers/000: the SMO solver, the swarm, the model file, and
//! the trained estimator end to end on synthetic recordings (generated here, no files).

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use wrenchflow_offline::drive::replay::{ReplayOptions, ReplaySource};
use wrenchflow_offline::dynamics::{ModelStage, ModelStageConfig, RigidBodyDynamics};
use wrenchflow_offline::estimator::{self, EstimatorParams};
use wrenchflow_offline::learn::pso::{minimize, PsoOptions};
use wrenchflow_offline::learn::svr::{train_smo, JointModel, SmoOptions, SvrModel};
use wrenchflow_offline::learn::svr_train::{self, TrainOptions};
use wrenchflow_offline::mapping::DampingConfig;
use wrenchflow_offline::model::Robot;
use wrenchflow_offline::pipeline::Pipeline;
use wrenchflow_offline::safety::CollisionRule;

fn target(x: &[f64]) -> f64 {
    x[0].sin() + 0.5 * x[1] * x[1]
}

#[test]
fn smo_fits_a_known_function() {
    let mut rng = ChaCha8Rng::seed_from_u64(7);
    let l = 300;
    let x: Vec<f64> = (0..2 * l).map(|_| rng.gen_range(-2.0..2.0)).collect();
    let y: Vec<f64> = x.chunks(2).map(target).collect();
    let eps = 0.02;
    let r = train_smo(&x, 2, &y, &SmoOptions::new(10.0, 0.5, eps)).unwrap();
    assert!(r.converged, "SMO did not converge in {} iterations", r.iterations);
    // The ε-tube: a fitted ε-SVR leaves (almost) every training point within ε (+ the
    // solver tolerance) — that is what the dual's optimum means with C large enough.
    let worst_train = x.chunks(2).zip(&y).map(|(xi, yi)| (r.predict(xi) - yi).abs()).fold(0.0, f64::max);
    assert!(worst_train < eps + 0.02, "worst training residual {worst_train}");
    // Sparse: points strictly inside the tube are not support vectors.
    assert!(r.n_support() < l, "{} support vectors of {l}", r.n_support());
    // And it generalises on fresh points inside the range.
    let test: Vec<f64> = (0..400).map(|_| rng.gen_range(-1.8..1.8)).collect();
    let rmse = (test.chunks(2).map(|xi| (r.predict(xi) - target(xi)).powi(2)).sum::<f64>() / 200.0).sqrt();
    assert!(rmse < 0.03, "test RMSE {rmse}");
}

#[test]
fn smo_refuses_bad_input() {
    let e = train_smo(&[0.0, 1.0, f64::NAN], 1, &[0.0, 1.0, 2.0], &SmoOptions::new(1.0, 1.0, 0.1)).unwrap_err();
    assert!(e.contains("not finite"), "{e}");
    let e = train_smo(&[0.0, 1.0], 1, &[0.0, 1.0], &SmoOptions::new(1.0, -1.0, 0.1)).unwrap_err();
    assert!(e.contains("gamma"), "{e}");
}

#[test]
fn pso_finds_the_optimum_of_a_simple_function() {
    // A bowl in log space with its minimum inside the paper's box at (C, γ) = (3, 0.1).
    let f = |p: &[f64]| (p[0].log10() - 3f64.log10()).powi(2) + (p[1].log10() - 0.1f64.log10()).powi(2);
    let o = PsoOptions { iterations: 30, ..PsoOptions::default() };
    let r = minimize(&[0.1, 0.01], &[100.0, 1.0], &o, f).unwrap();
    assert_eq!(r.evaluations, 30 * 31);
    assert!((r.best[0] / 3.0 - 1.0).abs() < 0.02 && (r.best[1] / 0.1 - 1.0).abs() < 0.02, "{:?}", r.best);
    assert!(r.history.windows(2).all(|w| w[1] <= w[0]), "global best got worse: {:?}", r.history);
    // Linear scale, an optimum on a face of the box (Rosenbrock-like valley clipped).
    let g = |p: &[f64]| (p[0] - 1.0).powi(2) + 10.0 * (p[1] - p[0] * p[0]).powi(2);
    let o = PsoOptions { iterations: 60, log_scale: false, ..PsoOptions::default() };
    let r = minimize(&[-2.0, -1.0], &[2.0, 0.5], &o, g).unwrap();
    // Constrained optimum: the y = 0.5 face, where d/dx[(x−1)² + 10(0.5 − x²)²] = 0, i.e.
    // 20x³ − 9x − 1 = 0: x ≈ 0.7207.
    assert!((r.best[1] - 0.5).abs() < 1e-9 && (r.best[0] - 0.7207).abs() < 0.01, "{:?}", r.best);
    // Deterministic: same seed, same answer.
    assert_eq!(r, minimize(&[-2.0, -1.0], &[2.0, 0.5], &o, g).unwrap());
}

fn small_model() -> SvrModel {
    let x = [0.0, 0.1, 0.2, 1.0, 1.0, 0.5, -1.0, 0.3, 0.0];
    let y = [0.0, 1.0, -0.5];
    let r = train_smo(&x, 3, &y, &SmoOptions::new(10.0, 0.5, 0.01)).unwrap();
    let j = JointModel {
        c: 10.0,
        gamma: 0.5,
        epsilon: 0.01,
        x_mean: vec![0.1, 0.0, -0.2],
        x_std: vec![2.0, 1.0, 0.5],
        y_mean: 1.5,
        y_std: 3.0,
        bias: r.bias,
        support: r.support.chunks(3).map(|s| s.to_vec()).collect(),
        coef: r.coef,
    };
    SvrModel::new(vec![j, JointModel::constant(0.25, 3)], serde_json::json!({"test": true}))
}

#[test]
fn model_file_round_trips() {
    let m = small_model();
    let dir = std::env::temp_dir().join(format!("wf_svr_rt_{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let path = dir.join("model.json");
    m.save(&path).unwrap();
    let back = SvrModel::load(&path).unwrap();
    // serde_json's default float parsing may differ from the written value in the last
    // bit, so numbers compare to 1e-12 and the structure exactly.
    assert_eq!((back.format.as_str(), back.version, &back.features, back.n_joints()), (m.format.as_str(), m.version, &m.features, 2));
    assert_eq!(back.training, m.training);
    for (a, b) in back.joints.iter().zip(&m.joints) {
        assert_eq!(a.support.len(), b.support.len());
        let fa: Vec<f64> = [a.c, a.gamma, a.epsilon, a.y_mean, a.y_std, a.bias]
            .into_iter()
            .chain(a.x_mean.clone())
            .chain(a.x_std.clone())
            .chain(a.coef.clone())
            .chain(a.support.concat())
            .collect();
        let fb: Vec<f64> = [b.c, b.gamma, b.epsilon, b.y_mean, b.y_std, b.bias]
            .into_iter()
            .chain(b.x_mean.clone())
            .chain(b.x_std.clone())
            .chain(b.coef.clone())
            .chain(b.support.concat())
            .collect();
        assert!(fa.iter().zip(&fb).all(|(x, y)| (x - y).abs() <= 1e-12 * y.abs().max(1.0)), "{fa:?} vs {fb:?}");
    }
    let x = [0.3, -0.2, 0.1];
    assert!((back.joints[0].predict(&x) - m.joints[0].predict(&x)).abs() < 1e-12);
    assert_eq!(back.joints[1].predict(&x), 0.25);
    std::fs::remove_dir_all(&dir).ok();
}

#[test]
fn broken_model_files_name_the_file_and_the_field() {
    let dir = std::env::temp_dir().join(format!("wf_svr_bad_{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let good = serde_json::to_value(small_model()).unwrap();
    type Corrupt = Box<dyn Fn(&mut serde_json::Value)>;
    let cases: Vec<(&str, Corrupt, &str)> = vec![
        (
            "no_gamma",
            Box::new(|v: &mut serde_json::Value| {
                v["joints"][0].as_object_mut().unwrap().remove("gamma");
            }),
            "gamma",
        ),
        (
            "short_sv",
            Box::new(|v: &mut serde_json::Value| v["joints"][0]["support"][0] = serde_json::json!([1.0, 2.0])),
            "joints[0].support[0]",
        ),
        ("coef_len", Box::new(|v: &mut serde_json::Value| v["joints"][1]["coef"] = serde_json::json!([1.0])), "joints[1].coef"),
        ("neg_gamma", Box::new(|v: &mut serde_json::Value| v["joints"][1]["gamma"] = serde_json::json!(-1.0)), "joints[1].gamma"),
        ("bad_std", Box::new(|v: &mut serde_json::Value| v["joints"][0]["x_std"][2] = serde_json::json!(0.0)), "joints[0].x_std[2]"),
        ("format", Box::new(|v: &mut serde_json::Value| v["format"] = serde_json::json!("xgboost")), "format"),
        ("features", Box::new(|v: &mut serde_json::Value| v["features"] = serde_json::json!(["q"])), "features"),
    ];
    for (name, edit, field) in cases {
        let mut v = good.clone();
        edit(&mut v);
        let path = dir.join(format!("{name}.json"));
        std::fs::write(&path, serde_json::to_string(&v).unwrap()).unwrap();
        let e = SvrModel::load(&path).unwrap_err();
        assert!(e.contains(&path.display().to_string()) && e.contains(field), "{name}: {e}");
    }
    let path = dir.join("truncated.json");
    std::fs::write(&path, "{\"format\": \"wrenchflow-svr\", \"vers").unwrap();
    let e = SvrModel::load(&path).unwrap_err();
    assert!(e.contains("truncated.json") && e.contains("line 1"), "{e}");
    // Through the registry: a missing file and a missing --model.
    let mut p = EstimatorParams::for_rate(1000.0);
    let e = estimator::build("svr", 2, &p).err().unwrap();
    assert!(e.contains("--model"), "{e}");
    p.model = Some(dir.join("nope.json"));
    let e = estimator::build("svr", 2, &p).err().unwrap();
    assert!(e.contains("nope.json"), "{e}");
    // A model for 2 joints on a 7-joint robot.
    let path = dir.join("good.json");
    small_model().save(&path).unwrap();
    p.model = Some(path);
    let e = estimator::build("svr", 7, &p).err().unwrap();
    assert!(e.contains("2 joints") && e.contains("good.json"), "{e}");
    std::fs::remove_dir_all(&dir).ok();
}

/// A synthetic Panda recording at 1 kHz: the commanded path a sum of sines, the position
/// error the response of a stiff position loop to a known external torque,
/// τ_ext = −k e + 0.5 tanh(4 q̇) (a nonlinear yield the regression has to learn).
fn synthetic_csv(seed: u64, seconds: f64, with_target: bool) -> (Vec<u8>, Vec<Vec<f64>>) {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let n = 7;
    let k = [600.0, 600.0, 600.0, 600.0, 400.0, 400.0, 100.0];
    let phase: Vec<f64> = (0..n).map(|_| rng.gen_range(0.0..std::f64::consts::TAU)).collect();
    let load_f: Vec<f64> = (0..n).map(|_| rng.gen_range(0.3..0.9)).collect();
    let mut s = String::from("t");
    let mut families = vec!["q", "qd", "tau"];
    if with_target {
        families.push("q_target");
    }
    families.push("tau_ext");
    for fam in families {
        for j in 1..=n {
            s += &format!(",{fam}_{j}");
        }
    }
    s += "\n";
    let rows = (seconds * 1000.0) as usize;
    let mut truth = vec![Vec::new(); n];
    let mut prev_q = vec![0.0; n];
    for r in 0..rows {
        let t = r as f64 * 1e-3;
        let mut q = vec![0.0; n];
        let mut qt = vec![0.0; n];
        for j in 0..n {
            qt[j] = 0.3 * (0.5 * t + phase[j]).sin();
            // External torque ~ a few N·m, slow; the error it makes: e = −τ/k (+ noise).
            // Stationary over the file, so the tail the test row uses looks like the rest.
            let e = 0.006 * (2.0 * std::f64::consts::PI * load_f[j] * t + phase[j]).sin();
            q[j] = qt[j] - e + rng.gen_range(-1e-5..1e-5);
        }
        s += &format!("{t}");
        let qd: Vec<f64> = (0..n).map(|j| if r == 0 { 0.0 } else { (q[j] - prev_q[j]) / 1e-3 }).collect();
        for v in q.iter().chain(&qd).chain(&vec![0.0; n]) {
            s += &format!(",{v}");
        }
        if with_target {
            for v in &qt {
                s += &format!(",{v}");
            }
        }
        for j in 0..n {
            let te = -k[j] * (qt[j] - q[j]) + 0.5 * (4.0 * qd[j]).tanh();
            truth[j].push(te);
            s += &format!(",{te}");
        }
        s += "\n";
        prev_q = q;
    }
    (s.into_bytes(), truth)
}

fn stage(robot: &Robot) -> ModelStage {
    ModelStage::new(Box::new(RigidBodyDynamics::new(robot)), ModelStageConfig::for_rate(1000.0)).unwrap()
}

fn replay(name: &str, bytes: &[u8]) -> ReplaySource {
    ReplaySource::from_csv_bytes(name, bytes, ReplayOptions { expected_joints: Some(7), ..Default::default() }).unwrap()
}

#[test]
fn trained_estimator_predicts_a_synthetic_recording() {
    let robot = Robot::load("panda").unwrap();
    let (train_csv, _) = synthetic_csv(1, 6.0, true);
    let rec = svr_train::collect("train.csv", &mut replay("train.csv", &train_csv), &mut stage(&robot)).unwrap();
    assert_eq!(rec.rows(), 6000);
    let o = TrainOptions { samples: 200, validation_samples: 300, particles: 4, iterations: 2, ..TrainOptions::default() };
    let mut calls = 0;
    let (model, report) = svr_train::train(std::slice::from_ref(&rec), &[], &o, &mut |_, _| calls += 1).unwrap();
    assert_eq!(calls, 7 * 4 * 3);
    assert_eq!(report.joints.len(), 7);
    for j in &report.joints {
        assert!(j.n_support <= 200 && j.n_support > 0, "joint {}: {} SVs", j.joint, j.n_support);
        assert!(j.test.r.unwrap() > 0.95, "joint {} test row {:?}", j.joint, j.test);
        assert!(j.c >= 0.1 && j.c <= 100.0 && j.gamma >= 0.01 && j.gamma <= 1.0);
    }
    // The bar's figure: joint 7's load (k 100, 0.6 N·m) is a sixth of the others' (k 400–600),
    // so it does not count as carrying load; the others' mean R does.
    let (loaded, r) = report.load_carrying_r().unwrap();
    assert_eq!(loaded, vec![1, 2, 3, 4, 5, 6]);
    let want = report.joints[..6].iter().map(|j| j.test.r.unwrap()).sum::<f64>() / 6.0;
    assert!((r - want).abs() < 1e-12, "{r} vs {want}");
    let w = report.variance_weighted_r().unwrap();
    let rs: Vec<f64> = report.joints.iter().map(|j| j.test.r.unwrap()).collect();
    assert!(w >= rs.iter().cloned().fold(1.0, f64::min) && w <= rs.iter().cloned().fold(-1.0, f64::max), "{w} {rs:?}");
    // Deterministic: the same call gives the same model.
    let (again, _) = svr_train::train(&[rec], &[], &o, &mut |_, _| {}).unwrap();
    assert_eq!(again, model);

    // The estimator through the graph's data path on a recording it has not seen.
    let (test_csv, truth) = synthetic_csv(2, 3.0, true);
    let pipeline = || {
        let est = estimator::svr::SvrEstimator::from_model(7, &model).unwrap();
        Pipeline::new(
            "panda",
            Box::new(RigidBodyDynamics::new(&robot)),
            ModelStageConfig::for_rate(1000.0),
            Box::new(est),
            "svr",
            DampingConfig::default(),
            CollisionRule::default(),
        )
        .unwrap()
    };
    let (rows, rejected) = pipeline().run(&mut replay("test.csv", &test_csv)).unwrap();
    assert!(rejected.is_empty(), "{rejected:?}");
    for j in 0..7 {
        let est: Vec<f64> = rows.iter().map(|r| r.tau_ext[j]).collect();
        let m = wrenchflow_offline::eval::metrics::compute(&truth[j], &est);
        assert!(m.r.unwrap() > 0.95, "joint {}: {m:?}", j + 1);
    }

    // Without a commanded position the estimator refuses each sample by name.
    let (no_target, _) = synthetic_csv(3, 0.1, false);
    let (rows, rejected) = pipeline().run(&mut replay("nt.csv", &no_target)).unwrap();
    assert!(rows.is_empty() && !rejected.is_empty());
    assert!(rejected[0].contains("q_cmd"), "{}", rejected[0]);
    // And training refuses such a file, naming it and the columns.
    let e = svr_train::collect("nt.csv", &mut replay("nt.csv", &no_target), &mut stage(&robot)).unwrap_err();
    assert!(e.contains("nt.csv") && e.contains("q_target"), "{e}");
}
