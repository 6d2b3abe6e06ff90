//! Cost per step of the Kalman filters (`ckf`, `akf`, paper 001) next to the momentum
//! observer and `direct`, on real model samples (2 s of the built-in simulator's free
//! motion, UR5 6 joints and Panda 7 joints, state n + 6 = 12 / 13), cycled with a
//! monotonic clock. Run: `cargo bench -p wrenchflow-offline --bench kalman`.
use criterion::{black_box, criterion_group, criterion_main, Criterion};
use wrenchflow_offline::drive::{DriveSample, DriveSource};
use wrenchflow_offline::dynamics::{ModelStage, ModelStageConfig, RigidBodyDynamics};
use wrenchflow_offline::estimator::{self, EstimatorInput, EstimatorOutput, EstimatorParams};
use wrenchflow_offline::model::Robot;
use wrenchflow_offline::msg::{Header, ModelSample};
use wrenchflow_offline::sim::{Scenario, Simulator};

fn samples(scenario: &str, robot: &Robot) -> Vec<ModelSample> {
    let mut sc = Scenario::load(scenario).expect("scenario");
    sc.duration_s = Some(2.0);
    let mut sim = Simulator::from_scenario(sc).expect("sim");
    let mut stage = ModelStage::new(Box::new(RigidBodyDynamics::new(robot)), ModelStageConfig::for_rate(1000.0)).expect("stage");
    let mut s = DriveSample::with_joints(robot.model.nv);
    let mut out = Vec::new();
    let mut seq = 0;
    while sim.next_sample(&mut s).expect("sample") {
        seq += 1;
        let js = s.to_joint_state(Header::source("bench", seq, 0, s.t), false);
        stage.step(s.t, &js.q, &js.qd).expect("step");
        out.push(stage.to_model_sample(js));
    }
    out
}

fn bench_robot(c: &mut Criterion, preset: &str, scenario: &str) {
    let robot = Robot::load(preset).expect("preset");
    let n = robot.model.nv;
    let ms = samples(scenario, &robot);
    let mut g = c.benchmark_group(format!("estimator_step/{preset}"));
    for algo in ["direct", "momentum", "ckf", "akf"] {
        let mut est = estimator::build(algo, n, &EstimatorParams::for_rate(1000.0)).expect("build");
        let mut out = EstimatorOutput::new(n);
        let mut k = 0usize;
        g.bench_function(algo, |b| {
            b.iter(|| {
                let m = &ms[k % ms.len()];
                let mut x = EstimatorInput::from_model_sample(m, n).expect("input");
                x.t = k as f64 * 1e-3;
                k += 1;
                est.step(&x, &mut out);
                black_box(out.tau_ext[0]);
            })
        });
    }
    g.finish();
}

fn benches(c: &mut Criterion) {
    bench_robot(c, "ur5", "free_motion");
    bench_robot(c, "panda", "panda_free_motion");
}

criterion_group!(kalman, benches);
criterion_main!(kalman);
