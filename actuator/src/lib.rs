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
//! - Realtime, `event`: the sensor looks every check period, so the plant is integrated in
//!   wall-clock pace (one RK4 step per dt/speed) and published at every step.

use std::collections::VecDeque;
use std::sync::Arc;
use std::time::{Duration, Instant};

use kairos_core::trigger::TriggerKind;
use kairos_core::{Integrator, Setup, MAX_M, MAX_N};
use kairos_link::clock::{cpu_time_s, now_ns, sleep_until_ns};
use kairos_link::payload::{Command, PlantState, Tick, NONE_U64};
use kairos_link::stats::{DurationHistogram, Percentiles};
use kairos_link::{
    attach, names, wait_for, wait_once, waitset, ClockMode, Inbox, LinkError, LoopOptions, Outbox, Qos, RunScope,
};
use serde::Serialize;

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
    /// Commands the controller marked as refused (applied as u = 0).
    pub refused_commands: u64,
    /// user + sys CPU time of the loop (from the first message handled to the end), s.
    pub cpu_s: f64,
    /// user + sys CPU time of the whole process, start-up included, s.
    pub cpu_total_s: f64,
    /// Wall time of the run, s.
    pub wall_s: f64,
    /// Why the run ended early, if it did.
    pub error: Option<String>,
}

struct Plant {
    integ: Integrator,
    out: Outbox<PlantState>,
    epoch_ns: u64,
    n: usize,
}

impl Plant {
    fn publish(&self) -> Result<(), LinkError> {
        let mut x = [0.0; MAX_N];
        x[..self.n].copy_from_slice(self.integ.x());
        let seq = self.out.sent();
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
}

/// The input being held and what was applied.
struct Hold {
    u: [f64; MAX_M],
    m: usize,
    applied: u64,
    refused: u64,
    last: Option<u64>,
    latency: DurationHistogram,
    cpu0: Option<f64>,
}

impl Hold {
    fn apply(&mut self, c: &Command) {
        if self.cpu0.is_none() {
            // CPU of the loop is counted from the first command applied on.
            self.cpu0 = Some(cpu_time_s());
        }
        self.latency.record_diff_ns(now_ns(), c.t_sample_pub_ns);
        self.u = [0.0; MAX_M];
        if c.refusal == 0 {
            self.u[..self.m].copy_from_slice(&c.u[..self.m]);
        } else {
            self.refused += 1;
        }
        self.applied += 1;
        self.last = Some(c.seq);
    }
    fn u(&self) -> &[f64] {
        &self.u[..self.m]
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
    let mut plant = Plant {
        integ: Integrator::new(Arc::clone(&setup.plant), setup.sim.dt_s),
        out: Outbox::open(&node, names::PLANT, Qos::LATEST)?,
        epoch_ns: 0,
        n,
    };
    let end = (setup.sim.t_end_s / setup.sim.dt_s).round() as u64;
    let dt = setup.sim.dt_s;
    let mut hold = Hold {
        u: [0.0; MAX_M],
        m,
        applied: 0,
        refused: 0,
        last: None,
        latency: DurationHistogram::default(),
        cpu0: None,
    };

    let result = (|| -> Result<(), LinkError> {
        let ws = waitset()?;
        let _g1 = attach(&ws, &commands.listener)?;
        let _g2 = match &ticks {
            Some(t) => Some(attach(&ws, &t.listener)?),
            None => None,
        };
        wait_for("the controller and sensor to connect", opts.startup_timeout, || {
            commands.publishers() >= 1
                && plant.out.subscribers() >= 1
                && ticks.as_ref().is_none_or(|t| t.publishers() >= 1)
        })?;
        plant.publish()?;
        let mut last_rx = Instant::now();
        match (opts.clock, setup.trigger.kind) {
            (ClockMode::Virtual, _) => {
                let ticks = ticks.as_ref().expect("virtual clock has ticks");
                let mut pending: VecDeque<Tick> = VecDeque::new();
                while plant.integ.step() < end {
                    let mut got = commands.drain(|c| hold.apply(c))?;
                    got += ticks.drain(|t| pending.push_back(*t))?;
                    while let Some(t) = pending.front().copied() {
                        if t.after_command != NONE_U64 && hold.last.is_none_or(|a| a < t.after_command) {
                            break;
                        }
                        pending.pop_front();
                        let to = t.to_step.min(end);
                        if to > plant.integ.step() {
                            plant.integ.advance(hold.u(), to - plant.integ.step());
                        }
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
                let paced = kind == TriggerKind::Event;
                let now_step = |epoch: u64| -> u64 {
                    let el = now_ns().saturating_sub(epoch) as f64 * 1e-9 * opts.speed;
                    ((el / dt) as u64).min(end)
                };
                while plant.integ.step() < end && plant.integ.diverged_at().is_none() {
                    let mut err = None;
                    let got = commands.drain(|c| {
                        if plant.epoch_ns == 0 {
                            plant.epoch_ns = c.t_sample_pub_ns;
                        }
                        // The old input acted until now.
                        let to = now_step(plant.epoch_ns).max(c.step).min(end);
                        if to > plant.integ.step() {
                            plant.integ.advance(hold.u(), to - plant.integ.step());
                        }
                        hold.apply(c);
                        if !paced {
                            // Everyone knows t_{k+1}: integrate ahead to it under u_k.
                            let ahead = (c.step + c.interval_steps).min(end);
                            if ahead > plant.integ.step() {
                                plant.integ.advance(hold.u(), ahead - plant.integ.step());
                            }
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
                    }
                    if plant.integ.step() >= end {
                        break;
                    }
                    if paced && plant.epoch_ns != 0 {
                        let to = now_step(plant.epoch_ns);
                        if to > plant.integ.step() {
                            plant.integ.advance(hold.u(), to - plant.integ.step());
                            plant.publish()?;
                        }
                        let next_deadline =
                            plant.epoch_ns + ((plant.integ.step() + 1) as f64 * dt / opts.speed * 1e9) as u64;
                        sleep_until_ns(next_deadline);
                    } else if !wait_once(&ws, Duration::from_millis(100))? {
                        return Err(LinkError::Timeout(0.0, "termination request".into()));
                    }
                    if last_rx.elapsed() > opts.peer_timeout {
                        return Err(LinkError::Timeout(opts.peer_timeout.as_secs_f64(), "a command".into()));
                    }
                }
                plant.publish()?;
            }
        }
        Ok(())
    })();
    Ok(ActuatorReport {
        role: "actuator",
        command_received: commands.received(),
        applied: hold.applied,
        tick_received: ticks.as_ref().map_or(0, |t| t.received()),
        plant_sent: plant.out.sent(),
        latency_us: hold.latency.percentiles(),
        latency_buckets: hold.latency.buckets(),
        cost: plant.integ.cost(),
        final_state: plant.integ.x().to_vec(),
        t_end_s: plant.integ.t_s(),
        settling_time_s: plant.integ.settling_time_s(),
        diverged_at_s: plant.integ.diverged_at().map(|s| s as f64 * dt),
        refused_commands: hold.refused,
        cpu_s: cpu_time_s() - hold.cpu0.unwrap_or_else(cpu_time_s),
        cpu_total_s: cpu_time_s(),
        wall_s: t0.elapsed().as_secs_f64(),
        error: result.err().map(|e| e.to_string()),
    })
}
