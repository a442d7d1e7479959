//! `kairos demo`: the three processes, the chosen trigger and then the periodic baseline,
//! side by side, under a supervisor that owns the run id, forwards signals and reports every
//! fault.
//!
//! - [`spawn`]: starting the roles with the serialized run configuration;
//! - [`supervisor`]: faults, restarts, crashes, stalls, signals, the roles' reports;
//! - [`report`]: the typed report of a run; [`table`]: its text form;
//! - [`faults`]: `--fault` and `--restart`, and the fault records; [`died`]: reports of dead
//!   roles from their checkpoints.
//! - [`hosts`]: `--hosts 2`, the loop across two hosts ([`netns`]: the two namespaces).

pub mod bench_hosts;
pub mod died;
pub mod faults;
pub mod hosts;
pub mod netns;
pub mod report;
pub mod spawn;
pub mod supervisor;
pub mod table;
pub mod traces;

use std::path::{Path, PathBuf};
use std::process::ExitCode;
use std::time::Duration;

use anyhow::Result;
use kairos_core::trigger::TriggerKind;
use kairos_core::{RunConfig, Setup};
use kairos_link::{ClockMode, LoopOptions, RunScope};

use crate::options::{default_root, link_err, loop_options};
pub use faults::{Fault, Restart};
use report::RunReport;

use crate::args::{LoopArgs, RunArgs};
use crate::cmd::sim::OutDir;
use crate::error::{user, user_msg};

/// How a demo runs (besides the run's and the loop's flags).
pub struct How<'a> {
    /// `--fault`.
    pub faults: &'a [Fault],
    /// `--restart`.
    pub restart: Restart,
    /// `--json`.
    pub json: bool,
    /// Not `--no-baseline`.
    pub with_baseline: bool,
    /// `--hosts`: 1, or 2 (src/demo/hosts.rs).
    pub hosts: u32,
    /// `--world-cmd`: the external world process's command line.
    pub world_cmd: Option<&'a str>,
}

/// A demo checked before anything starts.
pub struct Plan {
    cfg: RunConfig,
    base_cfg: RunConfig,
    base_setup: Setup,
    setup: Setup,
    opts: LoopOptions,
    run_id: String,
    root: PathBuf,
    pin: bool,
    world_cmd: Option<String>,
}

fn check_faults(faults: &[Fault], setup: &Setup, opts: &LoopOptions, hosts: u32) -> Result<()> {
    if let Some(f) = faults
        .iter()
        .find(|f| f.role == crate::cmd::role::Role::World && !setup.world.external)
    {
        return Err(user_msg(format!(
            "--fault: {} needs --world-cmd (there is no world process to kill)",
            f.spec()
        )));
    }
    if !faults.is_empty() && opts.clock == ClockMode::Virtual {
        return Err(user_msg(
            "--fault: needs --clock realtime (the virtual clock has no time to miss a deadline in)",
        ));
    }
    if let Some(f) = faults.iter().find(|f| f.net.is_some() && hosts < 2) {
        return Err(user_msg(format!(
            "--fault: {} needs --hosts 2 (there is no network on one host)",
            f.spec()
        )));
    }
    if let Some(f) = faults.iter().find(|f| f.at_s >= setup.sim.t_end_s) {
        return Err(user_msg(format!(
            "--fault: {} is not before --t-end {}",
            f.spec(),
            setup.sim.t_end_s
        )));
    }
    for (i, f) in faults.iter().enumerate() {
        if faults[..i].contains(f) {
            return Err(user_msg(format!("--fault: {} is given twice", f.spec())));
        }
    }
    Ok(())
}

/// `--world-cmd` (which implies `--world external`) and `--world external` (which a demo
/// cannot serve without it: its two runs need a world each), before anything starts.
fn check_world_cmd(cfg: &mut RunConfig, how: &How) -> Result<()> {
    let Some(line) = how.world_cmd else {
        if cfg.world_is_external() {
            return Err(user_msg(
                "--world external: kairos demo starts the world itself, give it --world-cmd \"CMD\" (a world started by hand serves roles started by hand: kairos actuator --world external)",
            ));
        }
        return Ok(());
    };
    match cfg.world.as_deref() {
        None => cfg.world = Some(kairos_core::config::WORLD_EXTERNAL.into()),
        Some(w) if w == kairos_core::config::WORLD_EXTERNAL => {}
        Some(w) => {
            return Err(user_msg(format!(
                "--world-cmd: the world is the process's, not '{w}' (--world external or no --world)"
            )))
        }
    }
    let Some(first) = line.split_whitespace().next() else {
        return Err(user_msg(
            "--world-cmd: empty (a command line, e.g. \"python3 world.py\")",
        ));
    };
    if how.hosts > 1 {
        return Err(user_msg(
            "--world-cmd: not with --hosts 2 (the world runs beside the actuator, on one host)",
        ));
    }
    // The program must be there (a path, or a name on PATH); a shell's quoting is left to it.
    let found = |p: &Path| {
        use std::os::unix::fs::PermissionsExt;
        std::fs::metadata(p).is_ok_and(|m| m.is_file() && m.permissions().mode() & 0o111 != 0)
    };
    let exists = match first.starts_with(['"', '\'']) || first.contains('=') {
        true => true,
        false if first.contains('/') => found(Path::new(first)),
        false => {
            std::env::var_os("PATH").is_some_and(|path| std::env::split_paths(&path).any(|d| found(&d.join(first))))
        }
    };
    if !exists {
        return Err(user_msg(format!(
            "--world-cmd: '{first}' is not an executable file, nor a program on PATH"
        )));
    }
    Ok(())
}

/// `--hosts 2`'s own refusals, before anything starts.
fn check_hosts(hosts: u32, opts: &LoopOptions, restart: Restart) -> Result<()> {
    if hosts < 2 {
        return Ok(());
    }
    crate::net::require("--hosts 2")?;
    if opts.prewake {
        return Err(user_msg(
            "--prewake: not with --hosts 2 (a spin for a message that crosses a network only burns the core)",
        ));
    }
    if restart == Restart::OnFailure {
        return Err(user_msg(
            "--restart: not with --hosts 2 (a restarted role would resume on one host's checkpoint only)",
        ));
    }
    netns::check_rights()
}

/// The wall time a lockstep run may take per plant second before the supervisor calls it hung
/// (on top of its start-ups, a peer timeout and 30 s): a 500 s event-triggered virtual run (half
/// a million lockstep ticks) took 55–63 s here, near the fixed 60 s the timeout was; 0.5 s is
/// four times that pace. A stalled role is caught sooner by its peers' timeout.
pub const VIRTUAL_WALL_PER_PLANT_S: f64 = 0.5;

impl Plan {
    /// How long the supervisor lets one run of `setup` take before it kills it: the run's wall
    /// time, two start-ups, a peer timeout and 30 s.
    fn run_timeout(&self, setup: &Setup) -> Duration {
        let o = &self.opts;
        let expected = match o.clock {
            ClockMode::Realtime => setup.sim.t_end_s / o.speed,
            ClockMode::Virtual => setup.sim.t_end_s * VIRTUAL_WALL_PER_PLANT_S,
        };
        let slack = 2.0 * o.startup_timeout.as_secs_f64() + o.peer_timeout.as_secs_f64() + 30.0;
        kairos_link::clock::secs(expected + slack)
    }

    /// Validate everything before anything is started.
    fn check(run: &RunArgs, lp: &LoopArgs, how: &How) -> Result<Plan> {
        let (faults, restart) = (how.faults, how.restart);
        let mut cfg = run.to_config();
        check_world_cmd(&mut cfg, how)?;
        let setup = Setup::build(&cfg).map_err(user)?;
        let base_cfg = cfg.periodic_baseline();
        let base_setup = Setup::build(&base_cfg).map_err(user)?;
        let mut opts = loop_options(lp, setup.sim.t_end_s)?;
        check_faults(faults, &setup, &opts, how.hosts)?;
        check_hosts(how.hosts, &opts, restart)?;
        // Checkpoints and supervision when processes may die and come back.
        let supervised = !faults.is_empty() || restart == Restart::OnFailure;
        opts.checkpoint |= supervised;
        opts.supervised |= supervised;
        opts.restarts = restart == Restart::OnFailure;
        let run_id = lp
            .run_id
            .clone()
            .unwrap_or_else(|| format!("demo{}", std::process::id()));
        kairos_link::check_run_id(&run_id).map_err(link_err)?;
        if run_id.len() + 3 > kairos_link::MAX_RUN_ID {
            return Err(user_msg(format!(
                "--run-id: '{run_id}' must be at most {} characters for a demo",
                kairos_link::MAX_RUN_ID - 3
            )));
        }
        let root = lp.root.clone().unwrap_or_else(default_root);
        // The root is checked before anything starts (the run directories are made by the
        // runs, once the run id is held: a demo refused on a live id must not touch its files).
        if !root.is_absolute() {
            return Err(user_msg(format!(
                "--root: '{}' must be an absolute path",
                root.display()
            )));
        }
        // The runs are <id>-st and <id>-pe; the message names the id as given.
        kairos_link::scope::check_socket_room_with(&root, &run_id, 3).map_err(link_err)?;
        kairos_link::root::check_root(&root).map_err(link_err)?;
        Ok(Plan {
            cfg,
            base_cfg,
            base_setup,
            setup,
            opts,
            run_id,
            root,
            pin: lp.pin,
            world_cmd: how.world_cmd.map(str::to_string),
        })
    }
}

/// `kairos demo`: the chosen trigger, then (unless `--no-baseline`) the periodic baseline.
pub fn cmd_demo_with(run: &RunArgs, lp: &LoopArgs, how: &How, out: Option<PathBuf>) -> Result<ExitCode> {
    let (faults, restart, json_out) = (how.faults, how.restart, how.json);
    // First of all: a SIGTERM while the plan is checked (policy iteration can take seconds)
    // ends the demo with its report (interrupted), not with the default death and none.
    supervisor::catch_signals();
    let mut plan = Plan::check(run, lp, how)?;
    // The run id first: a demo refused on a live id creates nothing, not even its --out.
    let _claim = kairos_link::membership::claim_run_id(&plan.root, &plan.run_id).map_err(link_err)?;
    // Then its runs' roles: refused before anything starts while a role started by hand holds one.
    kairos_link::membership::check_demo_runs_free(&plan.root, &plan.run_id).map_err(link_err)?;
    let out = out.map(|d| OutDir::prepare("--out", &d)).transpose()?;
    // With --out the roles record the run's traces for it.
    plan.opts.trace = out.is_some();
    // Made after the run id is held, so dropped (namespaces, mounts) before it is released.
    let two = match how.hosts {
        2 => Some(hosts::Hosts::create(&plan.root, &plan.run_id)?),
        _ => None,
    };
    let two = two.as_ref();
    if !json_out {
        banner(&plan, how);
    }
    // Faults are injected into the self-triggered run; the baseline is the clean reference.
    let (mut main, main_traces) = run_either(&plan, two, (&plan.cfg, &plan.setup), "st", faults, restart)?;
    let baseline = match how.with_baseline && supervisor::interrupted().is_none() {
        true => Some(run_either(
            &plan,
            two,
            (&plan.base_cfg, &plan.base_setup),
            "pe",
            &[],
            restart,
        )?),
        false => None,
    };
    let (baseline, base_traces) = baseline.unzip();
    if let Some(dir) = &out {
        write_out(dir.path(), &main, baseline.as_ref())?;
        traces::write(dir.path(), "", &plan.setup, &main, &main_traces)?;
        // The baseline beside the run as `sim --out` writes it: periodic_* (none when the
        // run itself is periodic).
        if let (Some(b), Some(t)) = (&baseline, &base_traces) {
            if plan.setup.trigger.kind != TriggerKind::Periodic {
                traces::write(dir.path(), "periodic", &plan.base_setup, b, t)?;
            }
        }
    }
    let code = exit_code(&main, baseline.as_ref(), how.with_baseline);
    main.latency_buckets = None;
    main.tail = main.tail.take().map(|t| t.without_buckets());
    main.baseline = baseline.map(|mut b| {
        b.latency_buckets = None;
        b.tail = b.tail.take().map(|t| t.without_buckets());
        Box::new(b)
    });
    if json_out {
        println!(
            "{}",
            serde_json::to_string(&crate::runfile::with_config(serde_json::to_value(&main)?))?
        );
    } else {
        table::print_table(&main);
    }
    Ok(code)
}

fn banner(plan: &Plan, how: &How) {
    eprintln!(
        "kairos demo: {} with {}{}, {} clock{}{} …",
        plan.setup.plant.name,
        plan.setup.trigger.kind.name(),
        match how.with_baseline {
            true => " then the periodic baseline",
            false => "",
        },
        plan.opts.clock.name(),
        match plan.opts.clock {
            ClockMode::Realtime => format!(" at {:.2}× speed", plan.opts.speed),
            ClockMode::Virtual => String::new(),
        },
        match how.hosts {
            2 => ", across two hosts (network namespaces, zenoh)",
            _ => "",
        }
    );
}

/// One run on one host, or across the two.
fn run_either(
    plan: &Plan,
    two: Option<&hosts::Hosts>,
    run: (&RunConfig, &Setup),
    suffix: &str,
    faults: &[Fault],
    restart: Restart,
) -> Result<(RunReport, traces::RunTraces)> {
    match two {
        Some(h) => {
            let port = hosts::PORT + u16::from(suffix == "pe");
            hosts::run_once(plan, run, suffix, faults, restart, h, port)
        }
        None => run_once(plan, run, suffix, faults, restart),
    }
}

/// 128 + signal when interrupted, 1 when a run failed, 3 when the self-triggered run
/// diverged, else 0.
fn exit_code(main: &RunReport, baseline: Option<&RunReport>, wanted_baseline: bool) -> ExitCode {
    let status = |s: &str| main.status == s || baseline.is_some_and(|b| b.status == s);
    // A signal that came after both runs had ended cut nothing short: the report is whole and
    // the exit says how the runs ended (a signal before the baseline started did cut it).
    let cut = status("interrupted") || (wanted_baseline && baseline.is_none());
    if let Some(sig) = supervisor::interrupted().filter(|_| cut) {
        ExitCode::from((128 + sig) as u8)
    } else if status("failed") {
        ExitCode::from(1)
    } else if kairos_core::outcome::failed_control(&main.status) {
        ExitCode::from(3)
    } else {
        ExitCode::SUCCESS
    }
}

/// `--out`: demo.json (both runs, with their latency histograms), one CSV per histogram and
/// the run's latency by kind of cycle (latency_kinds.csv).
fn write_out(dir: &Path, main: &RunReport, baseline: Option<&RunReport>) -> Result<()> {
    let both = serde_json::json!({"run": main, "baseline": baseline});
    std::fs::write(dir.join("demo.json"), serde_json::to_string_pretty(&both)?)?;
    for (tag, r) in [("latency_st", Some(main)), ("latency_pe", baseline)] {
        let mut s = String::from("latency_ns,count\n");
        for (v, k) in r.and_then(|r| r.latency_buckets.as_ref()).into_iter().flatten() {
            s.push_str(&format!("{v},{k}\n"));
        }
        std::fs::write(dir.join(format!("{tag}.csv")), s)?;
    }
    // The run's latency by kind of cycle, a column per kind (`kairos plot` stacks them).
    if let Some(t) = &main.tail {
        let kinds = t.kinds();
        let mut rows: std::collections::BTreeMap<u64, [u64; 4]> = Default::default();
        for (i, (_, k)) in kinds.iter().enumerate() {
            for &(v, n) in &k.buckets {
                rows.entry(v).or_default()[i] += n;
            }
        }
        let names: Vec<&str> = kinds.iter().map(|k| k.0).collect();
        let mut s = format!("latency_ns,{}\n", names.join(","));
        for (v, n) in rows {
            s.push_str(&format!("{v},{},{},{},{}\n", n[0], n[1], n[2], n[3]));
        }
        std::fs::write(dir.join("latency_kinds.csv"), s)?;
    }
    Ok(())
}

/// One run of the loop (one trigger), supervised to its end; its files are removed however
/// it ended, its traces (with `--out`) taken from its directory first.
/// (`run`: the configuration and the setup `Plan::check` built from it, once.)
fn run_once(
    plan: &Plan,
    run: (&RunConfig, &Setup),
    suffix: &str,
    faults: &[Fault],
    restart: Restart,
) -> Result<(RunReport, traces::RunTraces)> {
    let (cfg, setup) = run;
    let run_id = format!("{}-{suffix}", plan.run_id);
    let scope = RunScope::new(&run_id, &plan.root).map_err(link_err)?;
    let mut sp = spawn::Spawner::new(&run_id, plan.root.clone(), cfg, plan.opts, plan.pin)?;
    sp.world_cmd = plan.world_cmd.clone();
    let timeout = plan.run_timeout(setup);
    let steal0 = kairos_link::os::host_steal_s();
    let res = spawn::Loop::start(&sp).and_then(|l| supervisor::supervise(l, &sp, &scope, faults, restart, timeout));
    let steal = kairos_link::os::host_steal_s().zip(steal0).map(|(b, a)| b - a);
    let res = res.map(|mut r| {
        r.roles.fill_from_checkpoints(&scope);
        r
    });
    let traces = traces::collect(&scope);
    let removed = scope.cleanup();
    let res = res?;
    if let Some(line) = &res.refused {
        // The actuator refused the run (its world): the demo's refusal, one line, exit 2.
        return Err(user_msg(
            line.trim_start_matches("kairos actuator: ")
                .trim_start_matches("kairos: "),
        ));
    }
    let mut rep = report::build(setup, &sp, res, removed);
    rep.host_steal_s = steal;
    Ok((rep, traces))
}
