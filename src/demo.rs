//! `kairos demo`: the three processes, the chosen trigger and then the periodic baseline,
//! side by side; and the stand-alone role entry points `kairos sensor|controller|actuator`.

use std::io::Read;
use std::path::PathBuf;
use std::process::{Child, Command, ExitCode, Stdio};
use std::time::{Duration, Instant};

use anyhow::{anyhow, Context, Result};
use kairos_core::trigger::TriggerKind;
use kairos_core::{simulate, Setup};
use kairos_link::{ClockMode, LinkError, LoopOptions, RunScope, SafeMode};
use serde_json::{json, Value};

use crate::args::{LoopArgs, RunArgs};
use crate::{report, user_msg};

/// The three roles.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Role {
    /// Wakes at t_k, reads the plant, publishes the sample.
    Sensor,
    /// Runs the controller step, publishes command and schedule.
    Controller,
    /// Holds u, integrates the plant.
    Actuator,
}

impl Role {
    /// The role's name (its subcommand).
    pub fn name(self) -> &'static str {
        match self {
            Role::Sensor => "sensor",
            Role::Controller => "controller",
            Role::Actuator => "actuator",
        }
    }
}

fn link_err(e: LinkError) -> anyhow::Error {
    match e {
        LinkError::BadRunId(_) | LinkError::BadRoot(_) | LinkError::Incompatible { .. } => user_msg(e.to_string()),
        other => anyhow!(other),
    }
}

/// The default root path of iceoryx2's files; runs share it, their prefixes keep them apart.
fn default_root() -> PathBuf {
    std::env::temp_dir().join("kairos")
}

fn loop_options(lp: &LoopArgs, default_speed: f64) -> Result<LoopOptions> {
    let speed = lp.speed.unwrap_or(default_speed);
    if !(speed.is_finite() && speed > 0.0 && speed <= 1e4) {
        return Err(user_msg(format!("--speed: must be in (0, 1e4], got {speed}")));
    }
    for (name, v) in [
        ("--startup-timeout", lp.startup_timeout),
        ("--peer-timeout", lp.peer_timeout),
    ] {
        if !(v.is_finite() && v > 0.0 && v <= 3600.0) {
            return Err(user_msg(format!("{name}: must be in (0, 3600] s, got {v}")));
        }
    }
    if !(lp.margin_ms.is_finite() && (1.0..=60_000.0).contains(&lp.margin_ms)) {
        return Err(user_msg(format!(
            "--margin-ms: must be in [1, 60000] ms, got {}",
            lp.margin_ms
        )));
    }
    Ok(LoopOptions {
        clock: lp.clock,
        speed,
        startup_timeout: Duration::from_secs_f64(lp.startup_timeout),
        peer_timeout: Duration::from_secs_f64(lp.peer_timeout),
        margin: Duration::from_secs_f64(lp.margin_ms * 1e-3),
        safe: lp.safe,
        checkpoint: lp.checkpoint,
        resume: lp.resume,
        supervised: lp.supervised,
        prewake: lp.prewake,
    })
}

/// `kairos sensor|controller|actuator`: one role of the loop, in this process. Prints its
/// report as one JSON line on stdout when the run ends.
pub fn cmd_role(role: Role, run: &RunArgs, lp: &LoopArgs) -> Result<ExitCode> {
    let setup = Setup::build(&run.to_config()).map_err(crate::user)?;
    let run_id = lp.run_id.clone().unwrap_or_else(|| "manual".into());
    let root = lp.root.clone().unwrap_or_else(default_root);
    let opts = loop_options(lp, 1.0)?;
    let scope = RunScope::new(&run_id, &root).map_err(link_err)?;
    let layout = if lp.pin { pin(role) } else { "unpinned".to_string() };
    let (mut value, error) = match role {
        Role::Sensor => {
            let r = kairos_sensor::run(&scope, &setup, opts).map_err(link_err)?;
            (serde_json::to_value(&r)?, r.error)
        }
        Role::Controller => {
            let r = kairos_controller::run(&scope, &setup, opts).map_err(link_err)?;
            (serde_json::to_value(&r)?, r.error)
        }
        Role::Actuator => {
            let r = kairos_actuator::run(&scope, &setup, opts).map_err(link_err)?;
            (serde_json::to_value(&r)?, r.error)
        }
    };
    value["layout"] = json!(layout);
    // Started by hand (no supervisor): the last process of the run to leave removes what the
    // run left in /dev/shm and the root (iceoryx2 keeps its global management segment).
    if !lp.supervised && scope.alive_nodes().is_empty() {
        scope.cleanup();
    }
    println!("{}", serde_json::to_string(&value)?);
    // (A foreign payload type fails when the ports are opened, before the loop: it came back
    // above as an `Err` and exits 2 as bad input.)
    if let Some(e) = error {
        eprintln!("kairos {}: {e}", role.name());
        return Ok(ExitCode::from(1));
    }
    Ok(ExitCode::SUCCESS)
}

/// `--pin`: with three CPUs or more (of this process's affinity mask), one role per CPU and
/// the sensor at SCHED_FIFO 10 when allowed. With two: the sensor and the controller on the
/// first, the actuator alone on the second, all SCHED_OTHER — the sensor hands its core to the
/// controller right after its send (a yield, which a SCHED_FIFO sensor could not), and the
/// actuator spins for the command on a core of its own. Returns what was granted.
fn pin(role: Role) -> String {
    let cpus = kairos_link::clock::allowed_cpus();
    let idx = match (cpus.len(), role) {
        (0 | 1, _) => return "unpinned (one CPU)".to_string(),
        (_, Role::Sensor) => 0,
        (2, Role::Controller) => 0,
        (2, Role::Actuator) => 1,
        (_, Role::Controller) => 1,
        (_, Role::Actuator) => 2,
    };
    let cpu = cpus[idx];
    let mut s = if kairos_link::clock::pin_to_cpu(cpu) {
        format!("cpu{cpu}")
    } else {
        return "unpinned (refused)".to_string();
    };
    if role == Role::Sensor && cpus.len() >= 3 {
        s.push_str(if kairos_link::clock::realtime_priority(10) {
            ", SCHED_FIFO 10"
        } else {
            ", SCHED_OTHER"
        });
    }
    s
}

/// One loop run's processes (killed and reaped when dropped).
struct Loop {
    children: Vec<(Role, Child)>,
}

impl Drop for Loop {
    fn drop(&mut self) {
        for (_, c) in &mut self.children {
            let _ = c.kill();
            let _ = c.wait();
        }
    }
}

/// How one run's processes are started.
struct Spawner<'a> {
    run: &'a RunArgs,
    lp: &'a LoopArgs,
    run_id: &'a str,
    root: &'a std::path::Path,
    speed: f64,
    /// Checkpoints and supervision (faults or restarts requested).
    supervised: bool,
}

impl Spawner<'_> {
    fn spawn(&self, role: Role, resume: bool) -> Result<Child> {
        let exe = std::env::current_exe().context("cannot find the kairos executable")?;
        let clock = if self.lp.clock == ClockMode::Virtual {
            "virtual"
        } else {
            "realtime"
        };
        let safe = if self.lp.safe == SafeMode::Hold { "hold" } else { "zero" };
        let mut cmd = Command::new(&exe);
        cmd.arg(role.name())
            .args(["--run-id", self.run_id])
            .arg("--root")
            .arg(self.root)
            .args(["--clock", clock])
            .args(["--speed", &self.speed.to_string()])
            .args(["--startup-timeout", &self.lp.startup_timeout.to_string()])
            .args(["--peer-timeout", &self.lp.peer_timeout.to_string()])
            .args(["--margin-ms", &self.lp.margin_ms.to_string()])
            .args(["--safe", safe])
            .args(self.run.to_argv())
            .stdin(Stdio::null())
            .stdout(Stdio::piped())
            .stderr(Stdio::piped());
        if self.supervised {
            cmd.args(["--checkpoint", "--supervised"]);
        }
        if resume {
            cmd.arg("--resume");
        }
        if self.lp.prewake {
            cmd.arg("--prewake");
        }
        if self.lp.pin {
            cmd.arg("--pin");
        }
        cmd.spawn().with_context(|| format!("cannot start the {}", role.name()))
    }

    fn spawn_loop(&self) -> Result<Loop> {
        let mut l = Loop { children: Vec::new() };
        // The actuator (the plant) first, the sensor last: start-up order does not matter for
        // correctness (each waits for its peers) but this one connects fastest.
        for role in [Role::Actuator, Role::Controller, Role::Sensor] {
            let child = self.spawn(role, false)?;
            l.children.push((role, child));
        }
        Ok(l)
    }
}

/// An injected fault: SIGKILL a role at plant time `at_s`.
#[derive(Debug, Clone, Copy)]
pub struct Fault {
    /// Which process.
    pub role: Role,
    /// Plant time, s.
    pub at_s: f64,
}

impl std::str::FromStr for Fault {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, String> {
        let (what, at) = s
            .split_once('@')
            .ok_or_else(|| format!("'{s}' must look like kill-controller@T (T in plant seconds)"))?;
        let role = match what {
            "kill-sensor" => Role::Sensor,
            "kill-controller" => Role::Controller,
            "kill-actuator" => Role::Actuator,
            o => {
                return Err(format!(
                    "unknown fault '{o}' (kill-sensor, kill-controller, kill-actuator)"
                ))
            }
        };
        let at_s: f64 = at.parse().map_err(|_| format!("'{at}' is not a time in seconds"))?;
        if !(at_s.is_finite() && at_s > 0.0) {
            return Err(format!("time must be > 0, got {at}"));
        }
        Ok(Fault { role, at_s })
    }
}

/// Restart policy of the demo's supervisor.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum Restart {
    /// A dead process stays dead; the others keep the plant safe.
    Never,
    /// Restart a process that died (up to three times each); it resumes from its checkpoint.
    OnFailure,
}

/// What happened to one injected fault.
#[derive(Debug, Clone)]
struct FaultRecord {
    role: Role,
    at_s: Option<f64>,
    supervisor_detected_at_s: Option<f64>,
    restarted_at_s: Option<f64>,
    stale_nodes_removed: usize,
}

/// Reports of the three roles, keyed by role name.
struct LoopResult {
    reports: serde_json::Map<String, Value>,
    errors: Vec<String>,
    wall_s: f64,
    faults: Vec<FaultRecord>,
    restarts: u64,
}

/// The plant time now (realtime), from the epoch the actuator checkpointed.
fn plant_now_s(scope: &RunScope, epoch: &mut Option<u64>, speed: f64) -> Option<f64> {
    if epoch.is_none() {
        let v: Option<Value> = scope.read_checkpoint("actuator");
        *epoch = v.and_then(|v| v["epoch_ns"].as_u64()).filter(|&e| e != 0);
    }
    epoch.map(|e| kairos_link::clock::now_ns().saturating_sub(e) as f64 * 1e-9 * speed)
}

/// Wait for the run's processes; inject the faults; restart the dead (policy permitting);
/// kill everything after `timeout`. Collects each role's report (of its last incarnation,
/// whose counters carry over the earlier ones' through the checkpoints).
fn supervise(
    mut l: Loop,
    sp: &Spawner,
    scope: &RunScope,
    faults: &[Fault],
    restart: Restart,
    timeout: Duration,
) -> Result<LoopResult> {
    let t0 = Instant::now();
    let mut done = vec![false; l.children.len()];
    let mut failed = vec![false; l.children.len()];
    let mut errors = Vec::new();
    let mut records: Vec<FaultRecord> = faults
        .iter()
        .map(|f| FaultRecord {
            role: f.role,
            at_s: None,
            supervisor_detected_at_s: None,
            restarted_at_s: None,
            stale_nodes_removed: 0,
        })
        .collect();
    let mut restarts_of = [0u32; 3];
    let mut restarts = 0u64;
    let mut epoch = None;
    // Faults are timed on the plant clock (the actuator's epoch, read from its checkpoint) and
    // a death is restarted within a poll: then poll every 2 ms. Otherwise the supervisor only
    // waits, and must not wake every 2 ms beside a loop measured at µs on two cores.
    let poll = if faults.is_empty() && restart != Restart::OnFailure {
        Duration::from_millis(50)
    } else {
        Duration::from_millis(2)
    };
    while done.iter().any(|d| !d) {
        let now_s = if faults.is_empty() {
            None
        } else {
            plant_now_s(scope, &mut epoch, sp.speed)
        };
        for (f, r) in faults.iter().zip(records.iter_mut()) {
            if r.at_s.is_none() && now_s.is_some_and(|t| t >= f.at_s) {
                if let Some(i) = l.children.iter().position(|(role, _)| *role == f.role) {
                    if !done[i] {
                        let _ = l.children[i].1.kill();
                        r.at_s = now_s;
                    }
                }
            }
        }
        for (i, (role, c)) in l.children.iter_mut().enumerate() {
            if done[i] {
                continue;
            }
            let Some(status) = c.try_wait()? else { continue };
            // (A record exists only for an injected fault: only then is the plant clock read.)
            let mut record = records
                .iter_mut()
                .find(|r| r.role == *role && r.at_s.is_some() && r.supervisor_detected_at_s.is_none());
            if let Some(r) = record.as_mut() {
                r.supervisor_detected_at_s = plant_now_s(scope, &mut epoch, sp.speed);
            }
            let ri = match role {
                Role::Sensor => 0,
                Role::Controller => 1,
                Role::Actuator => 2,
            };
            if !status.success() && restart == Restart::OnFailure && restarts_of[ri] < 3 {
                // Dead-node detection: clean what the dead process left, then restart it; it
                // resumes from its checkpoint.
                let cleaned = scope.remove_dead_nodes();
                match sp.spawn(*role, true) {
                    Ok(child) => {
                        *c = child;
                        restarts_of[ri] += 1;
                        restarts += 1;
                        if let Some(r) = record.as_mut() {
                            r.restarted_at_s = plant_now_s(scope, &mut epoch, sp.speed);
                            r.stale_nodes_removed = cleaned;
                        }
                        continue;
                    }
                    Err(e) => errors.push(format!("restart of the {} failed: {e}", role.name())),
                }
            }
            done[i] = true;
            // A process killed by an injected fault is expected to be dead.
            if !status.success() && record.is_none() {
                failed[i] = true;
                errors.push(format!("{} exited with {status}", role.name()));
            }
        }
        if t0.elapsed() > timeout {
            errors.push(format!(
                "timed out after {:.0} s; killed the loop",
                timeout.as_secs_f64()
            ));
            for (i, (_, c)) in l.children.iter_mut().enumerate() {
                if !done[i] {
                    failed[i] = true;
                    let _ = c.kill();
                    let _ = c.wait();
                }
            }
            break;
        }
        std::thread::sleep(poll);
    }
    let wall_s = t0.elapsed().as_secs_f64();
    let mut reports = serde_json::Map::new();
    for (i, (role, c)) in l.children.iter_mut().enumerate() {
        let mut out = String::new();
        if let Some(mut s) = c.stdout.take() {
            let _ = s.read_to_string(&mut out);
        }
        let mut err = String::new();
        if let Some(mut s) = c.stderr.take() {
            let _ = s.read_to_string(&mut err);
        }
        // What a failed process said is an error; a healthy one's log lines are not.
        if failed[i] {
            for line in err.lines().filter(|l| !l.trim().is_empty()) {
                errors.push(format!("{}: {line}", role.name()));
            }
        }
        match out
            .lines()
            .rev()
            .find_map(|line| serde_json::from_str::<Value>(line).ok())
        {
            Some(v) => {
                if let Some(e) = v.get("error").and_then(Value::as_str) {
                    errors.push(format!("{}: {e}", role.name()));
                }
                reports.insert(role.name().into(), v);
            }
            None if failed[i] => errors.push(format!("{} printed no report", role.name())),
            None => {}
        }
    }
    errors.dedup();
    Ok(LoopResult {
        reports,
        errors,
        wall_s,
        faults: records,
        restarts,
    })
}

fn get(v: &Value, role: &str, key: &str) -> Value {
    v.get(role).and_then(|r| r.get(key)).cloned().unwrap_or(Value::Null)
}

fn counter(v: &Value, role: &str, key: &str) -> u64 {
    get(v, role, key).as_u64().unwrap_or(0)
}

/// One run of the loop (one trigger): its report object (SPEC section 4 keys).
/// Plant times in `v[role][key]` (a list) from `after` on.
/// The earliest of `times` at or after `after`.
fn earliest_from(times: impl Iterator<Item = f64>, after: f64) -> Option<f64> {
    times.filter(|&t| t >= after).reduce(f64::min)
}

/// The earliest entry of the role report's list `key` at or after `after`.
fn first_after(v: &Value, role: &str, key: &str, after: f64) -> Option<f64> {
    earliest_from(
        v.get(role)?.get(key)?.as_array()?.iter().filter_map(Value::as_f64),
        after,
    )
}

/// The `faults` objects of SPEC section 4: when each kill was detected by the loop itself
/// (a peer's deadline), when the plant input went safe, when the process was restarted.
fn fault_json(v: &Value, records: &[FaultRecord]) -> Value {
    // The first safe-state entry of the actuator for `why` at or after `after`.
    let safe_after = |after: f64, why: &str| -> Option<f64> {
        let events = v.get("actuator")?.get("safe_events")?.as_array()?;
        earliest_from(
            events
                .iter()
                .filter(|e| e["why"] == why)
                .filter_map(|e| e["at_s"].as_f64()),
            after,
        )
    };
    let list: Vec<Value> = records
        .iter()
        .map(|r| {
            let at = r.at_s.unwrap_or(f64::NAN);
            let (detected, safe) = match r.role {
                Role::Controller => {
                    let safe = safe_after(at, "deadline");
                    let d = [safe, first_after(v, "sensor", "controller_silent_at_s", at)];
                    (d.into_iter().flatten().reduce(f64::min), safe)
                }
                Role::Sensor => {
                    let safe = safe_after(at, "deadline");
                    let d = [safe, first_after(v, "controller", "sensor_silent_at_s", at)];
                    (d.into_iter().flatten().reduce(f64::min), safe)
                }
                // Without its actuator the plant gets no input from the kill on; the sensor
                // notices the plant state going stale.
                Role::Actuator => (first_after(v, "sensor", "actuator_silent_at_s", at), r.at_s),
            };
            // Detected: by the loop itself (a missed deadline) or by the supervisor (the
            // process is gone), whichever came first.
            let detected = [detected, r.supervisor_detected_at_s]
                .into_iter()
                .flatten()
                .reduce(f64::min);
            json!({
                "what": format!("kill-{}", r.role.name()),
                "at_s": r.at_s,
                "detected_at_s": detected,
                "safe_state_at_s": safe,
                "supervisor_detected_at_s": r.supervisor_detected_at_s,
                "restarted_at_s": r.restarted_at_s,
                "stale_nodes_removed": r.stale_nodes_removed,
            })
        })
        .collect();
    Value::Array(list)
}

fn run_once(
    run: &RunArgs,
    lp: &LoopArgs,
    run_id: &str,
    speed: f64,
    faults: &[Fault],
    restart: Restart,
) -> Result<Value> {
    let setup = Setup::build(&run.to_config()).map_err(crate::user)?;
    let root = lp.root.clone().unwrap_or_else(default_root);
    let scope = RunScope::new(run_id, &root).map_err(link_err)?;
    let plant_s = setup.sim.t_end_s;
    let expected = match lp.clock {
        ClockMode::Realtime => plant_s / speed,
        ClockMode::Virtual => 0.0,
    };
    let timeout = Duration::from_secs_f64(expected + 2.0 * lp.startup_timeout + lp.peer_timeout + 30.0);
    let sp = Spawner {
        run,
        lp,
        run_id,
        root: &root,
        speed,
        supervised: !faults.is_empty() || restart == Restart::OnFailure,
    };
    let res = sp
        .spawn_loop()
        .and_then(|l| supervise(l, &sp, &scope, faults, restart, timeout));
    // A process that died and was not restarted printed no report: its checkpoint has its
    // counters up to its death.
    let mut res = res;
    if let Ok(r) = res.as_mut() {
        for role in ["sensor", "controller", "actuator"] {
            if !r.reports.contains_key(role) {
                if let Some(mut c) = scope.read_checkpoint::<Value>(role) {
                    c["role"] = json!(role);
                    c["died"] = json!(true);
                    if let Some(log) = c.get("log").cloned() {
                        c["samples"] = log["samples"].clone();
                    }
                    c["wakeups"] = c.get("wakeups").cloned().unwrap_or(Value::Null);
                    r.reports.insert(role.into(), c);
                }
            }
        }
    }
    let removed = scope.cleanup();
    let res = res?;
    let v = Value::Object(res.reports);
    let faults_v = fault_json(&v, &res.faults);
    let lost = |a: u64, b: u64| a != b;
    let messages = json!({
        "sample": {"sent": counter(&v, "sensor", "sample_sent"), "received": counter(&v, "controller", "sample_received")},
        "command": {"sent": counter(&v, "controller", "command_sent"), "received": counter(&v, "actuator", "command_received")},
        "schedule": {"sent": counter(&v, "controller", "schedule_sent"), "received": counter(&v, "sensor", "schedule_received")},
        "plant": {"sent": counter(&v, "actuator", "plant_sent"), "received": counter(&v, "sensor", "plant_received")},
        "tick": {"sent": counter(&v, "sensor", "tick_sent"), "received": counter(&v, "actuator", "tick_received")},
    });
    let any_lost = ["sample", "command", "schedule", "tick"].iter().any(|k| {
        lost(
            messages[k]["sent"].as_u64().unwrap_or(0),
            messages[k]["received"].as_u64().unwrap_or(0),
        )
    });
    let weights: Vec<f64> = serde_json::from_value(get(&v, "controller", "weights")).unwrap_or_default();
    let diverged_at = get(&v, "actuator", "diverged_at_s");
    let refused_at = get(&v, "controller", "refused_at_s");
    let status = if !diverged_at.is_null() || !refused_at.is_null() {
        "diverged"
    } else if !res.errors.is_empty() || v.get("actuator").is_none() {
        "failed"
    } else {
        "ok"
    };
    // The single-process simulator on the same arguments, for comparison.
    let sim = simulate(&mut setup.controller.clone(), setup.sim);
    Ok(json!({
        "plant": setup.plant.name,
        "trigger": setup.trigger.kind.name(),
        "critic": setup.critic.name(),
        "clock": if lp.clock == ClockMode::Virtual { "virtual" } else { "realtime" },
        "speed": if lp.clock == ClockMode::Virtual { Value::Null } else { json!(speed) },
        "run_id": run_id,
        "samples": get(&v, "controller", "samples"),
        "interval_min_s": get(&v, "controller", "interval_min_s"),
        "interval_max_s": get(&v, "controller", "interval_max_s"),
        "settling_time_s": get(&v, "actuator", "settling_time_s"),
        "cost": get(&v, "actuator", "cost"),
        "weights": weights,
        "hjb_residual": report::residual_of(&setup, &weights),
        "final_state": get(&v, "actuator", "final_state"),
        "trajectory_hash": get(&v, "controller", "trajectory_hash"),
        "status": status,
        "diverged_at_s": if diverged_at.is_null() { refused_at } else { diverged_at },
        "messages": messages,
        "lost": any_lost,
        "sensor_wakeups": get(&v, "sensor", "wakeups"),
        "sensor_overruns": get(&v, "sensor", "overruns"),
        "stale_reads": get(&v, "sensor", "stale_reads"),
        "commands_applied": get(&v, "actuator", "applied"),
        "latency_us": get(&v, "actuator", "latency_us"),
        "hop1_us": get(&v, "actuator", "hop1_us"),
        "layout": {"sensor": get(&v, "sensor", "layout"), "controller": get(&v, "controller", "layout"), "actuator": get(&v, "actuator", "layout")},
        "hop2_us": get(&v, "actuator", "hop2_us"),
        "wake_jitter_us": get(&v, "sensor", "wake_jitter_us"),
        "controller_step_us": get(&v, "controller", "step_us"),
        "critic_prepared": get(&v, "controller", "prepared_used"),
        "prewake": {"sensor": get(&v, "sensor", "prewake"), "controller": get(&v, "controller", "prewake"), "actuator": get(&v, "actuator", "prewake")},
        "cpu_s": {"sensor": get(&v, "sensor", "cpu_s"), "controller": get(&v, "controller", "cpu_s"), "actuator": get(&v, "actuator", "cpu_s")},
        "duration_s": res.wall_s,
        "sim": {"samples": sim.samples, "trajectory_hash": sim.trajectory_hash, "cost": sim.cost},
        "matches_sim": sim.trajectory_hash == get(&v, "controller", "trajectory_hash").as_str().unwrap_or(""),
        "shm_files_removed": removed,
        "errors": res.errors,
        "faults": faults_v,
        "restarts": res.restarts,
        "safe_events": get(&v, "actuator", "safe_events"),
        "saturated_commands": get(&v, "actuator", "saturated_commands"),
        "latency_buckets": get(&v, "actuator", "latency_buckets"),
    }))
}

/// `kairos demo`: the chosen trigger, then (unless `--no-baseline`) the periodic baseline.
pub fn cmd_demo_with(
    run: &RunArgs,
    lp: &LoopArgs,
    faults: &[Fault],
    restart: Restart,
    json_out: bool,
    out: Option<PathBuf>,
    with_baseline: bool,
) -> Result<ExitCode> {
    // Validate everything before anything is started.
    let setup = Setup::build(&run.to_config()).map_err(crate::user)?;
    let mut base = run.clone();
    base.trigger = Some(TriggerKind::Periodic);
    Setup::build(&base.to_config()).map_err(crate::user)?;
    // Default speed: both runs in about 15 s of wall time.
    let speed_default = (2.0 * setup.sim.t_end_s / 14.0).max(1.0);
    let opts = loop_options(lp, speed_default)?;
    if !faults.is_empty() && opts.clock == ClockMode::Virtual {
        return Err(user_msg(
            "--fault: needs --clock realtime (the virtual clock has no time to miss a deadline in)",
        ));
    }
    if let Some(f) = faults.iter().find(|f| f.at_s >= setup.sim.t_end_s) {
        return Err(user_msg(format!(
            "--fault: kill-{}@{} is not before --t-end {}",
            f.role.name(),
            f.at_s,
            setup.sim.t_end_s
        )));
    }
    let run_id = lp
        .run_id
        .clone()
        .unwrap_or_else(|| format!("demo{}", std::process::id()));
    if run_id.len() + 3 > kairos_link::MAX_RUN_ID {
        return Err(user_msg(format!(
            "--run-id: '{run_id}' must be at most {} characters for a demo",
            kairos_link::MAX_RUN_ID - 3
        )));
    }
    RunScope::new(&format!("{run_id}-st"), &lp.root.clone().unwrap_or_else(default_root)).map_err(link_err)?;
    if !json_out {
        eprintln!(
            "kairos demo: {} with {} then the periodic baseline, {} clock{} …",
            setup.plant.name,
            setup.trigger.kind.name(),
            if opts.clock == ClockMode::Virtual {
                "virtual"
            } else {
                "realtime"
            },
            if opts.clock == ClockMode::Realtime {
                format!(" at {:.2}× speed", opts.speed)
            } else {
                String::new()
            }
        );
    }
    // Faults are injected into the self-triggered run; the baseline is the clean reference.
    let mut main = run_once(run, lp, &format!("{run_id}-st"), opts.speed, faults, restart)?;
    let baseline = if with_baseline {
        run_once(&base, lp, &format!("{run_id}-pe"), opts.speed, &[], restart)?
    } else {
        Value::Null
    };
    if let Some(dir) = &out {
        std::fs::create_dir_all(dir).with_context(|| format!("--out: cannot create {}", dir.display()))?;
        std::fs::write(
            dir.join("demo.json"),
            serde_json::to_string_pretty(&json!({"run": main, "baseline": baseline}))?,
        )?;
        for (tag, v) in [("latency_st", &main), ("latency_pe", &baseline)] {
            let mut s = String::from("latency_ns,count\n");
            for b in v["latency_buckets"].as_array().into_iter().flatten() {
                s.push_str(&format!("{},{}\n", b[0], b[1]));
            }
            std::fs::write(dir.join(format!("{tag}.csv")), s)?;
        }
    }
    let failed = main["status"] == "failed" || baseline["status"] == "failed";
    if let Some(o) = main.as_object_mut() {
        o.remove("latency_buckets");
    }
    let mut baseline = baseline;
    if let Some(o) = baseline.as_object_mut() {
        o.remove("latency_buckets");
    }
    main["baseline"] = baseline;
    if json_out {
        println!("{}", serde_json::to_string(&main)?);
    } else {
        print_table(&main);
    }
    Ok(if failed { ExitCode::from(1) } else { ExitCode::SUCCESS })
}

fn f(v: &Value, prec: usize) -> String {
    match v.as_f64() {
        Some(x) => format!("{x:.prec$}"),
        None => "-".into(),
    }
}

fn print_table(r: &Value) {
    let b = &r["baseline"];
    let row = |name: &str, a: String, c: String| println!("  {name:<28} {a:>18} {c:>18}");
    println!(
        "kairos demo — plant {}, critic {}, {} clock{}",
        r["plant"].as_str().unwrap_or("?"),
        r["critic"].as_str().unwrap_or("?"),
        r["clock"].as_str().unwrap_or("?"),
        r["speed"].as_f64().map_or(String::new(), |s| format!(" at {s:.2}×"))
    );
    row("", r["trigger"].as_str().unwrap_or("").to_string(), "periodic".into());
    row(
        "status",
        r["status"].as_str().unwrap_or("").into(),
        b["status"].as_str().unwrap_or("").into(),
    );
    row("samples", r["samples"].to_string(), b["samples"].to_string());
    for svc in ["sample", "command", "schedule"] {
        let m = |v: &Value| format!("{}/{}", v["messages"][svc]["sent"], v["messages"][svc]["received"]);
        row(&format!("{svc} sent/received"), m(r), m(b));
    }
    row("lost messages", r["lost"].to_string(), b["lost"].to_string());
    row(
        "sensor wake-ups",
        r["sensor_wakeups"].to_string(),
        b["sensor_wakeups"].to_string(),
    );
    let lat = |v: &Value, k: &str| f(&v["latency_us"][k], 1);
    row("latency p50 / µs", lat(r, "p50"), lat(b, "p50"));
    row("latency p99 / µs", lat(r, "p99"), lat(b, "p99"));
    row("latency max / µs", lat(r, "max"), lat(b, "max"));
    row(
        "latency count",
        r["latency_us"]["count"].to_string(),
        b["latency_us"]["count"].to_string(),
    );
    let jit = |v: &Value, k: &str| f(&v["wake_jitter_us"][k], 1);
    row("wake jitter p50 / µs", jit(r, "p50"), jit(b, "p50"));
    row("wake jitter p99 / µs", jit(r, "p99"), jit(b, "p99"));
    for p in ["sensor", "controller", "actuator"] {
        row(
            &format!("CPU {p} / ms"),
            f(&json!(r["cpu_s"][p].as_f64().map(|x| x * 1e3)), 1),
            f(&json!(b["cpu_s"][p].as_f64().map(|x| x * 1e3)), 1),
        );
    }
    row("cost", f(&r["cost"], 4), f(&b["cost"], 4));
    row(
        "settling time / s",
        f(&r["settling_time_s"], 3),
        f(&b["settling_time_s"], 3),
    );
    row("wall time / s", f(&r["duration_s"], 2), f(&b["duration_s"], 2));
    // Only the virtual clock is bit-identical to the simulator; realtime feels the latency.
    if r["clock"] == "virtual" {
        row(
            "matches kairos sim",
            r["matches_sim"].to_string(),
            b["matches_sim"].to_string(),
        );
    }
    for fault in r["faults"].as_array().into_iter().flatten() {
        println!(
            "  fault {} at {} s: detected {} s, input safe {} s, restarted {} s",
            fault["what"].as_str().unwrap_or("?"),
            f(&fault["at_s"], 3),
            f(&fault["detected_at_s"], 3),
            f(&fault["safe_state_at_s"], 3),
            f(&fault["restarted_at_s"], 3)
        );
    }
    for e in r["safe_events"].as_array().into_iter().flatten() {
        println!(
            "  safe state ({}) from {} s to {} s",
            e["why"].as_str().unwrap_or("?"),
            f(&e["at_s"], 3),
            f(&e["until_s"], 3)
        );
    }
    if r["lost"] == true || b["lost"] == true {
        println!("  ! messages were lost: sent ≠ received above");
    }
    for e in r["errors"]
        .as_array()
        .into_iter()
        .flatten()
        .chain(b["errors"].as_array().into_iter().flatten())
    {
        println!("  ! {}", e.as_str().unwrap_or(""));
    }
}
