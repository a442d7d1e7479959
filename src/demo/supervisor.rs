//! The demo's supervisor: waits for a run's processes, injects the faults, restarts the dead
//! (policy permitting), notices crashes and stalls, forwards SIGINT/SIGTERM/SIGHUP to the
//! roles and collects each role's report (of its last incarnation, whose counters carry the
//! earlier ones' through the checkpoints).

use std::os::unix::process::ExitStatusExt;
use std::sync::atomic::{AtomicI32, Ordering};
use std::time::{Duration, Instant};

use anyhow::Result;
use kairos_link::RunScope;

use super::faults::{Fault, FaultRecord, Kind, Restart};
use super::report::Roles;
use super::spawn::{Loop, Spawner};
use crate::cmd::role::Role;

/// The supervisor was continued after a stop (SIGCONT: Ctrl-Z of the process group and `fg`):
/// a late poll is then a stop, not a loaded machine.
static CONTINUED: std::sync::atomic::AtomicBool = std::sync::atomic::AtomicBool::new(false);

extern "C" fn on_continue(_: libc::c_int) {
    CONTINUED.store(true, Ordering::SeqCst);
}

/// The termination signal the supervisor received (0: none).
static SIGNAL: AtomicI32 = AtomicI32::new(0);

extern "C" fn on_signal(sig: libc::c_int) {
    SIGNAL.store(sig, Ordering::SeqCst);
}

/// Catch SIGINT, SIGTERM and SIGHUP: the supervisor then stops its roles and reports the run
/// as interrupted instead of dying and orphaning them.
pub fn catch_signals() {
    for sig in [libc::SIGINT, libc::SIGTERM, libc::SIGHUP] {
        // SAFETY: the handler only stores to an atomic.
        unsafe { libc::signal(sig, on_signal as *const () as libc::sighandler_t) };
    }
    // SAFETY: as above; SIGCONT still continues the process whatever its handler.
    unsafe { libc::signal(libc::SIGCONT, on_continue as *const () as libc::sighandler_t) };
}

/// The signal received, if any.
pub fn interrupted() -> Option<i32> {
    match SIGNAL.load(Ordering::SeqCst) {
        0 => None,
        s => Some(s),
    }
}

/// What a supervised run gave.
pub struct LoopResult {
    /// Each role's report (or what its checkpoint says, if it died).
    pub roles: Roles,
    /// What went wrong.
    pub errors: Vec<String>,
    /// Wall time, s.
    pub wall_s: f64,
    /// Every fault seen.
    pub faults: Vec<FaultRecord>,
    /// Restarts done.
    pub restarts: u64,
    /// The signal that interrupted the run.
    pub interrupted: Option<i32>,
    /// The actuator refused the run (exit 2): its line.
    pub refused: Option<String>,
}

/// Whether process `pid` is stopped (SIGSTOP, SIGTSTP: state T in /proc).
fn stopped(pid: u32) -> bool {
    std::fs::read_to_string(format!("/proc/{pid}/stat"))
        .ok()
        .and_then(|s| s.rsplit_once(')').map(|(_, r)| r.trim_start().starts_with('T')))
        .unwrap_or(false)
}

struct Watch<'a> {
    sp: &'a Spawner,
    scope: &'a RunScope,
    restart: Restart,
    done: Vec<bool>,
    failed: Vec<bool>,
    errors: Vec<String>,
    records: Vec<FaultRecord>,
    /// Open stall per child: (record index, wall start).
    stalls: Vec<Option<(usize, Instant)>>,
    restarts_of: [u32; 4],
    restarts: u64,
    epoch: Option<u64>,
    /// Stop the run now (its world is gone before it started, or the actuator refused it).
    stop_now: bool,
    /// The actuator exited 2: a refusal, the demo's too.
    refused: bool,
    /// The world process's own pid (its claim's), once known.
    world_pid: Option<u32>,
    /// When the world process exited, if it did.
    world_gone_at: Option<Instant>,
}

impl Watch<'_> {
    /// Plant time now (realtime), from the epoch the actuator published.
    fn plant_now_s(&mut self) -> Option<f64> {
        if self.epoch.is_none() {
            self.epoch = self.scope.read_epoch();
        }
        let speed = self.sp.opts.speed;
        self.epoch
            .map(|e| kairos_link::clock::now_ns().saturating_sub(e) as f64 * 1e-9 * speed)
    }

    fn inject(&mut self, l: &mut Loop, faults: &[Fault]) {
        let now_s = if faults.is_empty() { None } else { self.plant_now_s() };
        for (i, f) in faults.iter().enumerate() {
            if self.records[i].at_s.is_none() && now_s.is_some_and(|t| t >= f.at_s) {
                if let Some(k) = l.children.iter().position(|(role, _)| *role == f.role) {
                    if !self.done[k] {
                        if f.role == Role::World {
                            super::spawn::signal_world(&l.children[k].1, libc::SIGKILL);
                        }
                        let _ = l.children[k].1.kill();
                        self.records[i].at_s = now_s;
                    }
                }
            }
        }
    }

    /// The supervisor itself was stopped for `gap` and continued (Ctrl-Z stops the whole
    /// process group, the supervisor with its roles, so it never sees them stopped): every live
    /// role stalled as long, from the last poll before the gap.
    fn stalled_with_us(&mut self, l: &Loop, gap: Duration) {
        let speed = self.sp.opts.speed;
        let now = self.plant_now_s();
        for (k, (role, _)) in l.children.iter().enumerate() {
            if self.done[k] || self.stalls[k].is_some() {
                continue;
            }
            let mut r = FaultRecord::new(*role, Kind::Stall);
            r.at_s = now.map(|t| (t - gap.as_secs_f64() * speed).max(0.0));
            r.supervisor_detected_at_s = now;
            r.duration_s = Some(gap.as_secs_f64());
            self.records.push(r);
        }
    }

    fn watch_stalls(&mut self, l: &Loop) {
        for (k, (role, c)) in l.children.iter().enumerate() {
            if self.done[k] {
                continue;
            }
            // The world is its claim's process (under its `sh`, or a wrapper script).
            let pid = match role {
                Role::World => {
                    if self.world_pid.is_none() {
                        let claim = self.scope.held_claim(kairos_link::world::WORLD);
                        self.world_pid = claim.and_then(|c| c["pid"].as_u64()).map(|p| p as u32);
                    }
                    self.world_pid.unwrap_or(c.id())
                }
                _ => c.id(),
            };
            match (stopped(pid), self.stalls[k]) {
                (true, None) => {
                    let mut r = FaultRecord::new(*role, Kind::Stall);
                    r.at_s = self.plant_now_s();
                    r.supervisor_detected_at_s = r.at_s;
                    self.records.push(r);
                    self.stalls[k] = Some((self.records.len() - 1, Instant::now()));
                }
                (false, Some((i, t0))) => {
                    self.records[i].duration_s = Some(t0.elapsed().as_secs_f64());
                    self.stalls[k] = None;
                }
                _ => {}
            }
        }
    }

    /// The world exited and, 2 s on, the actuator is still there without having started its
    /// loop: the world went before it served (a command that exits, or fails), and the
    /// actuator would wait out its start-up. (At a run's end the world leaves on the
    /// actuator's last input and the actuator right after; a started actuator notices a lost
    /// world itself.)
    fn world_gone_early(&mut self, l: &Loop) {
        let Some(t) = self.world_gone_at else { return };
        let actuator = l.children.iter().position(|(r, _)| *r == Role::Actuator);
        if t.elapsed() < Duration::from_secs(2) || self.stop_now || actuator.is_none_or(|a| self.done[a]) {
            return;
        }
        let started = self
            .scope
            .held_claim("actuator")
            .is_some_and(|c| c["started"] == serde_json::Value::Bool(true));
        if !started {
            self.errors
                .push("the world process exited before it served the run".into());
            self.stop_now = true;
        }
    }

    /// A child exited: record it, restart it if the policy says so.
    fn exited(&mut self, l: &mut Loop, k: usize, status: std::process::ExitStatus) {
        let role = l.children[k].0;
        if role == Role::World {
            // What its `sh` or a wrapper script left running goes with it.
            super::spawn::signal_world(&l.children[k].1, libc::SIGKILL);
        }
        if role == Role::Actuator && status.code() == Some(2) {
            // Refused (its world has other dimensions or another step): the run cannot start.
            self.refused = true;
            self.stop_now = true;
        }
        let now_s = self.plant_now_s();
        let injected = self.records.iter().position(|r| {
            r.role == role && r.kind == Kind::Kill && r.at_s.is_some() && r.supervisor_detected_at_s.is_none()
        });
        let rec = match injected {
            Some(i) => Some(i),
            None if !status.success() => {
                let mut r = FaultRecord::new(role, Kind::Crash);
                r.at_s = now_s;
                r.signal = status.signal();
                self.records.push(r);
                Some(self.records.len() - 1)
            }
            None => None,
        };
        if let Some(i) = rec {
            self.records[i].supervisor_detected_at_s = now_s;
        }
        let ri = Role::ALL.iter().position(|r| *r == role).unwrap_or(3);
        // A restarted world starts again from its reset state; the actuator waits for it,
        // safe, and goes on from there (actuator/src/world.rs `rejoin`).
        if !status.success() && self.restart == Restart::OnFailure && self.restarts_of[ri] < 3 {
            // Dead-node detection: clean what the dead process left, then restart it; it
            // resumes from its checkpoint.
            let cleaned = self.scope.remove_dead_nodes();
            match self.sp.spawn(role, true) {
                Ok(child) => {
                    l.replace(k, child);
                    if role == Role::World {
                        // The new world has a pid of its own: stalls are watched on it.
                        self.world_pid = None;
                    }
                    self.restarts_of[ri] += 1;
                    self.restarts += 1;
                    if let Some(i) = rec {
                        self.records[i].restarted_at_s = self.plant_now_s();
                        self.records[i].stale_nodes_removed = cleaned;
                    }
                    return;
                }
                Err(e) => self.errors.push(format!("restart of the {} failed: {e}", role.name())),
            }
        }
        if role == Role::World {
            self.world_gone_at.get_or_insert_with(Instant::now);
        }
        self.done[k] = true;
        // A process killed by an injected fault is expected to be dead.
        if !status.success() && injected.is_none() {
            self.failed[k] = true;
            self.errors.push(format!("{} exited with {status}", role.name()));
        }
    }

    /// The roles are done but the world process is not (it did not leave on the run's end):
    /// 2 s on, it is stopped as at the end of any run (SIGTERM, then SIGKILL), not a failure.
    fn stop_world_after_roles(&mut self, l: &mut Loop, since: &mut Option<Instant>) {
        let Some(k) = l.children.iter().position(|(r, _)| *r == Role::World) else {
            return;
        };
        let roles_done = (0..l.children.len()).all(|i| i == k || self.done[i]);
        if self.done[k] || !roles_done {
            return;
        }
        let t = *since.get_or_insert_with(Instant::now);
        if t.elapsed() < Duration::from_secs(2) {
            return;
        }
        let c = &mut l.children[k].1;
        super::spawn::signal_world(c, libc::SIGTERM);
        let t0 = Instant::now();
        while matches!(c.try_wait(), Ok(None)) && t0.elapsed() < Duration::from_secs(1) {
            std::thread::sleep(Duration::from_millis(5));
        }
        super::spawn::signal_world(c, libc::SIGKILL);
        let _ = c.kill();
        let _ = c.wait();
        self.done[k] = true;
    }

    /// Stop every live role: continue the stopped ones first (iceoryx2 keeps only the last
    /// signal a process got, so a SIGCONT after the SIGTERM would hide it), then SIGTERM —
    /// each leaves at its next wait and reports — repeated every 100 ms, and SIGKILL after
    /// `grace`.
    fn stop_all(&mut self, l: &mut Loop, grace: Duration) {
        let live: Vec<usize> = (0..l.children.len()).filter(|&k| !self.done[k]).collect();
        let pids: Vec<u32> = l.children.iter().map(|(_, c)| c.id()).collect();
        let world = l.children.iter().position(|(r, _)| *r == Role::World);
        let kill = |k: usize, sig: i32| {
            // SAFETY: signalling our own child (the world: its whole group).
            let pid = if Some(k) == world {
                -(pids[k] as i32)
            } else {
                pids[k] as i32
            };
            unsafe { libc::kill(pid, sig) };
        };
        for &k in &live {
            if stopped(pids[k]) {
                kill(k, libc::SIGCONT);
            }
        }
        let t0 = Instant::now();
        while live.iter().any(|&k| stopped(pids[k])) && t0.elapsed() < Duration::from_millis(200) {
            std::thread::sleep(Duration::from_millis(2));
        }
        let mut last_term: Option<Instant> = None;
        loop {
            let running: Vec<usize> = live
                .iter()
                .copied()
                .filter(|&k| matches!(l.children[k].1.try_wait(), Ok(None)))
                .collect();
            if running.is_empty() || t0.elapsed() > grace {
                break;
            }
            if last_term.is_none_or(|t| t.elapsed() > Duration::from_millis(100)) {
                running.iter().for_each(|&k| kill(k, libc::SIGTERM));
                last_term = Some(Instant::now());
            }
            std::thread::sleep(Duration::from_millis(5));
        }
        for &k in &live {
            let c = &mut l.children[k].1;
            if matches!(c.try_wait(), Ok(None)) {
                self.failed[k] = true;
                let _ = c.kill();
            }
            if Some(k) == world {
                super::spawn::signal_world(c, libc::SIGKILL);
            }
            let _ = c.wait();
            self.done[k] = true;
        }
    }
}

/// Supervise run `l` until every role is done (or `timeout`, or a signal).
pub fn supervise(
    mut l: Loop,
    sp: &Spawner,
    scope: &RunScope,
    faults: &[Fault],
    restart: Restart,
    timeout: Duration,
) -> Result<LoopResult> {
    let t0 = Instant::now();
    let n = l.children.len();
    let mut w = Watch {
        sp,
        scope,
        restart,
        done: vec![false; n],
        failed: vec![false; n],
        errors: Vec::new(),
        records: faults.iter().map(|f| FaultRecord::new(f.role, Kind::Kill)).collect(),
        stalls: vec![None; n],
        restarts_of: [0; 4],
        restarts: 0,
        epoch: None,
        stop_now: false,
        refused: false,
        world_pid: None,
        world_gone_at: None,
    };
    // Faults are timed on the plant clock and a death is restarted within a poll: then poll
    // every 2 ms. Otherwise the supervisor must not wake every 2 ms beside a loop measured at
    // µs on two cores.
    let poll = if faults.is_empty() && restart != Restart::OnFailure {
        Duration::from_millis(50)
    } else {
        Duration::from_millis(2)
    };
    let mut stopped_by = None;
    let mut last_poll = Instant::now();
    let mut roles_done_at = None;
    while w.done.iter().any(|d| !d) {
        // Continued after a stop (the roles stopped with it, as Ctrl-Z stops the group): the
        // time since the last poll, less the poll, is the stall.
        let gap = last_poll.elapsed();
        last_poll = Instant::now();
        if CONTINUED.swap(false, Ordering::SeqCst) && gap > poll {
            w.stalled_with_us(&l, gap - poll);
        }
        if let Some(sig) = interrupted() {
            stopped_by = Some(sig);
            w.errors.push(format!("interrupted by signal {sig}; stopped the loop"));
            w.stop_all(&mut l, Duration::from_secs(3));
            break;
        }
        w.inject(&mut l, faults);
        w.watch_stalls(&l);
        w.world_gone_early(&l);
        w.stop_world_after_roles(&mut l, &mut roles_done_at);
        for k in 0..n {
            if w.done[k] {
                continue;
            }
            if let Some(status) = l.children[k].1.try_wait()? {
                w.exited(&mut l, k, status);
            }
        }
        if w.stop_now && w.done.iter().any(|d| !d) {
            w.stop_all(&mut l, Duration::from_secs(3));
            break;
        }
        if t0.elapsed() > timeout {
            w.errors.push(format!(
                "timed out after {:.0} s; killed the loop",
                timeout.as_secs_f64()
            ));
            w.stop_all(&mut l, Duration::from_millis(500));
            break;
        }
        std::thread::sleep(poll);
    }
    let wall_s = t0.elapsed().as_secs_f64();
    let roles = collect(&mut l, &w.failed, &mut w.errors);
    w.errors.dedup();
    // The actuator's own line of its refusal (what it printed on stderr).
    let refused = w
        .refused
        .then(|| {
            w.errors
                .iter()
                .find_map(|e| e.strip_prefix("actuator: "))
                .map(str::to_string)
        })
        .flatten();
    Ok(LoopResult {
        roles,
        errors: w.errors,
        wall_s,
        faults: w.records,
        restarts: w.restarts,
        interrupted: stopped_by,
        refused,
    })
}

/// Read each role's report off its stdout (a failed one's stderr lines become errors).
fn collect(l: &mut Loop, failed: &[bool], errors: &mut Vec<String>) -> Roles {
    let mut roles = Roles::default();
    for (k, (role, _)) in l.children.iter().enumerate() {
        let (out, err) = l.output[k].take();
        // What a failed process said is an error; a healthy one's log lines are not.
        if failed[k] {
            for line in err.lines().filter(|l| !l.trim().is_empty()) {
                errors.push(format!("{}: {line}", role.name()));
            }
        }
        match roles.parse(*role, &out) {
            Some(Some(e)) => errors.push(format!("{}: {e}", role.name())),
            Some(None) => {}
            None if failed[k] => errors.push(format!("{} printed no report", role.name())),
            None => {}
        }
    }
    roles
}
