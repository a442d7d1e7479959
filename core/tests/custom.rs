//! Rust dynamics plugged in through the `Dynamics` trait run like any other plant: the same
//! setup, policy iteration, trigger and simulator.

use std::sync::Arc;

use kairos_core::{simulate, ConfigError, Dynamics, Plant, RunConfig, Setup};

/// A damped oscillator with a state-dependent input gain, written in Rust.
#[derive(Debug)]
struct Oscillator {
    k: f64,
    c: f64,
}

impl Dynamics for Oscillator {
    fn n(&self) -> usize {
        2
    }
    fn m(&self) -> usize {
        1
    }
    fn f(&self, x: &[f64], out: &mut [f64]) {
        out[0] = x[1];
        out[1] = -self.k * x[0] - self.c * x[1];
    }
    fn g(&self, x: &[f64], out: &mut [f64]) {
        out[0] = 0.0;
        out[1] = 1.0 + 0.1 * x[0].cos();
    }
}

#[test]
fn a_rust_plant_trains_and_runs_to_the_origin() {
    let dynamics = Oscillator { k: 2.0, c: 0.5 };
    let mut xd = [0.0; 2];
    dynamics.xdot(&[0.0, 1.0], &[1.0], &mut xd);
    assert!(xd[0] == 1.0 && (xd[1] - (-0.5 + 1.1)).abs() < 1e-15, "{xd:?}");
    let plant = Plant::custom("oscillator", Arc::new(dynamics), vec![1.0, -1.0]).unwrap();
    let setup = Setup::build_with(&RunConfig::new("oscillator"), plant).unwrap();
    assert!(setup.train.is_some(), "a non-preset plant defaults to policy iteration");
    let mut ctl = setup.controller.clone();
    let r = simulate(&mut ctl, setup.sim);
    assert_eq!(r.status, "ok");
    assert!(r.final_state.iter().all(|v| v.abs() < 1e-2), "{:?}", r.final_state);
    assert!(
        r.samples > 1 && r.samples < 1000,
        "predictive by default: {}",
        r.samples
    );
}

#[derive(Debug)]
struct Singular;

impl Dynamics for Singular {
    fn n(&self) -> usize {
        1
    }
    fn m(&self) -> usize {
        1
    }
    fn f(&self, x: &[f64], out: &mut [f64]) {
        out[0] = -x[0] / x[0];
    }
    fn g(&self, _x: &[f64], out: &mut [f64]) {
        out[0] = 1.0;
    }
}

#[test]
fn a_rust_plant_singular_at_the_origin_is_refused() {
    match Plant::custom("singular", Arc::new(Singular), vec![1.0]) {
        Err(ConfigError::Invalid { field, reason }) => {
            assert_eq!(field, "f[0]");
            assert!(reason.contains("not finite"), "{reason}");
        }
        other => panic!("{other:?}"),
    }
}
