//! The sensor: sleeps to absolute deadlines, reads the plant state only when it wakes, and
//! publishes the sample. Self-triggered and periodic: it wakes exactly at the instants the
//! controller scheduled (never polls). Event-triggered: it wakes every check period, reads,
//! compares ‖x − x_k‖ with σ‖x‖ + ε and transmits when violated — the monitoring cost that
//! self-triggering avoids. With the virtual clock it drives the plant by ticks (lockstep).

use std::cell::{Cell, RefCell};
use std::time::Instant;

use kairos_core::trigger::{threshold_violated, TriggerKind};
use kairos_core::{Setup, MAX_N};
use kairos_link::clock::{cpu_time_s, now_ns, sleep_until_ns};
use kairos_link::payload::{PlantState, Sample, Schedule, Tick, NONE_U64};
use kairos_link::stats::{DurationHistogram, Percentiles};
use kairos_link::{
    attach, names, wait_for, wait_once, waitset, ClockMode, Inbox, Ipc, LinkError, LoopOptions, Outbox, Qos, RunScope,
    WaitSet,
};
use serde::Serialize;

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
    /// Periodic deadlines already past when the sensor went to sleep (counted, not drifted).
    pub overruns: u64,
    /// Wakes whose plant state was older than the instant being sampled.
    pub stale_reads: u64,
    /// Actual wake-up minus planned deadline.
    pub wake_jitter_us: Percentiles,
    /// user + sys CPU time of the loop (from the first round trip to the end), s.
    pub cpu_s: f64,
    /// user + sys CPU time of the whole process, start-up included, s.
    pub cpu_total_s: f64,
    /// Wall time of the run, s.
    pub wall_s: f64,
    /// Why the run ended early, if it did.
    pub error: Option<String>,
}

struct Sensor<'a> {
    setup: &'a Setup,
    opts: LoopOptions,
    samples: Outbox<Sample>,
    schedule: Inbox<Schedule>,
    plant: Inbox<PlantState>,
    tick: Option<Outbox<Tick>>,
    latest: Cell<Option<PlantState>>,
    wakeups: Cell<u64>,
    overruns: Cell<u64>,
    stale: Cell<u64>,
    jitter: RefCell<DurationHistogram>,
    cpu0: Cell<Option<f64>>,
}

fn bump(c: &Cell<u64>) {
    c.set(c.get() + 1);
}

/// Run the sensor until t_end (or until the loop breaks).
pub fn run(scope: &RunScope, setup: &Setup, opts: LoopOptions) -> Result<SensorReport, LinkError> {
    let t0 = Instant::now();
    let node = scope.node("sensor")?;
    let s = Sensor {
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
        wakeups: Cell::new(0),
        overruns: Cell::new(0),
        stale: Cell::new(0),
        jitter: RefCell::new(DurationHistogram::default()),
        cpu0: Cell::new(None),
    };
    let error = s.run_loop().err().map(|e| e.to_string());
    let wake_jitter_us = s.jitter.borrow().percentiles();
    let cpu0 = &s.cpu0;
    Ok(SensorReport {
        role: "sensor",
        sample_sent: s.samples.sent(),
        schedule_received: s.schedule.received(),
        plant_received: s.plant.received(),
        tick_sent: s.tick.as_ref().map_or(0, |t| t.sent()),
        wakeups: s.wakeups.get(),
        overruns: s.overruns.get(),
        stale_reads: s.stale.get(),
        wake_jitter_us,
        cpu_s: cpu_time_s() - cpu0.get().unwrap_or_else(cpu_time_s),
        cpu_total_s: cpu_time_s(),
        wall_s: t0.elapsed().as_secs_f64(),
        error,
    })
}

impl Sensor<'_> {
    fn end_step(&self) -> u64 {
        (self.setup.sim.t_end_s / self.setup.sim.dt_s).round() as u64
    }

    /// Block until a plant state with step ≥ `step` is there (virtual clock).
    fn wait_plant(&self, ws: &WaitSet<Ipc>, step: u64) -> Result<PlantState, LinkError> {
        let t0 = Instant::now();
        loop {
            if let Some(p) = self.plant.latest()? {
                self.latest.set(Some(p));
            }
            if let Some(p) = self.latest.get() {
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

    fn wait_schedule(&self, ws: &WaitSet<Ipc>, seq: u64) -> Result<Schedule, LinkError> {
        let t0 = Instant::now();
        let mut found = None;
        loop {
            self.schedule.drain(|s| {
                if s.seq == seq {
                    found = Some(*s);
                }
            })?;
            if let Some(s) = found {
                return Ok(s);
            }
            if t0.elapsed() > self.opts.peer_timeout {
                return Err(LinkError::Timeout(
                    self.opts.peer_timeout.as_secs_f64(),
                    format!("schedule {seq}"),
                ));
            }
            if !wait_once(ws, self.opts.peer_timeout)? {
                return Err(LinkError::Timeout(0.0, "termination request".into()));
            }
        }
    }

    fn publish(&self, seq: u64, step: u64, x: &[f64], t_wake_ns: u64) -> Result<(), LinkError> {
        let mut xs = [0.0; MAX_N];
        xs[..x.len()].copy_from_slice(x);
        let dt = self.setup.sim.dt_s;
        let n = x.len() as u32;
        self.samples.send_with(
            |s| s.t_pub_ns = now_ns(),
            Sample {
                seq,
                step,
                t_s: step as f64 * dt,
                x: xs,
                n,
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

    fn run_loop(&self) -> Result<(), LinkError> {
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
        let n = self.setup.plant.n;
        let end = self.end_step();
        let kind = self.setup.trigger.kind;
        let (sigma, eps) = (self.setup.trigger.sigma, self.setup.trigger.epsilon);
        let check = ((self.setup.trigger.event_check_s / self.setup.sim.dt_s).round() as u64).max(1);
        let dt = self.setup.sim.dt_s;

        let first = if virt {
            self.wait_plant(&ws, 0)?
        } else {
            wait_for("the first plant state", self.opts.startup_timeout, || {
                if let Ok(Some(p)) = self.plant.latest() {
                    self.latest.set(Some(p));
                }
                self.latest.get().is_some()
            })?;
            self.latest.get().expect("waited for it")
        };
        let mut x_k = [0.0; MAX_N];
        x_k[..n].copy_from_slice(&first.x[..n]);
        let mut step = 0u64;
        let epoch = now_ns();
        let deadline = |s: u64| epoch + self.opts.wall_ns(s as f64 * dt);
        bump(&self.wakeups);
        self.jitter.borrow_mut().record_ns(1);
        let mut k = 0u64;
        loop {
            self.publish(k, step, &x_k[..n], now_ns())?;
            let sched = self.wait_schedule(&ws, k)?;
            if k == 0 {
                // The loop's CPU is counted from the first round trip on (first touches of
                // the shared-memory segments are start-up).
                self.cpu0.set(Some(cpu_time_s()));
            }
            let next = sched.next_step.min(end);
            if kind != TriggerKind::Event {
                if virt {
                    self.tick(next, k)?;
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
                    let d = deadline(next);
                    if now_ns() > d {
                        bump(&self.overruns);
                    }
                    sleep_until_ns(d);
                    let woke = now_ns();
                    bump(&self.wakeups);
                    self.jitter.borrow_mut().record_diff_ns(woke, d);
                    if let Some(p) = self.plant.latest()? {
                        self.latest.set(Some(p));
                    }
                    let p = self
                        .latest
                        .get()
                        .ok_or_else(|| LinkError::Timeout(0.0, "plant state".into()))?;
                    if p.step < next {
                        bump(&self.stale);
                    }
                    x_k[..n].copy_from_slice(&p.x[..n]);
                }
                step = next;
            } else {
                // Event-triggered: look every `check` steps until the threshold fails or the
                // heartbeat is due.
                let mut x = [0.0; MAX_N];
                let mut after = k;
                loop {
                    let to = (step + check).min(next);
                    if virt {
                        self.tick(to, after)?;
                        after = NONE_U64;
                        if to >= end {
                            return Ok(());
                        }
                        let p = self.wait_plant(&ws, to)?;
                        x[..n].copy_from_slice(&p.x[..n]);
                        step = to;
                    } else {
                        if to >= end {
                            return Ok(());
                        }
                        let d = deadline(to);
                        if now_ns() > d {
                            bump(&self.overruns);
                        }
                        sleep_until_ns(d);
                        self.jitter.borrow_mut().record_diff_ns(now_ns(), d);
                        if let Some(p) = self.plant.latest()? {
                            self.latest.set(Some(p));
                        }
                        let p = self
                            .latest
                            .get()
                            .ok_or_else(|| LinkError::Timeout(0.0, "plant state".into()))?;
                        x[..n].copy_from_slice(&p.x[..n]);
                        step = to;
                    }
                    bump(&self.wakeups);
                    if threshold_violated(sigma, eps, &x[..n], &x_k[..n]) || step >= next {
                        break;
                    }
                }
                x_k = x;
            }
            k += 1;
        }
    }
}
