//! Dynamics benchmarks: one call of each algorithm at a random state, for the UR5 and the
//! Panda presets. Run: `cargo bench -p wrenchflow-core --bench dynamics`; against Pinocchio
//! in the same run: `scripts/pinocchio_bench.sh` (docs/latency.md).
use criterion::{black_box, criterion_group, criterion_main, Criterion};
use nalgebra::DMatrix;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use wrenchflow_core::model::*;

/// A pool of random states, cycled through so the branch predictor and caches do not see
/// one repeated input.
struct States {
    q: Vec<Vec<f64>>,
    qd: Vec<Vec<f64>>,
    qdd: Vec<Vec<f64>>,
    k: usize,
}

impl States {
    fn new(model: &Model) -> Self {
        let mut rng = ChaCha8Rng::seed_from_u64(42);
        let n = model.nv;
        let mut gen = |lo: f64, hi: f64| -> Vec<Vec<f64>> { (0..64).map(|_| (0..n).map(|_| rng.gen_range(lo..hi)).collect()).collect() };
        States { q: gen(-3.0, 3.0), qd: gen(-2.0, 2.0), qdd: gen(-5.0, 5.0), k: 0 }
    }
    fn next(&mut self) -> usize {
        self.k = (self.k + 1) % self.q.len();
        self.k
    }
}

fn bench_robot(c: &mut Criterion, name: &str) {
    let robot = Robot::load(name).expect("preset loads");
    let model = &robot.model;
    let mut data = Data::new(model);
    let mut s = States::new(model);
    let mut jac = DMatrix::zeros(6, model.nv);
    let mut g = c.benchmark_group(name);
    g.bench_function("rnea", |b| {
        b.iter(|| {
            let k = s.next();
            black_box(rnea(model, &mut data, &s.q[k], &s.qd[k], &s.qdd[k])[0]);
        })
    });
    g.bench_function("crba", |b| {
        b.iter(|| {
            let k = s.next();
            black_box(crba(model, &mut data, &s.q[k])[(0, 0)]);
        })
    });
    g.bench_function("coriolis_matrix", |b| {
        b.iter(|| {
            let k = s.next();
            black_box(coriolis_matrix(model, &mut data, &s.q[k], &s.qd[k])[(0, 0)]);
        })
    });
    g.bench_function("forward_dynamics", |b| {
        b.iter(|| {
            let k = s.next();
            black_box(forward_dynamics(model, &mut data, &s.q[k], &s.qd[k], &s.qdd[k])[0]);
        })
    });
    g.bench_function("aba", |b| {
        b.iter(|| {
            let k = s.next();
            black_box(aba(model, &mut data, &s.q[k], &s.qd[k], &s.qdd[k])[0]);
        })
    });
    g.bench_function("frame_jacobian", |b| {
        b.iter(|| {
            let k = s.next();
            tool_jacobian(model, &mut data, &s.q[k], &mut jac);
            black_box(jac[(0, 0)]);
        })
    });
    g.finish();
}

fn dynamics(c: &mut Criterion) {
    bench_robot(c, "ur5");
    bench_robot(c, "panda");
}

criterion_group!(benches, dynamics);
criterion_main!(benches);
