//! The bounded fuzz run of `cargo test` (fuzz/README.md): every committed corpus file of
//! every target of this crate, then a fixed number of seeded mutations of them, through
//! the entries the cargo-fuzz targets call (`wrenchflow_core::fuzz`). Fails on a panic, a
//! refusal without a message, a case slower than `fuzz::MAX_CASE_S`, and aborts naming the
//! case on an allocation above `fuzz::MAX_ALLOCATION`.

use std::path::PathBuf;
use std::time::Instant;

use prost::Message;
use wrenchflow_core::fuzz::{self, CappedAlloc};
use wrenchflow_core::msg;

#[global_allocator]
static ALLOC: CappedAlloc = CappedAlloc;

fn corpus_root() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../../fuzz/corpus")
}

/// Mutated cases per target: a few seconds each in a debug build. `WRENCHFLOW_FUZZ_CASES`
/// sets another count for a longer local run.
fn cases() -> usize {
    std::env::var("WRENCHFLOW_FUZZ_CASES").ok().and_then(|s| s.parse().ok()).unwrap_or(2000)
}

fn replay(name: &str) {
    let entry = fuzz::TARGETS.iter().find(|(n, _)| *n == name).expect("a target of this crate").1;
    let failures = PathBuf::from(env!("CARGO_TARGET_TMPDIR")).join("fuzz-failures");
    let t0 = Instant::now();
    let s = fuzz::replay(name, entry, &corpus_root().join(name), cases(), &failures).unwrap_or_else(|e| panic!("{e}"));
    eprintln!(
        "{name}: {} corpus files + {} mutations ({} refused), slowest case {:.3} s, {:.1} s in all",
        s.corpus_files,
        s.mutated_cases,
        s.refused,
        s.slowest_s,
        t0.elapsed().as_secs_f64()
    );
}

macro_rules! targets {
    ($($t:ident),* $(,)?) => {
        $(#[test] fn $t() { replay(stringify!($t)) })*

        #[test]
        fn every_target_is_replayed() {
            let names: Vec<&str> = fuzz::TARGETS.iter().map(|(n, _)| *n).collect();
            assert_eq!(names, [$(stringify!($t)),*]);
        }
    };
}

targets!(
    wire_joint_state,
    wire_model_sample,
    wire_ext_torque,
    wire_wrench,
    wire_control,
    urdf,
    robot_toml,
    params,
    kalman_calibration,
    ekf_calibration,
    gbt_model,
    svr_model,
);

/// Writes the generated seeds (encoded messages, a small model file) into the corpus:
/// `cargo test -p wrenchflow-core --test fuzz_corpus -- --ignored write_seeds`. The file
/// seeds (robots, URDFs, calibrations) are copies of the repository's own files.
#[test]
#[ignore = "writes the generated seeds into fuzz/corpus"]
fn write_seeds() {
    use wrenchflow_core::mapping;
    use wrenchflow_core::stage::{DynamicsStage, DynamicsStageArgs, EstimatorStage, EstimatorStageArgs, Stage, StageContext, Step};

    let write = |target: &str, file: &str, bytes: &[u8]| {
        let dir = corpus_root().join(target);
        std::fs::create_dir_all(&dir).unwrap();
        std::fs::write(dir.join(file), bytes).unwrap();
    };
    let robot = fuzz::preset("ur5").clone();
    let n = robot.n();
    let header = |seq: u64, epoch: u32| Some(msg::Header::source("ur5", seq, seq * 1_000_000, seq as f64 * 1e-3).with_epoch(epoch));
    let js = |seq: u64, epoch: u32| msg::JointState {
        header: header(seq, epoch),
        q: (0..n).map(|i| 0.1 + 0.2 * i as f64 + 1e-3 * seq as f64).collect(),
        qd: vec![1.0; n],
        tau: (0..n).map(|i| 5.0 - i as f64).collect(),
        q_cmd: vec![0.2; n],
        ..Default::default()
    };
    let states: Vec<_> = (1..=6).map(|k| js(k, 0)).collect();
    write("wire_joint_state", "stream.bin", &fuzz::encode_frames(&states));
    // A gap, a duplicate, a new epoch starting over, a sample without a header.
    let odd = [js(1, 0), js(2, 0), js(5, 0), js(5, 0), js(1, 1), msg::JointState { header: None, ..js(2, 1) }];
    write("wire_joint_state", "gap_dup_epoch.bin", &fuzz::encode_frames(&odd));

    let ctx = StageContext { robot: Some(robot.clone()), name: "ur5".into() };
    let mut dynamics = DynamicsStage::build(&DynamicsStageArgs::default(), &ctx).unwrap();
    let samples: Vec<msg::ModelSample> = states.iter().map(|s| dynamics.step(s.clone()).unwrap()).collect();
    let frames = fuzz::encode_frames(&samples);
    for (k, algo) in ["direct", "momentum", "ckf", "akf", "ekf"].iter().enumerate() {
        write("wire_model_sample", &format!("{algo}.bin"), &[&[k as u8][..], &frames].concat());
    }

    let mut estimator = EstimatorStage::build(&EstimatorStageArgs::default(), &ctx).unwrap();
    let exts: Vec<msg::ExternalTorque> = samples.iter().map(|m| estimator.step(m.clone()).unwrap()).collect();
    let frames = fuzz::encode_frames(&exts);
    write("wire_ext_torque", "pinv.bin", &[&[0u8][..], &frames].concat());
    write("wire_ext_torque", "prior.bin", &[&[1u8][..], &frames].concat());

    let wrenches: Vec<msg::Wrench> = exts
        .iter()
        .map(|x| {
            let mut w = mapping::wrench_sample(x, true, &Default::default()).unwrap();
            w.warmed_up = true;
            w
        })
        .collect();
    write("wire_wrench", "stream.bin", &fuzz::encode_frames(&wrenches));
    let mut push = wrenches.clone();
    for (k, w) in push.iter_mut().enumerate() {
        w.wrench[2] = -10.0 * k as f64;
    }
    write("wire_wrench", "push.bin", &fuzz::encode_frames(&push));

    let frame = |kind: u8, m: &dyn Fn() -> Vec<u8>| {
        let body = [&[kind][..], &m()].concat();
        let mut out = Vec::new();
        prost::encode_length_delimiter(body.len(), &mut out).unwrap();
        out.extend(body);
        out
    };
    let event = msg::SafetyEvent { time_ns: 5, cause: 1, detail: "|F| above".into(), values: vec![160.0], seq: 3, stop_id: 1 };
    let control = [
        frame(0, &|| {
            msg::SafetyState { mode: 0, stop_id: 0, acknowledged: true, force_limit: 140.0, ..Default::default() }.encode_to_vec()
        }),
        frame(3, &|| msg::JointCommand { header: header(1, 0), q: vec![0.1; n], qd: vec![0.0; n], source: "fuzz".into() }.encode_to_vec()),
        frame(1, &|| msg::StopCommand { stop_id: 1, stop: true, detail: "stop".into(), time_ns: 7, ..Default::default() }.encode_to_vec()),
        frame(2, &|| msg::StopAck { stop_id: 1, holding: true, time_ns: 8 }.encode_to_vec()),
        frame(0, &|| msg::SafetyState { mode: 1, stop_id: 1, last_event: Some(event.clone()), ..Default::default() }.encode_to_vec()),
        frame(4, &|| {
            msg::ActiveEstimator { active: "momentum".into(), previous: "ckf".into(), seq: 4, kind: 2, ..Default::default() }
                .encode_to_vec()
        }),
        frame(5, &|| {
            msg::Status { robot: "ur5".into(), stage: "dynamics".into(), instance: "main".into(), samples_in: 9, ..Default::default() }
                .encode_to_vec()
        }),
        frame(6, &|| b"wf/ur5/ext_torque/momentum".to_vec()),
        frame(7, &|| msg::Truth { header: header(2, 0), wrench: vec![0.0; 6], has_wrench: true, ..Default::default() }.encode_to_vec()),
        frame(1, &|| msg::StopCommand { stop_id: 1, stop: false, ..Default::default() }.encode_to_vec()),
    ]
    .concat();
    write("wire_control", "sequence.bin", &control);

    // A tiny SVR model of the file format (no support vectors), for a robot of two joints.
    let joint = wrenchflow_core::learn::svr::JointModel::constant(0.5, wrenchflow_core::learn::svr::FEATURES.len());
    let svr = wrenchflow_core::learn::svr::SvrModel::new(vec![joint.clone(), joint], serde_json::json!({"seed": 1}));
    write("svr_model", "constant_2.json", serde_json::to_string_pretty(&svr).unwrap().as_bytes());

    // A wrenchflow-format GBT model for the UR5's residual: one stump per joint.
    use wrenchflow_core::learn::gbt::{Ensemble, GbtModel, Precision, Target, Tree};
    let stump = |f: i64| Tree::from_arrays("stump", 2 * n, &[f, 0, 0], &[0.25, -1.0, 1.0], &[1, -1, -1], &[2, -1, -1], &[true; 3]).unwrap();
    let outputs = (0..n).map(|j| Ensemble { base_score: 0.1, trees: vec![stump(j as i64)], precision: Precision::F64 }).collect();
    let gbt = GbtModel { n_inputs: 2 * n, outputs, target: Target::Residual, meta: serde_json::json!({"seed": 1}) };
    let tmp = PathBuf::from(env!("CARGO_TARGET_TMPDIR")).join("gbt_ur5.json");
    gbt.save(&tmp).unwrap();
    write("gbt_model", "wrenchflow_ur5_residual.json", &std::fs::read(&tmp).unwrap());
}

fn corpus_file(target: &str, file: &str) -> Vec<u8> {
    std::fs::read(corpus_root().join(target).join(file)).unwrap()
}

/// What the fuzzers found (kept in the corpus as `crash-*`) is refused with an error that
/// names the field, not a panic or an allocation sized by the file.
#[test]
fn found_inputs_are_refused_with_a_message() {
    let e = fuzz::kalman_calibration(&corpus_file("kalman_calibration", "crash-period-huge.toml")).unwrap_err();
    assert!(e.contains("akf.period[0] = 9223372036854775807 samples: at most"), "{e}");
    let e = fuzz::gbt_model(&corpus_file("gbt_model", "crash-num-target-huge.json")).unwrap_err();
    assert!(e.contains("num_target: 1000000000000000000, at most"), "{e}");
    // A seq at u64::MAX, then again: the second is a duplicate, not an overflow.
    let e = fuzz::wire_joint_state(&corpus_file("wire_joint_state", "crash-seq-max.bin")).unwrap_err();
    assert!(!e.is_empty());
}
