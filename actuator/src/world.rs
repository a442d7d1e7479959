//! The external world, the actuator's side of the world protocol (link/src/world.rs is the
//! world's side, docs/world.md the sequence): a [`Physics`] whose steps another process takes.
//! The actuator asks it to advance to a step under the input held, at most
//! [`CHUNK_STEPS`] at a time, and takes the state it publishes after every step into its own
//! bookkeeping (cost, settling, divergence: `Integrator::take_step`, core/src/integrate.rs).
//! A state that is not finite, or of another dimension, is refused and counted; a world that
//! is gone or silent past the timeout is lost, and the plant cannot move on.

use std::collections::VecDeque;
use std::sync::Arc;
use std::time::{Duration, Instant};

use iceoryx2::node::Node;
use kairos_core::integrate::IntegratorState;
use kairos_core::physics::{Physics, Trouble};
use kairos_core::trace::StateTrace;
use kairos_core::{Integrator, MAX_M};
use kairos_link::payload::{WorldInput, WorldState, WORLD_END, WORLD_FREE};
use kairos_link::world::{CHUNK_STEPS, WORLD};
use kairos_link::{names, LinkError, Qos, RunScope, Rx, Transport, Tx, Waiter, Wake};
use serde::{Deserialize, Serialize};

/// What the actuator saw of the world process (the report's `world_process`).
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct WorldReport {
    /// The world's pid (from its claim), if it claimed.
    pub pid: Option<u64>,
    /// States the world published (its own count, from its last state).
    pub states_published: u64,
    /// Inputs the world read (its own count).
    pub inputs_read: u64,
    /// Inputs the actuator sent.
    pub inputs_sent: u64,
    /// States the actuator received.
    pub states_received: u64,
    /// Realtime: states the world published more than one step after their due instant
    /// (the world slower than real time).
    pub overruns: u64,
    /// Realtime: steps whose state never reached the actuator (its queue overflowed while it
    /// was stopped); the books hold the last state over them.
    #[serde(default)]
    pub states_missed: u64,
    /// States refused (not finite, or of another dimension).
    pub refused: u64,
    /// Worlds that joined after the first (a world restarted by its supervisor).
    #[serde(default)]
    pub restarts: u64,
    /// Realtime: steps that passed with no world (between one's death and the next one's
    /// hello); the books hold the last state over them.
    #[serde(default)]
    pub steps_without_world: u64,
    /// Sample publish → input applied in the world, from the world's own stamps (µs).
    #[serde(default)]
    pub applied_latency_us: Option<kairos_link::stats::Percentiles>,
}

/// A plant stepped by a world process.
pub struct ExternalWorld<S: Transport> {
    acc: Integrator,
    inputs: Tx<S, WorldInput>,
    states: Rx<S, WorldState>,
    waiter: Waiter<S>,
    n: usize,
    m: usize,
    timeout: Duration,
    /// Wall seconds per plant second (realtime); None in lockstep.
    wall_per_plant: Option<f64>,
    trouble: Option<Trouble>,
    lost: bool,
    report: WorldReport,
    /// The sample publish the next input answers (its first state gives sample → applied).
    input_from_ns: Option<u64>,
    applied: kairos_link::stats::DurationHistogram,
    /// The run (its world's claim: released by the kernel when the world dies).
    scope: Option<RunScope>,
    /// Where the world said it was at the hello: its step and state.
    hello: (u64, Vec<f64>),
    /// Realtime: the plant clock's epoch (wall ns of plant time 0), once the loop has one.
    epoch_ns: Option<u64>,
    /// Realtime: the inputs sent that the world may still be holding, oldest first (seq, u).
    held: VecDeque<(u64, [f64; MAX_M])>,
    /// Realtime: when the input in force was last sent (re-sent as a keep-alive).
    last_free: Option<Instant>,
    /// Realtime: the first self-paced input (states answering earlier ones are not steps).
    first_free: Option<u64>,
    /// The input whose first state gives sample → applied.
    latency_seq: Option<u64>,
    /// How long a world that left may take to come back (its supervisor restarts it); None:
    /// a world that leaves is lost.
    rejoin: Option<Duration>,
    /// Since when the world is gone, waiting for another; and when we last looked for one.
    away: Option<(Instant, Instant)>,
    /// The actuator's step at the world's step 0 (a restarted world counts from its start).
    base: u64,
    /// The counts of the worlds before this one (states published, inputs read).
    before: (u64, u64),
    /// The last state's seq (a world's states count up: a lower one is another world's).
    last_seq: Option<u64>,
}

/// Realtime: the input in force is sent again this often, well inside the world's
/// `WORLD_FREE_HOLD_MS` (link/src/payload.rs).
const KEEP_ALIVE: Duration = Duration::from_millis(100);

impl<S: Transport> ExternalWorld<S> {
    /// Open the world channels on `node`; nothing is sent yet ([`ExternalWorld::connect`]).
    /// `acc` is the bookkeeping plant (the model: its dimensions, Q and R); `timeout` bounds
    /// every wait for a state; `wall_per_plant` is 1/speed in realtime, None in lockstep;
    /// `rejoin` how long a world that left may take to come back (None: it is lost).
    pub fn open(
        node: &Node<S>,
        acc: Integrator,
        timeout: Duration,
        wall_per_plant: Option<f64>,
        rejoin: Option<Duration>,
    ) -> Result<Self, LinkError> {
        let (n, m) = (acc.x().len(), 0);
        Ok(ExternalWorld {
            acc,
            inputs: Tx::open(node, names::WORLD_INPUT, Qos::QUEUE)?,
            states: Rx::open(node, names::WORLD_STATE, Qos::QUEUE)?,
            waiter: Waiter::new()?,
            n,
            m,
            timeout,
            wall_per_plant,
            trouble: None,
            lost: false,
            report: WorldReport::default(),
            input_from_ns: None,
            applied: Default::default(),
            scope: None,
            hello: (0, Vec::new()),
            epoch_ns: None,
            held: VecDeque::new(),
            last_free: None,
            first_free: None,
            latency_seq: None,
            rejoin,
            away: None,
            base: 0,
            before: (0, 0),
            last_seq: None,
        })
    }

    /// Wait (up to `startup`) for the world of `scope` to claim the run and connect, then ask
    /// for its state (input 0, no step) and start from it. The world's dimensions must be the
    /// model's (`m` inputs): otherwise [`LinkError::Mismatch`] names both (a refusal, exit 2).
    pub fn connect(&mut self, scope: &RunScope, m: usize, startup: Duration) -> Result<(), LinkError> {
        self.m = m;
        let t0 = Instant::now();
        kairos_link::wait_until(
            "the world process (--world external)",
            startup,
            || Ok(self.there(scope)),
        )?;
        self.scope = Some(scope.clone());
        let (hello, x) = self.meet(scope, t0, startup)?;
        let dt = self.acc.dt_s();
        let fresh = Integrator::starting_at(Arc::clone(self.acc.plant()), dt, Some(&x));
        self.acc = match self.acc.moments().is_empty() {
            true => fresh,
            false => fresh.with_moments(),
        };
        self.hello = (hello.step, x);
        // Answers to the hello's repeats are not steps.
        self.settle_hello()
    }

    /// Whether a world holds the run's claim and both its ports are connected.
    fn there(&self, scope: &RunScope) -> bool {
        scope.held_claim(WORLD).is_some() && self.inputs.subscribers() >= 1 && self.states.publishers_connected() >= 1
    }

    /// Meet the world that is there: its dimensions from its claim (the model's, or
    /// [`LinkError::Mismatch`] naming both), its hello, its step (the run's `dt`), its state.
    fn meet(&mut self, scope: &RunScope, t0: Instant, startup: Duration) -> Result<(WorldState, Vec<f64>), LinkError> {
        let claim = scope.held_claim(WORLD).unwrap_or_default();
        self.report.pid = claim["pid"].as_u64();
        let (wn, wm) = (claim["config"]["n"].as_u64(), claim["config"]["m"].as_u64());
        let m = self.m;
        if wn != Some(self.n as u64) || wm != Some(m as u64) {
            return Err(LinkError::Mismatch {
                peer: "world".into(),
                fields: format!(
                    "states {} (the model {}), inputs {} (the model {m})",
                    wn.map_or("?".into(), |v| v.to_string()),
                    self.n,
                    wm.map_or("?".into(), |v| v.to_string())
                ),
            });
        }
        let hello = self.hello(t0, startup)?;
        let dt = self.acc.dt_s();
        if hello.dt != 0.0 && (hello.dt - dt).abs() > 1e-9 * dt {
            return Err(LinkError::Mismatch {
                peer: "world".into(),
                fields: format!("its step {} s (the run's --dt {dt} s)", hello.dt),
            });
        }
        let x = self.accept(&hello).ok_or_else(|| {
            LinkError::World(format!(
                "its state at the hello is not {} finite values: {:?}",
                self.n,
                &hello.x[..(hello.n as usize).min(hello.x.len())]
            ))
        })?;
        Ok((hello, x))
    }

    /// The world left: lost, or away if it may come back.
    fn left(&mut self, why: String) {
        match self.rejoin {
            Some(_) => self.go_away(why),
            None => self.lose(why),
        }
    }

    /// The world left and its supervisor may restart it: the plant holds still (the actuator
    /// safe, `world-lost`) until another world comes ([`ExternalWorld::rejoin`]).
    fn go_away(&mut self, why: String) {
        let now = Instant::now();
        self.away = Some((now, now));
        self.trouble = Some(Trouble::Away(why));
        self.before = (self.report.states_published, self.report.inputs_read);
        self.last_seq = None;
        self.held.clear();
        (self.first_free, self.last_free, self.latency_seq) = (None, None, None);
    }

    /// Away: is another world there? In lockstep (plant time waits) wait for it; in realtime
    /// look every 20 ms, the loop going on meanwhile. When one comes, meet it and go on from
    /// its state (a restarted simulator's reset state: the books jump there), its step 0 at
    /// the plant's step now; in realtime the steps without a world are booked at the last
    /// state. True when the world is there; the world lost if none came within `rejoin`.
    fn rejoin(&mut self) -> bool {
        let Some((since, looked)) = self.away else {
            return true;
        };
        let (Some(limit), Some(scope)) = (self.rejoin, self.scope.clone()) else {
            return false;
        };
        let never = || format!("it left, and no world came back within {:.0} s", limit.as_secs_f64());
        if self.wall_per_plant.is_none() {
            let left = limit.saturating_sub(since.elapsed());
            if kairos_link::wait_until("another world", left, || Ok(self.there(&scope))).is_err() {
                self.lose(never());
                return false;
            }
        } else if looked.elapsed() < Duration::from_millis(20) {
            return false;
        } else if !self.there(&scope) {
            if since.elapsed() > limit {
                self.lose(never());
            }
            self.away = Some((since, Instant::now()));
            return false;
        }
        while let Ok(Some(_)) = self.states.next() {} // the dead world's last states
        let (hello, x) = match self.meet(&scope, Instant::now(), Duration::from_secs(2)) {
            Ok(h) => h,
            Err(e) => {
                self.lose(format!("the world that came back: {e}"));
                return false;
            }
        };
        if let (Some(epoch), Some(_)) = (self.epoch_ns, self.wall_per_plant) {
            let now_step = kairos_link::clock::now_ns().saturating_sub(epoch) / self.wall_ns(1).max(1);
            while self.acc.step() < now_step {
                self.acc.take_step(None, &[0.0; MAX_M][..self.m]);
                self.report.steps_without_world += 1;
            }
        }
        let mut st = self.acc.snapshot();
        st.x = x;
        self.acc.restore(&st);
        self.base = self.acc.step().saturating_sub(hello.step);
        self.away = None;
        self.report.restarts += 1;
        true
    }

    /// The hello: input 0 asks for no step; its answer is the world's state where it is (step
    /// 0 for a world that starts with the run). Sent again every 20 ms until answered (a world
    /// that connected its input port just after we looked would miss the first), until
    /// `startup` has passed since `t0`.
    fn hello(&mut self, t0: Instant, startup: Duration) -> Result<WorldState, LinkError> {
        let mut last_send: Option<Instant> = None;
        let seq = self.inputs.sent();
        loop {
            if last_send.is_none_or(|t| t.elapsed() > Duration::from_millis(20)) {
                self.send(seq, 0, &[0.0; MAX_M], 0)?;
                last_send = Some(Instant::now());
            }
            if let Some(s) = self.states.next()? {
                self.count(&s);
                if s.input_seq == seq {
                    return Ok(s);
                }
                continue;
            }
            if t0.elapsed() > startup {
                return Err(LinkError::Timeout(
                    startup.as_secs_f64(),
                    "the world's state at step 0 (it connected but did not answer)".into(),
                ));
            }
            self.waiter_wait(Duration::from_millis(20))?;
        }
    }

    /// Drop the answers to the hello's repeats that are still coming (up to 50 ms).
    fn settle_hello(&mut self) -> Result<(), LinkError> {
        let t0 = Instant::now();
        while t0.elapsed() < Duration::from_millis(50) {
            match self.states.next()? {
                Some(s) => self.count(&s),
                None => std::thread::sleep(Duration::from_millis(2)),
            }
        }
        Ok(())
    }

    fn waiter_wait(&self, d: Duration) -> Result<(), LinkError> {
        let _g = self.waiter.attach(&self.states)?;
        self.states.clear_events();
        if self.states.has_pending() {
            return Ok(());
        }
        self.waiter.wait(d)
    }

    fn send(&mut self, seq: u64, to_step: u64, u: &[f64], flags: u32) -> Result<(), LinkError> {
        let mut uu = [0.0; MAX_M];
        uu[..u.len().min(MAX_M)].copy_from_slice(&u[..u.len().min(MAX_M)]);
        let r = self.wall_per_plant.unwrap_or(1.0);
        let due_ns = self.epoch_ns.map_or(0, |e| e + self.wall_ns(to_step + self.base));
        self.inputs.send(
            WorldInput {
                seq,
                to_step,
                dt: self.acc.dt_s(),
                u: uu,
                m: self.m as u32,
                flags,
                t_pub_ns: 0,
                speed: 1.0 / r,
                due_ns,
            },
            Wake::Now,
        )?;
        self.report.inputs_sent += 1;
        Ok(())
    }

    fn count(&mut self, s: &WorldState) {
        self.report.states_received += 1;
        self.report.states_published = self.report.states_published.max(self.before.0 + s.seq + 1);
        self.report.inputs_read = self.report.inputs_read.max(self.before.1 + s.inputs_read);
    }

    /// The state of `s` if it is the model's dimension and finite.
    fn accept(&self, s: &WorldState) -> Option<Vec<f64>> {
        let x = &s.x[..self.n];
        (s.n as usize == self.n && x.iter().all(|v| v.is_finite())).then(|| x.to_vec())
    }

    /// The world is gone: say why once; the plant stays where it is.
    fn lose(&mut self, why: String) {
        if !self.lost {
            self.lost = true;
            self.trouble = Some(Trouble::Lost(why));
        }
    }

    /// Wall ns from plant time 0 to `step` (realtime).
    fn wall_ns(&self, step: u64) -> u64 {
        (step as f64 * self.acc.dt_s() * self.wall_per_plant.unwrap_or(1.0) * 1e9) as u64
    }

    /// The next state the world publishes, waiting for it; None (and the world lost, or the
    /// run terminated) if it is gone, silent past the timeout, or cannot be read. `last` is
    /// when the previous state came.
    fn next_state(&mut self, last: &mut Instant) -> Option<WorldState> {
        loop {
            match self.states.next() {
                Ok(Some(s)) => {
                    *last = Instant::now();
                    if self.last_seq.is_some_and(|l| s.seq <= l) {
                        self.left(format!("another world answered at plant time {:.3} s", self.acc.t_s()));
                        return None;
                    }
                    self.last_seq = Some(s.seq);
                    self.count(&s);
                    return Some(s);
                }
                Ok(None) => {}
                Err(e) => {
                    self.lose(format!("cannot receive its state: {e}"));
                    return None;
                }
            }
            // Waiting on a world that paces itself: it holds still without the keep-alive.
            if let (Some(_), Some(&(_, u))) = (self.first_free, self.held.back()) {
                if self.last_free.is_some_and(|t| t.elapsed() > KEEP_ALIVE) && !self.send_free(&u[..self.m]) {
                    return None;
                }
            }
            // A dead world's publisher stays registered until its node is cleaned; its claim
            // goes with the process (and a restarted world's claim has another pid).
            let quiet = last.elapsed() > Duration::from_millis(20);
            let pid = |sc: &RunScope| sc.held_claim(WORLD).and_then(|c| c["pid"].as_u64());
            let gone = quiet && self.scope.as_ref().is_some_and(|sc| pid(sc) != self.report.pid);
            if self.states.publishers() == 0 || gone {
                self.left(format!("it left at plant time {:.3} s", self.acc.t_s()));
                return None;
            }
            if last.elapsed() > self.timeout {
                let t = self.timeout.as_secs_f64();
                self.lose(format!("no state for {t:.1} s at plant time {:.3} s", self.acc.t_s()));
                return None;
            }
            if let Err(LinkError::Terminated) = self.waiter_wait(Duration::from_millis(100)) {
                self.lost = true;
                self.trouble = Some(Trouble::Terminated);
                return None;
            }
        }
    }

    /// Book one step the world took, to state `s` under `u`. False if the plant diverged.
    fn book(&mut self, s: &WorldState, u: &[f64], trace: &mut Option<&mut StateTrace>) -> bool {
        let x = self.accept(s);
        self.acc.take_step(x.as_deref(), u);
        if let Some(tr) = trace.as_deref_mut() {
            tr.record(self.acc.step(), self.acc.t_s(), self.acc.x(), u);
        }
        if self.acc.diverged_at().is_some() {
            return false;
        }
        if x.is_none() {
            // Refused: the world has stepped on under this input, so its states are taken to
            // the input's end; the actuator goes safe when the hold returns (realtime: within
            // the few steps a hold covers).
            self.report.refused += 1;
            self.trouble.get_or_insert(Trouble::Refused);
        }
        true
    }

    /// Lockstep, one input: advance `steps` (≤ CHUNK_STEPS) under `u`. False if the world is
    /// lost or the plant diverged.
    fn chunk(&mut self, u: &[f64], steps: u64, trace: &mut Option<&mut StateTrace>) -> bool {
        let seq = self.inputs.sent();
        let to = self.acc.step() + steps;
        if let Err(e) = self.send(seq, to - self.base, u, 0) {
            self.lose(format!("cannot send it an input: {e}"));
            return false;
        }
        let mut last = Instant::now();
        while self.acc.step() < to {
            let Some(s) = self.next_state(&mut last) else {
                return false;
            };
            if s.input_seq != seq {
                continue; // an answer to an earlier input (the hello's repeats)
            }
            if s.step + self.base != self.acc.step() + 1 {
                self.lose(format!(
                    "it answered step {} where step {} was due (off the protocol: docs/world.md)",
                    s.step,
                    self.acc.step() + 1 - self.base
                ));
                return false;
            }
            if let Some(t) = self.input_from_ns.take() {
                self.applied.record_diff_ns(s.applied_ns, t);
            }
            if !self.book(&s, u, trace) {
                return false;
            }
        }
        true
    }

    /// Realtime: send the world `u` to hold from the plant's step on, pacing itself. False
    /// (the world lost) if it cannot be sent.
    fn send_free(&mut self, u: &[f64]) -> bool {
        let seq = self.inputs.sent();
        if let Err(e) = self.send(seq, self.acc.step() - self.base, u, WORLD_FREE) {
            self.lose(format!("cannot send it an input: {e}"));
            return false;
        }
        let mut uu = [0.0; MAX_M];
        uu[..u.len()].copy_from_slice(u);
        self.held.push_back((seq, uu));
        self.last_free = Some(Instant::now());
        self.first_free.get_or_insert(seq);
        if self.input_from_ns.is_some() && self.latency_seq.is_none() {
            self.latency_seq = Some(seq);
        }
        true
    }

    /// Realtime: the world paces itself ([`WORLD_FREE`]). Send it `u` if it is new (or as the
    /// keep-alive), then take its states until the plant is `steps` further on, each booked
    /// under the input the world says it held. A state more than a step after its due instant
    /// is an overrun; steps whose state was lost (a full queue) are counted and booked at the
    /// last state. False if the world is lost or the plant diverged.
    fn hold_free(&mut self, u: &[f64], steps: u64, epoch: u64, trace: &mut Option<&mut StateTrace>) -> bool {
        let to = self.acc.step() + steps;
        let new_u = self.held.back().is_none_or(|(_, h)| h[..u.len()] != *u);
        if !new_u && self.latency_seq.is_none() {
            // A command that kept the input in force applied nothing new: no sample → applied.
            self.input_from_ns = None;
        }
        if (new_u || self.last_free.is_none_or(|t| t.elapsed() > KEEP_ALIVE)) && !self.send_free(u) {
            return false;
        }
        let first = self.first_free.unwrap_or(0);
        let step_ns = self.wall_ns(1);
        let mut last = Instant::now();
        while self.acc.step() < to {
            let Some(s) = self.next_state(&mut last) else {
                return false;
            };
            let step = s.step + self.base;
            if s.input_seq < first || step <= self.acc.step() {
                continue; // an answer to the hello, or a step already booked
            }
            while self.held.len() > 1 && self.held[0].0 < s.input_seq {
                self.held.pop_front();
            }
            let Some(&(_, held)) = self.held.iter().find(|(q, _)| *q == s.input_seq) else {
                self.lose(format!(
                    "its state at step {} answers input {}, never sent",
                    s.step, s.input_seq
                ));
                return false;
            };
            let held = &held[..u.len()];
            let missed = step - self.acc.step() - 1;
            self.report.states_missed += missed;
            for _ in 0..missed {
                self.acc.take_step(None, held);
            }
            if s.t_pub_ns > epoch + self.wall_ns(step) + step_ns {
                self.report.overruns += 1;
            }
            if let (Some(q), Some(t)) = (self.latency_seq, self.input_from_ns) {
                if s.input_seq >= q {
                    self.applied.record_diff_ns(s.applied_ns, t);
                    (self.latency_seq, self.input_from_ns) = (None, None);
                }
            }
            if !self.book(&s, held, trace) {
                return false;
            }
        }
        true
    }

    /// The run is over: tell the world (it may leave).
    pub fn end(&mut self) {
        let seq = self.inputs.sent();
        let step = self.acc.step() - self.base;
        let _ = self.send(seq, step, &[0.0; MAX_M], WORLD_END);
    }

    /// The world's step at the hello (0 for a world that starts with the run).
    pub fn hello_step(&self) -> u64 {
        self.hello.0
    }

    /// What the actuator saw of the world.
    pub fn report(&self) -> WorldReport {
        WorldReport {
            applied_latency_us: (self.applied.count() > 0).then(|| self.applied.percentiles()),
            ..self.report.clone()
        }
    }
}

impl<S: Transport> Physics for ExternalWorld<S> {
    fn step(&self) -> u64 {
        self.acc.step()
    }
    fn dt_s(&self) -> f64 {
        self.acc.dt_s()
    }
    fn x(&self) -> &[f64] {
        self.acc.x()
    }
    fn moments(&self) -> &[f64] {
        self.acc.moments()
    }
    fn cost(&self) -> f64 {
        self.acc.cost()
    }
    fn settling_time_s(&self) -> Option<f64> {
        self.acc.settling_time_s()
    }
    fn diverged_at(&self) -> Option<u64> {
        self.acc.diverged_at()
    }
    fn peak_norm(&self) -> f64 {
        self.acc.peak_norm()
    }
    /// Lockstep: ask the world for `steps` steps under `u`, [`CHUNK_STEPS`] at a time.
    /// Realtime (once the loop's clock is anchored): the world paces itself, and its states
    /// are taken as plant time passes ([`ExternalWorld::hold_free`]).
    fn hold(&mut self, u: &[f64], steps: u64, mut trace: Option<&mut StateTrace>) -> bool {
        // A world that came back is at the plant's step now (realtime): the hold is to the
        // step it was asked for, not as many steps again.
        let target = self.acc.step() + steps;
        if self.lost || !self.rejoin() {
            return false;
        }
        let steps = target.saturating_sub(self.acc.step());
        if let (Some(_), Some(epoch)) = (self.wall_per_plant, self.epoch_ns) {
            return self.hold_free(u, steps, epoch, &mut trace);
        }
        let mut left = steps;
        while left > 0 {
            let k = left.min(CHUNK_STEPS);
            if !self.chunk(u, k, &mut trace) {
                return false;
            }
            if self.trouble.is_some() {
                // A state refused: the actuator goes safe at the end of this input.
                return true;
            }
            left -= k;
        }
        true
    }
    fn snapshot(&self) -> IntegratorState {
        self.acc.snapshot()
    }
    /// A restarted actuator's bookkeeping; the world keeps its own state (the next step's
    /// answer says where it is).
    /// A restarted actuator: the books from its predecessor's checkpoint, the step and state
    /// from the world, which went on to where the dead actuator last asked it to be.
    fn restore(&mut self, s: &IntegratorState) {
        let (step, x) = &self.hello;
        let mut s = s.clone();
        if !x.is_empty() {
            s.step = *step;
            s.x = x.clone();
        }
        self.acc.restore(&s)
    }
    fn take_trouble(&mut self) -> Option<Trouble> {
        self.trouble.take()
    }
    fn paced(&self) -> bool {
        self.wall_per_plant.is_some()
    }
    fn input_from(&mut self, t_sample_pub_ns: u64) {
        self.input_from_ns = Some(t_sample_pub_ns);
        self.latency_seq = None;
    }
    fn present(&self) -> bool {
        self.away.is_none() && !self.lost
    }
    fn anchor(&mut self, epoch_ns: u64) {
        self.epoch_ns.get_or_insert(epoch_ns);
    }
}
