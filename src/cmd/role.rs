//! `kairos sensor|controller|actuator`: one role of the loop, in this process. It claims its
//! role in the run (one per run), runs, and prints its report as one JSON line on stdout.

use std::path::Path;
use std::process::ExitCode;

use anyhow::Result;
use kairos_core::{RunConfig, Setup};
use kairos_link::{LinkError, LoopOptions, RunScope};
use serde::{Deserialize, Serialize};

use crate::args::{LoopArgs, RunArgs};
use crate::error::{user, user_msg};
use crate::options::{default_root, link_err, loop_options};

/// The three roles.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Role {
    /// Wakes at t_k, reads the plant, publishes the sample.
    Sensor,
    /// Runs the controller step, publishes command and schedule.
    Controller,
    /// Holds u, integrates the plant.
    Actuator,
    /// An external world process (`demo --world-cmd`, docs/world.md): not a kairos role, but
    /// started, watched and stopped with them.
    World,
}

impl Role {
    /// All three, in report order.
    pub const ALL: [Role; 3] = [Role::Sensor, Role::Controller, Role::Actuator];

    /// The role's name (its subcommand).
    pub fn name(self) -> &'static str {
        match self {
            Role::Sensor => "sensor",
            Role::Controller => "controller",
            Role::Actuator => "actuator",
            Role::World => "world",
        }
    }
}

/// What a role process prints: its report and where it ran.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct Printed<R> {
    /// The role's own report.
    #[serde(flatten)]
    pub report: R,
    /// The CPU layout granted by `--pin`.
    pub layout: String,
    /// The process's id (what perf and tracefs name it by); 0 when not known (it died).
    #[serde(default)]
    pub pid: u32,
}

/// The configuration the roles of a run must agree on: the run's configuration, the plant's
/// content (a plant file's bytes, not its path) and the clock.
pub fn fingerprint(cfg: &RunConfig, setup: &Setup, opts: &LoopOptions) -> serde_json::Value {
    // The effective configuration, not its spelling: `--trigger paper` given to one role and
    // left at its default (the paper's) in another is one run; the defaults a plant resolves
    // (δ, λ, period, t_end, the critic, the region) are compared as resolved.
    let mut eff = cfg.clone();
    eff.trigger = Some(setup.trigger.kind);
    eff.critic = Some(setup.critic);
    eff.delta = Some(setup.trigger.delta);
    eff.lambda = Some(setup.trigger.lambda);
    eff.period_s = Some(setup.trigger.period_s);
    eff.min_interval_s = Some(setup.trigger.min_interval_s);
    eff.event_check_s = setup.trigger.event_check_s;
    eff.check_period_s = Some(setup.trigger.check_period_s);
    // σ as resolved: `--sigma auto` that chose 0.1 and `--sigma 0.1` are one run.
    eff.sigma = Some(setup.trigger.sigma);
    eff.sigma_auto = false;
    eff.guard_period_s = setup.trigger.guard_period_s;
    eff.t_end_s = Some(setup.sim.t_end_s);
    eff.region = None;
    // The gain by its matrix, not by the path of its --gain file (the same K from the plant
    // file's [gain] or from a file is one run; one path holding two K in two directories is
    // not); --cost-budget only chose σ, which is compared as resolved.
    eff.gain = None;
    eff.cost_budget = None;
    let mut v = serde_json::to_value(&eff).unwrap_or_default();
    let mut h = kairos_core::hash::TrajectoryHash::default();
    // A preset is its name (a file of that name in one role's directory is not read: the
    // preset wins when loading too); a file, its bytes (the same file by two paths is one).
    match std::fs::read(&cfg.plant).ok().filter(|_| !setup.plant.preset) {
        Some(bytes) => bytes.iter().for_each(|b| h.word(u64::from(*b))),
        None => setup.plant.name.bytes().for_each(|b| h.word(u64::from(b))),
    }
    // The world's file too, when it is one (with or without parameter changes).
    let mut w = kairos_core::hash::TrajectoryHash::default();
    if let Some(spec) = cfg.world.as_ref().filter(|_| !setup.world.plant.preset) {
        let split = kairos_core::plant::params::split_spec(spec).ok().flatten();
        let base = split.map_or(spec.as_str(), |(b, _)| b);
        if let Ok(bytes) = std::fs::read(spec).or_else(|_| std::fs::read(base)) {
            bytes.iter().for_each(|b| w.word(u64::from(*b)));
        }
    }
    if let Some(o) = v.as_object_mut() {
        o.insert("region".into(), serde_json::json!(setup.region));
        o.insert("gain_k".into(), serde_json::json!(setup.controller.critic().gain()));
        // The world by its parameter changes; its file is in the digest.
        let world = cfg.world.as_deref().map(|spec| {
            if setup.world.plant.preset {
                // A preset's name in any case (its parameters are lower-case).
                return spec.to_ascii_lowercase();
            }
            kairos_core::plant::params::split_spec(spec)
                .ok()
                .flatten()
                .filter(|_| std::fs::metadata(spec).is_err())
                .map_or(String::new(), |(_, over)| format!("{over:?}"))
        });
        o.insert("world".into(), serde_json::json!(world));
        o.insert("plant".into(), setup.plant.name.clone().into());
        o.insert("plant_digest".into(), h.hex().into());
        o.insert("world_digest".into(), w.hex().into());
        o.insert("clock".into(), opts.clock.name().into());
        o.insert("speed".into(), opts.speed.into());
    }
    v
}

/// The run configuration, its setup and the loop options: as serialized by a supervisor, or
/// from the flags (with the demo's defaults: `--speed` as `kairos demo` sets it).
fn resolve(run: &RunArgs, lp: &LoopArgs) -> Result<(RunConfig, Setup, LoopOptions)> {
    let cfg = match &lp.run_config {
        Some(s) => serde_json::from_str(s).map_err(|e| user_msg(format!("--run-config: {e}")))?,
        None => run.to_config(),
    };
    let setup = Setup::build(&cfg).map_err(user)?;
    let opts: LoopOptions = match &lp.loop_options {
        Some(s) => serde_json::from_str(s).map_err(|e| user_msg(format!("--loop-options: {e}")))?,
        None => loop_options(lp, setup.sim.t_end_s)?,
    };
    opts.validate().map_err(|e| user_msg(format!("--loop-options: {e}")))?;
    Ok((cfg, setup, opts))
}

/// `kairos sensor|controller|actuator`.
pub fn cmd_role(role: Role, run: &RunArgs, lp: &LoopArgs) -> Result<ExitCode> {
    // Install the termination handler now: a SIGTERM before the first wait (the supervisor
    // died during start-up) is then a clean exit, not the default death that leaves files.
    kairos_link::os::handle_termination();
    // A role's report goes to whoever reads its stdout; if that is gone (a killed supervisor),
    // the write fails quietly instead of killing the role before it cleaned up.
    // SAFETY: setting a signal's disposition.
    unsafe { libc::signal(libc::SIGPIPE, libc::SIG_IGN) };
    let (cfg, setup, opts) = resolve(run, lp)?;
    let run_id = lp.run_id.clone().unwrap_or_else(|| "manual".into());
    let root = lp.root.clone().unwrap_or_else(default_root);
    let parent = orphan_guard(opts.supervised);
    // A demo with --out collects the run's trace files: the last role to leave keeps them.
    let leave_run = |scope: &RunScope| leave(scope, opts.supervised, opts.trace, parent);
    let scope = RunScope::new(&run_id, &root).map_err(link_err)?;
    let claim = scope.claim(role.name(), &fingerprint(&cfg, &setup, &opts));
    let claim = match claim.and_then(|c| not_a_demos_run(&run_id, &root).map(|()| c)) {
        Ok(c) => c,
        Err(e) => {
            leave_run(&scope);
            return Err(link_err(e));
        }
    };
    let mut layout = if lp.pin { pin(role) } else { "unpinned".to_string() };
    if let Some(p) = opts.rt {
        match kairos_link::os::enter_realtime(p) {
            Ok(granted) => layout = format!("{layout}, {granted}"),
            Err(e) => {
                drop(claim);
                leave_run(&scope);
                return Err(user_msg(format!("--rt: {e}")));
            }
        }
    }
    let out = match role {
        Role::Sensor => kairos_sensor::run(&scope, &setup, opts).map(|r| line(r.error.clone(), &r, &layout)),
        Role::Controller => kairos_controller::run(&scope, &setup, opts).map(|r| line(r.error.clone(), &r, &layout)),
        Role::Actuator => kairos_actuator::run(&scope, &setup, opts).map(|r| line(r.error.clone(), &r, &layout)),
        Role::World => Err(LinkError::World(
            "kairos has no world role to run (docs/world.md)".into(),
        )),
    };
    // A world of other dimensions is the actuator's refusal alone (the roles agree): no hold.
    let world_refused = matches!(&out, Err(LinkError::Mismatch { peer, .. }) if peer == "world");
    if let (Err(LinkError::Mismatch { .. }), false) = (&out, world_refused) {
        // Hold the claim until every role of the run has seen a mismatch (a role started
        // after this one left would otherwise find nobody and time out saying nothing).
        scope.hold_refused(role.name(), opts.startup_timeout);
    }
    drop(claim);
    // Leave (and clean up if last) before printing: an orphan's stdout may be a pipe nobody
    // reads any more.
    leave_run(&scope);
    let (error, report) = match out {
        Ok(v) => v,
        Err(e) => return Err(link_err(e)),
    };
    {
        use std::io::Write;
        let _ = writeln!(std::io::stdout(), "{report}");
    }
    match error {
        None => Ok(ExitCode::SUCCESS),
        Some(e) => {
            eprintln!("kairos {}: {e}", role.name());
            Ok(ExitCode::from(1))
        }
    }
}

/// A role started by hand on a run of a live demo (`<id>-st` while `kairos demo --run-id <id>`
/// runs) is refused: the demo's own role would be. Checked after the claim, as the demo checks
/// the roles after claiming its id, so of two that start together one sees the other.
fn not_a_demos_run(run_id: &str, root: &Path) -> Result<(), LinkError> {
    let Some(pid) = kairos_link::membership::demo_holding(root, run_id) else {
        return Ok(());
    };
    let mine = std::env::var("KAIROS_SUPERVISOR")
        .ok()
        .and_then(|p| p.parse::<u32>().ok());
    if mine == Some(pid) {
        return Ok(());
    }
    Err(LinkError::Taken {
        what: format!("run '{run_id}' (a run of a live kairos demo)"),
        holder: format!("pid {pid}"),
    })
}

/// The report line, and the run's error if any.
fn line<R: Serialize + Clone>(error: Option<String>, r: &R, layout: &str) -> (Option<String>, String) {
    let p = Printed {
        report: r.clone(),
        layout: layout.to_string(),
        pid: std::process::id(),
    };
    let v = serde_json::to_value(&p)
        .map(crate::runfile::with_config)
        .unwrap_or_default();
    (error, serde_json::to_string(&v).unwrap_or_default())
}

/// A supervised role dies with its supervisor: the kernel sends it SIGTERM when the parent
/// goes (a termination request, which the role answers by leaving at its next wait). Returns
/// the parent's pid, to tell later whether the role was orphaned.
pub(crate) fn orphan_guard(supervised: bool) -> i32 {
    // The supervisor names itself (it may be gone already, and the parent then a reaper).
    let named = std::env::var("KAIROS_SUPERVISOR")
        .ok()
        .and_then(|p| p.parse::<i32>().ok());
    // SAFETY: getppid and prctl(PR_SET_PDEATHSIG) have no memory effects.
    unsafe {
        let parent = named.unwrap_or_else(|| libc::getppid());
        if supervised || named.is_some() {
            libc::prctl(libc::PR_SET_PDEATHSIG, libc::SIGTERM);
            if libc::getppid() != parent {
                libc::raise(libc::SIGTERM); // the parent died before the guard was set
            }
        }
        parent
    }
}

/// Leaving the run: started by hand (no supervisor), or orphaned by one, the last process of
/// the run removes what it left in /dev/shm and its directory (iceoryx2 keeps its global
/// management segment), but its trace files when `traces` (the demo collects them) and its
/// supervisor lives.
pub(crate) fn leave(scope: &RunScope, supervised: bool, traces: bool, parent: i32) {
    // SAFETY: getppid has no failure mode.
    let orphaned = unsafe { libc::getppid() } != parent;
    if !supervised || orphaned {
        scope.leave_last_but(traces && !orphaned);
    }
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
        (_, Role::World) => return "unpinned".to_string(),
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
