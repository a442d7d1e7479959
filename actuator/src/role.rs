//! The actuator as a state machine: the physical plant (the core's RK4 [`Integrator`]), the
//! input it holds, and its safe state. No port, no clock: the driver ([`crate::driver`])
//! hands it commands, ticks and deadlines, with the plant instant they happen at.

use std::collections::VecDeque;

use kairos_core::integrate::MAX_MOMENTS;
use kairos_core::physics::{Physics, Trouble};
use kairos_core::sim::{world_integrator, IntegratorState};
use kairos_core::trace::{StateTrace, TraceRow};
use kairos_core::{Integrator, Setup, MAX_M, MAX_N};
use kairos_link::payload::{Command, PlantState, Tick, NONE_U64};
use kairos_link::stats::DurationHistogram;
use kairos_link::SafeMode;
use serde::{Deserialize, Serialize};

/// One stay in the safe state.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct SafeEvent {
    /// Plant time the safe input was applied, s.
    pub at_s: f64,
    /// Why: "deadline" (a command was late past the margin), "refused", "non-finite", "resumed",
    /// and with an external world "world-refused" (it published a non-finite state) or
    /// "world-lost" (it is gone).
    pub why: String,
    /// Plant time a valid command ended it, s.
    pub until_s: Option<f64>,
    /// The sample instant t_k of the last command received before it went safe, s (none
    /// before the first command). A fault at time T caused the event only if this is ≤ T:
    /// a later miss waited on a command the restarted loop had already sent.
    #[serde(default)]
    pub last_sample_s: Option<f64>,
}

/// What a restarted actuator needs. Counters carry over so the run's totals stay true.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct Checkpoint {
    /// The plant.
    pub plant: IntegratorState,
    /// Wall ns of plant time 0 (realtime), 0 before the first command.
    pub epoch_ns: u64,
    /// Commands received.
    pub command_received: u64,
    /// Commands superseded by a newer one before they were applied.
    #[serde(default)]
    pub command_skipped: u64,
    /// Commands applied.
    pub applied: u64,
    /// Plant states published.
    pub plant_sent: u64,
    /// Commands refused.
    pub refused: u64,
    /// Commands clamped.
    pub saturated: u64,
    /// The last command applied (its seq).
    pub last_seq: Option<u64>,
    /// The plant step of the sample the last command answered.
    #[serde(default)]
    pub last_sample_step: Option<u64>,
    /// Latency histogram (value ns, count).
    pub latency_buckets: Vec<(u64, u64)>,
    /// Safe-state stays.
    pub safe_events: Vec<SafeEvent>,
}

/// Messages the actuator's ports counted (this process only).
#[derive(Debug, Clone, Copy, Default)]
pub struct Wire {
    /// Commands received.
    pub command_received: u64,
    /// Commands superseded by a newer one before they were applied.
    pub command_skipped: u64,
    /// Plant states sent.
    pub plant_sent: u64,
}

/// The actuator's state, driving the world `W` (the world seam, core/src/physics.rs; the
/// built-in RK4 [`Integrator`] by default).
#[derive(Debug, Clone)]
pub struct Actuator<W = Integrator> {
    integ: W,
    n: usize,
    m: usize,
    end: u64,
    /// Every t_{k+1} is known when a command arrives (not `event`): integrate ahead to it.
    schedule_known: bool,
    u: [f64; MAX_M],
    u_max: Option<f64>,
    safe_mode: SafeMode,
    applied: u64,
    refused: u64,
    saturated: u64,
    last: Option<u64>,
    /// Plant step of the sample the last command answered.
    last_sample_step: Option<u64>,
    /// Sensor publish → actuator apply.
    pub latency: DurationHistogram,
    /// Sensor publish → controller publish.
    pub hop1: DurationHistogram,
    /// Controller publish → actuator apply.
    pub hop2: DurationHistogram,
    /// The controller runs on another host (its claim is held by `kairos link`).
    pub remote_controller: bool,
    safe: Option<usize>,
    events: Vec<SafeEvent>,
    ticks: VecDeque<Tick>,
    base: Wire,
    /// Wall ns of plant time 0 from a dead actuator's checkpoint.
    pub resumed_epoch_ns: u64,
    /// The state rows (`--out`), as `kairos sim` records them.
    trace: Option<StateTrace>,
    /// Why the world can no longer move (an external world gone), once it is so.
    lost: Option<String>,
    /// A termination request came while the world was being waited for.
    terminated: bool,
}

impl Actuator<Integrator> {
    /// The world of `setup` at its x0, integrated by kairos's own RK4 (or a dead actuator's
    /// plant, from its checkpoint).
    pub fn new(setup: &Setup, safe_mode: SafeMode, resume: Option<Checkpoint>) -> Actuator {
        let world = world_integrator(&setup.world, setup.sim.dt_s, setup.critic);
        Actuator::with_world(setup, world, safe_mode, resume)
    }
}

impl<W: Physics> Actuator<W> {
    /// The actuator of `setup` driving `world` (at the world's own state; a checkpoint's plant
    /// is restored into it).
    pub fn with_world(setup: &Setup, world: W, safe_mode: SafeMode, resume: Option<Checkpoint>) -> Actuator<W> {
        let dt = setup.sim.dt_s;
        let mut a = Actuator {
            integ: world,
            n: setup.plant.n,
            m: setup.plant.m,
            end: (setup.sim.t_end_s / dt).round() as u64,
            schedule_known: setup.trigger.schedule_known(),
            u: [0.0; MAX_M],
            u_max: setup.u_max,
            safe_mode,
            applied: 0,
            refused: 0,
            saturated: 0,
            last: None,
            last_sample_step: None,
            latency: DurationHistogram::default(),
            hop1: DurationHistogram::default(),
            hop2: DurationHistogram::default(),
            remote_controller: false,
            safe: None,
            events: Vec::new(),
            ticks: VecDeque::new(),
            base: Wire::default(),
            resumed_epoch_ns: 0,
            trace: None,
            lost: None,
            terminated: false,
        };
        if let Some(c) = resume {
            a.restore(c);
        }
        a
    }

    fn restore(&mut self, c: Checkpoint) {
        self.integ.restore(&c.plant);
        self.resumed_epoch_ns = c.epoch_ns;
        self.base = Wire {
            command_received: c.command_received,
            command_skipped: c.command_skipped,
            plant_sent: c.plant_sent,
        };
        self.applied = c.applied;
        self.refused = c.refused;
        self.saturated = c.saturated;
        self.last = c.last_seq;
        self.last_sample_step = c.last_sample_step;
        self.events = c.safe_events;
        for &(v, k) in &c.latency_buckets {
            self.latency.record_n_ns(v, k.min(1_000_000));
        }
    }

    /// Record the state and the input held every `every` integration steps, and at an
    /// instant on that grid where the input changes (the rows of `kairos sim`'s trace.csv).
    pub fn with_trace(mut self, every: u64) -> Actuator<W> {
        self.trace = Some(StateTrace::new(every));
        self
    }

    /// The state rows recorded so far (none without [`Actuator::with_trace`]).
    pub fn trace_rows(&self) -> &[TraceRow] {
        self.trace.as_ref().map_or(&[], |t| &t.rows)
    }

    /// A row with the input now held, if the plant's step is on the trace grid.
    fn mark(&mut self) {
        if let Some(tr) = self.trace.as_mut() {
            tr.record(self.integ.step(), self.integ.t_s(), self.integ.x(), &self.u[..self.m]);
        }
    }

    /// The plant reached the end of the run, or diverged.
    pub fn finished(&self) -> bool {
        self.integ.step() >= self.end || self.integ.diverged_at().is_some()
    }

    /// The plant reached the end of the run.
    pub fn at_end(&self) -> bool {
        self.integ.step() >= self.end
    }

    /// Every t_{k+1} is known when a command arrives (not `event`).
    pub fn schedule_known(&self) -> bool {
        self.schedule_known
    }

    /// Whether the safe input is applied.
    pub fn is_safe(&self) -> bool {
        self.safe.is_some()
    }

    /// Whether the plant must follow the wall clock step by step: in the safe state, and
    /// under `event` (the sensor may sample any time); otherwise it is integrated on
    /// commands only.
    pub fn paced_by_wall(&self) -> bool {
        self.integ.paced() || !self.schedule_known || self.is_safe()
    }

    /// Why the world can no longer move, if it cannot (an external world gone).
    pub fn world_lost(&self) -> Option<&str> {
        self.lost.as_deref()
    }

    /// Whether a termination request came while the world was being waited for.
    pub fn terminated(&self) -> bool {
        self.terminated
    }

    /// The plant, integration steps taken.
    pub fn step(&self) -> u64 {
        self.integ.step()
    }

    /// The plant.
    pub fn integrator(&self) -> &W {
        &self.integ
    }

    /// The plant, to change it (an external world is told the run is over).
    pub fn world_mut(&mut self) -> &mut W {
        &mut self.integ
    }

    /// The end of the run, in steps.
    pub fn end(&self) -> u64 {
        self.end
    }

    /// Run the plant on to `step` (at most the end) under the input held.
    pub fn run_to(&mut self, step: u64) {
        let step = step.min(self.end);
        while step > self.integ.step() {
            let u = self.u;
            let before = self.integ.step();
            let ok = self.integ.hold(&u[..self.m], step - before, self.trace.as_mut());
            // A world that stopped short (a state refused: at the end of its input) goes safe
            // there and on from there.
            self.take_trouble();
            if !ok || self.integ.step() == before || self.lost.is_some() || self.terminated {
                break;
            }
        }
    }

    /// What went wrong in the world during the last hold: the safe state, saying why.
    fn take_trouble(&mut self) {
        match self.integ.take_trouble() {
            Some(Trouble::Refused) => self.enter_safe("world-refused"),
            Some(Trouble::Lost(why)) => {
                self.enter_safe("world-lost");
                self.lost.get_or_insert(why);
            }
            Some(Trouble::Away(_)) => self.enter_safe("world-lost"),
            Some(Trouble::Terminated) => self.terminated = true,
            None => {}
        }
    }

    fn enter_safe(&mut self, why: &'static str) {
        if self.safe.is_none() {
            if self.safe_mode == SafeMode::Zero || why != "deadline" {
                self.u = [0.0; MAX_M];
            }
            let dt = self.integ.dt_s();
            self.events.push(SafeEvent {
                at_s: self.integ.t_s(),
                why: why.into(),
                until_s: None,
                last_sample_s: self.last_sample_step.map(|k| k as f64 * dt),
            });
            self.safe = Some(self.events.len() - 1);
        }
    }

    /// A command arrives at wall time `now_ns`. In realtime `now_step` is where the plant
    /// is on the wall clock: the old input acted until then (the plant feels the latency),
    /// and with t_{k+1} known the plant is integrated ahead to it under u_k. In lockstep
    /// (`None`) only ticks move the plant.
    pub fn on_command(&mut self, c: &Command, now_ns: u64, now_step: Option<u64>) {
        if let Some(now) = now_step {
            self.run_to(now.max(c.step));
        }
        self.apply(c, now_ns);
        self.integ.input_from(c.t_sample_pub_ns);
        if now_step.is_some() && self.integ.paced() {
            // A world that paces itself gets the new input now, not at the next step.
            let u = self.u;
            self.integ.hold(&u[..self.m], 0, None);
            self.take_trouble();
        }
        self.mark();
        if now_step.is_some() && self.schedule_known && !self.is_safe() && !self.integ.paced() {
            self.run_to(c.step + c.interval_steps);
        }
    }

    /// Apply a command at the plant's instant. Commands the controller refused, or with a
    /// non-finite input, are never applied: the actuator goes safe instead. |u_i| ≤ u_max
    /// is enforced here as well.
    fn apply(&mut self, c: &Command, now_ns: u64) {
        self.latency.record_diff_ns(now_ns, c.t_sample_pub_ns);
        // The controller's stamp is on its host's clock: with the controller on another host
        // the two hops cannot be told apart here (the whole latency is on this host's clock).
        if !self.remote_controller {
            self.hop1.record_diff_ns(c.t_pub_ns, c.t_sample_pub_ns);
            self.hop2.record_diff_ns(now_ns, c.t_pub_ns);
        }
        self.last = Some(c.seq);
        self.last_sample_step = Some(c.step);
        let u = &c.u[..self.m];
        if !self.integ.present() {
            return; // no world to apply it to: safe (world-lost) until one is back
        }
        if c.refusal != 0 || !u.iter().all(|v| v.is_finite()) {
            self.refused += 1;
            self.enter_safe(if c.refusal != 0 { "refused" } else { "non-finite" });
            return;
        }
        self.u = [0.0; MAX_M];
        self.u[..self.m].copy_from_slice(u);
        if let Some(umax) = self.u_max {
            if self.u[..self.m].iter().any(|v| v.abs() > umax) {
                self.saturated += 1;
            }
            for v in &mut self.u[..self.m] {
                *v = v.clamp(-umax, umax);
            }
        }
        self.applied += 1;
        if let Some(i) = self.safe.take() {
            self.events[i].until_s = Some(self.integ.t_s());
        }
    }

    /// Lockstep: a tick asks to move the plant (once its command is in force).
    pub fn on_tick(&mut self, t: &Tick) {
        self.ticks.push_back(*t);
    }

    /// Lockstep: move the plant by the next tick whose command is in force. True if it moved
    /// (publish the state then).
    pub fn advance_pending(&mut self) -> bool {
        let Some(t) = self.ticks.front().copied() else {
            return false;
        };
        if t.after_command != NONE_U64 && self.last.is_none_or(|a| a < t.after_command) {
            return false;
        }
        self.ticks.pop_front();
        self.run_to(t.to_step);
        true
    }

    /// A command overdue past the margin at plant step `now_step`: the controller (or the
    /// sensor) is gone. The plant runs to now under the old input, then the safe input
    /// applies. True if the actuator just went safe.
    pub fn on_deadline(&mut self, now_step: u64) -> bool {
        if self.is_safe() {
            return false;
        }
        self.run_to(now_step);
        self.enter_safe("deadline");
        self.mark();
        true
    }

    /// A restarted actuator: the plant went on without it to `now_step`, with nothing applied.
    pub fn on_resume(&mut self, now_step: u64) {
        self.enter_safe("resumed");
        self.mark();
        self.run_to(now_step);
    }

    /// The plant state to publish (update `seq` of this process, plant epoch `epoch_ns`).
    pub fn plant_state(&self, sent: u64, epoch_ns: u64) -> PlantState {
        let mut x = [0.0; MAX_N];
        x[..self.n].copy_from_slice(self.integ.x());
        let mut moments = [0.0; MAX_MOMENTS];
        let mo = self.integ.moments();
        moments[..mo.len()].copy_from_slice(mo);
        PlantState {
            seq: self.base.plant_sent + sent,
            step: self.integ.step(),
            x,
            n: self.n as u32,
            flags: if self.is_safe() {
                kairos_link::payload::PLANT_SAFE
            } else {
                0
            } | if self.integ.diverged_at().is_some() {
                kairos_link::payload::PLANT_DIVERGED
            } else {
                0
            },
            cost: self.integ.cost(),
            epoch_ns,
            t_pub_ns: 0,
            moments,
        }
    }

    /// The counters so far, as a restarted actuator reloads them.
    pub fn checkpoint(&self, wire: Wire, epoch_ns: u64) -> Checkpoint {
        let w = self.total(wire);
        Checkpoint {
            plant: self.integ.snapshot(),
            epoch_ns,
            command_received: w.command_received,
            command_skipped: w.command_skipped,
            applied: self.applied,
            plant_sent: w.plant_sent,
            refused: self.refused,
            saturated: self.saturated,
            last_seq: self.last,
            last_sample_step: self.last_sample_step,
            latency_buckets: self.latency.buckets(),
            safe_events: self.events.clone(),
        }
    }

    /// This process's counts plus its predecessors'.
    pub fn total(&self, wire: Wire) -> Wire {
        Wire {
            command_received: self.base.command_received + wire.command_received,
            command_skipped: self.base.command_skipped + wire.command_skipped,
            plant_sent: self.base.plant_sent + wire.plant_sent,
        }
    }

    /// Commands applied, refused, saturated.
    pub fn counts(&self) -> (u64, u64, u64) {
        (self.applied, self.refused, self.saturated)
    }

    /// Every stay in the safe state.
    pub fn safe_events(&self) -> &[SafeEvent] {
        &self.events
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

    fn command(seq: u64, step: u64, interval: u64, u: f64) -> Command {
        let mut us = [0.0; MAX_M];
        us[0] = u;
        Command {
            seq,
            step,
            interval_steps: interval,
            next_t_s: (step + interval) as f64 * 1e-3,
            u: us,
            m: 1,
            refusal: 0,
            t_sample_pub_ns: 1_000,
            t_pub_ns: 3_000,
            wait: 0,
            flags: 0,
        }
    }

    #[test]
    fn a_missed_deadline_puts_the_plant_in_its_safe_state_until_a_command_comes() {
        let mut a = Actuator::new(&setup(TriggerKind::Paper), SafeMode::Zero, None);
        // Realtime: the command lands at step 2; the plant is integrated ahead to t_1 = 200.
        a.on_command(&command(0, 0, 200, 1.5), 10_000, Some(2));
        assert_eq!(a.step(), 200);
        assert!(!a.is_safe());
        assert_eq!(a.latency.count(), 1);
        // Sample publish → apply: 9 µs (the histogram keeps 3 significant digits).
        assert!(
            (a.latency.percentiles().max - 9.0).abs() < 0.01,
            "{:?}",
            a.latency.percentiles()
        );
        // No command by t_1 + margin: at step 260 the plant goes safe (u = 0).
        assert!(a.on_deadline(260));
        assert!(!a.on_deadline(270), "already safe");
        assert_eq!(a.step(), 260);
        assert!(a.is_safe() && a.paced_by_wall());
        let ev = a.safe_events().to_vec();
        assert_eq!(ev.len(), 1);
        assert_eq!(
            (ev[0].why.as_str(), ev[0].at_s, ev[0].until_s),
            ("deadline", 0.26, None)
        );
        // The next valid command ends the stay.
        a.on_command(&command(1, 300, 100, -0.5), 20_000, Some(300));
        assert!(!a.is_safe());
        assert_eq!(a.safe_events()[0].until_s, Some(0.3));
        assert_eq!(a.counts(), (2, 0, 0));
    }

    #[test]
    fn hold_keeps_the_last_input_through_a_deadline_and_refusals_are_never_applied() {
        let st = setup(TriggerKind::Paper);
        let mut hold = Actuator::new(&st, SafeMode::Hold, None);
        hold.on_command(&command(0, 0, 100, 1.0), 0, Some(0));
        hold.on_deadline(150);
        let mut zero = Actuator::new(&st, SafeMode::Zero, None);
        zero.on_command(&command(0, 0, 100, 1.0), 0, Some(0));
        zero.on_deadline(150);
        hold.run_to(400);
        zero.run_to(400);
        assert_ne!(hold.integrator().x(), zero.integrator().x(), "hold keeps u = 1");
        let mut bad = command(1, 400, 100, 2.0);
        bad.refusal = 3;
        zero.on_command(&bad, 0, Some(400));
        let mut nan = command(2, 500, 100, f64::NAN);
        nan.refusal = 0;
        zero.on_command(&nan, 0, Some(500));
        assert_eq!(zero.counts(), (1, 2, 0));
    }

    #[test]
    fn lockstep_ticks_wait_for_their_command() {
        let mut a = Actuator::new(&setup(TriggerKind::Paper), SafeMode::Zero, None);
        a.on_tick(&Tick {
            seq: 0,
            to_step: 350,
            after_command: 0,
        });
        assert!(!a.advance_pending(), "command 0 is not in force yet");
        assert_eq!(a.step(), 0);
        a.on_command(&command(0, 0, 350, 0.7), 0, None);
        assert_eq!(a.step(), 0, "in lockstep only ticks move the plant");
        assert!(a.advance_pending());
        assert_eq!(a.step(), 350);
        assert!(!a.advance_pending());
    }

    #[test]
    fn a_checkpoint_resumes_the_plant_exactly() {
        let st = setup(TriggerKind::Paper);
        let mut a = Actuator::new(&st, SafeMode::Zero, None);
        a.on_command(&command(0, 0, 300, 1.2), 5_000, Some(0));
        let wire = Wire {
            command_received: 1,
            command_skipped: 0,
            plant_sent: 3,
        };
        let c = a.checkpoint(wire, 123);
        let back: Checkpoint = serde_json::from_str(&serde_json::to_string(&c).unwrap()).unwrap();
        let mut b = Actuator::new(&st, SafeMode::Zero, Some(back));
        assert_eq!(b.resumed_epoch_ns, 123);
        assert_eq!(b.step(), 300);
        assert_eq!(b.integrator().x(), a.integrator().x());
        assert_eq!(b.total(Wire::default()).plant_sent, 3);
        assert_eq!(b.plant_state(2, 123).seq, 5);
        // The plant went on without it: safe ("resumed") from its checkpoint's instant.
        b.on_resume(450);
        assert_eq!(b.step(), 450);
        assert_eq!(b.safe_events()[0].why, "resumed");
        assert_eq!(b.safe_events()[0].at_s, 0.3);
        assert_eq!(b.latency.count(), 1);
    }
}
