//! The controller process: sleeps on the sample event, takes every pending sample, and for
//! each runs the core's `Controller::on_sample` — the very code the simulator runs — then
//! publishes the command (u_k, t_{k+1}) to the actuator and the schedule (t_{k+1}) to the
//! sensor.
//!
//! [`role`] is the state machine (no port, no clock), [`driver`] its ports and waiting.

pub mod driver;
pub mod fleet;
pub mod role;

use std::time::Instant;

use iceoryx2::node::Node;
use kairos_core::Setup;
use kairos_link::checkpoint::{Checkpointer, TraceFile};
use kairos_link::clock::cpu_time_s;
use kairos_link::prewake::PrewakeStats;
use kairos_link::stats::Percentiles;
use kairos_link::{Event, LinkError, LoopOptions, RunScope, Transport, Waiter};
use serde::{Deserialize, Serialize};

use driver::{Driver, Ports};
pub use role::{refusal_code, Answer, Checkpoint, Controller};

/// What the controller measured.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct ControllerReport {
    /// Always "controller".
    pub role: String,
    /// Samples received.
    pub sample_received: u64,
    /// Samples received but superseded by a newer one before they were answered (a backlog
    /// after a stall: the latest sample wins).
    #[serde(default)]
    pub sample_skipped: u64,
    /// Commands sent.
    pub command_sent: u64,
    /// Schedules sent.
    pub schedule_sent: u64,
    /// Samples processed (t_k in [0, t_end)).
    pub samples: u64,
    /// Shortest realised interval, s.
    pub interval_min_s: Option<f64>,
    /// Longest realised interval, s.
    pub interval_max_s: Option<f64>,
    /// Mean realised interval, s.
    pub interval_mean_s: Option<f64>,
    /// FNV-1a over (step, x_k, u_k): equals `kairos sim`'s under the virtual clock.
    pub trajectory_hash: String,
    /// Weights at the end.
    pub weights: Vec<f64>,
    /// First refusal (divergence), if any: (t, why).
    pub refused_at_s: Option<f64>,
    /// Why it refused.
    pub refusal: Option<String>,
    /// Where the inter-event times collapsed onto the rule's check period (crate
    /// kairos_core::outcome::ZENO), s.
    #[serde(default)]
    pub zeno_at_s: Option<f64>,
    /// Wall time of one on_sample step (critic + trigger prediction).
    pub step_us: Percentiles,
    /// Plant time at which a due sample was later than the margin (the sensor went silent).
    pub sensor_silent_at_s: Vec<f64>,
    /// Whether this process resumed a dead controller (weights reloaded).
    pub resumed: bool,
    /// Samples whose critic update was computed before they arrived (t_{k+1} known).
    pub prepared_used: u64,
    /// Critic updates that changed the weights (this process's).
    #[serde(default)]
    pub critic_updates: u64,
    /// `irl`'s input map (kairos_core::irl::Identification).
    #[serde(default)]
    pub identification: Option<kairos_core::irl::Identification>,
    /// Pre-wake statistics (with --prewake).
    pub prewake: Option<PrewakeStats>,
    /// The first checkpoint that could not be written, if any (checkpoints on).
    pub checkpoint_error: Option<String>,
    /// The first write of the samples' trace file that failed, if any (traces on).
    #[serde(default)]
    pub trace_error: Option<String>,
    /// user + sys CPU time of the loop (from the first message handled to the end), s; None when
    /// the loop never started.
    pub cpu_s: Option<f64>,
    /// user + sys CPU time of the whole process, start-up included, s.
    pub cpu_total_s: f64,
    /// Wall time of the run, s.
    pub wall_s: f64,
    /// Why the run ended early, if it did.
    pub error: Option<String>,
}

/// Run the controller of the run `scope` until the last sample has been answered.
pub fn run(scope: &RunScope, setup: &Setup, opts: LoopOptions) -> Result<ControllerReport, LinkError> {
    let t0 = Instant::now();
    let node = scope.node("controller")?;
    run_on(&node, scope, setup, opts, t0)
}

/// Run the controller on `node` (any transport: `ipc` between processes, `local` in one).
pub fn run_on<S: Transport>(
    node: &Node<S>,
    scope: &RunScope,
    setup: &Setup,
    opts: LoopOptions,
    t0: Instant,
) -> Result<ControllerReport, LinkError> {
    let ports = Ports::open(node)?;
    let waiter = Waiter::new()?;
    let _attached = waiter.attach(ports.samples())?;
    let ckpt: Option<Checkpoint> = opts.resume.then(|| scope.read_checkpoint("controller")).flatten();
    let resumed = ckpt.is_some();
    let mut ctl = Controller::new(setup, ckpt);
    if opts.clock == kairos_link::ClockMode::Realtime {
        // The held input is u_k only once the command is applied (core/src/irl.rs).
        let s = kairos_core::irl::REALTIME_MIN_ID_INTERVAL_WALL_S * opts.speed;
        ctl.core_mut().critic_mut().set_min_id_interval(s);
    }
    if opts.trace {
        ctl = ctl.with_samples();
    }
    let mut driver = Driver::new(&ports, &waiter, setup, opts);
    let header = kairos_core::trace::samples_header(setup.plant.n, setup.plant.m, setup.basis.len());
    let mut saver = Saver {
        scope,
        ckpt: Checkpointer::new(scope, "controller", opts.checkpoint),
        trace: TraceFile::new("samples.csv", header, opts.trace),
    };
    // Before the first message: the peers are there and on this configuration.
    let joined = scope.join("controller", resumed, |check| driver.await_peers(check))?;
    driver.remote_sensor = scope.held_claim("sensor").is_some_and(|c| !c["remote"].is_null());
    let result = joined.and_then(|_| serve(&mut ctl, &mut driver, &mut saver));
    saver.flush(&ctl);
    let mut r = report(&ctl, &driver, setup.sim.dt_s, t0, result.err());
    r.resumed = resumed;
    r.checkpoint_error = saver.ckpt.error;
    r.trace_error = saver.trace.error;
    Ok(r)
}

/// What the controller writes as it goes: its checkpoint and its samples' trace file.
struct Saver<'a> {
    scope: &'a RunScope,
    ckpt: Checkpointer<'a>,
    trace: TraceFile,
}

impl Saver<'_> {
    /// Append the samples recorded since the last flush to the run's trace file.
    fn flush(&mut self, ctl: &Controller) {
        self.trace
            .flush(self.scope, ctl.sample_rows(), kairos_core::trace::sample_line);
    }
}

/// The loop: answer every sample until the run is answered to its end or the sensor leaves.
/// After each answer the checkpoint (and, with it, the samples so far) is written.
fn serve<S: Transport>(ctl: &mut Controller, driver: &mut Driver<S>, saver: &mut Saver) -> Result<(), LinkError> {
    let checkpoints = saver.ckpt.on();
    let mut started = false;
    loop {
        match driver.next(ctl)? {
            Event::Sample(s) => {
                let a = driver.answer(ctl, &s)?;
                saver.ckpt.save(|| ctl.checkpoint(driver.wire()));
                if checkpoints {
                    saver.flush(ctl);
                }
                // Marked after the first checkpoint: a controller killed before it can still
                // be restarted with --resume (it finds no checkpoint, and no mark).
                if !std::mem::replace(&mut started, true) {
                    saver.scope.mark_started("controller");
                }
                if ctl.done_after(&a) {
                    return Ok(());
                }
            }
            Event::Deadline => ctl.on_deadline(driver.late_t_s(), driver.margin_s()),
            _ => return Ok(()),
        }
    }
}

pub(crate) fn report<S: Transport>(
    ctl: &Controller,
    driver: &Driver<S>,
    dt: f64,
    t0: Instant,
    error: Option<LinkError>,
) -> ControllerReport {
    let w = ctl.total(driver.wire());
    let log = ctl.log();
    let (imin, imax, imean) = log.intervals_s(dt);
    ControllerReport {
        role: "controller".into(),
        sample_received: w.sample_received,
        sample_skipped: w.sample_skipped,
        command_sent: w.command_sent,
        schedule_sent: w.schedule_sent,
        samples: log.samples,
        interval_min_s: imin,
        interval_max_s: imax,
        interval_mean_s: imean,
        trajectory_hash: log.hash_hex(),
        weights: ctl.core().weights().to_vec(),
        refused_at_s: ctl.refused().map(|r| r.0),
        refusal: ctl.refused().map(|r| r.1.clone()),
        zeno_at_s: log.zeno_at_s(dt),
        step_us: driver.step_hist.percentiles(),
        prepared_used: ctl.core().prepared_used(),
        critic_updates: ctl.core().critic().updates(),
        identification: ctl.core().critic().identification(),
        sensor_silent_at_s: ctl.sensor_silent_at_s().to_vec(),
        resumed: false,
        prewake: driver.prewake_stats(),
        checkpoint_error: None,
        trace_error: None,
        cpu_s: driver.cpu0.map(|cpu0| cpu_time_s() - cpu0),
        cpu_total_s: cpu_time_s(),
        wall_s: t0.elapsed().as_secs_f64(),
        error: error.map(|e| e.to_string()),
    }
}
