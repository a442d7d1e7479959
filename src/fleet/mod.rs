//! `kairos fleet`: N independent loops on one machine — each plant with its own sensor and
//! actuator process — served by K controller processes, then the periodic fleet of the same
//! N; or (`--find-max`) the largest N each holds without a deadline miss (docs/fleet.md).
//!
//! - [`run`]: one fleet's processes, supervised to their end, and its files removed;
//! - [`report`]: the typed report of a fleet and its text form;
//! - [`find_max`]: the search for the largest fleet.

pub mod find_max;
pub mod report;
pub mod run;

use std::path::PathBuf;
use std::process::ExitCode;

use anyhow::Result;
use clap::Args;
use kairos_core::rng::SplitMix64;
use kairos_core::{RunConfig, Setup};
use kairos_link::{ClockMode, LoopOptions};

use crate::args::{LoopArgs, RunArgs};
use crate::error::{user, user_msg};
use crate::options::{default_root, link_err, loop_options};

/// The longest fleet: a loop's run id is the fleet's plus `-s<i>` (or `-p<i>`), within the
/// 24 characters of a run id.
pub const MAX_LOOPS: usize = 9999;

/// Flags of `kairos fleet` beside the run and loop flags.
#[derive(Debug, Clone, Args)]
pub struct FleetArgs {
    /// Independent loops (plants), each with its own sensor and actuator process.
    #[arg(long)]
    pub loops: Option<usize>,
    /// Controller processes the loops are shared out to (loop i to controller i mod K).
    #[arg(long, default_value_t = 1)]
    pub controllers: usize,
    /// Every loop starts at the plant's x0 (they fire in lockstep); default: initial states
    /// drawn uniformly from the plant's box from --seed.
    #[arg(long)]
    pub sync: bool,
    /// Find the largest fleet with no deadline miss and pooled p99 ≤ --max-p99-ms, for the
    /// trigger and for periodic (JSON `max_loops`).
    #[arg(long)]
    pub find_max: bool,
    /// The search's ceiling (default: what this system allows, see the message of --loops).
    #[arg(long)]
    pub max_loops: Option<usize>,
    /// The latency bound of --find-max, wall ms.
    #[arg(long, allow_negative_numbers = true, default_value_t = 2.0)]
    pub max_p99_ms: f64,
    /// --find-max's latency bound relative to the machine: the pooled p99 at most K × the p99
    /// of one loop alone, measured first (the search's one-loop probe) in the same run for each
    /// trigger; replaces --max-p99-ms (K in [1, 1000]).
    #[arg(long, value_name = "K", allow_negative_numbers = true, requires = "find_max")]
    pub max_p99_over_alone: Option<f64>,
}

/// A fleet checked before anything starts.
#[derive(Debug, Clone)]
pub struct Plan {
    /// The trigger's configuration (x0 per loop aside).
    pub cfg: RunConfig,
    /// Its setup.
    pub setup: Setup,
    /// The periodic fleet's.
    pub base_cfg: RunConfig,
    /// Its setup.
    pub base_setup: Setup,
    /// Each loop's initial state.
    pub x0s: Vec<Vec<f64>>,
    /// Controller processes.
    pub controllers: usize,
    /// The loop options of every role.
    pub opts: LoopOptions,
    /// The fleet's id (each loop's run is `<id>-s<i>` / `<id>-p<i>`).
    pub id: String,
    /// The root of every loop's run.
    pub root: PathBuf,
}

/// Flags of `demo` that a fleet does not take (it has no faults, restarts or pre-wake).
fn refuse_loop_flags(lp: &LoopArgs) -> Result<()> {
    for (set, flag) in [
        (lp.checkpoint, "--checkpoint"),
        (lp.resume, "--resume"),
        (lp.supervised, "--supervised"),
        (lp.prewake, "--prewake"),
        (lp.pin, "--pin"),
        // Not yet: a fleet's many processes at SCHED_FIFO on two cores would starve the
        // supervisor and each other (docs/tails.md, "Real-time priority").
        (lp.rt.is_some(), "--rt"),
        (lp.run_config.is_some(), "--run-config"),
        (lp.loop_options.is_some(), "--loop-options"),
    ] {
        if set {
            return Err(user_msg(format!("{flag}: not taken by kairos fleet")));
        }
    }
    Ok(())
}

/// A fleet's default root: on tmpfs (`/dev/shm/kairos-<uid>`) when there is one. iceoryx2
/// syncs each port's and node's files to disk as it creates them; hundreds of loops starting
/// at once on a disk root wait seconds on those syncs (128 loops did not start in 10 s with
/// the root on ext4, and did in 3 s on tmpfs — docs/fleet.md).
pub fn fleet_root() -> PathBuf {
    let shm = std::path::Path::new("/dev/shm");
    match shm.is_dir() {
        true => {
            // SAFETY: geteuid has no failure mode.
            let uid = unsafe { libc::geteuid() };
            shm.join(format!("kairos-{uid}"))
        }
        false => default_root(),
    }
}

/// The most loops this system allows: processes (RLIMIT_NPROC), the fleet controller's file
/// descriptors (RLIMIT_NOFILE, hard limit: kairos raises the soft one), and the run ids.
pub fn system_limit(controllers: usize) -> (usize, String) {
    let (nofile, nproc) = (run::raise_nofile(), run::rlimit(libc::RLIMIT_NPROC));
    let by_fd = (nofile.saturating_sub(64) / run::FDS_PER_LOOP) * controllers.max(1);
    // Leave room for what the user already runs: half of the processes they may start.
    let by_proc = (nproc / 2).saturating_sub(controllers) / 2;
    // A role process holds 11–12 MB resident (measured; docs/fleet.md): three quarters of
    // the memory available now, at 12 MB a process.
    let by_mem = run::mem_available_mb() * 3 / 4 / 12 / 2;
    let mut limits = vec![
        (MAX_LOOPS, format!("{MAX_LOOPS} (kairos's run ids)")),
        (
            by_mem,
            format!(
                "{by_mem} (3/4 of the {} MB of memory available, 12 MB a process)",
                run::mem_available_mb()
            ),
        ),
        (
            by_fd,
            format!(
                "{by_fd} ({nofile} file descriptors per controller process, {} per loop)",
                run::FDS_PER_LOOP
            ),
        ),
        (
            by_proc,
            format!("{by_proc} (half of RLIMIT_NPROC {nproc}, two processes per loop)"),
        ),
    ];
    limits.sort_by_key(|l| l.0);
    limits.swap_remove(0)
}

impl Plan {
    /// Validate everything before anything starts.
    pub fn check(run: &RunArgs, lp: &LoopArgs, fa: &FleetArgs, loops: usize) -> Result<Plan> {
        refuse_loop_flags(lp)?;
        if run.x0.is_some() {
            return Err(user_msg(
                "--x0: not taken by kairos fleet (initial states come from --seed, or --sync)",
            ));
        }
        if fa.controllers == 0 {
            return Err(user_msg("--controllers: must be at least 1"));
        }
        if loops == 0 {
            return Err(user_msg("--loops: must be at least 1"));
        }
        let (limit, why) = system_limit(fa.controllers);
        if loops > limit {
            return Err(user_msg(format!(
                "--loops: {loops} is more than this system allows: {why}"
            )));
        }
        if fa.controllers > loops {
            return Err(user_msg(format!(
                "--controllers: {} is more than --loops {loops}",
                fa.controllers
            )));
        }
        let cfg = run.to_config();
        let setup = Setup::build(&cfg).map_err(user)?;
        let base_cfg = cfg.periodic_baseline();
        let base_setup = Setup::build(&base_cfg).map_err(user)?;
        let mut opts = loop_options(lp, setup.sim.t_end_s)?;
        opts.startup_timeout = startup_timeout(opts.startup_timeout, loops);
        // A loop's actuator joins when the controller opens its command sender and then waits
        // for a first command while the other loops are opened: as long as start-up may take.
        opts.peer_timeout = opts.peer_timeout.max(opts.startup_timeout);
        let id = lp.run_id.clone().unwrap_or_else(|| format!("fl{}", std::process::id()));
        kairos_link::check_run_id(&id).map_err(link_err)?;
        let room = 2 + (loops - 1).to_string().len();
        if id.len() + room > kairos_link::MAX_RUN_ID {
            return Err(user_msg(format!(
                "--run-id: '{id}' must be at most {} characters for a fleet of {loops}",
                kairos_link::MAX_RUN_ID - room
            )));
        }
        let root = lp.root.clone().unwrap_or_else(fleet_root);
        if !root.is_absolute() {
            return Err(user_msg(format!(
                "--root: '{}' must be an absolute path",
                root.display()
            )));
        }
        kairos_link::scope::check_socket_room_with(&root, &id, room).map_err(link_err)?;
        kairos_link::root::check_root(&root).map_err(link_err)?;
        let x0s = spread(&setup, loops, run.seed, fa.sync);
        for x0 in &x0s {
            setup
                .world
                .plant
                .check_at(std::slice::from_ref(x0), "at a fleet's initial state")
                .map_err(user)?;
        }
        Ok(Plan {
            cfg,
            setup,
            base_cfg,
            base_setup,
            x0s,
            controllers: fa.controllers,
            opts,
            id,
            root,
        })
    }

    /// The same plan with `loops` loops (the initial states drawn again).
    pub fn with_loops(&self, loops: usize, seed: u64, sync: bool) -> Plan {
        let mut opts = self.opts;
        opts.startup_timeout = startup_timeout(opts.startup_timeout, loops);
        opts.peer_timeout = opts.peer_timeout.max(opts.startup_timeout);
        Plan {
            x0s: spread(&self.setup, loops, seed, sync),
            controllers: self.controllers.min(loops),
            opts,
            ..self.clone()
        }
    }
}

/// Hundreds of processes take a while to start on two cores (each builds the whole setup,
/// pi's training included: 256 loops' 512 processes took more than 23 s): at least 10 s +
/// 150 ms a loop.
fn startup_timeout(given: std::time::Duration, loops: usize) -> std::time::Duration {
    given.max(kairos_link::clock::secs(10.0 + 0.15 * loops as f64))
}

/// The initial states: the plant's x0 for every loop with `sync`, else drawn uniformly from
/// the plant's box (the one its training and constants use) from `seed`; loop 0 always
/// starts at the plant's x0.
pub fn spread(setup: &Setup, loops: usize, seed: u64, sync: bool) -> Vec<Vec<f64>> {
    let x0 = setup.world.plant.x0.clone();
    let mut rng = SplitMix64::new(seed ^ 0x666c_6565_7421);
    (0..loops)
        .map(|i| match sync || i == 0 {
            true => x0.clone(),
            false => setup.region.iter().map(|&h| rng.uniform(-h, h)).collect(),
        })
        .collect()
}

/// `kairos fleet`.
pub fn cmd_fleet(
    run: &RunArgs,
    lp: &LoopArgs,
    fa: &FleetArgs,
    json: bool,
    no_baseline: bool,
    out: Option<PathBuf>,
) -> Result<ExitCode> {
    if fa.find_max {
        if fa.loops.is_some() {
            return Err(user_msg(
                "--loops: not with --find-max (it searches for it; --max-loops caps it)",
            ));
        }
        if no_baseline {
            return Err(user_msg(
                "--no-baseline: not with --find-max (it searches periodic too)",
            ));
        }
        return find_max::cmd(run, lp, fa, json, out);
    }
    if fa.max_loops.is_some() {
        return Err(user_msg("--max-loops: only with --find-max"));
    }
    let loops = fa.loops.ok_or_else(|| user_msg("--loops: required (or --find-max)"))?;
    let plan = Plan::check(run, lp, fa, loops)?;
    let _claim = kairos_link::membership::claim_run_id(&plan.root, &plan.id).map_err(link_err)?;
    let out = out.map(|d| crate::cmd::sim::OutDir::prepare("--out", &d)).transpose()?;
    crate::demo::supervisor::catch_signals();
    if !json {
        eprintln!(
            "kairos fleet: {} loops of {} with {} on {} controller process{}, {} clock{} …",
            loops,
            plan.setup.plant.name,
            plan.setup.trigger.kind.name(),
            plan.controllers,
            if plan.controllers == 1 { "" } else { "es" },
            plan.opts.clock.name(),
            match plan.opts.clock {
                ClockMode::Realtime => format!(" at {:.2}× speed", plan.opts.speed),
                ClockMode::Virtual => String::new(),
            }
        );
    }
    let mut main = run::run_fleet(&plan, false)?;
    if !no_baseline && crate::demo::supervisor::interrupted().is_none() {
        main.baseline = Some(Box::new(run::run_fleet(&plan, true)?));
    }
    if let Some(dir) = &out {
        std::fs::write(dir.path().join("fleet.json"), serde_json::to_string_pretty(&main)?)?;
    }
    if json {
        println!(
            "{}",
            serde_json::to_string(&crate::runfile::with_config(serde_json::to_value(&main)?))?
        );
    } else {
        report::print_table(&main);
    }
    Ok(exit_code(&main))
}

/// 128 + signal when interrupted, 1 when a fleet failed, 3 when a loop of the self-triggered
/// fleet diverged, else 0.
fn exit_code(main: &report::FleetReport) -> ExitCode {
    let any = |s: &str| main.status == s || main.baseline.as_ref().is_some_and(|b| b.status == s);
    if let Some(sig) = crate::demo::supervisor::interrupted() {
        ExitCode::from((128 + sig) as u8)
    } else if any("failed") {
        ExitCode::from(1)
    } else if kairos_core::outcome::failed_control(&main.status) {
        ExitCode::from(3)
    } else {
        ExitCode::SUCCESS
    }
}
