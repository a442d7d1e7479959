//! The world protocol, the world process's side: a plant that lives outside kairos (a physics
//! engine, a rig's driver, a simulator the user trusts) serves the actuator of a run. In
//! lockstep the actuator asks it to advance to a step under an input ([`WorldInput`]); it
//! steps, publishing its state after every step ([`WorldState`]); an input that asks for no
//! step gets one answer, its current state (the first, input 0, is its hello). In realtime
//! the input says [`WORLD_FREE`]: the world holds it and paces itself on CLOCK_MONOTONIC ×
//! speed, publishing each state as it takes the step. docs/world.md has the
//! sequence; actuator/src/world.rs is the actuator's side; python/kairos_world.py is the
//! same protocol for Python worlds.

use std::path::Path;
use std::time::{Duration, Instant};

use kairos_core::{MAX_M, MAX_N};

use crate::channel::{Qos, Rx, Tx, Waiter, Wake};
use crate::clock::now_ns;
use crate::error::LinkError;
use crate::membership::Claim;
use crate::os::sleep_until_ns;
use crate::payload::{WorldInput, WorldState, WORLD_END, WORLD_FREE, WORLD_FREE_HOLD_MS};
use crate::{names, Ipc, RunScope};

/// The role name a world claims in its run (one world per run).
pub const WORLD: &str = "world";

/// At most this many steps per input: the states of one input fit the actuator's queue
/// ([`Qos::QUEUE`], 256) with room for a stalled reader.
pub const CHUNK_STEPS: u64 = 128;

/// A plant behind the protocol: its dimensions, its reset state, one step under a held input.
pub trait World {
    /// State dimension.
    fn n(&self) -> usize;
    /// Input dimension.
    fn m(&self) -> usize;
    /// The state at plant time 0.
    fn reset(&mut self) -> Vec<f64>;
    /// The state after `dt` seconds under `u` (held).
    fn step(&mut self, u: &[f64], dt: f64) -> Vec<f64>;
}

/// How a world's service ended.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Served {
    /// Inputs read.
    pub inputs_read: u64,
    /// States published.
    pub states_published: u64,
    /// Whether the actuator said the run is over (else: it left, or no input came in time).
    pub ended: bool,
}

/// A world's ports in its run.
pub struct WorldPort {
    _claim: Claim,
    inputs: Rx<Ipc, WorldInput>,
    states: Tx<Ipc, WorldState>,
    waiter: Waiter<Ipc>,
    _node: iceoryx2::node::Node<Ipc>,
}

impl WorldPort {
    /// Join the run of `scope` as its world (refused if the run has one).
    pub fn open(scope: &RunScope, n: usize, m: usize) -> Result<WorldPort, LinkError> {
        let claim = scope.claim(WORLD, &serde_json::json!({"n": n, "m": m}))?;
        let node = scope.node(WORLD)?;
        Ok(WorldPort {
            inputs: Rx::open(&node, names::WORLD_INPUT, Qos::QUEUE)?,
            states: Tx::open(&node, names::WORLD_STATE, Qos::QUEUE)?,
            waiter: Waiter::new()?,
            _node: node,
            _claim: claim,
        })
    }

    /// The next input, waiting up to `timeout` (None if none came).
    pub fn next_input(&self, timeout: Duration) -> Result<Option<WorldInput>, LinkError> {
        if let Some(i) = self.inputs.next()? {
            return Ok(Some(i));
        }
        let _g = self.waiter.attach(&self.inputs)?;
        self.inputs.clear_events();
        if let Some(i) = self.inputs.next()? {
            return Ok(Some(i));
        }
        self.waiter.wait(timeout)?;
        self.inputs.next()
    }

    /// Whether an actuator is connected to this world's states.
    pub fn actuator_there(&self) -> bool {
        self.states.subscribers() > 0
    }

    /// Publish the state `x` at `step`, after holding input `input` (read at `applied_ns`).
    pub fn publish(
        &self,
        input: &WorldInput,
        step: u64,
        x: &[f64],
        m: usize,
        applied_ns: u64,
    ) -> Result<(), LinkError> {
        let mut s = WorldState {
            seq: self.states.sent(),
            inputs_read: self.inputs.received(),
            input_seq: input.seq,
            step,
            x: [0.0; MAX_N],
            n: x.len() as u32,
            m: m as u32,
            dt: 0.0,
            applied_ns,
            t_pub_ns: 0,
        };
        s.x[..x.len().min(MAX_N)].copy_from_slice(&x[..x.len().min(MAX_N)]);
        self.states.send(s, Wake::Now).map(|_| ())
    }

    /// Inputs read, states published.
    pub fn counts(&self) -> (u64, u64) {
        (self.inputs.received(), self.states.sent())
    }
}

/// Serve `world` to the actuator of run `run_id` until it says the run is over, or leaves
/// (no input for `idle` once an actuator was there). A world that leaves last removes the
/// run's files, as a role does.
pub fn serve(run_id: &str, root: &Path, world: &mut dyn World, idle: Duration) -> Result<Served, LinkError> {
    let scope = RunScope::new(run_id, root)?;
    let served = serve_in(&scope, world, idle);
    // A world refused (the run has one) leaves the files alone: they are the other's.
    if !matches!(served, Err(LinkError::Taken { .. })) {
        scope.leave_last();
    }
    served
}

fn serve_in(scope: &RunScope, world: &mut dyn World, idle: Duration) -> Result<Served, LinkError> {
    let (n, m) = (world.n(), world.m());
    if n == 0 || n > MAX_N || m == 0 || m > MAX_M {
        return Err(LinkError::Net(format!(
            "a world of {n} states and {m} inputs: kairos carries 1..={MAX_N} states and 1..={MAX_M} inputs"
        )));
    }
    let port = WorldPort::open(scope, n, m)?;
    let mut w = Serving {
        x: world.reset(),
        step: 0,
        free: None,
        greeted: false,
    };
    let mut seen = false;
    let mut quiet = Instant::now();
    loop {
        let Some(input) = w.next_input(&port)? else {
            seen |= port.actuator_there();
            if w.free.is_some() {
                if quiet.elapsed() > Duration::from_millis(WORLD_FREE_HOLD_MS) {
                    w.free = None; // the actuator went silent: hold still
                } else {
                    w.pace(&port, world, m)?;
                }
            } else if seen && quiet.elapsed() > idle {
                return Ok(done(&port, false));
            }
            continue;
        };
        quiet = Instant::now();
        seen = true;
        if input.flags & WORLD_END != 0 {
            return Ok(done(&port, true));
        }
        w.take(input, &port, world, m)?;
    }
}

/// Where a served world is, and the input it paces itself under, if it does.
struct Serving {
    x: Vec<f64>,
    step: u64,
    free: Option<Free>,
    /// Whether it answered a hello: until then it takes no step (the inputs of an actuator
    /// that met a world before this one are not this world's).
    greeted: bool,
}

/// A [`WORLD_FREE`] input in force, and when the world first read its u.
struct Free {
    input: WorldInput,
    applied_ns: u64,
}

impl Free {
    /// The wall instant step `k` is due.
    fn due_of(&self, k: u64) -> u64 {
        let i = &self.input;
        let span = (k as f64 - i.to_step as f64) * i.dt / i.speed.max(1e-9) * 1e9;
        (i.due_ns as f64 + span).max(0.0) as u64
    }
}

impl Serving {
    /// The next input: waited for on its event (up to 100 ms), or, pacing itself, up to a
    /// millisecond before the next step is due, then slept to the step precisely (an input
    /// that comes meanwhile is read at the step, where it would apply anyway).
    fn next_input(&self, port: &WorldPort) -> Result<Option<WorldInput>, LinkError> {
        let Some(f) = &self.free else {
            return port.next_input(Duration::from_millis(100));
        };
        let due = f.due_of(self.step + 1);
        let left = due.saturating_sub(now_ns());
        if left > 2_000_000 {
            return port.next_input(Duration::from_nanos(left - 1_000_000).min(Duration::from_millis(100)));
        }
        if let Some(i) = port.inputs.next()? {
            return Ok(Some(i));
        }
        sleep_until_ns(due);
        port.inputs.next()
    }

    /// Answer an input (not the run's end): hold a self-paced one and take what is due; in
    /// lockstep, step to its `to_step`, publishing each state, or answer with the state where
    /// the world is (a hello).
    fn take(&mut self, input: WorldInput, port: &WorldPort, world: &mut dyn World, m: usize) -> Result<(), LinkError> {
        let applied = now_ns();
        let free = input.flags & WORLD_FREE != 0;
        if !self.greeted && (free || input.to_step > self.step) {
            return Ok(()); // an actuator that has not met this world (it came back after one died)
        }
        if free {
            // The same u again (the actuator's keep-alive) keeps its first read's stamp.
            let applied = match &self.free {
                Some(f) if f.input.u == input.u => f.applied_ns,
                _ => applied,
            };
            self.free = Some(Free {
                input,
                applied_ns: applied,
            });
            return self.pace(port, world, m);
        }
        self.free = None;
        let u = &input.u[..(input.m as usize).min(MAX_M)];
        if input.to_step <= self.step {
            self.greeted = true;
            return port.publish(&input, self.step, &self.x, m, applied);
        }
        while self.step < input.to_step {
            self.x = world.step(u, input.dt);
            self.step += 1;
            port.publish(&input, self.step, &self.x, m, applied)?;
        }
        Ok(())
    }

    /// Take every step that is due (a world that fell behind catches up at once).
    fn pace(&mut self, port: &WorldPort, world: &mut dyn World, m: usize) -> Result<(), LinkError> {
        let Some(f) = &self.free else { return Ok(()) };
        let u = &f.input.u[..(f.input.m as usize).min(MAX_M)];
        while now_ns() >= f.due_of(self.step + 1) {
            self.x = world.step(u, f.input.dt);
            self.step += 1;
            port.publish(&f.input, self.step, &self.x, m, f.applied_ns)?;
            if port.inputs.has_pending() {
                break; // a new input first
            }
        }
        Ok(())
    }
}

/// A world process's exit once it has served: 0, or one line on stderr and 2 when it was
/// refused (the run has a world, a bad id, root or dimension), 1 when it failed.
pub fn exit_code(served: Result<Served, LinkError>) -> std::process::ExitCode {
    match served {
        Ok(s) => {
            eprintln!(
                "world: {} inputs read, {} states published",
                s.inputs_read, s.states_published
            );
            std::process::ExitCode::SUCCESS
        }
        Err(e) => {
            eprintln!("world: {e}");
            let refused = matches!(
                e,
                LinkError::Taken { .. } | LinkError::Net(_) | LinkError::BadRunId(_) | LinkError::BadRoot(_)
            );
            std::process::ExitCode::from(if refused { 2 } else { 1 })
        }
    }
}

fn done(port: &WorldPort, ended: bool) -> Served {
    let (inputs_read, states_published) = port.counts();
    Served {
        inputs_read,
        states_published,
        ended,
    }
}
