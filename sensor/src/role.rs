//! The sensor as a state machine: which instant comes next, what to transmit there, and what
//! it counted. No port, no clock: the driver ([`crate::driver`]) wakes it at the instants it
//! asks for and hands it what it read there.

use std::sync::Arc;

use kairos_core::trigger::Reference;
use kairos_core::watch::Watch;
use kairos_core::world::{Noise, PushReport, Reactions};
use kairos_core::{Setup, MAX_N};
use kairos_link::payload::{PlantState, Sample, Schedule, NONE_U64};
use kairos_link::stats::DurationHistogram;
use serde::{Deserialize, Serialize};

/// What the sensor does next.
#[derive(Debug, Clone, Copy)]
// A 472-byte Sample moved once per wake-up costs less than a heap allocation in the hot path.
#[allow(clippy::large_enum_variant)]
pub enum Next {
    /// Transmit this sample (the driver stamps the wake and publish times).
    Publish(Sample),
    /// Sleep to plant step `step` and read the plant there. In lockstep the plant is first
    /// moved there, once command `after_command` (or [`NONE_U64`]) is in force.
    Wake {
        /// The instant, in integration steps.
        step: u64,
        /// The command that must be applied before the plant moves (lockstep).
        after_command: u64,
    },
    /// The run is over; in lockstep the plant is still moved to `step` first.
    End {
        /// The last instant.
        step: u64,
        /// As for [`Next::Wake`].
        after_command: u64,
    },
}

/// What the driver read when the sensor woke.
#[derive(Debug, Clone, Copy)]
pub struct Reading {
    /// The newest plant state.
    pub plant: PlantState,
    /// Wake-up minus planned deadline, ns (realtime).
    pub late_ns: Option<u64>,
    /// The deadline had passed before the sensor went to sleep.
    pub overran: bool,
}

/// What a restarted sensor needs: where the sequence stands and the run's counters.
#[derive(Debug, Clone, Default, Serialize, Deserialize)]
pub struct Checkpoint {
    /// The next sample's k.
    pub next_seq: u64,
    /// Samples published (by this sensor and the ones before it).
    pub sample_sent: u64,
    /// Schedules received.
    pub schedule_received: u64,
    /// Plant-state updates received.
    pub plant_received: u64,
    /// Wake-ups.
    pub wakeups: u64,
    /// Overruns.
    pub overruns: u64,
    /// Stale reads.
    pub stale: u64,
    /// Wake jitter histogram (value ns, count).
    pub jitter_buckets: Vec<(u64, u64)>,
    /// Plant times the controller was silent.
    pub controller_silent_at_s: Vec<f64>,
    /// Plant times the actuator was silent.
    pub actuator_silent_at_s: Vec<f64>,
    /// Looks at the plant between scheduled instants (guarded).
    pub guard_wakeups: u64,
    /// The pushes and the samples that answered them.
    pub reactions: Reactions,
}

/// Messages the sensor's ports counted (this process only).
#[derive(Debug, Clone, Copy, Default)]
pub struct Wire {
    /// Samples sent.
    pub sample_sent: u64,
    /// Schedules received.
    pub schedule_received: u64,
    /// Plant states received.
    pub plant_received: u64,
}

/// The sensor's state.
#[derive(Debug, Clone)]
pub struct Sensor {
    n: usize,
    dt: f64,
    end: u64,
    period: u64,
    margin_steps: u64,
    /// The sensor's own check (event, guarded).
    watch: Option<Watch>,
    noise: Noise,
    guard_wakeups: u64,
    reactions: Reactions,
    /// The next sample's k.
    seq: u64,
    /// The instant the sensor is at (its last wake-up), steps.
    step: u64,
    /// The state last transmitted.
    x_k: [f64; MAX_N],
    /// The instant the controller scheduled (event: the heartbeat), steps.
    scheduled: u64,
    /// Event rule: looking at the plant every check period until the threshold fails.
    watching: bool,
    base: Checkpoint,
    wakeups: u64,
    overruns: u64,
    stale: u64,
    jitter: DurationHistogram,
    controller_silent: Vec<f64>,
    actuator_silent: Vec<f64>,
}

impl Sensor {
    /// A sensor for `setup`; `margin_s` is how stale (plant s) a plant state may be before the
    /// actuator counts as silent. `resume` carries a dead sensor's checkpoint on.
    pub fn new(setup: &Setup, margin_s: f64, resume: Option<Checkpoint>) -> Sensor {
        let dt = setup.sim.dt_s;
        // A resumed sensor carries the reactions on; a new one starts them from the pushes.
        let reactions = match &resume {
            Some(c) => c.reactions.clone(),
            None => Reactions::new(&setup.world.pushes, dt),
        };
        let base = resume.unwrap_or_default();
        let mut jitter = DurationHistogram::default();
        for &(v, k) in &base.jitter_buckets {
            for _ in 0..k.min(1_000_000) {
                jitter.record_ns(v);
            }
        }
        Sensor {
            n: setup.plant.n,
            dt,
            end: (setup.sim.t_end_s / dt).round() as u64,
            period: ((setup.trigger.period_s / dt).round() as u64).max(1),
            margin_steps: (margin_s / dt) as u64,
            watch: setup
                .trigger
                .sensor_check()
                .map(|c| Watch::new(c, Arc::clone(&setup.plant), dt)),
            noise: setup.world.noise,
            guard_wakeups: base.guard_wakeups,
            reactions,
            seq: base.next_seq,
            step: 0,
            x_k: [0.0; MAX_N],
            scheduled: 0,
            watching: false,
            wakeups: base.wakeups,
            overruns: base.overruns,
            stale: base.stale,
            jitter,
            controller_silent: base.controller_silent_at_s.clone(),
            actuator_silent: base.actuator_silent_at_s.clone(),
            base,
        }
    }

    /// The first sample, from the first plant state. A resumed sensor samples at once, at the
    /// plant's current instant; a new one at t = 0.
    pub fn start(&mut self, first: &PlantState, resumed: bool) -> Next {
        self.step = if resumed { first.step } else { 0 };
        self.wakeups += 1;
        self.jitter.record_ns(1);
        self.transmit(first)
    }

    /// Read the plant at the current step as the sensor measures it (x with its noise, the
    /// plant's integrators as they are), and transmit it.
    fn transmit(&mut self, p: &PlantState) -> Next {
        self.x_k = self.noise.read(self.step, &p.x[..self.n]);
        self.reactions.on_sample(self.step);
        let mut s = self.sample();
        s.cost = p.cost;
        s.moments = p.moments;
        Next::Publish(s)
    }

    /// The k of the sample whose schedule the sensor awaits.
    pub fn awaiting(&self) -> u64 {
        self.seq
    }

    fn sample(&self) -> Sample {
        let mut s = Sample::zeroed();
        s.seq = self.seq;
        s.step = self.step;
        s.t_s = self.step as f64 * self.dt;
        s.x = self.x_k;
        s.n = self.n as u32;
        s
    }

    /// The controller answered the awaited sample (`Some`), or stayed silent past the margin
    /// at plant time `now_s` (`None`: sample again after one period, a heartbeat that lets a
    /// restarted controller pick the loop up at once).
    pub fn on_schedule(&mut self, s: Option<&Schedule>, now_s: f64) -> Next {
        let next = match s {
            Some(s) => s.next_step,
            None => {
                self.controller_silent.push(now_s);
                // The wait for the schedule took plant time (the margin is wall time: at 5×,
                // 50 ms is 250 plant ms): the heartbeat is the first period boundary not
                // already past, not one period after the sample — else plant time outruns the
                // sensor by the margin at every heartbeat (the run at 1×, a stall's backlog
                // of past instants to work through afterwards).
                let now_step = (now_s / self.dt - 1e-6).ceil().max(0.0) as u64;
                let periods = now_step.saturating_sub(self.step).div_ceil(self.period).max(1);
                self.step + periods * self.period
            }
        };
        self.watching = false;
        if let (Some(w), Some(s)) = (self.watch.as_mut(), s) {
            w.arm(self.step, &self.x_k[..self.n], &s.u[..(s.m as usize).min(s.u.len())]);
            self.watching = true;
        }
        self.scheduled = next.min(self.end);
        self.seq += 1;
        self.next_wake(self.seq - 1)
    }

    fn next_wake(&self, after_command: u64) -> Next {
        let step = match (self.watching, &self.watch) {
            (true, Some(w)) => (self.step + w.check().every_steps).min(self.scheduled),
            _ => self.scheduled,
        };
        if step >= self.end {
            Next::End { step, after_command }
        } else {
            Next::Wake { step, after_command }
        }
    }

    /// The sensor woke at `step` (plant time `now_s`) and read `r`.
    pub fn on_tick(&mut self, step: u64, r: &Reading, now_s: f64) -> Next {
        self.wakeups += 1;
        self.overruns += r.overran as u64;
        if let Some(late) = r.late_ns {
            self.jitter.record_ns(late);
        }
        let p = &r.plant;
        if p.step < step {
            self.stale += 1;
            if p.step + self.margin_steps < step {
                self.actuator_silent.push(now_s);
            }
        }
        self.step = step;
        let transmit = match (self.watching, self.watch.as_mut()) {
            (true, Some(_)) if step >= self.scheduled => true,
            (true, Some(w)) => {
                self.guard_wakeups += (w.check().reference == Reference::Prediction) as u64;
                let x = self.noise.read(step, &p.x[..self.n]);
                w.violated(step, &x[..self.n])
            }
            _ => true,
        };
        if transmit {
            self.transmit(p)
        } else {
            self.next_wake(NONE_U64)
        }
    }

    /// The counters so far, as a restarted sensor reloads them.
    pub fn checkpoint(&self, wire: Wire) -> Checkpoint {
        Checkpoint {
            next_seq: self.seq,
            sample_sent: self.base.sample_sent + wire.sample_sent,
            schedule_received: self.base.schedule_received + wire.schedule_received,
            plant_received: self.base.plant_received + wire.plant_received,
            wakeups: self.wakeups,
            overruns: self.overruns,
            stale: self.stale,
            jitter_buckets: self.jitter.buckets(),
            controller_silent_at_s: self.controller_silent.clone(),
            actuator_silent_at_s: self.actuator_silent.clone(),
            guard_wakeups: self.guard_wakeups,
            reactions: self.reactions.clone(),
        }
    }

    /// Looks of the guarded sensor between samples (None for the other rules).
    pub fn guard_wakeups(&self) -> Option<u64> {
        let guarded = self
            .watch
            .as_ref()
            .is_some_and(|w| w.check().reference == Reference::Prediction);
        guarded.then_some(self.guard_wakeups)
    }

    /// The pushes with their reactions.
    pub fn pushes(&self) -> Vec<PushReport> {
        self.reactions.report()
    }

    /// The wake jitter so far.
    pub fn jitter(&self) -> &DurationHistogram {
        &self.jitter
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use kairos_core::trigger::TriggerKind;
    use kairos_core::RunConfig;

    fn setup(trigger: TriggerKind, t_end: f64) -> Setup {
        let mut c = RunConfig::new("pendulum");
        c.trigger = Some(trigger);
        c.t_end_s = Some(t_end);
        Setup::build(&c).expect("preset builds")
    }

    fn plant_at(step: u64, x: &[f64]) -> PlantState {
        let mut p = PlantState {
            seq: 0,
            step,
            x: [0.0; MAX_N],
            n: x.len() as u32,
            flags: 0,
            cost: 0.0,
            epoch_ns: 0,
            t_pub_ns: 0,
            moments: [0.0; kairos_core::integrate::MAX_MOMENTS],
        };
        p.x[..x.len()].copy_from_slice(x);
        p
    }

    fn reading(step: u64, x: &[f64]) -> Reading {
        Reading {
            plant: plant_at(step, x),
            late_ns: Some(1_000),
            overran: false,
        }
    }

    fn schedule(seq: u64, next_step: u64) -> Schedule {
        Schedule {
            seq,
            next_step,
            next_t_s: next_step as f64 * 1e-3,
            u: [0.0; kairos_core::MAX_M],
            m: 1,
            flags: 0,
            t_pub_ns: 0,
        }
    }

    #[test]
    fn a_scheduled_sensor_wakes_only_at_the_instants_it_is_given() {
        let mut s = Sensor::new(&setup(TriggerKind::Paper, 1.0), 0.05, None);
        let Next::Publish(first) = s.start(&plant_at(0, &[0.5, -0.5]), false) else {
            panic!("the first thing is a sample")
        };
        assert_eq!((first.seq, first.step, first.x[0]), (0, 0, 0.5));
        // The controller names t_1 = 0.35 s: the sensor sleeps to exactly that step.
        let next = s.on_schedule(Some(&schedule(0, 350)), 0.0);
        let Next::Wake { step, after_command } = next else {
            panic!("{next:?}")
        };
        assert_eq!((step, after_command), (350, 0));
        let next = s.on_tick(350, &reading(350, &[0.4, -0.3]), 0.35);
        let Next::Publish(k1) = next else { panic!("{next:?}") };
        assert_eq!((k1.seq, k1.step, k1.x[1]), (1, 350, -0.3));
        assert!((k1.t_s - 0.35).abs() < 1e-12);
        // An instant at or past t_end ends the run instead of waking.
        let next = s.on_schedule(Some(&schedule(1, 5_000)), 0.35);
        assert!(
            matches!(
                next,
                Next::End {
                    step: 1000,
                    after_command: 1
                }
            ),
            "{next:?}"
        );
        let c = s.checkpoint(Wire::default());
        assert_eq!((c.wakeups, c.next_seq, c.stale), (2, 2, 0));
    }

    #[test]
    fn a_silent_controller_is_answered_by_a_heartbeat_one_period_on() {
        let st = setup(TriggerKind::Paper, 10.0);
        let period = (st.trigger.period_s / st.sim.dt_s).round() as u64;
        let mut s = Sensor::new(&st, 0.05, None);
        s.start(&plant_at(0, &[0.5, -0.5]), false);
        assert_eq!(s.awaiting(), 0);
        let next = s.on_schedule(None, 0.05);
        assert!(matches!(next, Next::Wake { step, .. } if step == period), "{next:?}");
        assert_eq!(s.checkpoint(Wire::default()).controller_silent_at_s, vec![0.05]);
    }

    #[test]
    fn a_heartbeat_goes_to_the_first_period_boundary_after_plant_time_now() {
        let st = setup(TriggerKind::Paper, 10.0);
        let period = (st.trigger.period_s / st.sim.dt_s).round() as u64;
        let mut s = Sensor::new(&st, 0.05, None);
        s.start(&plant_at(0, &[0.5, -0.5]), false);
        // The margin's wait lasted 5.2 periods of plant time (a fast run): the heartbeat is at
        // the 6th boundary, not the 1st (which is past).
        let now = 5.2 * period as f64 * st.sim.dt_s;
        let next = s.on_schedule(None, now);
        assert!(
            matches!(next, Next::Wake { step, .. } if step == 6 * period),
            "{next:?}"
        );
    }

    #[test]
    fn the_event_sensor_looks_every_check_and_transmits_only_past_the_threshold() {
        let st = setup(TriggerKind::Event, 10.0);
        let check = st.trigger.sensor_check().expect("event has a sensor check");
        let mut s = Sensor::new(&st, 0.05, None);
        s.start(&plant_at(0, &[1.0, 0.0]), false);
        let Next::Wake { step, .. } = s.on_schedule(Some(&schedule(0, 2_000)), 0.0) else {
            panic!()
        };
        assert_eq!(step, check.every_steps);
        // Within σ‖x‖ + ε of x_k: look again, no transmission, no command to wait for.
        let next = s.on_tick(step, &reading(step, &[0.9, 0.0]), 0.001);
        assert!(
            matches!(next, Next::Wake { step: s2, after_command: NONE_U64 } if s2 == 2 * check.every_steps),
            "{next:?}"
        );
        // Far from x_k: transmit.
        let next = s.on_tick(2 * check.every_steps, &reading(2, &[0.1, 0.0]), 0.002);
        assert!(
            matches!(next, Next::Publish(k) if k.seq == 1 && k.x[0] == 0.1),
            "{next:?}"
        );
    }

    #[test]
    fn the_guarded_sensor_transmits_when_the_plant_leaves_the_prediction() {
        let st = setup(TriggerKind::Guarded, 10.0);
        let check = st.trigger.sensor_check().expect("guarded has a sensor check");
        assert_eq!(check.every_steps, 50, "--guard-period 0.05 s at dt 1 ms");
        let mut s = Sensor::new(&st, 0.05, None);
        s.start(&plant_at(0, &[0.0, 0.0]), false);
        // At the origin under u = 0 the model's prediction stays at the origin.
        let next = s.on_schedule(Some(&schedule(0, 2_000)), 0.0);
        assert!(matches!(next, Next::Wake { step: 50, .. }), "{next:?}");
        // The plant is where predicted: look again, one guard wake-up counted, no sample.
        let next = s.on_tick(50, &reading(50, &[0.0, 0.0]), 0.05);
        assert!(
            matches!(
                next,
                Next::Wake {
                    step: 100,
                    after_command: NONE_U64
                }
            ),
            "{next:?}"
        );
        assert_eq!(s.guard_wakeups(), Some(1));
        // A push moved it 0.5 away from the prediction: transmit at once.
        let next = s.on_tick(100, &reading(100, &[0.5, 0.0]), 0.1);
        assert!(
            matches!(next, Next::Publish(k) if k.seq == 1 && k.step == 100 && k.x[0] == 0.5),
            "{next:?}"
        );
        assert_eq!(s.guard_wakeups(), Some(2));
        assert_eq!(
            Sensor::new(&setup(TriggerKind::Predictive, 1.0), 0.05, None).guard_wakeups(),
            None
        );
    }

    #[test]
    fn a_stale_plant_state_past_the_margin_marks_the_actuator_silent() {
        let mut s = Sensor::new(&setup(TriggerKind::Periodic, 10.0), 0.05, None);
        s.start(&plant_at(0, &[0.5, -0.5]), false);
        s.on_schedule(Some(&schedule(0, 100)), 0.0);
        // 10 steps old: stale, within the 50-step margin.
        s.on_tick(100, &reading(90, &[0.5, -0.5]), 0.1);
        s.on_schedule(Some(&schedule(1, 200)), 0.1);
        // 150 steps old: past the margin.
        s.on_tick(200, &reading(50, &[0.5, -0.5]), 0.2);
        let c = s.checkpoint(Wire::default());
        assert_eq!(c.stale, 2);
        assert_eq!(c.actuator_silent_at_s, vec![0.2]);
    }

    #[test]
    fn a_checkpoint_resumes_the_sequence_and_every_counter() {
        let st = setup(TriggerKind::Paper, 10.0);
        let mut s = Sensor::new(&st, 0.05, None);
        s.start(&plant_at(0, &[0.5, -0.5]), false);
        s.on_schedule(Some(&schedule(0, 300)), 0.0);
        s.on_tick(300, &reading(300, &[0.3, -0.2]), 0.3);
        let wire = Wire {
            sample_sent: 2,
            schedule_received: 1,
            plant_received: 5,
        };
        let c = s.checkpoint(wire);
        let json = serde_json::to_string(&c).unwrap();
        let back: Checkpoint = serde_json::from_str(&json).unwrap();
        let mut r = Sensor::new(&st, 0.05, Some(back));
        let Next::Publish(k) = r.start(&plant_at(420, &[0.2, -0.1]), true) else {
            panic!()
        };
        // A resumed sensor samples at once, at the plant's instant, with the next k.
        assert_eq!((k.seq, k.step), (1, 420));
        let c2 = r.checkpoint(Wire::default());
        assert_eq!((c2.sample_sent, c2.schedule_received, c2.plant_received), (2, 1, 5));
        assert_eq!(c2.wakeups, c.wakeups + 1);
        assert_eq!(r.jitter().count(), s.jitter().count() + 1);
    }
}
