//! The traces of a run (`--out`): the state and input every few integration steps, and every
//! sampling instant with its input, planned interval and weights; and their CSV form. The
//! simulator records both; in the three-process loop the actuator records the states and the
//! controller the samples, with these same functions, so a virtual-clock demo writes the
//! very bytes `kairos sim --out` writes (docs/traces.md has the columns).

use serde::Serialize;

use crate::integrate::Integrator;

/// Integration steps between rows of `trace.csv` (10 ms of plant time at the default 1 ms step).
pub const EVERY_STEPS: u64 = 10;

/// One row of the state trace.
#[derive(Debug, Clone, Serialize)]
pub struct TraceRow {
    /// Plant time, s.
    pub t_s: f64,
    /// State.
    pub x: Vec<f64>,
    /// Input being held.
    pub u: Vec<f64>,
}

/// One sampling instant.
#[derive(Debug, Clone, Serialize)]
pub struct SampleRow {
    /// t_k, s.
    pub t_s: f64,
    /// x_k.
    pub x: Vec<f64>,
    /// u_k.
    pub u: Vec<f64>,
    /// Δ_k the controller planned, s.
    pub planned_interval_s: f64,
    /// Critic weights after the update at t_k.
    pub weights: Vec<f64>,
}

/// Traces recorded when asked (`--out`).
#[derive(Debug, Clone, Default, Serialize)]
pub struct Traces {
    /// State and input every `every_steps` steps.
    pub states: Vec<TraceRow>,
    /// Every sample.
    pub samples: Vec<SampleRow>,
}

/// The state rows of a run: one at every integration step that is a multiple of `every`,
/// with the input held there, plus one at a sampling instant on that grid with the new input
/// (so the input column steps where it changed).
#[derive(Debug, Clone)]
pub struct StateTrace {
    /// Rows so far.
    pub rows: Vec<TraceRow>,
    /// Steps between rows.
    pub every: u64,
}

impl StateTrace {
    /// An empty trace with a row every `every` steps (at least 1).
    pub fn new(every: u64) -> StateTrace {
        StateTrace {
            rows: Vec::new(),
            every: every.max(1),
        }
    }

    /// Record the plant's state `x` at `step` (plant time `t_s`) under input `u` if the step is
    /// on the grid (any world's: core/src/physics.rs).
    pub fn record(&mut self, step: u64, t_s: f64, x: &[f64], u: &[f64]) {
        if step.is_multiple_of(self.every) {
            self.rows.push(TraceRow {
                t_s,
                x: x.to_vec(),
                u: u.to_vec(),
            });
        }
    }
}

/// [`Integrator::advance`] by `steps` under `u`, recording a row at every step of the trace's
/// grid on the way (the same steps, the same arithmetic: only where it pauses differs).
pub fn advance_traced(integ: &mut Integrator, u: &[f64], steps: u64, trace: Option<&mut StateTrace>) -> bool {
    let Some(tr) = trace else {
        return integ.advance(u, steps);
    };
    let end = integ.step() + steps;
    let mut ok = true;
    while ok && integ.step() < end {
        let before = integ.step();
        let to_grid = tr.every - before % tr.every;
        ok = integ.advance(u, to_grid.min(end - before));
        if integ.step() == before {
            break;
        }
        tr.record(integ.step(), integ.t_s(), integ.x(), u);
    }
    ok && integ.diverged_at().is_none()
}

fn header(prefix: &str, k: usize) -> String {
    (1..=k).map(|i| format!(",{prefix}{i}")).collect()
}

fn cells(vals: &[f64]) -> String {
    vals.iter().map(|v| format!(",{v}")).collect()
}

/// The header of `trace.csv`: `t_s,x1..xn,u1..um`.
pub fn trace_header(n: usize, m: usize) -> String {
    format!("t_s{}{}\n", header("x", n), header("u", m))
}

/// One line of `trace.csv` (numbers as Rust prints `f64`: the shortest form that reads back).
pub fn trace_line(r: &TraceRow) -> String {
    format!("{}{}{}\n", r.t_s, cells(&r.x), cells(&r.u))
}

/// The header of `samples.csv`: `t_s,x1..xn,u1..um,interval_s,w1..wl`.
pub fn samples_header(n: usize, m: usize, l: usize) -> String {
    format!("t_s{}{},interval_s{}\n", header("x", n), header("u", m), header("w", l))
}

/// One line of `samples.csv`.
pub fn sample_line(s: &SampleRow) -> String {
    format!(
        "{}{}{},{}{}\n",
        s.t_s,
        cells(&s.x),
        cells(&s.u),
        s.planned_interval_s,
        cells(&s.weights)
    )
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::Plant;
    use std::sync::Arc;

    #[test]
    fn a_traced_advance_takes_the_same_steps_and_records_every_grid_step() {
        let plant = Arc::new(Plant::load("pendulum").unwrap());
        let mut a = Integrator::new(Arc::clone(&plant), 1e-3);
        let mut b = Integrator::new(plant, 1e-3);
        let mut tr = StateTrace::new(10);
        a.advance(&[0.3], 37);
        advance_traced(&mut b, &[0.3], 37, Some(&mut tr));
        assert_eq!(a.x(), b.x());
        assert_eq!(a.cost(), b.cost());
        let t: Vec<f64> = tr.rows.iter().map(|r| r.t_s).collect();
        assert_eq!(t, [0.01, 0.02, 0.03]);
        assert_eq!(trace_line(&tr.rows[0]).split(',').count(), 4);
        assert_eq!(trace_header(2, 1), "t_s,x1,x2,u1\n");
        assert_eq!(samples_header(2, 1, 3), "t_s,x1,x2,u1,interval_s,w1,w2,w3\n");
    }
}
