//! The actuator's driver: its ports, the clock, and what moves the plant between commands —
//! the sensor's ticks in lockstep, the wall clock in realtime (step by step under `event`
//! and in the safe state; otherwise the plant is integrated on commands and the actuator
//! sleeps, or pre-wakes, until the next one is due).

use std::time::{Duration, Instant};

use kairos_core::Setup;
use kairos_link::checkpoint::{Checkpointer, TraceFile};
use kairos_link::clock::{cpu_time_s, now_ns, Clock};
use kairos_link::payload::{Command, PlantState, Tick};
use kairos_link::prewake::{Catch, Prewake, PrewakeStats};
use kairos_link::{names, wait_until, Event, LinkError, LoopOptions, Qos, RunScope, Rx, Transport, Tx, Waiter, Wake};

use crate::role::{Actuator, Wire};
use crate::tail::{cycle_line, Tail, CYCLES_HEADER};
use kairos_core::physics::Physics;

/// The actuator's ports. `ticks` exists in lockstep only.
pub struct Ports<S: Transport> {
    commands: Rx<S, Command>,
    plant: Tx<S, PlantState>,
    ticks: Option<Rx<S, Tick>>,
}

impl<S: Transport> Ports<S> {
    /// Open the actuator's channels on `node` (with the tick channel when `lockstep`).
    pub fn open(node: &iceoryx2::node::Node<S>, lockstep: bool) -> Result<Ports<S>, LinkError> {
        Ok(Ports {
            commands: Rx::open(node, names::COMMAND, Qos::QUEUE)?,
            plant: Tx::open(node, names::PLANT, Qos::LATEST)?,
            ticks: match lockstep {
                true => Some(Rx::open(node, names::TICK, Qos::QUEUE)?),
                false => None,
            },
        })
    }

    /// Wake `waiter` on commands and ticks.
    pub fn attach<'w>(
        &'w self,
        waiter: &'w Waiter<S>,
    ) -> Result<Vec<kairos_link::channel::Attached<'w, 'w, S>>, LinkError> {
        let mut v = vec![waiter.attach(&self.commands)?];
        if let Some(t) = &self.ticks {
            v.push(waiter.attach(t)?);
        }
        Ok(v)
    }

    /// What the ports counted.
    pub fn wire(&self) -> Wire {
        Wire {
            command_received: self.commands.received(),
            command_skipped: 0,
            plant_sent: self.plant.sent(),
        }
    }

    /// Ticks received (lockstep).
    pub fn ticks_received(&self) -> u64 {
        self.ticks.as_ref().map_or(0, |t| t.received())
    }
}

/// What the driver knows of time and of its peers.
pub struct Driver<'a, S: Transport> {
    ports: &'a Ports<S>,
    waiter: &'a Waiter<S>,
    scope: &'a RunScope,
    opts: LoopOptions,
    clock: Box<dyn Clock>,
    dt: f64,
    prewake_on: bool,
    /// The pre-wake's statistics and margins.
    pub prewake: Prewake,
    due: Option<u64>,
    /// The plant step the next command is due at (t_{k+1} of the last one), when known.
    next_step: Option<u64>,
    next_deadline: Option<u64>,
    missed: Option<u64>,
    last_rx: Instant,
    last_save: Instant,
    /// CPU time at the first command applied (the loop's CPU is counted from there).
    pub cpu0: Option<f64>,
    /// Checkpoints (and the first one that could not be written).
    pub saver: Checkpointer<'a>,
    /// The state rows' file (`LoopOptions::trace`), appended at each checkpoint and at the end.
    pub trace: TraceFile,
    /// Commands superseded by a newer one before they were applied.
    pub skipped: u64,
    /// The command in hand was caught by the pre-wake spin, on time: no backlog behind it.
    fresh: bool,
    /// How the wait for the command in hand ended.
    catch: Catch,
    /// The latency tail by kind of cycle (realtime).
    pub tail: Tail,
    /// Its rows' file (cycles.csv), with the state rows'.
    pub cycles: TraceFile,
}

impl<'a, S: Transport> Driver<'a, S> {
    /// Over `ports`, sleeping in `waiter`; checkpoints go to `scope`.
    pub fn new(
        ports: &'a Ports<S>,
        waiter: &'a Waiter<S>,
        scope: &'a RunScope,
        setup: &Setup,
        opts: LoopOptions,
    ) -> Self {
        let clock = opts.make_clock();
        let prewake_on = opts.prewake_on(clock.as_ref()) && setup.trigger.schedule_known();
        Driver {
            prewake_on,
            ports,
            waiter,
            scope,
            opts,
            clock,
            dt: setup.sim.dt_s,
            prewake: Prewake::for_loop(prewake_on, opts.prewake_budget),
            due: None,
            next_step: None,
            next_deadline: None,
            missed: None,
            last_rx: Instant::now(),
            last_save: Instant::now(),
            cpu0: None,
            saver: Checkpointer::new(scope, "actuator", opts.checkpoint),
            trace: TraceFile::new(
                "trace.csv",
                kairos_core::trace::trace_header(setup.plant.n, setup.plant.m),
                opts.trace,
            ),
            skipped: 0,
            fresh: false,
            catch: Catch::Event,
            tail: if opts.trace { Tail::with_rows() } else { Tail::default() },
            cycles: TraceFile::new("cycles.csv", CYCLES_HEADER.into(), opts.trace),
        }
    }

    /// Wait (start-up) for the controller and the sensor.
    /// `check` runs at every poll (the peers' configuration: its error ends the wait; false while
    /// a role of the run is not claimed yet).
    pub fn await_peers(&self, mut check: impl FnMut() -> Result<bool, LinkError>) -> Result<(), LinkError> {
        let p = self.ports;
        wait_until(
            "the controller and sensor to connect",
            self.opts.startup_timeout,
            || {
                let claimed = check()?;
                Ok(claimed
                    && p.commands.publishers_connected() >= 1
                    && p.plant.subscribers() >= 1
                    && p.ticks.as_ref().is_none_or(|t| t.publishers_connected() >= 1))
            },
        )
    }

    /// Start: publish the first plant state. A resumed actuator's plant went on without it:
    /// it runs the plant to now with nothing applied (the safe state) until a command comes.
    pub fn start<W: Physics>(&mut self, a: &mut Actuator<W>) -> Result<(), LinkError> {
        self.clock.set_epoch(a.resumed_epoch_ns);
        if let Some(e) = self.clock.epoch_ns() {
            a.world_mut().anchor(e);
            a.on_resume(self.now_step(a));
            self.due = Some(now_ns() + self.margin_ns());
        }
        self.publish(a)
    }

    fn margin_ns(&self) -> u64 {
        self.opts.margin.as_nanos() as u64
    }

    /// The plant step of wall time now (realtime), at most the end.
    fn now_step<W: Physics>(&self, a: &Actuator<W>) -> u64 {
        ((self.clock.now_s() / self.dt) as u64).min(a.end())
    }

    /// Publish the plant state.
    pub fn publish<W: Physics>(&self, a: &Actuator<W>) -> Result<(), LinkError> {
        let epoch = self.clock.epoch_ns().unwrap_or(0);
        self.ports
            .plant
            .send(a.plant_state(self.ports.plant.sent(), epoch), Wake::Now)
            .map(|_| ())
    }

    /// Write the checkpoint (when asked), keeping the first failure.
    pub fn save<W: Physics>(&mut self, a: &Actuator<W>) {
        let (wire, epoch) = (self.wire(), self.clock.epoch_ns().unwrap_or(0));
        self.saver.save(|| a.checkpoint(wire, epoch));
        if self.opts.checkpoint {
            self.flush_trace(a);
        }
        self.last_save = Instant::now();
    }

    /// Append the state rows recorded since the last flush to the run's trace file.
    pub fn flush_trace<W: Physics>(&mut self, a: &Actuator<W>) {
        self.trace
            .flush(self.scope, a.trace_rows(), kairos_core::trace::trace_line);
        self.cycles.flush(self.scope, self.tail.rows(), cycle_line);
    }

    fn got(&mut self, e: Option<Event>) -> Option<Event> {
        if e.is_some() {
            self.last_rx = Instant::now();
        }
        e
    }

    fn receive(&mut self) -> Result<Option<Event>, LinkError> {
        if let Some(mut c) = self.ports.commands.next()? {
            if self.next_deadline.take().is_some() {
                // Due and pre-woken for, but there before the pre-wake began.
                self.catch = Catch::Late;
            }
            // In realtime a backlog (the actuator was stalled) is stale: the newest command
            // wins, the older ones are counted as skipped. In lockstep every command is in
            // force for its own ticks.
            if !self.clock.lockstep() && !std::mem::take(&mut self.fresh) {
                while let Some(newer) = self.ports.commands.next()? {
                    self.skipped += 1;
                    c = newer;
                }
            }
            return Ok(self.got(Some(Event::Command(c))));
        }
        if let Some(t) = &self.ports.ticks {
            if let Some(t) = t.next()? {
                return Ok(self.got(Some(Event::Tick(t))));
            }
        }
        Ok(None)
    }

    /// The next event: a command, a tick (lockstep), a command overdue past the margin
    /// ([`Event::Deadline`]), or the end of the run ([`Event::End`]). Between them the
    /// wall clock moves the plant when it must ([`Actuator::paced_by_wall`]).
    pub fn next<W: Physics>(&mut self, a: &mut Actuator<W>) -> Result<Event, LinkError> {
        loop {
            if a.terminated() {
                return Err(LinkError::Terminated);
            }
            if let Some(why) = a.world_lost() {
                return Err(LinkError::World(why.into()));
            }
            // What is there is handled first (no syscall before the message).
            if let Some(e) = self.receive()? {
                return Ok(e);
            }
            self.ports.commands.clear_events();
            if let Some(t) = &self.ports.ticks {
                t.clear_events();
            }
            if let Some(e) = self.receive()? {
                return Ok(e);
            }
            if a.finished() {
                return Ok(Event::End);
            }
            if self.due.is_some_and(|d| !a.is_safe() && now_ns() > d) {
                return Ok(Event::Deadline);
            }
            if a.paced_by_wall() && self.clock.epoch_ns().is_some() {
                // The wall pace sleeps (restarted after signals), never in the waiter that
                // answers a termination request: look for one here, at most a step after it came.
                if kairos_link::os::termination_requested() {
                    return Err(LinkError::Terminated);
                }
                self.pace(a)?;
            } else if !self.prewait() {
                self.block()?;
            }
            // In the safe state the actuator keeps the plant going to t_end whatever happened
            // to the others (in realtime); otherwise silence past the peer timeout ends it.
            let lockstep = self.clock.lockstep();
            if (lockstep || !a.is_safe()) && self.last_rx.elapsed() > self.opts.peer_timeout {
                let what = if lockstep { "a command or tick" } else { "a command" };
                return Err(LinkError::Timeout(self.opts.peer_timeout.as_secs_f64(), what.into()));
            }
        }
    }

    /// Wall-clock pace: the world goes on, one integration step at a time.
    fn pace<W: Physics>(&mut self, a: &mut Actuator<W>) -> Result<(), LinkError> {
        let to = self.now_step(a);
        if to > a.step() {
            a.run_to(to);
            self.publish(a)?;
        }
        if self.last_save.elapsed() > Duration::from_millis(20) {
            self.save(a);
        }
        // To the next step, or until a command comes: it is applied as it arrives, not at
        // the next step (hop 2 was up to a step long with a world that paces itself).
        let now = now_ns();
        let next = self.clock.wall_of((a.step() + 1) as f64 * self.dt).unwrap_or(0);
        let left = next.min(now + 1_000_000).saturating_sub(now);
        if left > 0 {
            self.waiter.wait(Duration::from_nanos(left))?;
        }
        Ok(())
    }

    /// Pre-wake: sleep to just before the next command is due, spin for it. True if it came.
    fn prewait(&mut self) -> bool {
        let Some(deadline) = self.next_deadline.take() else {
            return false;
        };
        let commands = &self.ports.commands;
        let (catch, got) = self.prewake.wait(deadline, || commands.take_one().unwrap_or(true));
        self.catch = catch;
        // Caught while spinning (not already waiting when we woke, as after a stall).
        self.fresh = self.catch == Catch::Caught;
        if !got {
            self.missed = Some(deadline);
        }
        got
    }

    /// When the sample after `c`'s is due (wall ns), from `c`'s sample's own publish: the
    /// epoch is the first sample's publish, later than the sensor's own epoch by that cold
    /// cycle's work (its deadlines would be late by as much: controller/src/driver.rs).
    fn next_sample_ns(&self, c: &Command) -> u64 {
        let span = c.next_t_s - c.step as f64 * self.dt;
        c.t_sample_pub_ns + self.clock.wall_span_ns(span.max(0.0))
    }

    /// Block on the command (and tick) events until one fires, the due command is late, or
    /// 100 ms pass.
    fn block(&mut self) -> Result<(), LinkError> {
        let timeout = match self.due {
            Some(d) => Duration::from_nanos(d.saturating_sub(now_ns()).max(1_000_000)),
            None => Duration::from_millis(100),
        };
        self.waiter.wait(timeout.min(Duration::from_millis(100)))
    }

    /// Apply a command: the plant feels it at its wall instant (realtime) or at once
    /// (lockstep); then the next command's deadline is armed.
    pub fn on_command<W: Physics>(&mut self, a: &mut Actuator<W>, c: &Command) -> Result<(), LinkError> {
        if self.clock.epoch_ns().is_none() {
            self.clock.set_epoch(c.t_sample_pub_ns);
            if let Some(e) = self.clock.epoch_ns() {
                // For a supervisor timing faults on the plant clock (once per run).
                let _ = self.scope.write_epoch(e);
                a.world_mut().anchor(e);
            }
        }
        let now_step = (!self.clock.lockstep()).then(|| self.now_step(a));
        let now = now_ns();
        a.on_command(c, now, now_step);
        let own = std::mem::take(&mut self.catch);
        let next_sample = self.next_sample_ns(c);
        if !self.clock.lockstep() {
            self.tail.record(c, own, now, now > next_sample);
        }
        let first = self.cpu0.is_none();
        self.cpu0.get_or_insert_with(cpu_time_s);
        if let Some(d) = self.missed.take() {
            self.prewake.arrived_late(d);
        }
        let next_wall = self.clock.wall_of(c.next_t_s);
        self.due = next_wall.map(|w| w + self.margin_ns());
        self.next_step = a.schedule_known().then_some(c.step + c.interval_steps);
        if self.prewake_on && c.step + c.interval_steps < a.end() {
            self.next_deadline = Some(next_sample);
        }
        let moved = if self.clock.lockstep() {
            self.advance(a)
        } else {
            self.publish(a)?;
            self.save(a);
            Ok(())
        };
        // Marked after the first checkpoint (see controller/src/lib.rs `serve`).
        if first {
            self.scope.mark_started("actuator");
        }
        moved
    }

    /// Lockstep: move the plant by every tick whose command is in force, publishing each.
    pub fn advance<W: Physics>(&mut self, a: &mut Actuator<W>) -> Result<(), LinkError> {
        while a.advance_pending() {
            self.publish(a)?;
        }
        Ok(())
    }

    /// A command overdue: run the plant to now and go safe.
    pub fn on_deadline<W: Physics>(&mut self, a: &mut Actuator<W>) -> Result<(), LinkError> {
        if a.on_deadline(self.now_step(a)) {
            self.publish(a)?;
        }
        Ok(())
    }

    /// The run ended (realtime: a last state and checkpoint).
    pub fn finish<W: Physics>(&mut self, a: &mut Actuator<W>) -> Result<(), LinkError> {
        if !self.clock.lockstep() {
            self.take_late(a)?;
            self.publish(a)?;
            self.save(a);
        }
        Ok(())
    }

    /// The plant reached its end on the wall clock while commands for samples before it may
    /// still be on their way (a loaded host; the loops of a fleet all ending at once): each is
    /// taken until its deadline like any command (counted and applied; the plant does not move
    /// past its end), and one that does not come in time is a missed deadline.
    fn take_late<W: Physics>(&mut self, a: &mut Actuator<W>) -> Result<(), LinkError> {
        while !a.is_safe() && self.next_step.is_some_and(|s| s < a.end()) {
            let Some(due) = self.due else { break };
            if let Some(Event::Command(c)) = self.receive()? {
                self.on_command(a, &c)?;
                continue;
            }
            if now_ns() > due {
                a.on_deadline(a.end());
                break;
            }
            self.ports.commands.clear_events();
            if let Some(Event::Command(c)) = self.receive()? {
                self.on_command(a, &c)?;
                continue;
            }
            let left = Duration::from_nanos(due.saturating_sub(now_ns()));
            self.waiter
                .wait(left.clamp(Duration::from_micros(100), Duration::from_millis(10)))?;
        }
        Ok(())
    }

    /// What the ports counted, and the commands this driver skipped.
    pub fn wire(&self) -> Wire {
        Wire {
            command_skipped: self.skipped,
            ..self.ports.wire()
        }
    }

    /// Pre-wake statistics (when asked for).
    pub fn prewake_stats(&self) -> Option<PrewakeStats> {
        self.opts.prewake.then(|| self.prewake.stats())
    }
}
