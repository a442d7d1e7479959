//! The controller as a state machine: a sample in, a command and a schedule out. No port, no
//! clock: the driver ([`crate::driver`]) hands it each sample and sends what it answers.

use kairos_core::controller::Refusal;
use kairos_core::critic::CriticLaw;
use kairos_core::integrate::moments_len;
use kairos_core::irl::Reading;
use kairos_core::sim::SampleLog;
use kairos_core::trace::SampleRow;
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
    /// The critic's ε̂_M.
    #[serde(default)]
    pub eps_m: f64,
    /// (t_k, x_k, u_k) of the last sample answered.
    pub last: Option<(f64, Vec<f64>, Vec<f64>)>,
    /// The run's samples so far.
    pub log: SampleLog,
    /// Samples received.
    pub sample_received: u64,
    /// Samples superseded by a newer one before they were answered.
    #[serde(default)]
    pub sample_skipped: u64,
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
    /// Samples superseded by a newer one before they were answered.
    pub sample_skipped: u64,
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
    /// Every sample with its answer (`--out`), as `kairos sim` records them.
    rows: Option<Vec<SampleRow>>,
}

impl Controller {
    /// A controller for `setup`, resuming a dead one's checkpoint if given.
    pub fn new(setup: &Setup, resume: Option<Checkpoint>) -> Controller {
        let mut c = Controller {
            ctl: setup.controller.clone(),
            log: SampleLog::watching_zeno(setup.trigger.zeno_floor_steps()),
            refused: None,
            silent: Vec::new(),
            n: setup.plant.n,
            m: setup.plant.m,
            dt: setup.sim.dt_s,
            end: (setup.sim.t_end_s / setup.sim.dt_s).round() as u64,
            schedule_known: setup.trigger.schedule_known(),
            ahead: None,
            base: Wire::default(),
            rows: None,
        };
        if let Some(k) = resume {
            c.ctl.resume(&k.weights, k.eps_m, k.last);
            c.log = k.log;
            c.refused = k.refused;
            c.silent = k.sensor_silent_at_s;
            c.base = Wire {
                sample_received: k.sample_received,
                sample_skipped: k.sample_skipped,
                command_sent: k.command_sent,
                schedule_sent: k.schedule_sent,
            };
        }
        c
    }

    /// Record every sample: t_k, x_k, u_k, the planned Δ_k and the weights after the update
    /// (the rows of `kairos sim`'s samples.csv).
    pub fn with_samples(mut self) -> Controller {
        self.rows = Some(Vec::new());
        self
    }

    /// The samples recorded so far (none without [`Controller::with_samples`]).
    pub fn sample_rows(&self) -> &[SampleRow] {
        self.rows.as_deref().unwrap_or(&[])
    }

    /// The step at a sample: learn on the interval just ended, u_k = û(x_k), t_{k+1}.
    pub fn on_sample(&mut self, s: &Sample) -> Answer {
        let (n, m) = (self.n, self.m);
        // `irl` learns from the plant's integrators read with x (core/src/irl.rs).
        let reading = (self.ctl.critic().law() == CriticLaw::Irl).then(|| Reading {
            cost: s.cost,
            moments: s.moments[..moments_len(n)].to_vec(),
        });
        let d = self.ctl.on_reading(s.t_s, &s.x[..n], reading.as_ref());
        self.log.record(s.step, &s.x[..n], &d.u[..m]);
        if let Some(rows) = self.rows.as_mut() {
            rows.push(SampleRow {
                // As the simulator stamps it: step × dt.
                t_s: s.step as f64 * self.dt,
                x: s.x[..n].to_vec(),
                u: d.u[..m].to_vec(),
                planned_interval_s: d.interval_s,
                weights: self.ctl.weights().to_vec(),
            });
        }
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
                wait: 0,
                flags: 0,
            },
            schedule: Schedule {
                seq: s.seq,
                next_step,
                next_t_s: d.next_t_s,
                u,
                m: m as u32,
                flags: 0,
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
            eps_m: self.ctl.eps_m(),
            last: self.ctl.last_sample(),
            log: self.log.clone(),
            sample_received: w.sample_received,
            sample_skipped: w.sample_skipped,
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
            sample_skipped: self.base.sample_skipped + wire.sample_skipped,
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

    /// The core controller, to adjust.
    pub fn core_mut(&mut self) -> &mut kairos_core::Controller {
        &mut self.ctl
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

#[cfg(test)]
mod tests {
    use super::*;
    use kairos_core::trigger::TriggerKind;
    use kairos_core::RunConfig;

    fn setup(trigger: TriggerKind) -> Setup {
        let mut c = RunConfig::new("pendulum");
        c.trigger = Some(trigger);
        c.t_end_s = Some(5.0);
        Setup::build(&c).expect("preset builds")
    }

    fn sample(seq: u64, step: u64, x: &[f64]) -> Sample {
        let mut s = Sample::zeroed();
        s.seq = seq;
        s.step = step;
        s.t_s = step as f64 * 1e-3;
        s.x[..x.len()].copy_from_slice(x);
        s.n = x.len() as u32;
        s.t_pub_ns = 777;
        s
    }

    #[test]
    fn a_sample_is_answered_with_the_core_controllers_input_and_instant() {
        let st = setup(TriggerKind::Paper);
        let mut ctl = Controller::new(&st, None);
        let mut reference = st.controller.clone();
        let x = [0.5, -0.5];
        let a = ctl.on_sample(&sample(0, 0, &x));
        let d = reference.on_sample(0.0, &x);
        assert_eq!(a.command.u[0], d.u[0]);
        assert_eq!((a.command.seq, a.schedule.seq), (0, 0));
        assert_eq!(a.command.interval_steps, d.interval_steps);
        assert_eq!(a.schedule.next_step, d.interval_steps);
        assert_eq!(a.command.t_sample_pub_ns, 777, "latency is measured from the sample");
        assert_eq!(a.command.refusal, 0);
        assert!(!a.last);
        assert_eq!(ctl.samples(), 1);
    }

    #[test]
    fn an_update_prepared_before_the_sample_gives_the_same_answer() {
        let st = setup(TriggerKind::Predictive);
        let mut early = Controller::new(&st, None);
        let mut plain = Controller::new(&st, None);
        let x0 = [0.5, -0.5];
        let a = early.on_sample(&sample(0, 0, &x0));
        plain.on_sample(&sample(0, 0, &x0));
        assert!(early.prepare_next(&a).is_some(), "a scheduled rule knows t_1");
        let k = a.schedule.next_step;
        let x1 = [0.4, -0.3];
        let b1 = early.on_sample(&sample(1, k, &x1));
        let b2 = plain.on_sample(&sample(1, k, &x1));
        assert_eq!(b1.command.u[0].to_bits(), b2.command.u[0].to_bits());
        assert_eq!(early.core().weights(), plain.core().weights());
        assert_eq!(early.core().prepared_used(), 1);
    }

    #[test]
    fn under_event_only_the_sensor_knows_the_end() {
        let st = setup(TriggerKind::Event);
        let mut ctl = Controller::new(&st, None);
        let a = ctl.on_sample(&sample(0, 4_990, &[0.01, 0.0]));
        assert!(a.last, "the heartbeat lies past t_end");
        assert!(!ctl.done_after(&a));
        assert!(ctl.prepare_next(&a).is_none());
    }

    #[test]
    fn a_non_finite_state_is_refused_and_recorded_once() {
        let st = setup(TriggerKind::Paper);
        let mut ctl = Controller::new(&st, None);
        let a = ctl.on_sample(&sample(0, 0, &[f64::NAN, 0.0]));
        assert_ne!(a.command.refusal, 0);
        ctl.on_sample(&sample(1, 50, &[f64::INFINITY, 0.0]));
        assert_eq!(ctl.refused().map(|r| r.0), Some(0.0));
    }

    #[test]
    fn a_checkpoint_resumes_weights_log_and_counters() {
        let st = setup(TriggerKind::Paper);
        let mut ctl = Controller::new(&st, None);
        let mut x = [0.5, -0.5, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0];
        let mut step = 0;
        for k in 0..4 {
            let a = ctl.on_sample(&sample(k, step, &x[..2]));
            step = a.schedule.next_step;
            x[0] *= 0.8;
        }
        ctl.on_deadline(1.0, 0.05);
        let wire = Wire {
            sample_received: 4,
            sample_skipped: 1,
            command_sent: 4,
            schedule_sent: 4,
        };
        let c = ctl.checkpoint(wire);
        // Through JSON, as the checkpoint file carries it.
        let back: Checkpoint = serde_json::from_str(&serde_json::to_string(&c).unwrap()).unwrap();
        let mut resumed = Controller::new(&st, Some(back));
        assert_eq!(resumed.core().weights(), ctl.core().weights());
        assert_eq!(resumed.log().hash_hex(), ctl.log().hash_hex());
        assert_eq!(resumed.sensor_silent_at_s(), &[1.05]);
        assert_eq!(resumed.total(Wire::default()).command_sent, 4);
        assert_eq!(resumed.total(Wire::default()).sample_skipped, 1);
        // Both learn the same from the next sample: the resumed one carries (t_k, x_k, u_k).
        let s = sample(4, step, &x[..2]);
        let (a, b) = (ctl.on_sample(&s), resumed.on_sample(&s));
        assert_eq!(a.command.u[0].to_bits(), b.command.u[0].to_bits());
        assert_eq!(ctl.core().weights(), resumed.core().weights());
    }
}
