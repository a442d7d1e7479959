//! The sensor: sleeps to absolute deadlines, reads the plant state only when it wakes, and
//! publishes the sample. Self-triggered and periodic: it wakes exactly at the instants the
//! controller scheduled (never polls). Event-triggered: it wakes every check period, reads,
//! compares ‖x − x_k‖ with σ‖x‖ + ε and transmits when violated — the monitoring cost that
//! self-triggering avoids. With the virtual clock it drives the plant by ticks (lockstep).
//!
//! Faults: a schedule later than the margin means the controller is gone; the sensor then
//! samples every period (a heartbeat) until a controller answers again. A plant state older
//! than the instant being sampled by more than the margin means the actuator is gone.

use std::cell::{Cell, RefCell};
use std::time::{Duration, Instant};

use kairos_core::trigger::{threshold_violated, TriggerKind};
use kairos_core::{Setup, MAX_N};
use kairos_link::clock::{cpu_time_s, now_ns, sleep_until_ns};
use kairos_link::payload::{PlantState, Sample, Schedule, Tick, NONE_U64};
use kairos_link::prewake::{Prewake, PrewakeStats};
use kairos_link::stats::{DurationHistogram, Percentiles};
use kairos_link::{
    attach, names, wait_for, wait_once, waitset, ClockMode, Inbox, Ipc, LinkError, LoopOptions, Outbox, Qos, RunScope,
    WaitSet,
};
use serde::{Deserialize, Serialize};

/// What the sensor measured.
#[derive(Debug, Clone, Serialize)]
pub struct SensorReport {
    /// Always "sensor".
    pub role: &'static str,
    /// Samples published.
    pub sample_sent: u64,
    /// Schedules received.
    pub schedule_received: u64,
    /// Plant-state updates received (read when waking).
    pub plant_received: u64,
    /// Virtual-clock ticks sent.
    pub tick_sent: u64,
    /// Times the sensor woke up to look at the plant.
    pub wakeups: u64,
    /// Deadlines already past when the sensor went to sleep (counted, not drifted).
    pub overruns: u64,
    /// Wakes whose plant state was older than the instant being sampled.
    pub stale_reads: u64,
    /// Actual wake-up minus planned deadline.
    pub wake_jitter_us: Percentiles,
    /// Pre-wake of the sensor's own deadlines (with --prewake).
    pub prewake: Option<PrewakeStats>,
    /// Plant times at which a schedule was later than the margin (controller silent).
    pub controller_silent_at_s: Vec<f64>,
    /// Plant times at which the plant state was older than the margin (actuator silent).
    pub actuator_silent_at_s: Vec<f64>,
    /// Whether this process resumed a dead sensor.
    pub resumed: bool,
    /// user + sys CPU time of the loop (from the first round trip to the end), s.
    pub cpu_s: f64,
    /// user + sys CPU time of the whole process, start-up included, s.
    pub cpu_total_s: f64,
    /// Wall time of the run, s.
    pub wall_s: f64,
    /// Why the run ended early, if it did.
    pub error: Option<String>,
}

/// What a restarted sensor needs: where the sequence stands and the run's counters.
#[derive(Debug, Clone, Default, Serialize, Deserialize)]
struct Checkpoint {
    next_seq: u64,
    sample_sent: u64,
    schedule_received: u64,
    plant_received: u64,
    wakeups: u64,
    overruns: u64,
    stale: u64,
    jitter_buckets: Vec<(u64, u64)>,
    controller_silent_at_s: Vec<f64>,
    actuator_silent_at_s: Vec<f64>,
}

struct Sensor<'a> {
    scope: &'a RunScope,
    setup: &'a Setup,
    opts: LoopOptions,
    samples: Outbox<Sample>,
    schedule: Inbox<Schedule>,
    plant: Inbox<PlantState>,
    tick: Option<Outbox<Tick>>,
    latest: Cell<Option<PlantState>>,
    base: Checkpoint,
    wakeups: Cell<u64>,
    overruns: Cell<u64>,
    stale: Cell<u64>,
    jitter: RefCell<DurationHistogram>,
    /// With --prewake: wake ahead of each deadline and spin to it (not for `event`, whose
    /// sensor wakes every check period).
    pw: Option<RefCell<Prewake>>,
    controller_silent: RefCell<Vec<f64>>,
    actuator_silent: RefCell<Vec<f64>>,
    cpu0: Cell<Option<f64>>,
}

fn bump(c: &Cell<u64>) {
    c.set(c.get() + 1);
}

/// Run the sensor until t_end (or until the loop breaks).
pub fn run(scope: &RunScope, setup: &Setup, opts: LoopOptions) -> Result<SensorReport, LinkError> {
    let t0 = Instant::now();
    let node = scope.node("sensor")?;
    let ckpt: Option<Checkpoint> = if opts.resume {
        scope.read_checkpoint("sensor")
    } else {
        None
    };
    let resumed = ckpt.is_some();
    let base = ckpt.unwrap_or_default();
    let jitter = RefCell::new(DurationHistogram::default());
    for &(v, k) in &base.jitter_buckets {
        for _ in 0..k.min(1_000_000) {
            jitter.borrow_mut().record_ns(v);
        }
    }
    let s = Sensor {
        scope,
        setup,
        opts,
        samples: Outbox::open(&node, names::SAMPLE, Qos::QUEUE)?,
        schedule: Inbox::open(&node, names::SCHEDULE, Qos::QUEUE)?,
        plant: Inbox::open(&node, names::PLANT, Qos::LATEST)?,
        tick: match opts.clock {
            ClockMode::Virtual => Some(Outbox::open(&node, names::TICK, Qos::QUEUE)?),
            ClockMode::Realtime => None,
        },
        latest: Cell::new(None),
        wakeups: Cell::new(base.wakeups),
        overruns: Cell::new(base.overruns),
        stale: Cell::new(base.stale),
        jitter,
        pw: (opts.prewake && setup.trigger.kind != TriggerKind::Event).then(|| RefCell::new(Prewake::default())),
        controller_silent: RefCell::new(base.controller_silent_at_s.clone()),
        actuator_silent: RefCell::new(base.actuator_silent_at_s.clone()),
        cpu0: Cell::new(None),
        base,
    };
    let error = s.run_loop(resumed).err().map(|e| e.to_string());
    let c = s.counters(0);
    let cpu0 = s.cpu0.get();
    let wake_jitter_us = s.jitter.borrow().percentiles();
    Ok(SensorReport {
        role: "sensor",
        sample_sent: c.sample_sent,
        schedule_received: c.schedule_received,
        plant_received: c.plant_received,
        tick_sent: s.tick.as_ref().map_or(0, |t| t.sent()),
        wakeups: c.wakeups,
        overruns: c.overruns,
        stale_reads: c.stale,
        wake_jitter_us,
        prewake: s.pw.as_ref().map(|p| p.borrow().stats()),
        controller_silent_at_s: c.controller_silent_at_s,
        actuator_silent_at_s: c.actuator_silent_at_s,
        resumed,
        cpu_s: cpu_time_s() - cpu0.unwrap_or_else(cpu_time_s),
        cpu_total_s: cpu_time_s(),
        wall_s: t0.elapsed().as_secs_f64(),
        error,
    })
}

impl Sensor<'_> {
    fn end_step(&self) -> u64 {
        (self.setup.sim.t_end_s / self.setup.sim.dt_s).round() as u64
    }

    fn counters(&self, next_seq: u64) -> Checkpoint {
        Checkpoint {
            next_seq,
            sample_sent: self.base.sample_sent + self.samples.sent(),
            schedule_received: self.base.schedule_received + self.schedule.received(),
            plant_received: self.base.plant_received + self.plant.received(),
            wakeups: self.wakeups.get(),
            overruns: self.overruns.get(),
            stale: self.stale.get(),
            jitter_buckets: self.jitter.borrow().buckets(),
            controller_silent_at_s: self.controller_silent.borrow().clone(),
            actuator_silent_at_s: self.actuator_silent.borrow().clone(),
        }
    }

    fn save(&self, next_seq: u64) {
        if self.opts.checkpoint {
            let _ = self.scope.write_checkpoint("sensor", &self.counters(next_seq));
        }
    }

    /// The newest plant state (read now).
    fn read_plant(&self) -> Result<Option<PlantState>, LinkError> {
        if let Some(p) = self.plant.latest()? {
            self.latest.set(Some(p));
        }
        Ok(self.latest.get())
    }

    /// Block until a plant state with step ≥ `step` is there (virtual clock).
    fn wait_plant(&self, ws: &WaitSet<Ipc>, step: u64) -> Result<PlantState, LinkError> {
        let t0 = Instant::now();
        loop {
            if let Some(p) = self.read_plant()? {
                if p.step >= step {
                    return Ok(p);
                }
            }
            if t0.elapsed() > self.opts.peer_timeout {
                return Err(LinkError::Timeout(
                    self.opts.peer_timeout.as_secs_f64(),
                    format!("plant state at step {step}"),
                ));
            }
            if !wait_once(ws, self.opts.peer_timeout)? {
                return Err(LinkError::Timeout(0.0, "termination request".into()));
            }
        }
    }

    /// The schedule answering sample `seq`, or None once `timeout` has passed.
    fn wait_schedule(&self, ws: &WaitSet<Ipc>, seq: u64, timeout: Duration) -> Result<Option<Schedule>, LinkError> {
        let t0 = Instant::now();
        let mut found = None;
        loop {
            self.schedule.drain(|s| {
                if s.seq == seq {
                    found = Some(*s);
                }
            })?;
            if found.is_some() {
                return Ok(found);
            }
            let left = timeout.saturating_sub(t0.elapsed());
            if left.is_zero() {
                return Ok(None);
            }
            if !wait_once(ws, left.max(Duration::from_millis(1)))? {
                return Err(LinkError::Timeout(0.0, "termination request".into()));
            }
        }
    }

    fn publish(&self, seq: u64, step: u64, x: &[f64], t_wake_ns: u64, quiet: bool) -> Result<(), LinkError> {
        let mut xs = [0.0; MAX_N];
        xs[..x.len()].copy_from_slice(x);
        let dt = self.setup.sim.dt_s;
        let send = if quiet {
            Outbox::send_quiet_with
        } else {
            Outbox::send_with
        };
        // Stamped in the chunk, just before it goes (the loan is not part of the hop).
        send(
            &self.samples,
            |s: &mut Sample| s.t_pub_ns = now_ns(),
            Sample {
                seq,
                step,
                t_s: step as f64 * dt,
                x: xs,
                n: x.len() as u32,
                flags: 0,
                t_wake_ns,
                t_pub_ns: 0,
            },
        )
    }

    fn tick(&self, to_step: u64, after_command: u64) -> Result<(), LinkError> {
        let t = self.tick.as_ref().expect("virtual clock has ticks");
        let seq = t.sent();
        t.send(Tick {
            seq,
            to_step,
            after_command,
        })
    }

    /// Sleep to the wall deadline of plant step `step`, then read the plant.
    fn wake_at(&self, epoch: u64, step: u64) -> Result<PlantState, LinkError> {
        let d = epoch + self.opts.wall_ns(step as f64 * self.setup.sim.dt_s);
        if now_ns() > d {
            bump(&self.overruns);
        }
        // The sample's chunk is loaned before sleeping, off the path from wake-up to publish.
        let _ = self.samples.preload();
        match &self.pw {
            Some(pw) => {
                pw.borrow_mut().wake_at(d, || {
                    let _ = self.samples.preload();
                    let _ = self.plant.has_pending();
                });
            }
            None => sleep_until_ns(d),
        }
        self.jitter.borrow_mut().record_diff_ns(now_ns(), d);
        bump(&self.wakeups);
        let p = self
            .read_plant()?
            .ok_or_else(|| LinkError::Timeout(0.0, "plant state".into()))?;
        if p.step < step {
            bump(&self.stale);
            let margin_steps = (self.opts.margin.as_secs_f64() * self.opts.speed / self.setup.sim.dt_s) as u64;
            if p.step + margin_steps < step {
                let now_s = self.opts.plant_s_since(epoch);
                self.actuator_silent.borrow_mut().push(now_s);
            }
        }
        Ok(p)
    }

    fn run_loop(&self, resumed: bool) -> Result<(), LinkError> {
        let ws = waitset()?;
        let _g1 = attach(&ws, &self.schedule.listener)?;
        let virt = self.opts.clock == ClockMode::Virtual;
        // Only the virtual clock waits for plant updates; in realtime the sensor reads the
        // latest state when its own deadline wakes it, and must not be woken by the plant.
        let _g2 = if virt {
            Some(attach(&ws, &self.plant.listener)?)
        } else {
            None
        };
        if !resumed {
            wait_for(
                "the controller and actuator to connect",
                self.opts.startup_timeout,
                || {
                    self.samples.subscribers() >= 1
                        && self.schedule.publishers() >= 1
                        && self.plant.publishers() >= 1
                        && self.tick.as_ref().is_none_or(|t| t.subscribers() >= 1)
                },
            )?;
        }
        let n = self.setup.plant.n;
        let end = self.end_step();
        let kind = self.setup.trigger.kind;
        let (sigma, eps) = (self.setup.trigger.sigma, self.setup.trigger.epsilon);
        let dt = self.setup.sim.dt_s;
        let check = ((self.setup.trigger.event_check_s / dt).round() as u64).max(1);
        let period = ((self.setup.trigger.period_s / dt).round() as u64).max(1);

        let first = if virt {
            self.wait_plant(&ws, 0)?
        } else {
            wait_for("the first plant state", self.opts.startup_timeout, || {
                matches!(self.read_plant(), Ok(Some(_)))
            })?;
            self.latest.get().expect("waited for it")
        };
        let mut x_k = [0.0; MAX_N];
        x_k[..n].copy_from_slice(&first.x[..n]);
        // A resumed sensor samples at once, at the plant's current instant.
        let mut step = if resumed { first.step } else { 0 };
        let epoch = if resumed && first.epoch_ns != 0 {
            first.epoch_ns
        } else {
            now_ns()
        };
        bump(&self.wakeups);
        self.jitter.borrow_mut().record_ns(1);
        let mut k = self.base.next_seq;
        let sched_timeout = if virt { self.opts.peer_timeout } else { self.opts.margin };
        loop {
            // With pre-wake the controller is spinning for this sample: the (≈ 50 µs) notify
            // is deferred and sent only if no schedule came within 300 µs (it fell back to
            // blocking).
            let quiet = self.opts.prewake && !virt;
            self.publish(k, step, &x_k[..n], now_ns(), quiet)?;
            let mut sched = None;
            if quiet {
                // The controller may be spinning on this core: hand it the CPU now.
                std::thread::yield_now();
                sched = self.wait_schedule(&ws, k, Duration::from_micros(300))?;
                if sched.is_none() {
                    self.samples.notify()?;
                }
            }
            if sched.is_none() {
                sched = self.wait_schedule(&ws, k, sched_timeout)?;
            }
            if self.cpu0.get().is_none() {
                // The loop's CPU is counted from the first round trip on (first touches of
                // the shared-memory segments are start-up).
                self.cpu0.set(Some(cpu_time_s()));
            }
            let sched_next = match sched {
                Some(s) => s.next_step,
                None if virt => {
                    return Err(LinkError::Timeout(
                        self.opts.peer_timeout.as_secs_f64(),
                        format!("schedule {k}"),
                    ))
                }
                None => {
                    // No controller answered in time: keep sampling on a heartbeat of one
                    // period, so a restarted controller picks the loop up at once.
                    let now_s = self.opts.plant_s_since(epoch);
                    self.controller_silent.borrow_mut().push(now_s);
                    step + period
                }
            };
            k += 1;
            self.save(k);
            let next = sched_next.min(end);
            if kind != TriggerKind::Event || sched.is_none() {
                if virt {
                    self.tick(next, k - 1)?;
                    if next >= end {
                        return Ok(());
                    }
                    let p = self.wait_plant(&ws, next)?;
                    bump(&self.wakeups);
                    x_k[..n].copy_from_slice(&p.x[..n]);
                } else {
                    if next >= end {
                        return Ok(());
                    }
                    let p = self.wake_at(epoch, next)?;
                    x_k[..n].copy_from_slice(&p.x[..n]);
                }
                step = next;
            } else {
                // Event-triggered: look every `check` steps until the threshold fails or the
                // heartbeat is due.
                let mut x = [0.0; MAX_N];
                let mut after = k - 1;
                loop {
                    let to = (step + check).min(next);
                    if to >= end {
                        if virt {
                            self.tick(to, after)?;
                        }
                        return Ok(());
                    }
                    let p = if virt {
                        self.tick(to, after)?;
                        after = NONE_U64;
                        let p = self.wait_plant(&ws, to)?;
                        bump(&self.wakeups);
                        p
                    } else {
                        self.wake_at(epoch, to)?
                    };
                    x[..n].copy_from_slice(&p.x[..n]);
                    step = to;
                    if threshold_violated(sigma, eps, &x[..n], &x_k[..n]) || step >= next {
                        break;
                    }
                }
                x_k = x;
            }
        }
    }
}
