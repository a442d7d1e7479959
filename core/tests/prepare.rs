//! The critic update computed ahead of the sample (`Controller::prepare`, used by the
//! controller process while it waits for a scheduled sample) is bit-identical to the one
//! computed at the sample, and is only used for the instant it was prepared for.

use std::sync::Arc;

use kairos_core::sim::Integrator;
use kairos_core::{simulate, Controller, RunConfig, Setup};

/// Run a closed loop, calling `prepare(t_{k+1})` after every sample when `ahead`; return the
/// controller and the bit patterns of every input and weight vector seen.
fn closed_loop(setup: &Setup, ahead: bool) -> (Controller, Vec<u64>) {
    let mut ctl = setup.controller.clone();
    let plant = Arc::clone(ctl.plant());
    let (n, m) = (plant.n, plant.m);
    let dt = setup.sim.dt_s;
    let end = (setup.sim.t_end_s / dt).round() as u64;
    let mut integ = Integrator::new(Arc::clone(&plant), dt);
    let mut bits = Vec::new();
    while integ.step() < end {
        let step = integ.step();
        let x: Vec<f64> = integ.x().to_vec();
        let d = ctl.on_sample(step as f64 * dt, &x[..n]);
        if let Some(r) = d.refusal {
            // (The faithful law diverges on the pendulum: both runs must refuse alike.)
            bits.push(step);
            bits.push(r as u64);
            break;
        }
        bits.extend(d.u[..m].iter().map(|v| v.to_bits()));
        bits.extend(ctl.weights().iter().map(|v| v.to_bits()));
        let next = (step + d.interval_steps).min(end);
        if ahead {
            // As the sensor stamps it: step × dt.
            ctl.prepare(next as f64 * dt);
        }
        assert!(integ.advance(&d.u[..m], next - step));
    }
    (ctl, bits)
}

fn setup(plant: &str, critic: &str) -> Setup {
    let mut c = RunConfig::new(plant);
    c.critic = Some(critic.parse().expect("a critic law"));
    Setup::build(&c).expect("a preset")
}

#[test]
fn prepared_updates_are_bit_identical_and_all_used() {
    for (plant, critic) in [("pendulum", "nested"), ("pendulum", "faithful"), ("crane", "nested")] {
        let s = setup(plant, critic);
        let (plain, a) = closed_loop(&s, false);
        let (ahead, b) = closed_loop(&s, true);
        assert_eq!(a, b, "{plant}/{critic}: prepared run differs");
        assert_eq!(plain.prepared_used(), 0);
        // Every sample but the first (which has no interval behind it) used the prepared one.
        let sim = simulate(&mut s.controller.clone(), s.sim);
        assert_eq!(ahead.prepared_used(), sim.samples - 1, "{plant}/{critic}");
        // And the weights moved: the test compares learning, not a frozen critic.
        assert_ne!(ahead.weights(), s.controller.weights(), "{plant}/{critic}");
    }
}

#[test]
fn a_sample_at_another_instant_computes_afresh() {
    let s = setup("pendulum", "nested");
    let dt = s.sim.dt_s;
    let x0 = s.controller.plant().x0.clone();
    let mut a = s.controller.clone();
    let mut b = s.controller.clone();
    a.on_sample(0.0, &x0);
    b.on_sample(0.0, &x0);
    // b prepares for t = 0.05 s, but the sample comes at 0.07 s (e.g. a heartbeat).
    b.prepare(5.0 * dt);
    let x1 = [x0[0] * 0.9, x0[1] * 0.9];
    let da = a.on_sample(7.0 * dt, &x1);
    let db = b.on_sample(7.0 * dt, &x1);
    assert_eq!(b.prepared_used(), 0);
    assert_eq!(da.u[0].to_bits(), db.u[0].to_bits());
    assert_eq!(
        a.weights().iter().map(|v| v.to_bits()).collect::<Vec<_>>(),
        b.weights().iter().map(|v| v.to_bits()).collect::<Vec<_>>()
    );
    // New weights (set_weights, a resume) drop what was prepared from the old ones.
    b.prepare(9.0 * dt);
    b.set_weights(&[1.0, 0.0, 1.0]);
    b.on_sample(9.0 * dt, &x1);
    assert_eq!(b.prepared_used(), 0);
}
