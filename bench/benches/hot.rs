//! The loop's hot paths per sample: one controller step of the self-triggered predictive
//! trigger with the PI critic (`on_sample` on a fresh clone of the controller, as built by
//! `Setup::build`, so every iteration starts from the same state); the paper trigger's step
//! with the nested critic learning on 50 ms of held data, whole and split as the controller
//! process runs it (`prepare` while it waits, then what is left when the sample lands); and
//! one RK4 step of the plant the actuator integrates. (The whole-run benches are in
//! core/benches/sim.rs.)
//!
//! `cargo bench -p kairos-bench --bench hot`

use std::hint::black_box;

use criterion::{criterion_group, criterion_main, BatchSize, Criterion};
use kairos_core::critic::CriticLaw;
use kairos_core::sim::{rk4_step, Rk4Scratch};
use kairos_core::trigger::TriggerKind;
use kairos_core::{RunConfig, Setup};

fn controller_step(c: &mut Criterion) {
    let mut cfg = RunConfig::new("pendulum");
    cfg.trigger = Some(TriggerKind::Predictive);
    cfg.critic = Some(CriticLaw::Pi);
    let setup = Setup::build(&cfg).expect("the pendulum preset builds");
    // At x0 the prediction meets the threshold after a few tens of model steps; near the
    // origin it runs to the heartbeat.
    for (name, x) in [("x0", [1.0, -1.0]), ("near origin", [1e-4, -1e-4])] {
        c.bench_function(&format!("hot on_sample predictive (pi), {name}"), |b| {
            b.iter_batched(
                || setup.controller.clone(),
                |mut ctl| ctl.on_sample(black_box(0.0), black_box(&x)),
                BatchSize::SmallInput,
            )
        });
    }
}

fn paper_step_split(c: &mut Criterion) {
    let setup = Setup::build(&RunConfig::new("pendulum")).expect("the pendulum preset builds");
    let x = [0.3, -0.2];
    let mut ctl = setup.controller.clone();
    let mut t = 0.0;
    c.bench_function("hot on_sample paper (nested critic, 50 ms held)", |b| {
        b.iter(|| {
            t += 0.05;
            black_box(ctl.on_sample(t, black_box(&x)).interval_steps)
        })
    });
    let mut ctl = setup.controller.clone();
    ctl.on_sample(0.0, &x);
    c.bench_function("hot prepare (the critic's 50 ms update, ahead of the sample)", |b| {
        b.iter(|| ctl.prepare(black_box(0.05)))
    });
    // One prepare per step (PerIteration: a batch would prepare many and keep only the last).
    let ctl = std::cell::RefCell::new(setup.controller.clone());
    ctl.borrow_mut().on_sample(0.0, &x);
    let steps = std::cell::Cell::new(0u64);
    let mut t = 0.0;
    c.bench_function("hot on_sample paper after prepare (the work left at the sample)", |b| {
        b.iter_batched(
            || {
                t += 0.05;
                ctl.borrow_mut().prepare(t);
                t
            },
            |t| {
                steps.set(steps.get() + 1);
                black_box(ctl.borrow_mut().on_sample(t, black_box(&x)).interval_steps)
            },
            BatchSize::PerIteration,
        )
    });
    assert_eq!(
        ctl.borrow().prepared_used(),
        steps.get(),
        "every timed step used its prepared update"
    );
}

fn rk4(c: &mut Criterion) {
    let setup = Setup::build(&RunConfig::new("pendulum")).expect("the pendulum preset builds");
    let plant = setup.plant.clone();
    let dt = setup.sim.dt_s;
    let mut s = Rk4Scratch::default();
    let mut x = [1.0, -1.0];
    c.bench_function("hot rk4_step pendulum (dt 1 ms, u held)", |b| {
        b.iter(|| {
            rk4_step(&plant, black_box(&mut x), black_box(&[0.1]), dt, &mut s);
            if !x[0].is_finite() || x[0].abs() > 1e3 {
                x = [1.0, -1.0];
            }
        })
    });
}

criterion_group!(benches, controller_step, paper_step_split, rk4);
criterion_main!(benches);
