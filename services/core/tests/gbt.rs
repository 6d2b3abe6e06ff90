//! Gradient-boosted trees (paper 003): training fits a known function, deterministic;
//! the XGBoost import reproduces XGBoost's own predictions; save/load round-trips; broken
//! files fail with the file and field named; the learned dynamics models keep the
//! identity τ_model = M q̈ + C q̇ + g + τ_friction and learn a residual.
use std::path::PathBuf;

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use wrenchflow_core::dynamics::{DynamicsModel, DynamicsTerms, LearnedDynamics, LearnedMode, RigidBodyDynamics};
use wrenchflow_core::learn::gbt::{self, Dataset, Fit, GbtModel, GbtOptions, Target};
use wrenchflow_core::model::Robot;

fn fixture(name: &str) -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("tests/fixtures/gbt").join(name)
}

/// y = 3 sin(x0) + 0.5 x2 + 0.8 sign(x2) − x1 x3: smooth, a step (Coulomb-like) and an
/// interaction, on 4 inputs.
fn truth(x: &[f64]) -> f64 {
    3.0 * x[0].sin() + 0.5 * x[2] + 0.8 * x[2].signum() - x[1] * x[3]
}

fn sample(m: usize, seed: u64) -> (Vec<f64>, Vec<f64>) {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let x: Vec<f64> = (0..m * 4).map(|_| rng.gen_range(-2.0..2.0)).collect();
    let y = x.chunks(4).map(truth).collect();
    (x, y)
}

fn small_opts() -> GbtOptions {
    GbtOptions { n_trees: 150, max_depth: 4, learning_rate: 0.2, min_child_weight: 2.0, subsample: 0.8, ..Default::default() }
}

#[test]
fn trees_fit_a_known_function_on_held_out_points() {
    let (x, y) = sample(3000, 1);
    let e = gbt::train(&Dataset { n_inputs: 4, x: &x, y: &y }, &small_opts()).unwrap();
    let (xt, yt) = sample(1000, 2);
    let p: Vec<f64> = xt.chunks(4).map(|r| e.predict(r)).collect();
    let fit = Fit::of(&p, &yt);
    // The target's spread is ≈ 2.6; the trees must explain almost all of it.
    assert!(fit.rms_target > 2.0, "{fit:?}");
    assert!(fit.rmse < 0.35, "held-out RMSE {fit:?}");
    assert!(fit.r > 0.99, "held-out R {fit:?}");
}

#[test]
fn training_is_deterministic_and_the_seed_matters() {
    let (x, y) = sample(800, 3);
    let d = Dataset { n_inputs: 4, x: &x, y: &y };
    let o = GbtOptions { n_trees: 30, ..small_opts() };
    let a = gbt::train(&d, &o).unwrap();
    let b = gbt::train(&d, &o).unwrap();
    assert_eq!(a, b);
    let c = gbt::train(&d, &GbtOptions { seed: 9, ..o }).unwrap();
    assert_ne!(a, c, "subsample 0.8 with another seed must draw other rows");
}

#[test]
fn bad_options_and_data_are_errors() {
    let (x, mut y) = sample(50, 4);
    let d = Dataset { n_inputs: 4, x: &x, y: &y };
    let e = gbt::train(&d, &GbtOptions { max_depth: 0, ..small_opts() }).unwrap_err();
    assert!(e.contains("max_depth"), "{e}");
    let e = gbt::train(&d, &GbtOptions { subsample: 1.5, ..small_opts() }).unwrap_err();
    assert!(e.contains("subsample"), "{e}");
    y[7] = f64::NAN;
    let e = gbt::train(&Dataset { n_inputs: 4, x: &x, y: &y }, &small_opts()).unwrap_err();
    assert!(e.contains("target row 7"), "{e}");
}

/// Reads the fixture's inputs and XGBoost's predictions.
fn xgboost_cases() -> Vec<([f64; 4], [f64; 2])> {
    let text = std::fs::read_to_string(fixture("xgboost_2x4.csv")).unwrap();
    text.lines()
        .skip(1)
        .map(|l| {
            let v: Vec<f64> = l.split(',').map(|s| s.parse().unwrap()).collect();
            ([v[0], v[1], v[2], v[3]], [v[4], v[5]])
        })
        .collect()
}

#[test]
fn xgboost_import_matches_xgboosts_predictions() {
    let m = GbtModel::load(&fixture("xgboost_2x4.json")).unwrap();
    assert_eq!((m.n_inputs, m.n_outputs(), m.n_trees()), (4, 2, 24));
    assert_eq!(m.target, Target::Unspecified);
    let cases = xgboost_cases();
    assert_eq!(cases.len(), 30);
    let mut out = [0.0; 2];
    let mut worst: f64 = 0.0;
    for (x, want) in &cases {
        m.predict_into(x, &mut out);
        for j in 0..2 {
            worst = worst.max((out[j] - want[j]).abs());
        }
    }
    assert!(worst <= 1e-6, "largest difference from XGBoost {worst:e}");
}

#[test]
fn save_load_round_trip_is_exact() {
    let (x, y) = sample(500, 5);
    let e = gbt::train(&Dataset { n_inputs: 4, x: &x, y: &y }, &GbtOptions { n_trees: 20, ..small_opts() }).unwrap();
    let imported = GbtModel::load(&fixture("xgboost_2x4.json")).unwrap();
    let dir = std::env::temp_dir().join(format!("wf_gbt_rt_{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    for (k, m) in
        [GbtModel { n_inputs: 4, outputs: vec![e.clone(), e], target: Target::Residual, meta: serde_json::json!({"k": 1}) }, imported]
            .into_iter()
            .enumerate()
    {
        let p = dir.join(format!("m{k}.json"));
        m.save(&p).unwrap();
        let back = GbtModel::load(&p).unwrap();
        assert_eq!(back, m);
    }
    std::fs::remove_dir_all(&dir).ok();
}

#[test]
fn broken_models_name_the_file_and_field() {
    let good = std::fs::read_to_string(fixture("xgboost_2x4.json")).unwrap();
    let cases = [
        (good.replacen("\"left_children\":[1,", "\"left_children\":[0,", 1), "trees[0].left[0] = 0"),
        (good.replacen("\"reg:squarederror\"", "\"binary:logistic\"", 1), "learner.objective.name"),
        (good.replacen("\"split_indices\":[0,", "\"split_indices\":[9,", 1), "trees[0].split_feature[0] = 9"),
        (
            good.replacen("\"num_feature\":\"4\",\"num_target\"", "\"num_feature\":\"x\",\"num_target\"", 1),
            "learner_model_param.num_feature",
        ),
        (good[..good.len() / 2].to_string(), "not JSON"),
    ];
    for (text, want) in cases {
        assert_ne!(text, good, "the fixture changed: {want}");
        let e = GbtModel::from_json_str("m.json", &text).err().unwrap_or_else(|| panic!("{want}: loaded"));
        assert!(e.starts_with("m.json: ") && e.contains(want), "{want:?} not in {e:?}");
    }
    // wrenchflow's own format.
    let (x, y) = sample(200, 6);
    let e = gbt::train(&Dataset { n_inputs: 4, x: &x, y: &y }, &GbtOptions { n_trees: 3, ..small_opts() }).unwrap();
    let m = GbtModel { n_inputs: 4, outputs: vec![e], target: Target::Torque, meta: serde_json::Value::Null };
    let p = std::env::temp_dir().join(format!("wf_gbt_broken_{}.json", std::process::id()));
    m.save(&p).unwrap();
    let text = std::fs::read_to_string(&p).unwrap();
    std::fs::write(&p, text.replacen("\"n_inputs\":4", "\"n_inputs\":2", 1)).unwrap();
    let e = GbtModel::load(&p).unwrap_err();
    assert!(e.contains(&p.display().to_string()) && e.contains("split_feature"), "{e}");
    std::fs::write(&p, text.replacen("\"target\":\"torque\"", "\"tagret\":\"torque\"", 1)).unwrap();
    let e = GbtModel::load(&p).unwrap_err();
    assert!(e.contains("target"), "{e}");
    let e = GbtModel::load(&PathBuf::from("/nonexistent/m.json")).unwrap_err();
    assert!(e.contains("/nonexistent/m.json"), "{e}");
    std::fs::remove_file(&p).ok();
}

/// A learned residual on the UR5: the trees learn a friction-like torque the rigid body
/// lacks, `rnea+gbt` adds it in τ_friction, β and τ_model alike; `gbt` on the full torque
/// makes τ_model the trees' own output. Both keep M, J and p of the rigid body.
#[test]
fn learned_dynamics_fill_every_term_consistently() {
    let robot = Robot::load("ur5").unwrap();
    let n = robot.model.nv;
    let extra = |q: &[f64], qd: &[f64]| -> Vec<f64> { (0..n).map(|j| 2.0 * qd[j].tanh() + 0.5 * q[j].cos()).collect() };
    let mut rigid = RigidBodyDynamics::new(&robot);
    let mut rng = ChaCha8Rng::seed_from_u64(11);
    let m = 3000;
    let mut x = Vec::with_capacity(m * 2 * n);
    let mut ys = vec![Vec::with_capacity(m); n];
    let mut yfull = vec![Vec::with_capacity(m); n];
    let mut terms = DynamicsTerms::new(n);
    let zero = vec![0.0; n];
    for _ in 0..m {
        let q: Vec<f64> = (0..n).map(|_| rng.gen_range(-2.0..2.0)).collect();
        let qd: Vec<f64> = (0..n).map(|_| rng.gen_range(-1.0..1.0)).collect();
        rigid.compute(&q, &qd, &zero, &mut terms);
        let e = extra(&q, &qd);
        for j in 0..n {
            ys[j].push(e[j]);
            yfull[j].push(terms.tau_model[j] + e[j]);
        }
        x.extend(q);
        x.extend(qd);
    }
    let o = GbtOptions { n_trees: 120, max_depth: 5, learning_rate: 0.2, ..Default::default() };
    let fit = |y: &Vec<Vec<f64>>| -> Vec<gbt::Ensemble> {
        y.iter().map(|yj| gbt::train(&Dataset { n_inputs: 2 * n, x: &x, y: yj }, &o).unwrap()).collect()
    };
    let residual = GbtModel { n_inputs: 2 * n, outputs: fit(&ys), target: Target::Residual, meta: serde_json::Value::Null };
    let full = GbtModel { n_inputs: 2 * n, outputs: fit(&yfull), target: Target::Torque, meta: serde_json::Value::Null };

    // The wrong mode is refused, naming the source.
    let e = LearnedDynamics::new(&robot, residual.clone(), LearnedMode::Full, "r.json").err().unwrap();
    assert!(e.contains("r.json") && e.contains("rnea+gbt"), "{e}");
    let e = LearnedDynamics::new(&Robot::load("panda").unwrap(), residual.clone(), LearnedMode::Residual, "r.json").err().unwrap();
    assert!(e.contains("n_inputs"), "{e}");

    let mut res = LearnedDynamics::new(&robot, residual, LearnedMode::Residual, "r").unwrap();
    let mut gb = LearnedDynamics::new(&robot, full.clone(), LearnedMode::Full, "f").unwrap();
    assert_eq!((res.name(), gb.name()), ("rnea+gbt", "gbt"));
    let (mut tr, mut tg) = (DynamicsTerms::new(n), DynamicsTerms::new(n));
    let mut err_res: f64 = 0.0;
    let mut err_rigid: f64 = 0.0;
    for _ in 0..200 {
        let q: Vec<f64> = (0..n).map(|_| rng.gen_range(-1.8..1.8)).collect();
        let qd: Vec<f64> = (0..n).map(|_| rng.gen_range(-0.9..0.9)).collect();
        let qdd: Vec<f64> = (0..n).map(|_| rng.gen_range(-1.0..1.0)).collect();
        rigid.compute(&q, &qd, &qdd, &mut terms);
        res.compute(&q, &qd, &qdd, &mut tr);
        gb.compute(&q, &qd, &qdd, &mut tg);
        let e = extra(&q, &qd);
        let mut xin = q.clone();
        xin.extend(&qd);
        let mut yf = vec![0.0; n];
        full.predict_into(&xin, &mut yf);
        for j in 0..n {
            // The rigid body's inertial and kinematic terms are untouched.
            assert_eq!(tr.momentum[j], terms.momentum[j]);
            assert_eq!(tg.gravity[j], terms.gravity[j]);
            // One correction in three places.
            let c = tr.tau_model[j] - terms.tau_model[j];
            assert!((tr.tau_friction[j] - terms.tau_friction[j] - c).abs() < 1e-12);
            assert!((tr.beta[j] - terms.beta[j] - c).abs() < 1e-12);
            // gbt: τ_model is the trees' torque.
            assert!((tg.tau_model[j] - yf[j]).abs() < 1e-9, "{} vs {}", tg.tau_model[j], yf[j]);
            err_res = err_res.max((c - e[j]).abs());
            err_rigid = err_rigid.max(e[j].abs());
        }
        assert_eq!(tr.jacobian, terms.jacobian);
        assert_eq!(tr.mass, terms.mass);
    }
    assert!(err_res < 0.3 && err_rigid > 1.5, "learned residual max error {err_res}, residual itself up to {err_rigid}");
}
