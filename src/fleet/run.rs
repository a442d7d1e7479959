//! One fleet's processes: K fleet controllers, then N actuators and N sensors (each loop a run
//! of its own), supervised to their end — a signal to `kairos fleet` ends every process of
//! every loop — and every loop's files removed however it ended. The children write their
//! reports to files (hundreds of pipes would need a reader thread each).

use std::fs::File;
use std::path::{Path, PathBuf};
use std::process::Child;
use std::time::{Duration, Instant};

use anyhow::{Context, Result};
use kairos_link::{ClockMode, RunScope};

use super::report::{self, ControllerSummary, FleetReport, LoopOutput};

/// Each loop's reports, each controller process's figures, and what went wrong.
type Collected = (Vec<LoopOutput>, Vec<ControllerSummary>, Vec<String>);
use super::Plan;
use crate::cmd::fleet_controller;
use crate::cmd::role::Role;
use crate::demo::spawn::{supervised_command, Spawner};
use crate::demo::supervisor::interrupted;
use crate::options::link_err;

/// File descriptors the fleet controller holds per loop (its node and the three services with
/// their event services and ports), measured with `ls /proc/PID/fd` on a fleet of 64 loops
/// (docs/fleet.md), with room to spare.
pub const FDS_PER_LOOP: usize = 16;

/// A resource limit (soft), or a large number when unlimited.
pub fn rlimit(which: libc::__rlimit_resource_t) -> usize {
    let mut r = libc::rlimit {
        rlim_cur: 0,
        rlim_max: 0,
    };
    // SAFETY: getrlimit writes into `r`.
    if unsafe { libc::getrlimit(which, &mut r) } != 0 || r.rlim_cur == libc::RLIM_INFINITY {
        return usize::MAX / 4;
    }
    r.rlim_cur as usize
}

/// MemAvailable of /proc/meminfo, MB (a large number where it cannot be read).
pub fn mem_available_mb() -> usize {
    std::fs::read_to_string("/proc/meminfo")
        .ok()
        .and_then(|m| {
            m.lines()
                .find(|l| l.starts_with("MemAvailable:"))
                .and_then(|l| l.split_whitespace().nth(1)?.parse::<usize>().ok())
        })
        .map_or(usize::MAX / 4, |kb| kb / 1024)
}

/// Raise this process's soft limit of open files to its hard limit (children inherit it);
/// returns the limit now in force.
pub fn raise_nofile() -> usize {
    let mut r = libc::rlimit {
        rlim_cur: 0,
        rlim_max: 0,
    };
    // SAFETY: getrlimit/setrlimit read and write `r`.
    unsafe {
        if libc::getrlimit(libc::RLIMIT_NOFILE, &mut r) == 0 && r.rlim_cur < r.rlim_max {
            let raised = libc::rlimit {
                rlim_cur: r.rlim_max,
                rlim_max: r.rlim_max,
            };
            if libc::setrlimit(libc::RLIMIT_NOFILE, &raised) == 0 {
                r = raised;
            }
        }
    }
    if r.rlim_cur == libc::RLIM_INFINITY {
        usize::MAX / 4
    } else {
        r.rlim_cur as usize
    }
}

/// A child and where its output goes.
struct Proc {
    what: Kind,
    loop_index: usize,
    child: Child,
    out: PathBuf,
    err: PathBuf,
    exit: Option<std::process::ExitStatus>,
}

#[derive(Debug, Clone, Copy, PartialEq)]
enum Kind {
    Role(Role),
    Fleet,
}

/// The fleet's working directory (plans and outputs), removed when dropped.
struct WorkDir(PathBuf);

impl Drop for WorkDir {
    fn drop(&mut self) {
        let _ = std::fs::remove_dir_all(&self.0);
    }
}

/// Every child killed and reaped when dropped (an error or a signal mid-start).
struct Procs(Vec<Proc>);

impl Drop for Procs {
    fn drop(&mut self) {
        for p in self.0.iter_mut().filter(|p| p.exit.is_none()) {
            let _ = p.child.kill();
            let _ = p.child.wait();
        }
    }
}

fn start(cmd: &mut std::process::Command, dir: &Path, name: &str) -> Result<(Child, PathBuf, PathBuf)> {
    let (out, err) = (dir.join(format!("{name}.out")), dir.join(format!("{name}.err")));
    cmd.stdout(File::create(&out)?).stderr(File::create(&err)?);
    let child = cmd.spawn().with_context(|| format!("cannot start {name}"))?;
    Ok((child, out, err))
}

/// Run one fleet (`periodic`: the baseline) to its end and report it.
pub fn run_fleet(plan: &Plan, periodic: bool) -> Result<FleetReport> {
    let (cfg, setup, tag) = match periodic {
        false => (&plan.cfg, &plan.setup, 's'),
        true => (&plan.base_cfg, &plan.base_setup, 'p'),
    };
    let n = plan.x0s.len();
    let run_ids: Vec<String> = (0..n).map(|i| format!("{}-{tag}{i}", plan.id)).collect();
    let scopes = run_ids
        .iter()
        .map(|id| RunScope::new(id, &plan.root).map_err(link_err))
        .collect::<Result<Vec<_>>>()?;
    let work = WorkDir(plan.root.join(format!("kairos_{}-{tag}.fleet", plan.id)));
    std::fs::create_dir_all(&work.0).context("cannot make the fleet's work directory")?;
    // This user's only, as the run directories are: it holds the controllers' plans and the
    // roles' output.
    {
        use std::os::unix::fs::PermissionsExt;
        std::fs::set_permissions(&work.0, std::fs::Permissions::from_mode(0o700))
            .context("cannot make the fleet's work directory private")?;
    }
    let t0 = Instant::now();
    let res = spawn_all(plan, cfg, &run_ids, &work.0).and_then(|procs| supervise(plan, procs, n));
    let wall_s = t0.elapsed().as_secs_f64();
    let removed: usize = scopes.iter().map(|s| s.cleanup()).sum();
    let (loops, controllers, errors) = res?;
    let o = report::Outcome {
        loops,
        controllers,
        errors,
        wall_s,
        removed,
    };
    Ok(report::build(plan, setup, &run_ids, o))
}

/// Start the fleet controllers, then each loop's actuator and sensor.
fn spawn_all(plan: &Plan, cfg: &kairos_core::RunConfig, run_ids: &[String], dir: &Path) -> Result<Procs> {
    let exe = std::env::current_exe().context("cannot find the kairos executable")?;
    let n = run_ids.len();
    let mut procs = Procs(Vec::with_capacity(2 * n + plan.controllers));
    for k in 0..plan.controllers {
        let mine: Vec<usize> = (k..n).step_by(plan.controllers).collect();
        let fp = fleet_controller::Plan {
            root: plan.root.clone(),
            config: cfg.clone(),
            loops: mine
                .iter()
                .map(|&i| (run_ids[i].clone(), plan.x0s[i].clone()))
                .collect(),
            opts: plan.opts,
        };
        let path = dir.join(format!("controller{k}.json"));
        std::fs::write(&path, serde_json::to_string(&fp)?)?;
        let mut cmd = supervised_command(&exe);
        cmd.arg("fleet-controller").arg("--plan").arg(&path);
        let (child, out, err) = start(&mut cmd, dir, &format!("controller{k}"))?;
        procs.0.push(Proc {
            what: Kind::Fleet,
            loop_index: k,
            child,
            out,
            err,
            exit: None,
        });
    }
    for role in [Role::Actuator, Role::Sensor] {
        for (i, id) in run_ids.iter().enumerate() {
            if interrupted().is_some() {
                return Ok(procs);
            }
            let c = kairos_core::RunConfig {
                x0: Some(plan.x0s[i].clone()),
                ..cfg.clone()
            };
            let sp = Spawner::new(id, plan.root.clone(), &c, plan.opts, false)?;
            let mut cmd = sp.command(role, false)?;
            let (child, out, err) = start(&mut cmd, dir, &format!("{}{i}", role.name()))?;
            procs.0.push(Proc {
                what: Kind::Role(role),
                loop_index: i,
                child,
                out,
                err,
                exit: None,
            });
        }
    }
    Ok(procs)
}

/// Wait for every child; on a signal, end them all (SIGTERM, then SIGKILL after 3 s); past the
/// timeout, kill them. Returns what each printed, and the fleet's errors.
fn supervise(plan: &Plan, mut procs: Procs, n: usize) -> Result<Collected> {
    let o = &plan.opts;
    let expected = match o.clock {
        ClockMode::Realtime => plan.setup.sim.t_end_s / o.speed,
        ClockMode::Virtual => plan.setup.sim.t_end_s * crate::demo::VIRTUAL_WALL_PER_PLANT_S * n as f64,
    };
    let timeout = kairos_link::clock::secs(
        expected + 2.0 * o.startup_timeout.as_secs_f64() + o.peer_timeout.as_secs_f64() + 30.0,
    );
    let t0 = Instant::now();
    let mut errors = Vec::new();
    let mut term_sent: Option<Instant> = None;
    loop {
        for p in procs.0.iter_mut().filter(|p| p.exit.is_none()) {
            if let Ok(Some(st)) = p.child.try_wait() {
                p.exit = Some(st);
            }
        }
        if procs.0.iter().all(|p| p.exit.is_some()) {
            break;
        }
        if let Some(sig) = interrupted() {
            match term_sent {
                None => {
                    for p in procs.0.iter().filter(|p| p.exit.is_none()) {
                        // SAFETY: signalling our own child.
                        unsafe { libc::kill(p.child.id() as i32, libc::SIGTERM) };
                    }
                    errors.push(format!("interrupted by signal {sig}"));
                    term_sent = Some(Instant::now());
                }
                Some(t) if t.elapsed() > Duration::from_secs(3) => break, // Procs' drop kills the rest
                Some(_) => {}
            }
        } else if t0.elapsed() > timeout {
            errors.push(format!(
                "timed out after {:.0} s: the remaining processes were killed",
                timeout.as_secs_f64()
            ));
            break;
        }
        std::thread::sleep(Duration::from_millis(20));
    }
    let (loops, controllers) = collect(&mut procs, n, &mut errors);
    Ok((loops, controllers, errors))
}

/// What every child printed, by loop; a child that ended badly is named in `errors`.
fn collect(procs: &mut Procs, n: usize, errors: &mut Vec<String>) -> (Vec<LoopOutput>, Vec<ControllerSummary>) {
    let mut outs: Vec<LoopOutput> = (0..n).map(|_| LoopOutput::default()).collect();
    let mut fleet = Vec::new();
    for p in procs.0.iter_mut() {
        if p.exit.is_none() {
            let _ = p.child.kill();
            p.exit = p.child.wait().ok();
        }
        let out = std::fs::read_to_string(&p.out).unwrap_or_default();
        let err = std::fs::read_to_string(&p.err).unwrap_or_default();
        let ok = p.exit.is_some_and(|s| s.success());
        let name = match p.what {
            Kind::Role(r) => format!("{} of loop {}", r.name(), p.loop_index),
            Kind::Fleet => format!("controller process {}", p.loop_index),
        };
        if !ok {
            let why = err.lines().rev().find(|l| !l.trim().is_empty()).unwrap_or("no message");
            errors.push(format!("{name}: {} ({why})", describe(p.exit)));
        }
        match p.what {
            Kind::Role(r) => outs[p.loop_index].parse(r, &out),
            Kind::Fleet => fleet.push(out),
        }
    }
    let controllers = report::spread_controllers(&mut outs, &fleet, errors);
    (outs, controllers)
}

fn describe(st: Option<std::process::ExitStatus>) -> String {
    use std::os::unix::process::ExitStatusExt;
    match st {
        None => "still running, killed".into(),
        Some(s) => match (s.code(), s.signal()) {
            (Some(c), _) => format!("exit {c}"),
            (_, Some(sig)) => format!("killed by signal {sig}"),
            _ => "ended".into(),
        },
    }
}
