//! How a finished run ended, judged from its state: a run that did not diverge can still have
//! failed to stabilise the plant (a pole that fell over and lies at 4.5 rad, a cart that drove
//! off, a critic whose weights stayed zero): such a run is not `ok` (docs/method.md,
//! "Outcome").

use crate::linalg::vnorm;
use crate::world::World;

/// The `status` of a run that completed without diverging but did not stabilise the plant.
pub const NOT_STABILISED: &str = "not_stabilised";

/// Whether a run on `world` that ended at `final_state` stabilised the plant: it settled, or it
/// ended closer to the origin than the largest state it was given (x0, or a push).
pub fn stabilised(world: &World, final_state: &[f64], settled: bool) -> bool {
    if settled {
        return true;
    }
    let x0 = world.x0.as_deref().unwrap_or(&world.plant.x0);
    let given = world.pushes.iter().map(|p| vnorm(&p.dx)).fold(vnorm(x0), f64::max);
    // Written so that a NaN final state is not stabilised.
    vnorm(final_state) < given.max(1e-9)
}

/// The reason a not-stabilised run is given in its report.
pub fn describe(world: &World, final_state: &[f64]) -> String {
    let x0 = world.x0.as_deref().unwrap_or(&world.plant.x0);
    format!(
        "the state did not settle and ended at ‖x‖ = {:.3e}, no closer to the origin than it started (‖x0‖ = {:.3e})",
        vnorm(final_state),
        vnorm(x0)
    )
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::sync::Arc;

    fn pendulum() -> World {
        World::exact(&Arc::new(crate::plant::Plant::load("pendulum").unwrap()))
    }

    #[test]
    fn a_run_that_ends_farther_out_than_it_started_is_not_stabilised() {
        let w = pendulum();
        let far: Vec<f64> = w.plant.x0.iter().map(|v| v * 3.0 + 1.0).collect();
        let near: Vec<f64> = w.plant.x0.iter().map(|v| v * 0.5).collect();
        assert!(!stabilised(&w, &far, false));
        assert!(stabilised(&w, &near, false));
        assert!(stabilised(&w, &far, true));
        assert!(!stabilised(&w, &[f64::NAN, 0.0], false));
    }
}
