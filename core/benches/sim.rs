//! Micro- and whole-run benchmarks of the numerics (criterion):
//! a 50 s pendulum run, policy iteration, one controller step, one RK4 step.
//!
//! `cargo bench -p kairos-core --bench sim`

use std::hint::black_box;

use criterion::{criterion_group, criterion_main, Criterion};
use kairos_core::basis::Basis;
use kairos_core::critic::CriticLaw;
use kairos_core::sim::{rk4_step, Rk4Scratch};
use kairos_core::train::{policy_iteration, InitPolicy, TrainOptions};
use kairos_core::trigger::TriggerKind;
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

fn controller_step(c: &mut Criterion) {
    let mut cfg = RunConfig::new("pendulum");
    cfg.trigger = Some(TriggerKind::Predictive);
    cfg.critic = Some(CriticLaw::Pi);
    let setup = Setup::build(&cfg).unwrap();
    // At x0 the threshold fails after a few tens of model steps; near the origin the
    // prediction runs to the 2 s heartbeat (2000 RK4 steps).
    for (name, x) in [("x0", [1.0, -1.0]), ("near origin, heartbeat", [1e-4, -1e-4])] {
        let mut ctl = setup.controller.clone();
        c.bench_function(&format!("on_sample predictive (pi), {name}"), |b| {
            b.iter(|| black_box(ctl.on_sample(0.0, black_box(&x)).interval_steps))
        });
    }
    // The paper trigger with the nested critic learning on 50 ms of held data.
    let setup = Setup::build(&RunConfig::new("pendulum")).unwrap();
    let mut ctl = setup.controller.clone();
    let mut t = 0.0;
    c.bench_function("on_sample paper (nested critic, 50 ms held)", |b| {
        b.iter(|| {
            t += 0.05;
            black_box(ctl.on_sample(t, black_box(&[0.3, -0.2])).interval_steps)
        })
    });
}

fn rk4(c: &mut Criterion) {
    let plant = Plant::pendulum();
    let mut s = Rk4Scratch::default();
    let mut x = [1.0, -1.0];
    c.bench_function("rk4_step pendulum", |b| {
        b.iter(|| {
            rk4_step(&plant, black_box(&mut x), black_box(&[0.1]), 1e-3, &mut s);
            if !x[0].is_finite() || x[0].abs() < 1e-6 {
                x = [1.0, -1.0];
            }
        })
    });
}

criterion_group!(benches, sim, train, controller_step, rk4);
criterion_main!(benches);
