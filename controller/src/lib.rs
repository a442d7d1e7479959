//! The controller process: sleeps in a WaitSet on the sample event, drains every pending
//! sample, and for each runs the core's `Controller::on_sample` — the very code the
//! simulator runs — then publishes the command (u_k, t_{k+1}) to the actuator and the
//! schedule (t_{k+1}) to the sensor.

use std::time::Instant;

use kairos_core::controller::Refusal;
use kairos_core::sim::SampleLog;
use kairos_core::trigger::TriggerKind;
use kairos_core::{Setup, MAX_M};
use kairos_link::clock::{cpu_time_s, now_ns};
use kairos_link::payload::{Command, Sample, Schedule};
use kairos_link::stats::{DurationHistogram, Percentiles};
use kairos_link::{attach, names, wait_for, wait_once, waitset, Inbox, LinkError, LoopOptions, Outbox, Qos, RunScope};
use serde::{Deserialize, Serialize};

/// What the controller measured.
#[derive(Debug, Clone, Serialize)]
pub struct ControllerReport {
    /// Always "controller".
    pub role: &'static str,
    /// Samples received.
    pub sample_received: u64,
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
    /// Wall time of one on_sample step (critic + trigger prediction).
    pub step_us: Percentiles,
    /// Plant time at which a due sample was later than the margin (the sensor went silent).
    pub sensor_silent_at_s: Vec<f64>,
    /// Whether this process resumed a dead controller (weights reloaded).
    pub resumed: bool,
    /// Samples whose critic update was computed before they arrived (t_{k+1} known).
    pub prepared_used: u64,
    /// Pre-wake statistics (with --prewake).
    pub prewake: Option<kairos_link::prewake::PrewakeStats>,
    /// user + sys CPU time of the loop (from the first message handled to the end), s.
    pub cpu_s: f64,
    /// user + sys CPU time of the whole process, start-up included, s.
    pub cpu_total_s: f64,
    /// Wall time of the run, s.
    pub wall_s: f64,
    /// Why the run ended early, if it did.
    pub error: Option<String>,
}

/// Encode a refusal on the wire (0 = none).
pub fn refusal_code(r: Option<Refusal>) -> u32 {
    match r {
        None => 0,
        Some(Refusal::NonFiniteState) => 1,
        Some(Refusal::StateExploded) => 2,
        Some(Refusal::CriticDiverged) => 3,
        Some(Refusal::NonFiniteInput) => 4,
    }
}

/// What a restarted controller reloads: its weights, the sample it learns from next, the
/// run's sample log and its counters.
#[derive(Debug, Clone, Serialize, Deserialize)]
struct Checkpoint {
    weights: Vec<f64>,
    last: Option<(f64, Vec<f64>, Vec<f64>)>,
    log: SampleLog,
    sample_received: u64,
    command_sent: u64,
    schedule_sent: u64,
    refused: Option<(f64, String)>,
    sensor_silent_at_s: Vec<f64>,
}

/// Run the controller until the last sample of the run has been answered.
pub fn run(scope: &RunScope, setup: &Setup, opts: LoopOptions) -> Result<ControllerReport, LinkError> {
    let t0 = Instant::now();
    let node = scope.node("controller")?;
    let samples = Inbox::<Sample>::open(&node, names::SAMPLE, Qos::QUEUE)?;
    let commands = Outbox::<Command>::open(&node, names::COMMAND, Qos::QUEUE)?;
    let schedules = Outbox::<Schedule>::open(&node, names::SCHEDULE, Qos::QUEUE)?;
    let mut ctl = setup.controller.clone();
    let mut log = SampleLog::default();
    let mut step_hist = DurationHistogram::default();
    let mut pw = kairos_link::prewake::Prewake::default();
    let mut refused: Option<(f64, String)> = None;
    let mut silent: Vec<f64> = Vec::new();
    let (mut rx_base, mut cmd_base, mut sched_base) = (0u64, 0u64, 0u64);
    let ckpt: Option<Checkpoint> = if opts.resume {
        scope.read_checkpoint("controller")
    } else {
        None
    };
    let resumed = ckpt.is_some();
    if let Some(c) = ckpt {
        ctl.resume(&c.weights, c.last);
        log = c.log;
        rx_base = c.sample_received;
        cmd_base = c.command_sent;
        sched_base = c.schedule_sent;
        refused = c.refused;
        silent = c.sensor_silent_at_s;
    }
    // When the next sample is due (wall ns) and its plant time.
    let mut due: Option<(u64, f64)> = None;
    let end = (setup.sim.t_end_s / setup.sim.dt_s).round() as u64;
    let (n, m) = (setup.plant.n, setup.plant.m);
    let event = setup.trigger.kind == TriggerKind::Event;

    let cpu0 = std::cell::Cell::new(None);
    let result = (|| -> Result<(), LinkError> {
        let ws = waitset()?;
        let _g = attach(&ws, &samples.listener)?;
        if !resumed {
            wait_for("the sensor and actuator to connect", opts.startup_timeout, || {
                samples.publishers() >= 1 && commands.subscribers() >= 1 && schedules.subscribers() >= 1
            })?;
        }
        let mut done = false;
        let mut last_rx = Instant::now();
        let mut leaving = false;
        let prewake = opts.prewake && opts.clock == kairos_link::ClockMode::Realtime && !event;
        let mut epoch: Option<u64> = None;
        let mut next_deadline: Option<u64> = None;
        let mut missed: Option<u64> = None;
        // Realtime with a scheduled trigger: every t_{k+1} is known when u_k goes out.
        let schedule_known = opts.clock == kairos_link::ClockMode::Realtime && !event;
        let mut ahead: Option<f64> = None;
        while !done {
            let mut err = None;
            let got = samples.drain(|s| {
                if done || err.is_some() {
                    return;
                }
                let t_start = now_ns();
                let d = ctl.on_sample(s.t_s, &s.x[..n]);
                log.record(s.step, &s.x[..n], &d.u[..m]);
                if let (None, Some(r)) = (&refused, d.refusal) {
                    refused = Some((s.t_s, r.describe().to_string()));
                }
                let mut u = [0.0; MAX_M];
                u[..m].copy_from_slice(&d.u[..m]);
                let next_step = s.step + d.interval_steps;
                // Stamped in the chunk, just before it goes (the loan is not part of the hop).
                let mut t_pub = 0;
                let send = if prewake {
                    Outbox::send_quiet_with
                } else {
                    Outbox::send_with
                };
                let r1 = send(
                    &commands,
                    |c: &mut Command| {
                        t_pub = now_ns();
                        c.t_pub_ns = t_pub;
                    },
                    Command {
                        seq: s.seq,
                        step: s.step,
                        interval_steps: d.interval_steps,
                        next_t_s: d.next_t_s,
                        u,
                        m: m as u32,
                        refusal: refusal_code(d.refusal),
                        t_sample_pub_ns: s.t_pub_ns,
                        t_pub_ns: 0,
                    },
                );
                if r1.is_ok() {
                    step_hist.record_diff_ns(t_pub, t_start);
                }
                if prewake {
                    // The actuator may be spinning on this core: hand it the CPU now.
                    std::thread::yield_now();
                }
                let r2 = schedules.send(Schedule {
                    seq: s.seq,
                    next_step,
                    next_t_s: d.next_t_s,
                    // (t_pub is 0 only if the command's send failed: its error ends the run.)
                    t_pub_ns: if t_pub != 0 { t_pub } else { now_ns() },
                });
                // With pre-wake the actuator is spinning for the command: wake it (in case it
                // is blocked) only after the schedule is out.
                let r3 = if prewake { commands.notify() } else { Ok(()) };
                if let Err(e) = r1.and(r2).and(r3) {
                    err = Some(e);
                }
                if let Some(d) = missed.take() {
                    pw.arrived_late(d);
                }
                if schedule_known && next_step < end {
                    // t_{k+1} is known: the critic's update over [t_k, t_{k+1}) can be done
                    // now, before the sample (as the sensor stamps it: step × dt).
                    let t_next = next_step as f64 * setup.sim.dt_s;
                    ctl.prepare(t_next);
                    ahead = Some(t_next);
                }
                if prewake {
                    // The sensor's epoch: its sample 0 left at plant time 0 (within µs).
                    let e = *epoch.get_or_insert(s.t_pub_ns.saturating_sub(opts.wall_ns(s.t_s)));
                    next_deadline = (next_step < end).then(|| e + opts.wall_ns(d.next_t_s));
                }
                if opts.clock == kairos_link::ClockMode::Realtime {
                    due = Some((
                        s.t_pub_ns + opts.wall_ns(d.interval_s) + opts.margin.as_nanos() as u64,
                        d.next_t_s,
                    ));
                }
                if opts.checkpoint {
                    let _ = scope.write_checkpoint(
                        "controller",
                        &Checkpoint {
                            weights: ctl.weights().to_vec(),
                            last: ctl.last_sample(),
                            log: log.clone(),
                            sample_received: rx_base + samples.received(),
                            command_sent: cmd_base + commands.sent(),
                            schedule_sent: sched_base + schedules.sent(),
                            refused: refused.clone(),
                            sensor_silent_at_s: silent.clone(),
                        },
                    );
                }
                // The heartbeat of `event` may be preempted by the sensor: only it knows
                // when the run is over, and it says so by leaving.
                if cpu0.get().is_none() {
                    // CPU of the loop is counted from the first sample handled on.
                    cpu0.set(Some(cpu_time_s()));
                }
                if !event && next_step >= end {
                    done = true;
                }
            })?;
            if let Some(e) = err {
                return Err(e);
            }
            if got > 0 {
                last_rx = Instant::now();
            }
            if done {
                break;
            }
            if log.samples > 0 && samples.publishers() == 0 && (event || !opts.supervised) {
                // The sensor left (after its last look, or it died and nobody restarts it):
                // answer what it sent (one more drain) and end.
                if leaving {
                    break;
                }
                leaving = true;
                continue;
            }
            // Pre-wake: sleep to just before the next sample is due, then spin for it.
            if let Some(deadline) = next_deadline.take() {
                let mut warmed = false;
                let ready = || {
                    if !warmed {
                        // First thing after the pre-wake sleep: warm the step's caches and
                        // the chunks the answer will be written into.
                        if let Some(t) = ahead {
                            ctl.prepare(t);
                        }
                        std::hint::black_box(ctl.warm());
                        let _ = commands.preload();
                        let _ = schedules.preload();
                        warmed = true;
                    }
                    // (An error is surfaced by the drain that follows.)
                    samples.take_one().unwrap_or(true)
                };
                if pw.wait(deadline, ready) {
                    continue;
                }
                missed = Some(deadline);
            }
            // Blocking: loan the answer's chunks now rather than after the wake-up.
            if opts.clock == kairos_link::ClockMode::Realtime {
                let _ = commands.preload();
                let _ = schedules.preload();
            }
            let timeout = match due {
                Some((d, _)) => std::time::Duration::from_nanos(d.saturating_sub(now_ns()).max(1_000_000)),
                None => std::time::Duration::from_millis(100),
            };
            if !wait_once(&ws, timeout.min(std::time::Duration::from_millis(100)))? {
                return Err(LinkError::Timeout(0.0, "termination request".into()));
            }
            if let Some((d, t_due)) = due {
                if now_ns() > d {
                    // The sample due at t_due is later than the margin: the sensor is silent.
                    silent.push(t_due + opts.margin.as_secs_f64() * opts.speed);
                    due = None;
                }
            }
            if last_rx.elapsed() > opts.peer_timeout {
                return Err(LinkError::Timeout(opts.peer_timeout.as_secs_f64(), "a sample".into()));
            }
        }
        Ok(())
    })();
    let (imin, imax, imean) = log.intervals_s(setup.sim.dt_s);
    Ok(ControllerReport {
        role: "controller",
        sample_received: rx_base + samples.received(),
        command_sent: cmd_base + commands.sent(),
        schedule_sent: sched_base + schedules.sent(),
        samples: log.samples,
        interval_min_s: imin,
        interval_max_s: imax,
        interval_mean_s: imean,
        trajectory_hash: log.hash_hex(),
        weights: ctl.weights().to_vec(),
        refused_at_s: refused.as_ref().map(|r| r.0),
        refusal: refused.map(|r| r.1),
        step_us: step_hist.percentiles(),
        prepared_used: ctl.prepared_used(),
        sensor_silent_at_s: silent,
        resumed,
        prewake: opts.prewake.then(|| pw.stats()),
        cpu_s: cpu_time_s() - cpu0.get().unwrap_or_else(cpu_time_s),
        cpu_total_s: cpu_time_s(),
        wall_s: t0.elapsed().as_secs_f64(),
        error: result.err().map(|e| e.to_string()),
    })
}
