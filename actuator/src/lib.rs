//! The actuator: the physical world. It holds u_k (zero-order hold), integrates the plant
//! with the core's RK4 [`Integrator`], and publishes the plant state (latest value) that the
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

use std::collections::VecDeque;
use std::sync::Arc;
use std::time::{Duration, Instant};

use kairos_core::sim::IntegratorState;
use kairos_core::trigger::TriggerKind;
use kairos_core::{Integrator, Setup, MAX_M, MAX_N};
use kairos_link::clock::{cpu_time_s, now_ns, sleep_until_ns};
use kairos_link::payload::{Command, PlantState, Tick, NONE_U64};
use kairos_link::stats::{DurationHistogram, Percentiles};
use kairos_link::{
    attach, names, wait_for, wait_once, waitset, ClockMode, Inbox, LinkError, LoopOptions, Outbox, Qos, RunScope,
    SafeMode,
};
use serde::{Deserialize, Serialize};

/// One stay in the safe state.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct SafeEvent {
    /// Plant time the safe input was applied, s.
    pub at_s: f64,
    /// Why: "deadline" (a command was late past the margin), "refused", "non-finite", "resumed".
    pub why: String,
    /// Plant time a valid command ended it, s.
    pub until_s: Option<f64>,
}

/// What the actuator measured.
#[derive(Debug, Clone, Serialize)]
pub struct ActuatorReport {
    /// Always "actuator".
    pub role: &'static str,
    /// Commands received.
    pub command_received: u64,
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
    pub prewake: Option<kairos_link::prewake::PrewakeStats>,
    /// user + sys CPU time of the loop (from the first command applied to the end), s.
    pub cpu_s: f64,
    /// user + sys CPU time of the whole process, start-up included, s.
    pub cpu_total_s: f64,
    /// Wall time of the run, s.
    pub wall_s: f64,
    /// Why the run ended early, if it did.
    pub error: Option<String>,
}

/// What a restarted actuator needs. Counters carry over so the run's totals stay true.
#[derive(Debug, Clone, Serialize, Deserialize)]
struct Checkpoint {
    plant: IntegratorState,
    epoch_ns: u64,
    command_received: u64,
    applied: u64,
    plant_sent: u64,
    refused: u64,
    saturated: u64,
    last_seq: Option<u64>,
    latency_buckets: Vec<(u64, u64)>,
    safe_events: Vec<SafeEvent>,
}

struct Plant {
    integ: Integrator,
    out: Outbox<PlantState>,
    epoch_ns: u64,
    n: usize,
    sent_base: u64,
}

impl Plant {
    fn publish(&self) -> Result<(), LinkError> {
        let mut x = [0.0; MAX_N];
        x[..self.n].copy_from_slice(self.integ.x());
        let seq = self.sent_base + self.out.sent();
        self.out.send_with(
            |p| p.t_pub_ns = now_ns(),
            PlantState {
                seq,
                step: self.integ.step(),
                x,
                n: self.n as u32,
                flags: 0,
                cost: self.integ.cost(),
                epoch_ns: self.epoch_ns,
                t_pub_ns: 0,
            },
        )
    }

    fn advance_to(&mut self, step: u64, u: &[f64]) {
        if step > self.integ.step() {
            self.integ.advance(u, step - self.integ.step());
        }
    }
}

/// The input being held and what was applied.
struct Hold {
    u: [f64; MAX_M],
    m: usize,
    u_max: Option<f64>,
    safe_mode: SafeMode,
    applied: u64,
    refused: u64,
    saturated: u64,
    last: Option<u64>,
    latency: DurationHistogram,
    hop1: DurationHistogram,
    hop2: DurationHistogram,
    cpu0: Option<f64>,
    safe: Option<usize>,
    events: Vec<SafeEvent>,
}

impl Hold {
    fn enter_safe(&mut self, t_s: f64, why: &'static str) {
        if self.safe.is_none() {
            if self.safe_mode == SafeMode::Zero || why != "deadline" {
                self.u = [0.0; MAX_M];
            }
            self.events.push(SafeEvent {
                at_s: t_s,
                why: why.into(),
                until_s: None,
            });
            self.safe = Some(self.events.len() - 1);
        }
    }

    /// Apply a command at plant time `t_s`.
    fn apply(&mut self, c: &Command, t_s: f64) {
        if self.cpu0.is_none() {
            // CPU of the loop is counted from the first command applied on.
            self.cpu0 = Some(cpu_time_s());
        }
        let now = now_ns();
        self.latency.record_diff_ns(now, c.t_sample_pub_ns);
        self.hop1.record_diff_ns(c.t_pub_ns, c.t_sample_pub_ns);
        self.hop2.record_diff_ns(now, c.t_pub_ns);
        self.last = Some(c.seq);
        let u = &c.u[..self.m];
        if c.refusal != 0 {
            self.refused += 1;
            self.enter_safe(t_s, "refused");
            return;
        }
        if !u.iter().all(|v| v.is_finite()) {
            self.refused += 1;
            self.enter_safe(t_s, "non-finite");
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
            self.events[i].until_s = Some(t_s);
        }
    }
}

/// Run the actuator until the plant reaches t_end.
pub fn run(scope: &RunScope, setup: &Setup, opts: LoopOptions) -> Result<ActuatorReport, LinkError> {
    let t0 = Instant::now();
    let node = scope.node("actuator")?;
    let commands = Inbox::<Command>::open(&node, names::COMMAND, Qos::QUEUE)?;
    let ticks = match opts.clock {
        ClockMode::Virtual => Some(Inbox::<Tick>::open(&node, names::TICK, Qos::QUEUE)?),
        ClockMode::Realtime => None,
    };
    let n = setup.plant.n;
    let m = setup.plant.m;
    let dt = setup.sim.dt_s;
    let end = (setup.sim.t_end_s / dt).round() as u64;
    let mut plant = Plant {
        integ: Integrator::new(Arc::clone(&setup.plant), dt),
        out: Outbox::open(&node, names::PLANT, Qos::LATEST)?,
        epoch_ns: 0,
        n,
        sent_base: 0,
    };
    let mut hold = Hold {
        u: [0.0; MAX_M],
        m,
        u_max: setup.u_max,
        safe_mode: opts.safe,
        applied: 0,
        refused: 0,
        saturated: 0,
        last: None,
        latency: DurationHistogram::default(),
        hop1: DurationHistogram::default(),
        hop2: DurationHistogram::default(),
        cpu0: None,
        safe: None,
        events: Vec::new(),
    };
    let mut rx_base = 0u64;
    let mut pw = kairos_link::prewake::Prewake::default();
    let ckpt: Option<Checkpoint> = if opts.resume {
        scope.read_checkpoint("actuator")
    } else {
        None
    };
    let resumed = ckpt.is_some();
    if let Some(c) = &ckpt {
        plant.integ.restore(&c.plant);
        plant.epoch_ns = c.epoch_ns;
        plant.sent_base = c.plant_sent;
        rx_base = c.command_received;
        hold.applied = c.applied;
        hold.refused = c.refused;
        hold.saturated = c.saturated;
        hold.last = c.last_seq;
        hold.events = c.safe_events.clone();
        for &(v, k) in &c.latency_buckets {
            for _ in 0..k.min(1_000_000) {
                hold.latency.record_ns(v);
            }
        }
    }
    let save = |plant: &Plant, hold: &Hold, received: u64| {
        if opts.checkpoint {
            let _ = scope.write_checkpoint(
                "actuator",
                &Checkpoint {
                    plant: plant.integ.snapshot(),
                    epoch_ns: plant.epoch_ns,
                    command_received: received,
                    applied: hold.applied,
                    plant_sent: plant.sent_base + plant.out.sent(),
                    refused: hold.refused,
                    saturated: hold.saturated,
                    last_seq: hold.last,
                    latency_buckets: hold.latency.buckets(),
                    safe_events: hold.events.clone(),
                },
            );
        }
    };

    let result = (|| -> Result<(), LinkError> {
        let ws = waitset()?;
        let _g1 = attach(&ws, &commands.listener)?;
        let _g2 = match &ticks {
            Some(t) => Some(attach(&ws, &t.listener)?),
            None => None,
        };
        if !resumed {
            wait_for("the controller and sensor to connect", opts.startup_timeout, || {
                commands.publishers() >= 1
                    && plant.out.subscribers() >= 1
                    && ticks.as_ref().is_none_or(|t| t.publishers() >= 1)
            })?;
        }
        let mut last_rx = Instant::now();
        match (opts.clock, setup.trigger.kind) {
            (ClockMode::Virtual, _) => {
                plant.publish()?;
                let ticks = ticks.as_ref().expect("virtual clock has ticks");
                let mut pending: VecDeque<Tick> = VecDeque::new();
                while plant.integ.step() < end {
                    let t_s = plant.integ.t_s();
                    let mut got = commands.drain(|c| hold.apply(c, t_s))?;
                    got += ticks.drain(|t| pending.push_back(*t))?;
                    while let Some(t) = pending.front().copied() {
                        if t.after_command != NONE_U64 && hold.last.is_none_or(|a| a < t.after_command) {
                            break;
                        }
                        pending.pop_front();
                        let u = hold.u;
                        plant.advance_to(t.to_step.min(end), &u[..m]);
                        plant.publish()?;
                    }
                    if plant.integ.step() >= end || plant.integ.diverged_at().is_some() {
                        break;
                    }
                    if got > 0 {
                        last_rx = Instant::now();
                    } else if last_rx.elapsed() > opts.peer_timeout {
                        return Err(LinkError::Timeout(
                            opts.peer_timeout.as_secs_f64(),
                            "a command or tick".into(),
                        ));
                    }
                    if !wait_once(&ws, Duration::from_millis(100))? {
                        return Err(LinkError::Timeout(0.0, "termination request".into()));
                    }
                }
            }
            (ClockMode::Realtime, kind) => {
                let event = kind == TriggerKind::Event;
                let now_step = |epoch: u64| -> u64 { ((opts.plant_s_since(epoch) / dt) as u64).min(end) };
                let wall_of = |epoch: u64, t_s: f64| epoch + opts.wall_ns(t_s);
                let margin_ns = opts.margin.as_nanos() as u64;
                let mut due_ns: Option<u64> = None;
                let prewake = opts.prewake && !event;
                let mut next_deadline: Option<u64> = None;
                let mut missed: Option<u64> = None;
                if resumed && plant.epoch_ns != 0 {
                    // The plant went on without its actuator: nothing was applied meanwhile.
                    hold.enter_safe(plant.integ.t_s(), "resumed");
                    let to = now_step(plant.epoch_ns);
                    plant.advance_to(to, &[0.0; MAX_M][..m]);
                    due_ns = Some(now_ns() + margin_ns);
                }
                plant.publish()?;
                let mut last_save = Instant::now();
                while plant.integ.step() < end && plant.integ.diverged_at().is_none() {
                    let mut err = None;
                    let got = commands.drain(|c| {
                        if plant.epoch_ns == 0 {
                            plant.epoch_ns = c.t_sample_pub_ns;
                        }
                        // The old input acted until now.
                        let to = now_step(plant.epoch_ns).max(c.step).min(end);
                        let u = hold.u;
                        plant.advance_to(to, &u[..m]);
                        hold.apply(c, plant.integ.t_s());
                        if let Some(d) = missed.take() {
                            pw.arrived_late(d);
                        }
                        due_ns = Some(wall_of(plant.epoch_ns, c.next_t_s) + margin_ns);
                        if prewake && c.step + c.interval_steps < end {
                            next_deadline = Some(wall_of(plant.epoch_ns, c.next_t_s));
                        }
                        if !event && hold.safe.is_none() {
                            // Everyone knows t_{k+1}: integrate ahead to it under u_k.
                            let u = hold.u;
                            plant.advance_to((c.step + c.interval_steps).min(end), &u[..m]);
                        }
                        if let Err(e) = plant.publish() {
                            err = Some(e);
                        }
                    })?;
                    if let Some(e) = err {
                        return Err(e);
                    }
                    if got > 0 {
                        last_rx = Instant::now();
                        save(&plant, &hold, rx_base + commands.received());
                        last_save = Instant::now();
                    }
                    if plant.integ.step() >= end {
                        break;
                    }
                    // A command overdue past the margin: the controller (or the sensor) is gone.
                    if let Some(d) = due_ns {
                        if hold.safe.is_none() && now_ns() > d {
                            let u = hold.u;
                            plant.advance_to(now_step(plant.epoch_ns), &u[..m]);
                            hold.enter_safe(plant.integ.t_s(), "deadline");
                            plant.publish()?;
                        }
                    }
                    if (event || hold.safe.is_some()) && plant.epoch_ns != 0 {
                        // Wall-clock pace: the world goes on.
                        let to = now_step(plant.epoch_ns);
                        if to > plant.integ.step() {
                            let u = hold.u;
                            plant.advance_to(to, &u[..m]);
                            plant.publish()?;
                        }
                        if last_save.elapsed() > Duration::from_millis(20) {
                            save(&plant, &hold, rx_base + commands.received());
                            last_save = Instant::now();
                        }
                        let next = wall_of(plant.epoch_ns, (plant.integ.step() + 1) as f64 * dt);
                        sleep_until_ns(next.min(now_ns() + 1_000_000));
                    } else {
                        // Pre-wake: sleep to just before the next command is due, spin for it.
                        if let Some(deadline) = next_deadline.take() {
                            if pw.wait(deadline, || commands.take_one().unwrap_or(true)) {
                                continue;
                            }
                            missed = Some(deadline);
                        }
                        let timeout = match due_ns {
                            Some(d) => Duration::from_nanos(d.saturating_sub(now_ns()).max(1_000_000)),
                            None => Duration::from_millis(100),
                        };
                        if !wait_once(&ws, timeout.min(Duration::from_millis(100)))? {
                            return Err(LinkError::Timeout(0.0, "termination request".into()));
                        }
                    }
                    // In the safe state the actuator keeps the plant going to t_end whatever
                    // happened to the others; otherwise silence past the peer timeout ends it.
                    if hold.safe.is_none() && last_rx.elapsed() > opts.peer_timeout {
                        return Err(LinkError::Timeout(opts.peer_timeout.as_secs_f64(), "a command".into()));
                    }
                }
                plant.publish()?;
                save(&plant, &hold, rx_base + commands.received());
            }
        }
        Ok(())
    })();
    Ok(ActuatorReport {
        role: "actuator",
        command_received: rx_base + commands.received(),
        applied: hold.applied,
        tick_received: ticks.as_ref().map_or(0, |t| t.received()),
        plant_sent: plant.sent_base + plant.out.sent(),
        latency_us: hold.latency.percentiles(),
        latency_buckets: hold.latency.buckets(),
        hop1_us: hold.hop1.percentiles(),
        hop2_us: hold.hop2.percentiles(),
        cost: plant.integ.cost(),
        final_state: plant.integ.x().to_vec(),
        t_end_s: plant.integ.t_s(),
        settling_time_s: plant.integ.settling_time_s(),
        diverged_at_s: plant.integ.diverged_at().map(|s| s as f64 * dt),
        refused_commands: hold.refused,
        saturated_commands: hold.saturated,
        safe_events: hold.events.clone(),
        resumed,
        prewake: opts.prewake.then(|| pw.stats()),
        cpu_s: cpu_time_s() - hold.cpu0.unwrap_or_else(cpu_time_s),
        cpu_total_s: cpu_time_s(),
        wall_s: t0.elapsed().as_secs_f64(),
        error: result.err().map(|e| e.to_string()),
    })
}
