//! The controller as a state machine: a sample in, a command and a schedule out. No port, no
//! clock: the driver ([`crate::driver`]) hands it each sample and sends what it answers.

use kairos_core::controller::Refusal;
use kairos_core::sim::SampleLog;
use kairos_core::{Setup, MAX_M};
use kairos_link::payload::{Command, Sample, Schedule};
use serde::{Deserialize, Serialize};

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
pub struct Checkpoint {
    /// Critic weights.
    pub weights: Vec<f64>,
    /// (t_k, x_k, u_k) of the last sample answered.
    pub last: Option<(f64, Vec<f64>, Vec<f64>)>,
    /// The run's samples so far.
    pub log: SampleLog,
    /// Samples received.
    pub sample_received: u64,
    /// Commands sent.
    pub command_sent: u64,
    /// Schedules sent.
    pub schedule_sent: u64,
    /// The first refusal: (t, why).
    pub refused: Option<(f64, String)>,
    /// Plant times the sensor was silent.
    pub sensor_silent_at_s: Vec<f64>,
}

/// Messages the controller's ports counted (this process only).
#[derive(Debug, Clone, Copy, Default)]
pub struct Wire {
    /// Samples received.
    pub sample_received: u64,
    /// Commands sent.
    pub command_sent: u64,
    /// Schedules sent.
    pub schedule_sent: u64,
}

/// The answer to one sample.
#[derive(Debug, Clone, Copy)]
pub struct Answer {
    /// To the actuator: u_k until t_{k+1}.
    pub command: Command,
    /// To the sensor: wake at t_{k+1}.
    pub schedule: Schedule,
    /// t_{k+1}, plant s.
    pub next_t_s: f64,
    /// t_{k+1} is at or past the end of the run.
    pub last: bool,
}

/// The controller's state: the core controller (the very code `kairos sim` runs) and the
/// run's record.
#[derive(Debug, Clone)]
pub struct Controller {
    ctl: kairos_core::Controller,
    log: SampleLog,
    refused: Option<(f64, String)>,
    silent: Vec<f64>,
    n: usize,
    m: usize,
    dt: f64,
    end: u64,
    /// Every t_{k+1} is fixed when u_k goes out (not `event`).
    schedule_known: bool,
    /// The instant whose critic update was computed ahead.
    ahead: Option<f64>,
    base: Wire,
}

impl Controller {
    /// A controller for `setup`, resuming a dead one's checkpoint if given.
    pub fn new(setup: &Setup, resume: Option<Checkpoint>) -> Controller {
        let mut c = Controller {
            ctl: setup.controller.clone(),
            log: SampleLog::default(),
            refused: None,
            silent: Vec::new(),
            n: setup.plant.n,
            m: setup.plant.m,
            dt: setup.sim.dt_s,
            end: (setup.sim.t_end_s / setup.sim.dt_s).round() as u64,
            schedule_known: setup.trigger.schedule_known(),
            ahead: None,
            base: Wire::default(),
        };
        if let Some(k) = resume {
            c.ctl.resume(&k.weights, k.last);
            c.log = k.log;
            c.refused = k.refused;
            c.silent = k.sensor_silent_at_s;
            c.base = Wire {
                sample_received: k.sample_received,
                command_sent: k.command_sent,
                schedule_sent: k.schedule_sent,
            };
        }
        c
    }

    /// The step at a sample: learn on the interval just ended, u_k = û(x_k), t_{k+1}.
    pub fn on_sample(&mut self, s: &Sample) -> Answer {
        let (n, m) = (self.n, self.m);
        let d = self.ctl.on_sample(s.t_s, &s.x[..n]);
        self.log.record(s.step, &s.x[..n], &d.u[..m]);
        if let (None, Some(r)) = (&self.refused, d.refusal) {
            self.refused = Some((s.t_s, r.describe().to_string()));
        }
        let mut u = [0.0; MAX_M];
        u[..m].copy_from_slice(&d.u[..m]);
        let next_step = s.step + d.interval_steps;
        Answer {
            command: Command {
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
            schedule: Schedule {
                seq: s.seq,
                next_step,
                next_t_s: d.next_t_s,
                t_pub_ns: 0,
            },
            next_t_s: d.next_t_s,
            last: next_step >= self.end,
        }
    }

    /// After the answer went out: with t_{k+1} known, compute the critic's update over
    /// [t_k, t_{k+1}) now, before that sample arrives (bit-identical: same data, same
    /// arithmetic; see docs/architecture.md). Returns the instant prepared for.
    pub fn prepare_next(&mut self, a: &Answer) -> Option<f64> {
        if !self.schedule_known || a.last {
            return None;
        }
        // As the sensor stamps it: step × dt.
        let t_next = a.schedule.next_step as f64 * self.dt;
        self.ctl.prepare(t_next);
        self.ahead = Some(t_next);
        self.ahead
    }

    /// Just before the next sample is due: bring the step's caches back (and the prepared
    /// update, should it have been dropped). Returns a value for `black_box`.
    pub fn warm(&mut self) -> f64 {
        if let Some(t) = self.ahead {
            self.ctl.prepare(t);
        }
        self.ctl.warm()
    }

    /// Whether the run is answered to its end (scheduled rules: the last t_{k+1} is past
    /// t_end). Under `event` only the sensor knows when it is over; it says so by leaving.
    pub fn done_after(&self, a: &Answer) -> bool {
        self.schedule_known && a.last
    }

    /// The sample due at plant time `t_due_s` did not come within the margin (`margin_s`,
    /// plant s): the sensor is silent.
    pub fn on_deadline(&mut self, t_due_s: f64, margin_s: f64) {
        self.silent.push(t_due_s + margin_s);
    }

    /// Samples answered.
    pub fn samples(&self) -> u64 {
        self.log.samples
    }

    /// The counters so far, as a restarted controller reloads them.
    pub fn checkpoint(&self, wire: Wire) -> Checkpoint {
        let w = self.total(wire);
        Checkpoint {
            weights: self.ctl.weights().to_vec(),
            last: self.ctl.last_sample(),
            log: self.log.clone(),
            sample_received: w.sample_received,
            command_sent: w.command_sent,
            schedule_sent: w.schedule_sent,
            refused: self.refused.clone(),
            sensor_silent_at_s: self.silent.clone(),
        }
    }

    /// This process's counts plus its predecessors'.
    pub fn total(&self, wire: Wire) -> Wire {
        Wire {
            sample_received: self.base.sample_received + wire.sample_received,
            command_sent: self.base.command_sent + wire.command_sent,
            schedule_sent: self.base.schedule_sent + wire.schedule_sent,
        }
    }

    /// The run's sample log.
    pub fn log(&self) -> &SampleLog {
        &self.log
    }

    /// The core controller.
    pub fn core(&self) -> &kairos_core::Controller {
        &self.ctl
    }

    /// The first refusal: (t, why).
    pub fn refused(&self) -> Option<&(f64, String)> {
        self.refused.as_ref()
    }

    /// Plant times the sensor was silent.
    pub fn sensor_silent_at_s(&self) -> &[f64] {
        &self.silent
    }
}
