//! The single-process simulator: fixed-step RK4 with zero-order hold between samples.
//! [`Integrator`] is the plant side (the actuator process drives the same one);
//! [`simulate`] closes the loop through a [`Controller`].

use std::sync::Arc;

use serde::Serialize;

use crate::controller::{Controller, Refusal, EXPLODE_FACTOR};
use crate::hash::TrajectoryHash;
use crate::linalg::vnorm;
use crate::plant::{Plant, MAX_N};
use crate::trigger::{threshold_violated, TriggerKind};

/// Scratch space of one RK4 step (no allocation in the hot loop).
#[derive(Debug, Clone, Default)]
pub struct Rk4Scratch {
    k: [[f64; MAX_N]; 4],
    tmp: [f64; MAX_N],
}

#[inline(always)]
fn rk4<const COST: bool>(plant: &Plant, x: &mut [f64], u: &[f64], dt: f64, s: &mut Rk4Scratch) -> f64 {
    let n = plant.n;
    let mut cost = 0.0;
    let weights = [1.0, 2.0, 2.0, 1.0];
    let offsets = [0.0, 0.5, 0.5, 1.0];
    for stage in 0..4 {
        if stage == 0 {
            s.tmp[..n].copy_from_slice(&x[..n]);
        } else {
            let prev = s.k[stage - 1];
            for ((t, xi), ki) in s.tmp[..n].iter_mut().zip(&x[..n]).zip(&prev[..n]) {
                *t = xi + offsets[stage] * dt * ki;
            }
        }
        let (tmp, k) = (&s.tmp, &mut s.k[stage]);
        plant.xdot(&tmp[..n], u, &mut k[..n]);
        if COST {
            cost += weights[stage] * plant.running_cost(&tmp[..n], u);
        }
    }
    for (i, xi) in x[..n].iter_mut().enumerate() {
        *xi += dt / 6.0 * (s.k[0][i] + 2.0 * s.k[1][i] + 2.0 * s.k[2][i] + s.k[3][i]);
    }
    cost * dt / 6.0
}

/// One classical RK4 step of ẋ = f(x) + g(x)u with u held.
#[inline]
pub fn rk4_step(plant: &Plant, x: &mut [f64], u: &[f64], dt: f64, s: &mut Rk4Scratch) {
    rk4::<false>(plant, x, u, dt, s);
}

/// Why a run was declared diverged.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum Divergence {
    /// The plant state (or the accumulated cost) left every reasonable bound.
    State,
    /// The controller refused to go on.
    Controller(Refusal),
}

impl Divergence {
    /// One line for reports.
    pub fn describe(self) -> String {
        match self {
            Divergence::State => {
                format!("state or cost blew up (‖x‖ > {EXPLODE_FACTOR:.0e}·max(1, ‖x0‖) or not finite)")
            }
            Divergence::Controller(r) => r.describe().to_string(),
        }
    }
}

/// A resumable snapshot of an [`Integrator`].
#[derive(Debug, Clone, PartialEq, Serialize, serde::Deserialize)]
pub struct IntegratorState {
    /// Steps taken.
    pub step: u64,
    /// State.
    pub x: Vec<f64>,
    /// Cost so far.
    pub cost: f64,
    /// Last step with ‖x‖ above the settling band.
    pub last_outside: Option<u64>,
    /// Step of divergence.
    pub diverged_at: Option<u64>,
}

/// The plant: state, accumulated cost, settling and divergence bookkeeping.
#[derive(Debug, Clone)]
pub struct Integrator {
    plant: Arc<Plant>,
    x: [f64; MAX_N],
    cost: f64,
    step: u64,
    dt_s: f64,
    scratch: Rk4Scratch,
    settle_norm: f64,
    explode_norm: f64,
    last_outside: Option<u64>,
    diverged_at: Option<u64>,
}

impl Integrator {
    /// A plant at x0, t = 0.
    pub fn new(plant: Arc<Plant>, dt_s: f64) -> Integrator {
        let n = plant.n;
        let mut x = [0.0; MAX_N];
        x[..n].copy_from_slice(&plant.x0);
        let x0n = vnorm(&plant.x0);
        let mut it = Integrator {
            settle_norm: 0.02 * x0n,
            explode_norm: EXPLODE_FACTOR * x0n.max(1.0),
            plant,
            x,
            cost: 0.0,
            step: 0,
            dt_s,
            scratch: Rk4Scratch::default(),
            last_outside: None,
            diverged_at: None,
        };
        it.observe();
        it
    }

    /// Everything needed to resume this plant elsewhere (a restarted actuator).
    pub fn snapshot(&self) -> IntegratorState {
        IntegratorState {
            step: self.step,
            x: self.x().to_vec(),
            cost: self.cost,
            last_outside: self.last_outside,
            diverged_at: self.diverged_at,
        }
    }

    /// Resume from a snapshot.
    pub fn restore(&mut self, s: &IntegratorState) {
        let n = self.plant.n.min(s.x.len());
        self.x[..n].copy_from_slice(&s.x[..n]);
        self.step = s.step;
        self.cost = s.cost;
        self.last_outside = s.last_outside;
        self.diverged_at = s.diverged_at;
    }

    fn observe(&mut self) {
        let nx = vnorm(&self.x[..self.plant.n]);
        // Written so that a NaN norm counts as diverged and as not settled.
        let within = |bound: f64| nx <= bound;
        if !within(self.explode_norm) || !self.cost.is_finite() {
            self.diverged_at.get_or_insert(self.step);
        }
        if !within(self.settle_norm) {
            self.last_outside = Some(self.step);
        }
    }

    /// Advance `steps` integration steps under the held input u. Stops early (returning
    /// false) once the state diverges.
    pub fn advance(&mut self, u: &[f64], steps: u64) -> bool {
        let n = self.plant.n;
        for _ in 0..steps {
            if self.diverged_at.is_some() {
                return false;
            }
            self.cost += rk4::<true>(&self.plant, &mut self.x[..n], u, self.dt_s, &mut self.scratch);
            self.step += 1;
            self.observe();
        }
        self.diverged_at.is_none()
    }

    /// The state.
    pub fn x(&self) -> &[f64] {
        &self.x[..self.plant.n]
    }
    /// ∫ xᵀQx + uᵀRu so far.
    pub fn cost(&self) -> f64 {
        self.cost
    }
    /// Integration steps taken.
    pub fn step(&self) -> u64 {
        self.step
    }
    /// Plant time, s.
    pub fn t_s(&self) -> f64 {
        self.step as f64 * self.dt_s
    }
    /// Integration step, s.
    pub fn dt_s(&self) -> f64 {
        self.dt_s
    }
    /// Step at which the state diverged.
    pub fn diverged_at(&self) -> Option<u64> {
        self.diverged_at
    }
    /// First t after which ‖x‖ stays ≤ 2% of ‖x0‖ (None while it has not settled).
    pub fn settling_time_s(&self) -> Option<f64> {
        match self.last_outside {
            None => Some(0.0),
            Some(s) if s >= self.step => None,
            Some(s) => Some((s + 1) as f64 * self.dt_s),
        }
    }
}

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

/// What one run measured (SPEC section 4 key names).
#[derive(Debug, Clone, Serialize)]
pub struct SimReport {
    /// Sampling instants in [0, t_end), t_0 included.
    pub samples: u64,
    /// Shortest realised interval between consecutive samples, s.
    pub interval_min_s: Option<f64>,
    /// Longest realised interval, s.
    pub interval_max_s: Option<f64>,
    /// Mean realised interval, s.
    pub interval_mean_s: Option<f64>,
    /// First t after which ‖x‖ ≤ 2% ‖x0‖ for good.
    pub settling_time_s: Option<f64>,
    /// ∫ xᵀQx + uᵀRu dt over the run.
    pub cost: f64,
    /// Critic weights at the end (the last good ones if the critic diverged).
    pub weights: Vec<f64>,
    /// State at the end.
    pub final_state: Vec<f64>,
    /// FNV-1a over (step, x_k, u_k) of every sample.
    pub trajectory_hash: String,
    /// `ok` or `diverged`.
    pub status: String,
    /// When the run diverged, s.
    pub diverged_at_s: Option<f64>,
    /// Why it diverged.
    pub diverged_reason: Option<String>,
    /// Traces (not serialised into the JSON report).
    #[serde(skip)]
    pub traces: Option<Traces>,
}

/// Options of [`simulate`].
#[derive(Debug, Clone, Copy)]
pub struct SimOptions {
    /// Run length, s.
    pub t_end_s: f64,
    /// Integration step, s.
    pub dt_s: f64,
    /// Record traces every this many steps (None: no traces).
    pub trace_every_steps: Option<u64>,
}

/// Realised-interval statistics and the hash, shared by the simulator and the loop.
#[derive(Debug, Clone, Default, Serialize, serde::Deserialize)]
pub struct SampleLog {
    /// Samples so far.
    pub samples: u64,
    last_step: Option<u64>,
    min_steps: Option<u64>,
    max_steps: Option<u64>,
    hash: TrajectoryHash,
}

impl SampleLog {
    /// Record a sample at `step`.
    pub fn record(&mut self, step: u64, x: &[f64], u: &[f64]) {
        if let Some(prev) = self.last_step {
            let d = step - prev;
            self.min_steps = Some(self.min_steps.map_or(d, |m| m.min(d)));
            self.max_steps = Some(self.max_steps.map_or(d, |m| m.max(d)));
        }
        self.last_step = Some(step);
        self.samples += 1;
        self.hash.sample(step, x, u);
    }
    /// (min, max, mean) of the realised intervals, s.
    pub fn intervals_s(&self, dt_s: f64) -> (Option<f64>, Option<f64>, Option<f64>) {
        let mean = match (self.samples, self.last_step) {
            (s, Some(last)) if s > 1 => Some(last as f64 * dt_s / (s - 1) as f64),
            _ => None,
        };
        (
            self.min_steps.map(|s| s as f64 * dt_s),
            self.max_steps.map(|s| s as f64 * dt_s),
            mean,
        )
    }
    /// The trajectory hash.
    pub fn hash_hex(&self) -> String {
        self.hash.hex()
    }
}

/// Close the loop in one process: sample, decide, hold, integrate, until t_end.
pub fn simulate(controller: &mut Controller, opts: SimOptions) -> SimReport {
    let plant = Arc::clone(controller.plant());
    let (n, m) = (plant.n, plant.m);
    let dt = opts.dt_s;
    let end = (opts.t_end_s / dt).round() as u64;
    let mut integ = Integrator::new(Arc::clone(&plant), dt);
    let mut log = SampleLog::default();
    let mut traces = opts.trace_every_steps.map(|_| Traces::default());
    let every = opts.trace_every_steps.unwrap_or(u64::MAX).max(1);
    let kind = controller.trigger().config.kind;
    let (sigma, eps) = (controller.trigger().config.sigma, controller.trigger().config.epsilon);
    let check = controller.trigger().event_check_steps();
    let mut divergence: Option<(u64, Divergence)> = None;

    let record_states = |traces: &mut Option<Traces>, integ: &Integrator, u: &[f64]| {
        if let Some(tr) = traces.as_mut() {
            if integ.step().is_multiple_of(every) {
                tr.states.push(TraceRow {
                    t_s: integ.t_s(),
                    x: integ.x().to_vec(),
                    u: u.to_vec(),
                });
            }
        }
    };

    while integ.step() < end {
        let step = integ.step();
        let mut x_k = [0.0; MAX_N];
        x_k[..n].copy_from_slice(integ.x());
        let d = controller.on_sample(step as f64 * dt, &x_k[..n]);
        log.record(step, &x_k[..n], &d.u[..m]);
        if let Some(tr) = traces.as_mut() {
            tr.samples.push(SampleRow {
                t_s: step as f64 * dt,
                x: x_k[..n].to_vec(),
                u: d.u[..m].to_vec(),
                planned_interval_s: d.interval_s,
                weights: controller.weights().to_vec(),
            });
        }
        record_states(&mut traces, &integ, &d.u[..m]);
        if let Some(r) = d.refusal {
            divergence = Some((step, Divergence::Controller(r)));
            break;
        }
        let next = (step + d.interval_steps).min(end);
        let mut ok = true;
        while integ.step() < next && ok {
            let chunk = if kind == TriggerKind::Event {
                check.min(next - integ.step())
            } else {
                1
            };
            ok = integ.advance(&d.u[..m], chunk);
            record_states(&mut traces, &integ, &d.u[..m]);
            if kind == TriggerKind::Event && threshold_violated(sigma, eps, integ.x(), &x_k[..n]) {
                break;
            }
        }
        if !ok {
            divergence = Some((integ.diverged_at().unwrap_or(integ.step()), Divergence::State));
            break;
        }
    }
    let (imin, imax, imean) = log.intervals_s(dt);
    SimReport {
        samples: log.samples,
        interval_min_s: imin,
        interval_max_s: imax,
        interval_mean_s: imean,
        settling_time_s: if divergence.is_some() {
            None
        } else {
            integ.settling_time_s()
        },
        cost: integ.cost(),
        weights: controller.weights().to_vec(),
        final_state: integ.x().to_vec(),
        trajectory_hash: log.hash_hex(),
        status: if divergence.is_some() { "diverged" } else { "ok" }.into(),
        diverged_at_s: divergence.map(|(s, _)| s as f64 * dt),
        diverged_reason: divergence.map(|(_, d)| d.describe()),
        traces,
    }
}
