//! The actuator: the physical world. It holds u_k (zero-order hold), integrates the plant
//! with the core's RK4 integrator, and publishes the plant state (latest value) that the
//! sensor reads when it wakes.
//!
//! - Virtual clock: the plant advances only on the sensor's ticks, exactly to each instant
//!   (lockstep), so the run is bit-identical to `kairos sim`.
//! - Realtime, scheduled triggers (periodic, paper, predictive): on each command the plant is
//!   first integrated to *now* under the old input (the command's latency is felt by the
//!   plant), then the new input is applied and the plant is integrated ahead to t_{k+1},
//!   which every party knows. Between commands the actuator sleeps.
//! - Realtime, `event` (and the safe state): the plant is integrated at wall-clock pace (one
//!   RK4 step per dt/speed) and published as it goes.
//!
//! Deadlines: every command carries t_{k+1}, so the actuator knows when the next one is due.
//! If it is later than the margin, the actuator enters its safe state (u = 0, or hold) and
//! reports when. Commands the controller refused, or with a non-finite input, are never
//! applied: the actuator goes safe instead. |u_i| ≤ u_max is enforced here as well.
//!
//! [`role`] is the state machine (no port, no clock), [`driver`] its ports and pace.

pub mod driver;
pub mod role;
pub mod tail;
pub mod world;

use std::time::Instant;

use iceoryx2::node::Node;
use kairos_core::physics::Physics;
use kairos_core::Setup;
use kairos_link::clock::cpu_time_s;
use kairos_link::prewake::PrewakeStats;
use kairos_link::stats::Percentiles;
use kairos_link::{Event, LinkError, LoopOptions, RunScope, Transport, Waiter};
use serde::{Deserialize, Serialize};

use driver::{Driver, Ports};
pub use role::{Actuator, Checkpoint, SafeEvent};
pub use world::{ExternalWorld, WorldReport};

/// What the actuator measured.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct ActuatorReport {
    /// Always "actuator".
    pub role: String,
    /// Commands received.
    pub command_received: u64,
    /// Commands received but superseded by a newer one before they were applied (a backlog
    /// after a stall, realtime: the latest command wins).
    #[serde(default)]
    pub command_skipped: u64,
    /// Commands applied.
    pub applied: u64,
    /// Ticks received (virtual clock).
    pub tick_received: u64,
    /// Plant-state updates published.
    pub plant_sent: u64,
    /// Sensor publish → actuator apply.
    pub latency_us: Percentiles,
    /// Sensor publish → controller publish (hop 1 and the controller's step).
    pub hop1_us: Percentiles,
    /// Controller publish → actuator apply (hop 2).
    pub hop2_us: Percentiles,
    /// Latency histogram buckets (value ns, count), for plots.
    pub latency_buckets: Vec<(u64, u64)>,
    /// ∫ xᵀQx + uᵀRu over the run.
    pub cost: f64,
    /// State at the end.
    pub final_state: Vec<f64>,
    /// The largest ‖x‖ the plant reached (core/src/outcome.rs).
    #[serde(default)]
    pub peak_norm: f64,
    /// Plant time reached, s.
    pub t_end_s: f64,
    /// First t after which ‖x‖ ≤ 2% ‖x0‖ for good.
    pub settling_time_s: Option<f64>,
    /// When the plant state diverged, s.
    pub diverged_at_s: Option<f64>,
    /// Commands the controller marked as refused (never applied).
    pub refused_commands: u64,
    /// Commands whose input was clamped to ±u_max.
    pub saturated_commands: u64,
    /// Every stay in the safe state.
    pub safe_events: Vec<SafeEvent>,
    /// Whether this process resumed a dead actuator's plant.
    pub resumed: bool,
    /// Pre-wake statistics (with --prewake).
    pub prewake: Option<PrewakeStats>,
    /// The latency tail by kind of cycle (realtime; null under the virtual clock).
    #[serde(default)]
    pub tail: Option<tail::TailReport>,
    /// The first checkpoint that could not be written, if any (checkpoints on).
    pub checkpoint_error: Option<String>,
    /// The first write of the trace file that failed, if any (traces on).
    #[serde(default)]
    pub trace_error: Option<String>,
    /// user + sys CPU time of the loop (from the first command applied to the end), s; None when
    /// the loop never started.
    pub cpu_s: Option<f64>,
    /// user + sys CPU time of the whole process, start-up included, s.
    pub cpu_total_s: f64,
    /// Wall time of the run, s.
    pub wall_s: f64,
    /// Why the run ended early, if it did.
    pub error: Option<String>,
    /// What the actuator saw of an external world process (null for the built-in world).
    #[serde(default)]
    pub world_process: Option<WorldReport>,
}

/// Run the actuator of the run `scope` until the plant reaches t_end.
pub fn run(scope: &RunScope, setup: &Setup, opts: LoopOptions) -> Result<ActuatorReport, LinkError> {
    let t0 = Instant::now();
    let node = scope.node("actuator")?;
    run_on(&node, scope, setup, opts, t0)
}

/// Run the actuator on `node` (any transport: `ipc` between processes, `local` in one).
pub fn run_on<S: Transport>(
    node: &Node<S>,
    scope: &RunScope,
    setup: &Setup,
    opts: LoopOptions,
    t0: Instant,
) -> Result<ActuatorReport, LinkError> {
    let ports = Ports::open(node, opts.make_clock().lockstep())?;
    let ckpt: Option<Checkpoint> = opts.resume.then(|| scope.read_checkpoint("actuator")).flatten();
    let resumed = ckpt.is_some();
    let how = How {
        scope,
        setup,
        opts,
        t0,
        resumed,
    };
    if !setup.world.external {
        let a = Actuator::new(setup, opts.safe, ckpt);
        return drive(a, &ports, how);
    }
    // An external world (actuator/src/world.rs): there, and of the model's dimensions, before
    // the peers are waited for; the model keeps the books.
    let acc = kairos_core::sim::world_integrator(&setup.world, setup.sim.dt_s, setup.critic);
    let lockstep = opts.make_clock().lockstep();
    let wall_per_plant = (!lockstep).then(|| 1.0 / opts.speed);
    let rejoin = opts.restarts.then_some(opts.startup_timeout);
    let mut w = ExternalWorld::open(node, acc, opts.peer_timeout, wall_per_plant, rejoin)?;
    w.connect(scope, setup.plant.m, opts.startup_timeout)?;
    if ckpt.is_none() && w.hello_step() > 0 {
        w.end();
        return Err(LinkError::World(format!(
            "it is at step {}, not at the start of a run: a world serves one run from its reset state (start it again)",
            w.hello_step()
        )));
    }
    let a = Actuator::with_world(setup, w, opts.safe, ckpt);
    drive(a, &ports, how)
}

/// What [`drive`] runs with.
struct How<'a> {
    scope: &'a RunScope,
    setup: &'a Setup,
    opts: LoopOptions,
    t0: Instant,
    resumed: bool,
}

/// Join the run and serve it with the actuator `a`, whatever its world.
fn drive<S: Transport, W: Physics + WorldEnd>(
    mut a: Actuator<W>,
    ports: &Ports<S>,
    how: How,
) -> Result<ActuatorReport, LinkError> {
    let How {
        scope,
        setup,
        opts,
        t0,
        resumed,
    } = how;
    let waiter = Waiter::new()?;
    let _attached = ports.attach(&waiter)?;
    if opts.trace {
        a = a.with_trace(kairos_core::trace::EVERY_STEPS);
    }
    let mut driver = Driver::new(ports, &waiter, scope, setup, opts);
    // Before the first message: the peers are there and on this configuration.
    let joined = scope.join("actuator", resumed, |check| driver.await_peers(check));
    let joined = match joined {
        Ok(j) => j,
        Err(e) => {
            a.world_mut().end_world();
            return Err(e);
        }
    };
    a.remote_controller = scope.held_claim("controller").is_some_and(|c| !c["remote"].is_null());
    let result = joined.and_then(|_| serve(&mut a, &mut driver));
    a.world_mut().end_world();
    driver.flush_trace(&a);
    Ok(report(&a, ports, &driver, resumed, t0, result.err()))
}

/// What a world does when the run is over (an external one is told; the built-in one
/// nothing), and what the report says of it.
pub trait WorldEnd {
    /// The run is over.
    fn end_world(&mut self) {}
    /// The report's `world_process` (None for the built-in world).
    fn world_report(&self) -> Option<WorldReport> {
        None
    }
}

impl WorldEnd for kairos_core::Integrator {}

impl<S: Transport> WorldEnd for ExternalWorld<S> {
    fn end_world(&mut self) {
        self.end();
    }
    fn world_report(&self) -> Option<WorldReport> {
        Some(self.report())
    }
}

/// The loop: commands, ticks and deadlines until the plant reaches the end of the run.
fn serve<S: Transport, W: Physics>(a: &mut Actuator<W>, driver: &mut Driver<S>) -> Result<(), LinkError> {
    driver.start(a)?;
    loop {
        match driver.next(a)? {
            Event::Command(c) => driver.on_command(a, &c)?,
            Event::Tick(t) => {
                a.on_tick(&t);
                driver.advance(a)?;
            }
            Event::Deadline => driver.on_deadline(a)?,
            _ => return driver.finish(&mut *a),
        }
    }
}

fn report<S: Transport, W: Physics + WorldEnd>(
    a: &Actuator<W>,
    ports: &Ports<S>,
    driver: &Driver<S>,
    resumed: bool,
    t0: Instant,
    error: Option<LinkError>,
) -> ActuatorReport {
    let w = a.total(driver.wire());
    let (applied, refused, saturated) = a.counts();
    let integ = a.integrator();
    ActuatorReport {
        role: "actuator".into(),
        command_received: w.command_received,
        command_skipped: w.command_skipped,
        applied,
        tick_received: ports.ticks_received(),
        plant_sent: w.plant_sent,
        latency_us: a.latency.percentiles(),
        latency_buckets: a.latency.buckets(),
        hop1_us: a.hop1.percentiles(),
        hop2_us: a.hop2.percentiles(),
        cost: integ.cost(),
        final_state: integ.x().to_vec(),
        peak_norm: integ.peak_norm(),
        t_end_s: integ.t_s(),
        settling_time_s: integ.settling_time_s(),
        diverged_at_s: integ.diverged_at().map(|s| s as f64 * integ.dt_s()),
        refused_commands: refused,
        saturated_commands: saturated,
        safe_events: a.safe_events().to_vec(),
        resumed,
        prewake: driver.prewake_stats(),
        tail: (driver.tail.cycles() > 0).then(|| {
            let misses = a.safe_events().iter().filter(|e| e.why == "deadline").count();
            driver.tail.report(misses as u64)
        }),
        checkpoint_error: driver.saver.error.clone(),
        trace_error: driver.trace.error.clone(),
        cpu_s: driver.cpu0.map(|cpu0| cpu_time_s() - cpu0),
        cpu_total_s: cpu_time_s(),
        wall_s: t0.elapsed().as_secs_f64(),
        error: error.map(|e| e.to_string()),
        world_process: integ.world_report(),
    }
}
