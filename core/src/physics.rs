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
}
