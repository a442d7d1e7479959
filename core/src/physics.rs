//! The world seam: what the actuator drives. The actuator keeps everything it does for the
//! loop — commands, the zero-order hold, deadlines, the safe state, latency — and hands the
//! plant's evolution to a [`Physics`]: the built-in fixed-step RK4 [`Integrator`] (the default,
//! core/src/integrate.rs), or another world (an external process, a physics engine, a hardware
//! driver) that implements the same few calls. docs/architecture.md, "The world seam".

use crate::integrate::{Integrator, IntegratorState};
use crate::trace::{advance_traced, StateTrace};

/// A plant the actuator holds an input on and reads the state of, on the integration grid of
/// `dt_s` (plant time is `step() · dt_s()`).
pub trait Physics {
    /// Integration steps taken since plant time 0.
    fn step(&self) -> u64;
    /// The integration step, s.
    fn dt_s(&self) -> f64;
    /// Plant time now, s.
    fn t_s(&self) -> f64 {
        self.step() as f64 * self.dt_s()
    }
    /// The state now.
    fn x(&self) -> &[f64];
    /// ∫x dt and ∫x xᵀ dt since plant time 0 (empty when the critic does not learn by irl).
    fn moments(&self) -> &[f64];
    /// ∫ xᵀQx + uᵀRu dt so far.
    fn cost(&self) -> f64;
    /// First t after which ‖x‖ stayed within the settling band, if it has.
    fn settling_time_s(&self) -> Option<f64>;
    /// The step at which the state diverged (the plant then no longer moves).
    fn diverged_at(&self) -> Option<u64>;
    /// The largest ‖x‖ reached so far.
    fn peak_norm(&self) -> f64;
    /// Hold `u` for `steps` steps (fewer if the state diverges), recording the state rows of
    /// `trace` as it goes; false if it diverged.
    fn hold(&mut self, u: &[f64], steps: u64, trace: Option<&mut StateTrace>) -> bool;
    /// Everything needed to continue from here (a checkpoint).
    fn snapshot(&self) -> IntegratorState;
    /// Continue from a snapshot.
    fn restore(&mut self, s: &IntegratorState);
    /// What went wrong in the world since last asked (an external world: a state refused, the
    /// world gone); the actuator goes safe and says why. The built-in world: never.
    fn take_trouble(&mut self) -> Option<Trouble> {
        None
    }
    /// Whether the plant must never run ahead of the wall clock (an external world in
    /// realtime is stepped as plant time passes; the built-in one may be integrated ahead to
    /// the next sample, whose input is already known).
    fn paced(&self) -> bool {
        false
    }
    /// The input held from now on answers the sample published at `t_sample_pub_ns` (wall ns):
    /// an external world measures sample → input applied in the world from it.
    fn input_from(&mut self, _t_sample_pub_ns: u64) {}
    /// Whether the world is there to take an input (an external world may be away, between
    /// its death and its restart). The built-in world: always.
    fn present(&self) -> bool {
        true
    }
    /// Realtime: plant time 0 is the wall instant `epoch_ns` (CLOCK_MONOTONIC); an external
    /// world paces itself from it.
    fn anchor(&mut self, _epoch_ns: u64) {}
}

/// Why a world could not take a step as asked.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum Trouble {
    /// It published a state that is not finite (or of another dimension): refused, the state
    /// stays the last good one.
    Refused,
    /// It is gone, or stopped answering: the plant can no longer move.
    Lost(String),
    /// It is gone and may come back (its supervisor restarts it): the plant holds still
    /// until it does ([`Physics::present`]).
    Away(String),
    /// A termination request came while waiting for it.
    Terminated,
}

/// The built-in world: kairos's own RK4 integration of the plant's equations.
impl Physics for Integrator {
    fn step(&self) -> u64 {
        Integrator::step(self)
    }
    fn dt_s(&self) -> f64 {
        Integrator::dt_s(self)
    }
    fn t_s(&self) -> f64 {
        Integrator::t_s(self)
    }
    fn x(&self) -> &[f64] {
        Integrator::x(self)
    }
    fn moments(&self) -> &[f64] {
        Integrator::moments(self)
    }
    fn cost(&self) -> f64 {
        Integrator::cost(self)
    }
    fn settling_time_s(&self) -> Option<f64> {
        Integrator::settling_time_s(self)
    }
    fn diverged_at(&self) -> Option<u64> {
        Integrator::diverged_at(self)
    }
    fn peak_norm(&self) -> f64 {
        Integrator::peak_norm(self)
    }
    fn hold(&mut self, u: &[f64], steps: u64, trace: Option<&mut StateTrace>) -> bool {
        advance_traced(self, u, steps, trace)
    }
    fn snapshot(&self) -> IntegratorState {
        Integrator::snapshot(self)
    }
    fn restore(&mut self, s: &IntegratorState) {
        Integrator::restore(self, s)
    }
}

#[cfg(test)]
mod tests {
    use std::sync::Arc;

    use super::*;
    use crate::plant::Plant;

    /// Driving the integrator through the seam is driving it directly, bit for bit.
    #[test]
    fn the_builtin_world_through_the_seam_is_the_integrator_itself() {
        let p = Arc::new(Plant::load("pendulum").unwrap());
        let mut a = Integrator::starting_at(Arc::clone(&p), 1e-3, None);
        let mut b = a.clone();
        let w: &mut dyn Physics = &mut a;
        assert!(w.hold(&[0.3], 250, None));
        assert!(advance_traced(&mut b, &[0.3], 250, None));
        assert_eq!(w.x(), b.x());
        assert_eq!(w.step(), 250);
        assert_eq!(w.cost().to_bits(), b.cost().to_bits());
        assert_eq!(w.t_s(), b.t_s());
    }

    /// Steps another world took, fed in state by state, are kept as the integrator keeps its
    /// own: the same states and step, the cost by the trapezoid within 1e-5 of RK4's own
    /// quadrature, the moments likewise; a refused state keeps the last one and time passes.
    #[test]
    fn steps_taken_elsewhere_are_accounted_as_the_integrators_own() {
        use crate::integrate::{rk4_step, Rk4Scratch};
        let p = Arc::new(Plant::load("pendulum").unwrap());
        let mut own = Integrator::starting_at(Arc::clone(&p), 1e-3, None).with_moments();
        let mut fed = own.clone();
        let mut x = own.x().to_vec();
        let mut s = Rk4Scratch::default();
        for k in 0..2000 {
            let u = [0.5 - 0.001 * k as f64];
            rk4_step(&p, &mut x, &u, 1e-3, &mut s);
            own.advance(&u, 1);
            fed.take_step(Some(&x), &u);
        }
        assert_eq!(fed.x(), own.x());
        assert_eq!(fed.step(), 2000);
        let rel = |a: f64, b: f64| (a - b).abs() / b.abs().max(1e-12);
        assert!(rel(fed.cost(), own.cost()) < 1e-5, "{} vs {}", fed.cost(), own.cost());
        for (a, b) in fed.moments().iter().zip(own.moments()) {
            assert!((a - b).abs() < 1e-5 * b.abs().max(1e-3), "{a} vs {b}");
        }
        let before = fed.x().to_vec();
        fed.take_step(None, &[0.0]);
        assert_eq!((fed.x(), fed.step()), (&before[..], 2001));
    }
}
