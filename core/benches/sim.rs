//! Whole-run benchmarks of the numerics (criterion): a 50 s pendulum run, policy iteration.
//! The per-sample hot paths (controller step, RK4 step) are in bench/benches/hot.rs.
//!
//! `cargo bench -p kairos-core --bench sim`

use std::hint::black_box;

use criterion::{criterion_group, criterion_main, Criterion};
use kairos_core::basis::Basis;
use kairos_core::train::{policy_iteration, InitPolicy, TrainOptions};
use kairos_core::{simulate, Plant, RunConfig, Setup};

fn sim(c: &mut Criterion) {
    // The default run: paper trigger δ = 0.7, nested critic learning at the samples,
    // 50 000 RK4 steps of 1 ms.
    let setup = Setup::build(&RunConfig::new("pendulum")).unwrap();
    c.bench_function("sim pendulum 50 s (paper, nested, RK4 1 ms)", |b| {
        b.iter(|| {
            let mut ctl = setup.controller.clone();
            black_box(simulate(&mut ctl, black_box(setup.sim)).samples)
        })
    });
}

fn train(c: &mut Criterion) {
    let plant = Plant::pendulum();
    let basis = Basis::quadratic(2);
    let opts = TrainOptions {
        half: vec![1.0, 1.0],
        states: 1000,
        max_iterations: 50,
        tolerance: 1e-9,
        seed: 1,
        init: InitPolicy::Auto,
        w0: plant.defaults.w0.clone(),
    };
    c.bench_function("train pendulum region 1, 1000 states", |b| {
        b.iter(|| black_box(policy_iteration(&plant, &basis, black_box(&opts)).unwrap().iterations))
    });
}

criterion_group!(benches, sim, train);
criterion_main!(benches);
