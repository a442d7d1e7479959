//! The single-process simulator: [`simulate`] closes the loop through a [`Controller`],
//! holding u_k between samples. The plant side, RK4 and the [`Integrator`] (which the
//! actuator process drives too), lives in [`crate::integrate`] and is re-exported here.

use std::sync::Arc;

use serde::Serialize;

use crate::controller::{Controller, Refusal};
use crate::critic::CriticLaw;
use crate::hash::TrajectoryHash;
pub use crate::integrate::{rk4_step, Integrator, IntegratorState, Rk4Scratch, EXPLODE_FACTOR};
use crate::irl::Reading;
use crate::trace::advance_traced;
pub use crate::trace::{SampleRow, StateTrace, TraceRow, Traces};
use crate::watch::Watch;
use crate::world::{PushReport, PushTrain, Reactions, World};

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

/// What one run measured (the `--json` key names; docs/traces.md lists them).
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
    /// `ok`, `diverged`, `zeno` (the inter-event times collapsed onto the check period), or
    /// `not_stabilised` (completed, not settled, and no closer to the origin than it started:
    /// core/src/outcome.rs).
    pub status: String,
    /// Where the inter-event times collapsed (`zeno`), s.
    pub zeno_at_s: Option<f64>,
    /// Why the run is not `ok`, when it is not (the divergence's reason, or the outcome's).
    pub status_reason: Option<String>,
    /// When the run diverged, s.
    pub diverged_at_s: Option<f64>,
    /// Why it diverged.
    pub diverged_reason: Option<String>,
    /// Whether ‖x‖ ended within the settling band (2% of ‖x0‖) and stayed there.
    pub settled: bool,
    /// Looks of the guarded sensor at the plant between samples (`guarded` only).
    pub guard_wakeups: Option<u64>,
    /// The world's pushes, each with its reaction.
    pub pushes: Vec<PushReport>,
    /// Critic updates that changed the weights.
    pub critic_updates: u64,
    /// `irl`'s input map (into the report's `learning` object).
    #[serde(skip)]
    pub identification: Option<crate::irl::Identification>,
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
    /// The Zeno watch: the rule's floor (steps), the current run of intervals at it and where
    /// it began, and the first sample of a run of [`ZENO_RUN`] (crate::outcome::ZENO).
    #[serde(default)]
    zeno_floor: Option<u64>,
    #[serde(default)]
    zeno_run: u32,
    #[serde(default)]
    zeno_from: u64,
    #[serde(default)]
    zeno_at: Option<u64>,
}

pub use crate::outcome::ZENO_RUN;

impl SampleLog {
    /// A log that watches for Zeno behaviour: [`ZENO_RUN`] consecutive intervals at most
    /// `floor_steps` (a rule's check period; [`crate::trigger::TriggerConfig::zeno_floor_steps`]).
    pub fn watching_zeno(floor_steps: Option<u64>) -> SampleLog {
        SampleLog {
            zeno_floor: floor_steps,
            ..SampleLog::default()
        }
    }

    /// The instant, s, from which the inter-event times collapsed onto the floor, if they did.
    pub fn zeno_at_s(&self, dt_s: f64) -> Option<f64> {
        self.zeno_at.map(|s| s as f64 * dt_s)
    }

    /// Record a sample at `step`.
    pub fn record(&mut self, step: u64, x: &[f64], u: &[f64]) {
        if let Some(prev) = self.last_step {
            let d = step.saturating_sub(prev);
            if let Some(floor) = self.zeno_floor {
                if d <= floor {
                    if self.zeno_run == 0 {
                        self.zeno_from = prev;
                    }
                    self.zeno_run += 1;
                    if self.zeno_run >= ZENO_RUN && self.zeno_at.is_none() {
                        self.zeno_at = Some(self.zeno_from);
                    }
                } else {
                    self.zeno_run = 0;
                }
            }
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

/// What the sensor side of a run does between samples: its watch (`event`, `guarded`), how it
/// reads the world, and what it counted.
struct SensorSide<'w> {
    watch: Option<Watch>,
    world: &'w World,
    reactions: Reactions,
    /// Looks at the plant between scheduled instants (the guard's wake-ups).
    looks: u64,
}

/// Hold u from the current step until `next` (or, with a sensor check, until it fires).
/// False when the state diverged.
fn hold(
    integ: &mut Integrator,
    u: &[f64],
    next: u64,
    side: &mut SensorSide,
    mut trace: Option<&mut StateTrace>,
) -> bool {
    let every = side.watch.as_ref().map(|w| w.check().every_steps);
    let mut ok = true;
    while integ.step() < next && ok {
        let chunk = every.map_or(next - integ.step(), |c| c.min(next - integ.step()));
        ok = advance_traced(integ, u, chunk, trace.as_deref_mut());
        if integ.step() >= next || !ok {
            break;
        }
        if let Some(w) = side.watch.as_mut() {
            side.looks += 1;
            let x = side.world.noise.read(integ.step(), integ.x());
            if w.violated(integ.step(), &x) {
                break;
            }
        }
    }
    ok
}

/// The report of a finished run.
fn report(
    controller: &Controller,
    integ: &Integrator,
    log: &SampleLog,
    divergence: Option<(u64, Divergence)>,
    traces: Option<Traces>,
    side: &SensorSide,
) -> SimReport {
    let guarded = controller.trigger().config.kind == crate::trigger::TriggerKind::Guarded;
    let dt = integ.dt_s();
    let (imin, imax, imean) = log.intervals_s(dt);
    let settled = divergence.is_none() && integ.settling_time_s().is_some();
    let zeno_at = log.zeno_at_s(dt);
    let status = if divergence.is_some() {
        "diverged"
    } else if zeno_at.is_some() {
        crate::outcome::ZENO
    } else if !crate::outcome::stabilised(side.world, integ.x(), settled, integ.peak_norm()) {
        crate::outcome::NOT_STABILISED
    } else {
        "ok"
    };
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
        status: status.into(),
        zeno_at_s: zeno_at,
        status_reason: match (&divergence, status) {
            (Some((_, d)), _) => Some(d.describe()),
            (None, crate::outcome::NOT_STABILISED) => Some(crate::outcome::describe(side.world, integ.x())),
            (None, crate::outcome::ZENO) => zeno_at.map(|at| {
                let floor = controller.trigger().config.zeno_floor_steps().unwrap_or(1);
                crate::outcome::describe_zeno(at, floor as f64 * dt)
            }),
            _ => None,
        },
        diverged_at_s: divergence.map(|(s, _)| s as f64 * dt),
        diverged_reason: divergence.map(|(_, d)| d.describe()),
        settled,
        guard_wakeups: guarded.then_some(side.looks),
        pushes: side.reactions.report(),
        critic_updates: controller.critic().updates(),
        identification: controller.critic().identification(),
        traces,
    }
}

/// The plant side of a run on `world` (the simulator's and the actuator's): at x0, pushed by
/// the world's pushes, and keeping its moments ∫x dt, ∫x xᵀ dt when the critic learns by `irl`
/// (integrators of the plant the sensor reads with x; core/src/irl.rs).
pub fn world_integrator(world: &World, dt_s: f64, law: CriticLaw) -> Integrator {
    let integ = Integrator::starting_at(Arc::clone(&world.plant), dt_s, world.x0.as_deref())
        .with_pushes(PushTrain::new(&world.pushes, dt_s));
    if law == CriticLaw::Irl {
        integ.with_moments()
    } else {
        integ
    }
}

/// Close the loop in one process on the model itself: sample, decide, hold, integrate,
/// until t_end.
pub fn simulate(controller: &mut Controller, opts: SimOptions) -> SimReport {
    let world = World::exact(controller.plant());
    simulate_world(controller, opts, &world)
}

/// Close the loop in one process on `world`: the sensor reads it (with its noise), the
/// controller decides on its model, the world integrates the held input (and is pushed).
pub fn simulate_world(controller: &mut Controller, opts: SimOptions, world: &World) -> SimReport {
    let model = Arc::clone(controller.plant());
    let (n, m) = (model.n, model.m);
    let dt = opts.dt_s;
    let end = (opts.t_end_s / dt).round() as u64;
    let law = controller.critic().law();
    let mut integ = world_integrator(world, dt, law);
    // The plant's integrators, read with each sample, are what `irl` learns from.
    let metered = law == CriticLaw::Irl;
    let mut side = SensorSide {
        watch: controller
            .trigger()
            .config
            .sensor_check()
            .map(|c| Watch::new(c, Arc::clone(&model), dt)),
        world,
        reactions: Reactions::new(&world.pushes, dt),
        looks: 0,
    };
    let mut log = SampleLog::watching_zeno(controller.trigger().config.zeno_floor_steps());
    let mut states = opts.trace_every_steps.map(StateTrace::new);
    let mut samples = Vec::new();
    let mut divergence: Option<(u64, Divergence)> = None;

    while integ.step() < end {
        let step = integ.step();
        let x_k = world.noise.read(step, integ.x());
        side.reactions.on_sample(step);
        let reading = metered.then(|| Reading {
            cost: integ.cost(),
            moments: integ.moments().to_vec(),
        });
        let d = controller.on_reading(step as f64 * dt, &x_k[..n], reading.as_ref());
        log.record(step, &x_k[..n], &d.u[..m]);
        if let Some(tr) = states.as_mut() {
            tr.record(integ.step(), integ.t_s(), integ.x(), &d.u[..m]);
            samples.push(SampleRow {
                t_s: step as f64 * dt,
                x: x_k[..n].to_vec(),
                u: d.u[..m].to_vec(),
                planned_interval_s: d.interval_s,
                weights: controller.weights().to_vec(),
            });
        }
        if let Some(r) = d.refusal {
            divergence = Some((step, Divergence::Controller(r)));
            break;
        }
        if let Some(w) = side.watch.as_mut() {
            w.arm(step, &x_k[..n], &d.u[..m]);
        }
        let next = (step + d.interval_steps).min(end);
        if !hold(&mut integ, &d.u[..m], next, &mut side, states.as_mut()) {
            divergence = Some((integ.diverged_at().unwrap_or(integ.step()), Divergence::State));
            break;
        }
    }
    let traces = states.map(|s| Traces {
        states: s.rows,
        samples,
    });
    report(controller, &integ, &log, divergence, traces, &side)
}
