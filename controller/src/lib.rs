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
use serde::Serialize;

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
    let mut refused: Option<(f64, Refusal)> = None;
    let end = (setup.sim.t_end_s / setup.sim.dt_s).round() as u64;
    let (n, m) = (setup.plant.n, setup.plant.m);
    let event = setup.trigger.kind == TriggerKind::Event;

    let cpu0 = std::cell::Cell::new(None);
    let result = (|| -> Result<(), LinkError> {
        let ws = waitset()?;
        let _g = attach(&ws, &samples.listener)?;
        wait_for("the sensor and actuator to connect", opts.startup_timeout, || {
            samples.publishers() >= 1 && commands.subscribers() >= 1 && schedules.subscribers() >= 1
        })?;
        let mut done = false;
        let mut last_rx = Instant::now();
        while !done {
            let mut err = None;
            let got = samples.drain(|s| {
                if done || err.is_some() {
                    return;
                }
                let t_start = now_ns();
                let d = ctl.on_sample(s.t_s, &s.x[..n]);
                log.record(s.step, &s.x[..n], &d.u[..m]);
                if let (None, Some(r)) = (refused, d.refusal) {
                    refused = Some((s.t_s, r));
                }
                let mut u = [0.0; MAX_M];
                u[..m].copy_from_slice(&d.u[..m]);
                let next_step = s.step + d.interval_steps;
                let t_pub = now_ns();
                step_hist.record_diff_ns(t_pub, t_start);
                let r1 = commands.send(Command {
                    seq: s.seq,
                    step: s.step,
                    interval_steps: d.interval_steps,
                    next_t_s: d.next_t_s,
                    u,
                    m: m as u32,
                    refusal: refusal_code(d.refusal),
                    t_sample_pub_ns: s.t_pub_ns,
                    t_pub_ns: t_pub,
                });
                let r2 = schedules.send(Schedule {
                    seq: s.seq,
                    next_step,
                    next_t_s: d.next_t_s,
                    t_pub_ns: t_pub,
                });
                if let Err(e) = r1.and(r2) {
                    err = Some(e);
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
            if event && log.samples > 0 && samples.publishers() == 0 {
                // The sensor left after its last look: drain what it sent and end.
                samples.drain(|_| {})?;
                break;
            }
            if !wait_once(&ws, std::time::Duration::from_millis(100))? {
                return Err(LinkError::Timeout(0.0, "termination request".into()));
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
        sample_received: samples.received(),
        command_sent: commands.sent(),
        schedule_sent: schedules.sent(),
        samples: log.samples,
        interval_min_s: imin,
        interval_max_s: imax,
        interval_mean_s: imean,
        trajectory_hash: log.hash_hex(),
        weights: ctl.weights().to_vec(),
        refused_at_s: refused.map(|r| r.0),
        refusal: refused.map(|r| r.1.describe().to_string()),
        step_us: step_hist.percentiles(),
        cpu_s: cpu_time_s() - cpu0.get().unwrap_or_else(cpu_time_s),
        cpu_total_s: cpu_time_s(),
        wall_s: t0.elapsed().as_secs_f64(),
        error: result.err().map(|e| e.to_string()),
    })
}
