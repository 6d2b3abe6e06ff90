//! Speed of the built-in simulator: 10 s of simulated time at a 1 kHz control period
//! (4 physics substeps per period) for a few scenarios.

use criterion::{criterion_group, criterion_main, Criterion};
use wrenchflow_offline::drive::{DriveSample, DriveSource};
use wrenchflow_offline::sim::{Scenario, Simulator};

fn ten_seconds(c: &mut Criterion) {
    let mut g = c.benchmark_group("sim_10s_1kHz");
    g.sample_size(10);
    for name in ["free_motion", "contact", "payload", "panda_collision"] {
        let mut sc = Scenario::load(name).unwrap();
        sc.duration_s = Some(10.0);
        // Exactly 10 s per iteration (rewind would re-run a pre-roll).
        sc.preroll_s = 0.0;
        let mut sim = Simulator::from_scenario(sc).unwrap();
        let mut out = DriveSample::default();
        g.bench_function(name, |b| {
            b.iter(|| {
                sim.rewind().unwrap();
                while sim.next_sample(&mut out).unwrap() {}
                out.t
            })
        });
    }
    g.finish();
}

criterion_group!(benches, ten_seconds);
criterion_main!(benches);
