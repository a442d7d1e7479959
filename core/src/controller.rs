//! The controller: one type, one step. `on_sample(t_k, x_k)` learns from what happened
//! since the previous sample, computes u_k = û(x_k) and predicts t_{k+1}. The simulator
//! and the controller process call exactly this.

use std::sync::Arc;

use serde::Serialize;

use crate::critic::{Critic, CriticLaw, Learned};
pub use crate::integrate::EXPLODE_FACTOR;
use crate::irl::Reading;
use crate::linalg::vnorm;
use crate::plant::{Plant, MAX_M, MAX_N};
use crate::trigger::Trigger;

/// Why the controller refused to send an input (the actuator then goes safe).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum Refusal {
    /// x_k has a NaN or an infinity.
    NonFiniteState,
    /// ‖x_k‖ exceeded the divergence bound.
    StateExploded,
    /// The critic's weights went non-finite or exploded; the last good ones are kept.
    CriticDiverged,
    /// û(x_k) is not finite.
    NonFiniteInput,
}

impl Refusal {
    /// A one-line description for reports.
    pub fn describe(self) -> &'static str {
        match self {
            Refusal::NonFiniteState => "state is not finite",
            Refusal::StateExploded => "state exploded",
            Refusal::CriticDiverged => "critic weights diverged (non-finite or exploding)",
            Refusal::NonFiniteInput => "control input is not finite",
        }
    }
}

/// What the controller decided at a sample.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Decision {
    /// u_k (first `m` entries); zero when refused.
    pub u: [f64; MAX_M],
    /// Input dimension.
    pub m: usize,
    /// Δ_k in integration steps.
    pub interval_steps: u64,
    /// Δ_k, s.
    pub interval_s: f64,
    /// t_{k+1} = t_k + Δ_k, s.
    pub next_t_s: f64,
    /// Set when no input may be applied.
    pub refusal: Option<Refusal>,
}

/// The self-triggered approximate optimal controller.
#[derive(Debug, Clone)]
pub struct Controller {
    plant: Arc<Plant>,
    critic: Critic,
    trigger: Trigger,
    u_max: Option<f64>,
    explode_norm: f64,
    last: Option<(f64, [f64; MAX_N], [f64; MAX_M])>,
    /// The plant's integrators read with the last sample (`irl` learns from their increments).
    last_reading: Option<Reading>,
    /// The critic update for the interval ending at the time kept with it ([`Controller::prepare`]).
    staged: Option<(f64, Option<Learned>)>,
    prepared_used: u64,
    /// The step the run ends at, if known ([`Controller::with_end`]).
    end_step: Option<u64>,
}

impl Controller {
    /// A controller for `plant` with a critic, a trigger and an optional saturation |u_i| ≤ u_max.
    pub fn new(plant: Arc<Plant>, critic: Critic, trigger: Trigger, u_max: Option<f64>) -> Controller {
        let explode_norm = EXPLODE_FACTOR * vnorm(&plant.x0).max(1.0);
        Controller {
            plant,
            critic,
            trigger,
            u_max,
            explode_norm,
            last: None,
            last_reading: None,
            staged: None,
            prepared_used: 0,
            end_step: None,
        }
    }

    /// The run ends at `t_end_s`: no Δ_k reaches past it, and the predictive triggers
    /// integrate their model no further than it ([`Trigger::next_interval_steps_within`]).
    /// Only an interval that would have ended after t_end changes, and the simulator and the
    /// processes cut those at t_end anyway, so the samples are the same.
    pub fn with_end(mut self, t_end_s: f64) -> Controller {
        self.end_step = Some((t_end_s / self.trigger.config.dt_s).round() as u64);
        self
    }

    /// Steps from a sample at `t_k_s` to the end of the run (u64::MAX when it is not known).
    fn horizon_steps(&self, t_k_s: f64) -> u64 {
        let step = (t_k_s / self.trigger.config.dt_s).round() as u64;
        self.end_step.map_or(u64::MAX, |end| end.saturating_sub(step))
    }

    /// The plant model.
    pub fn plant(&self) -> &Arc<Plant> {
        &self.plant
    }

    /// The critic, to adjust (a realtime loop's identification: `Critic::set_min_id_interval`).
    pub fn critic_mut(&mut self) -> &mut Critic {
        &mut self.critic
    }

    /// The critic.
    pub fn critic(&self) -> &Critic {
        &self.critic
    }

    /// The trigger.
    pub fn trigger(&self) -> &Trigger {
        &self.trigger
    }

    /// Current weights.
    pub fn weights(&self) -> &[f64] {
        self.critic.weights()
    }

    /// Resume from saved weights (a restarted controller process).
    pub fn set_weights(&mut self, w: &[f64]) {
        self.critic.reset_weights(w);
        self.staged = None;
    }

    /// The data the critic learns from next (t_k, x_k, u_k of the last sample), to resume.
    pub fn last_sample(&self) -> Option<(f64, Vec<f64>, Vec<f64>)> {
        let (n, m) = (self.plant.n, self.plant.m);
        self.last.map(|(t, x, u)| (t, x[..n].to_vec(), u[..m].to_vec()))
    }

    /// The critic's ε̂_M (saved with the weights: see [`Controller::resume`]).
    pub fn eps_m(&self) -> f64 {
        self.critic.eps_m()
    }

    /// Resume a controller: weights, ε̂_M and the last sample it answered — all the state
    /// the next update depends on, so a resumed controller learns exactly as its predecessor
    /// would have.
    pub fn resume(&mut self, w: &[f64], eps_m: f64, last: Option<(f64, Vec<f64>, Vec<f64>)>) {
        self.set_weights(w);
        self.critic.set_eps_m(eps_m);
        self.last = last.map(|(t, x, u)| {
            let (mut xs, mut us) = ([0.0; MAX_N], [0.0; MAX_M]);
            let (n, m) = (x.len().min(MAX_N), u.len().min(MAX_M));
            xs[..n].copy_from_slice(&x[..n]);
            us[..m].copy_from_slice(&u[..m]);
            (t, xs, us)
        });
    }

    /// Compute, ahead of the sample, the critic's update over the interval that ends at
    /// `t_next_s` (the scheduled t_{k+1}, as the sensor will stamp it: step × dt). The next
    /// [`Controller::on_sample`] at exactly that instant takes it instead of computing it —
    /// the same arithmetic on the same data, so the result is bit-identical; a sample at any
    /// other instant (a heartbeat, a restart) computes afresh.
    pub fn prepare(&mut self, t_next_s: f64) {
        if let Some((t_prev, x_prev, u_prev)) = &self.last {
            let (n, m) = (self.plant.n, self.plant.m);
            let r = self
                .critic
                .learned(&self.plant, &x_prev[..n], &u_prev[..m], t_next_s - t_prev);
            self.staged = Some((t_next_s, r));
        }
    }

    /// Samples whose critic update had been prepared ahead.
    pub fn prepared_used(&self) -> u64 {
        self.prepared_used
    }

    /// Touch the step's code and data without changing anything (û and the trigger's
    /// prediction at the last sample), so that the next `on_sample` after a long sleep does not
    /// run cold. Costs about one step (with the predictive trigger, its model integration).
    /// Returns a value to pass to `black_box`.
    pub fn warm(&self) -> f64 {
        let mut u = [0.0; MAX_M];
        if let Some((t_k, x, u_last)) = &self.last {
            let (n, m) = (self.plant.n, self.plant.m);
            let horizon = self.horizon_steps(*t_k);
            self.critic.control(&self.plant, &x[..n], &mut u[..m]);
            // The trigger's prediction too: measured in the loop, the paper trigger's step at
            // the sample fell from 7 to 2.5 µs (warm, it is 0.12 µs: cold caches are the cost).
            // With the predictive trigger this is a whole prediction (≈ 0.1 ms near the origin),
            // run inside the pre-wake margin, before the sample is due.
            u[0] += self
                .trigger
                .next_interval_steps_within(&self.plant, &x[..n], &u_last[..m], horizon) as f64;
        }
        u[0]
    }

    /// Learn on the interval that ends at the sample (t_k, x_k): irl from the integrators'
    /// readings, the model-based laws from the update prepared for t_k or computed now. False
    /// when the critic diverged.
    fn learn_to(&mut self, plant: &Plant, t_k_s: f64, x_k: &[f64], reading: Option<&Reading>) -> bool {
        let (n, m) = (plant.n, plant.m);
        let Some((t_prev, x_prev, u_prev)) = self.last else {
            return true;
        };
        match self.staged.take() {
            _ if self.critic.law() == CriticLaw::Irl => {
                match reading
                    .zip(self.last_reading.as_ref())
                    .and_then(|(r, r0)| r.moments_since(r0, n))
                {
                    Some(dm) => self.critic.learn_interval(
                        plant,
                        crate::critic::IntervalData {
                            x_k: &x_prev[..n],
                            x_next: x_k,
                            u: &u_prev[..m],
                            dmom: &dm,
                            dt_s: t_k_s - t_prev,
                        },
                    ),
                    None => !self.critic.diverged(),
                }
            }
            Some((t, r)) if t.to_bits() == t_k_s.to_bits() => {
                self.prepared_used += 1;
                self.critic.commit(r)
            }
            _ => self.critic.learn(plant, &x_prev[..n], &u_prev[..m], t_k_s - t_prev),
        }
    }

    /// The step: at t_k with x_k, learn on the interval just ended, compute u_k, predict t_{k+1}.
    pub fn on_sample(&mut self, t_k_s: f64, x_k: &[f64]) -> Decision {
        self.on_reading(t_k_s, x_k, None)
    }

    /// [`Controller::on_sample`] with what the plant's integrators read at t_k (what `irl`
    /// learns from; None where the plant does not measure them, and then `irl` does not learn).
    pub fn on_reading(&mut self, t_k_s: f64, x_k: &[f64], reading: Option<&Reading>) -> Decision {
        let plant = Arc::clone(&self.plant);
        let (n, m) = (plant.n, plant.m);
        let mut d = Decision {
            u: [0.0; MAX_M],
            m,
            interval_steps: 0,
            interval_s: 0.0,
            next_t_s: t_k_s,
            refusal: None,
        };
        let x_k = &x_k[..n];
        if !x_k.iter().all(|v| v.is_finite()) {
            d.refusal = Some(Refusal::NonFiniteState);
        } else if vnorm(x_k) > self.explode_norm {
            d.refusal = Some(Refusal::StateExploded);
        }
        if d.refusal.is_none() && !self.learn_to(&plant, t_k_s, x_k, reading) {
            d.refusal = Some(Refusal::CriticDiverged);
        }
        if d.refusal.is_none() {
            self.critic.control(&plant, x_k, &mut d.u[..m]);
            if let Some(umax) = self.u_max {
                for u in &mut d.u[..m] {
                    *u = u.clamp(-umax, umax);
                }
            }
            if !d.u[..m].iter().all(|v| v.is_finite()) {
                d.refusal = Some(Refusal::NonFiniteInput);
            }
        }
        if d.refusal.is_some() {
            d.u = [0.0; MAX_M];
        }
        let horizon = self.horizon_steps(t_k_s);
        let (steps, eta) = self.trigger.schedule(&plant, x_k, &d.u[..m], horizon);
        d.interval_steps = steps;
        self.trigger.eta = eta;
        d.interval_s = d.interval_steps as f64 * self.trigger.config.dt_s;
        d.next_t_s = t_k_s + d.interval_s;
        let mut xs = [0.0; MAX_N];
        if x_k.iter().all(|v| v.is_finite()) {
            xs[..n].copy_from_slice(x_k);
        }
        self.last = Some((t_k_s, xs, d.u));
        self.last_reading = reading.cloned();
        self.staged = None;
        d
    }
}
