//! The cost against state dimension (docs/bench-dimension.md): on generated linear plants
//! (core/src/plant/linear_gen.rs, seed 1) of n = 2, 4, 8, 12, 16 states, one controller step
//! for the paper trigger (nested critic learning on the interval held) and the predictive
//! trigger (pi critic), each `on_sample` at x0 on a fresh clone of the controller
//! `Setup::build` made; one RK4 step of the plant; and `train`, policy iteration of the `pi`
//! critic over `kairos train`'s defaults (1000 states, LQR initial policy, ξ = 1e-9).
//!
//! Short by default (10–20 samples, ≈ 1 s each): `cargo bench -p kairos-bench --bench dimension`
//! takes about two minutes on 2 cores.

use std::hint::black_box;
use std::time::Duration;

use criterion::{criterion_group, criterion_main, BatchSize, BenchmarkId, Criterion};
use kairos_core::critic::CriticLaw;
use kairos_core::plant::linear_gen::LinearPlant;
use kairos_core::sim::{rk4_step, Rk4Scratch};
use kairos_core::train::{policy_iteration, InitPolicy, TrainOptions};
use kairos_core::trigger::TriggerKind;
use kairos_core::{Plant, RunConfig, Setup};

/// The state dimensions measured.
const DIMS: [usize; 5] = [2, 4, 8, 12, 16];

fn plant(n: usize) -> Plant {
    LinearPlant::generate(n, 1)
        .and_then(|p| p.plant())
        .expect("a generated plant builds")
}

fn setup(n: usize, trigger: TriggerKind, critic: CriticLaw) -> Setup {
    let mut cfg = RunConfig::new(format!("linear-n{n}"));
    cfg.trigger = Some(trigger);
    cfg.critic = Some(critic);
    Setup::build_with(&cfg, plant(n)).expect("a generated plant sets up")
}

fn controller_step(c: &mut Criterion) {
    let mut g = c.benchmark_group("dim on_sample");
    g.sample_size(20)
        .measurement_time(Duration::from_secs(1))
        .warm_up_time(Duration::from_millis(300));
    for (name, trigger, critic) in [
        ("paper (nested)", TriggerKind::Paper, CriticLaw::Nested),
        ("predictive (pi)", TriggerKind::Predictive, CriticLaw::Pi),
    ] {
        for n in DIMS {
            let s = setup(n, trigger, critic);
            let x0 = s.plant.x0.clone();
            // The first sample at t = 0 and, for the learning critic, a second one 50 ms later
            // that updates it over the interval held.
            let mut warm = s.controller.clone();
            warm.on_sample(0.0, &x0);
            // The predictive step integrates the model over the interval it predicts: its
            // length is the step's work (docs/bench-dimension.md divides by it).
            let steps = warm.clone().on_sample(0.05, &x0).interval_steps;
            eprintln!("dim on_sample {name} n {n}: interval {steps} steps");
            g.bench_with_input(BenchmarkId::new(name, n), &n, |b, _| {
                b.iter_batched(
                    || warm.clone(),
                    |mut ctl| ctl.on_sample(black_box(0.05), black_box(&x0)),
                    BatchSize::SmallInput,
                )
            });
        }
    }
    g.finish();
}

fn rk4(c: &mut Criterion) {
    let mut g = c.benchmark_group("dim rk4_step");
    g.sample_size(20)
        .measurement_time(Duration::from_secs(1))
        .warm_up_time(Duration::from_millis(300));
    for n in DIMS {
        let p = plant(n);
        let u = vec![0.1; p.m];
        let mut s = Rk4Scratch::default();
        let mut x = p.x0.clone();
        g.bench_with_input(BenchmarkId::new("dt 1 ms, u held", n), &n, |b, _| {
            b.iter(|| {
                rk4_step(&p, black_box(&mut x), black_box(&u), 1e-3, &mut s);
                if !x[0].is_finite() || x[0].abs() > 1e3 {
                    x.copy_from_slice(&p.x0);
                }
            })
        });
    }
    g.finish();
}

fn train(c: &mut Criterion) {
    let mut g = c.benchmark_group("dim train");
    g.sample_size(10)
        .measurement_time(Duration::from_secs(2))
        .warm_up_time(Duration::from_millis(300));
    for n in DIMS {
        let s = setup(n, TriggerKind::Predictive, CriticLaw::Pi);
        let opts = TrainOptions {
            half: s.region.clone(),
            states: 1000,
            max_iterations: 50,
            tolerance: 1e-9,
            seed: 1,
            init: InitPolicy::Auto,
            w0: vec![0.0; s.basis.len()],
        };
        g.bench_with_input(BenchmarkId::new("pi, 1000 states", n), &n, |b, _| {
            b.iter(|| {
                policy_iteration(&s.plant, &s.basis, black_box(&opts))
                    .expect("trains")
                    .iterations
            })
        });
    }
    g.finish();
}

criterion_group!(benches, controller_step, rk4, train);
criterion_main!(benches);
