//! `kairos watch RUN_ID`: attach to a running loop as an extra, passive subscriber and show,
//! once a second, what flows (src/cmd/watch/stats.rs) — on a terminal as a live view, off one
//! as a line per second, with `--json` as one JSON object per line (docs/watch.md).
//!
//! Passive means no count the loop reports can change:
//! - watch claims no role (link/src/membership.rs): the roles' one-per-run and same-config
//!   checks read only the roles' claims, and the last role to leave cleans up as before;
//! - it publishes nothing and opens no event service (no notifier, listener or publisher
//!   count moves; it never wakes a role);
//! - it joins a service only when joining cannot change what a role does: the roles see
//!   their peers by counting subscribers, so an early subscriber can end a role's start-up
//!   wait sooner. For `sample`, `command` and `schedule` that changes nothing: nothing is
//!   published on them before the sensor's first sample, and the sensor sends it only once
//!   the controller's schedule publisher (opened after its sample subscriber,
//!   controller/src/driver.rs `Ports::open`) and the actuator's plant publisher (opened after
//!   its command subscriber, actuator/src/driver.rs `Ports::open`) are there. Those three are
//!   joined as soon as they exist, so watch sees the first command too (joined once the
//!   actuator was in, it could miss it: the first sample goes within a millisecond of that).
//!   `plant` only once its own consumer, the sensor, is there: the actuator starts stepping
//!   its plant when it sees a plant subscriber ([`kairos_link::channel::Observer::join`]);
//! - the services allow 4 subscribers each (link/src/channel.rs) and the roles use one: a
//!   watch (and a Python tap) fit beside them.
//!
//! A watch that stops reading (SIGSTOP) does not hold the loop up either: the roles'
//! publishers skip a receiver whose queue (256) is full (link/src/channel.rs `Tx::open`), so
//! such a watch only misses messages. Watch reads every 2 ms; the screen and stdout are another
//! thread's, so a slow terminal or a full pipe never delays the reading.
//!
//! The run's end: the roles signal it by leaving — each releases its claim when it exits —
//! and a demo by releasing its run id. Watch exits 0 then; 2 (one line) when no such run
//! appeared within `--wait`; 128 + the signal on SIGINT/SIGTERM/SIGHUP, removing nothing.

mod stats;
mod view;

use std::path::{Path, PathBuf};
use std::process::ExitCode;
use std::sync::atomic::{AtomicI32, Ordering};
use std::sync::mpsc::Sender;
use std::time::{Duration, Instant};

use anyhow::Result;
use kairos_link::channel::{NotYet, Observer};
use kairos_link::membership::run_id_held;
use kairos_link::payload::{Command, PlantState, Sample, Schedule};
use kairos_link::{names, LinkError, Qos, RunScope};

use crate::error::user_msg;
use crate::options::{default_root, link_err};
use stats::Stats;
use view::{quit_requested, Msg};

/// How often watch reads its subscribers (their queues hold 256 messages).
const READ_EVERY: Duration = Duration::from_millis(2);
/// How often it looks at the roles' claims.
const LOOK_EVERY: Duration = Duration::from_millis(50);
/// How often it shows what it saw.
const SHOW_EVERY: Duration = Duration::from_secs(1);

/// The termination signal watch received (0: none).
static SIGNAL: AtomicI32 = AtomicI32::new(0);

extern "C" fn on_signal(sig: libc::c_int) {
    SIGNAL.store(sig, Ordering::SeqCst);
}

/// SIGINT, SIGTERM and SIGHUP end watch cleanly (its node is built without iceoryx2's own
/// handler, link/src/scope.rs `observer_node`). SIGTSTP is not caught: a stopped watch only
/// misses messages (see above).
fn catch_signals() {
    for sig in [libc::SIGINT, libc::SIGTERM, libc::SIGHUP] {
        // SAFETY: the handler only stores to an atomic.
        unsafe { libc::signal(sig, on_signal as *const () as libc::sighandler_t) };
    }
}

/// The signal received, if any.
fn interrupted() -> Option<i32> {
    match SIGNAL.load(Ordering::SeqCst) {
        0 => None,
        s => Some(s),
    }
}

/// The flags of `kairos watch`, checked.
struct Plan {
    run_id: String,
    root: PathBuf,
    wait: Duration,
}

/// Check every flag before anything is looked at (each refusal names its flag).
fn check(run_id: &str, root: Option<&Path>, wait_s: f64) -> Result<Plan> {
    if kairos_link::check_run_id(run_id).is_err() {
        return Err(user_msg(format!(
            "RUN_ID: '{run_id}' must be 1–{} characters of [A-Za-z0-9_-], not starting with '-'",
            kairos_link::MAX_RUN_ID
        )));
    }
    let root = root.map_or_else(default_root, Path::to_path_buf);
    if root.to_str().is_none() {
        return Err(user_msg("--root: not UTF-8"));
    }
    if !root.is_absolute() {
        return Err(user_msg(format!(
            "--root: '{}' must be an absolute path",
            root.display()
        )));
    }
    kairos_link::scope::check_socket_room(&root, run_id).map_err(link_err)?;
    if !(wait_s.is_finite() && (0.0..=3600.0).contains(&wait_s)) {
        return Err(user_msg(format!(
            "--wait: must be in [0, 3600] s, got {}",
            kairos_core::error::shown(wait_s)
        )));
    }
    Ok(Plan {
        run_id: run_id.into(),
        root,
        wait: kairos_link::clock::secs(wait_s),
    })
}

/// The flags' checks alone (src/props.rs drives them with hostile values).
#[cfg(test)]
pub fn check_flags(run_id: &str, root: Option<&Path>, wait_s: f64) -> Result<()> {
    check(run_id, root, wait_s).map(|_| ())
}

/// What RUN_ID names.
enum Target {
    /// A `kairos demo`'s id: its runs `<id>-st`, then `<id>-pe`.
    Demo,
    /// A run of roles (started by hand, or one of a demo's runs named in full).
    Run,
}

/// The run of `id` under `root` if any of its roles is alive.
fn live_run(id: &str, root: &Path) -> Option<RunScope> {
    RunScope::existing(id, root)
        .ok()
        .flatten()
        .filter(|s| !s.live_roles().is_empty())
}

/// Wait up to `plan.wait` for RUN_ID to be a demo's or a live run's. None on a signal.
fn find(plan: &Plan) -> Result<Option<Target>> {
    let t0 = Instant::now();
    loop {
        if run_id_held(&plan.root, &plan.run_id) {
            return Ok(Some(Target::Demo));
        }
        if live_run(&plan.run_id, &plan.root).is_some() {
            return Ok(Some(Target::Run));
        }
        if interrupted().is_some() || quit_requested() {
            return Ok(None);
        }
        if t0.elapsed() >= plan.wait {
            return Err(user_msg(format!(
                "no run '{}' under {} (waited {} s)",
                plan.run_id,
                plan.root.display(),
                plan.wait.as_secs_f64()
            )));
        }
        std::thread::sleep(Duration::from_millis(1));
    }
}

/// `kairos watch RUN_ID [--root DIR] [--wait SECS] [--json]`.
pub fn run(run_id: &str, root: Option<&Path>, wait_s: f64, json: bool) -> Result<ExitCode> {
    let plan = check(run_id, root, wait_s)?;
    catch_signals();
    let Some(target) = find(&plan)? else {
        return Ok(left());
    };
    let (tx, printer) = view::start(view::Mode::pick(json));
    let result = match target {
        Target::Run => watch_run(&plan.run_id, &plan.root, &Until::ALONE, &tx).map(|_| ()),
        Target::Demo => watch_demo(&plan, &tx),
    };
    drop(tx);
    let _ = printer.join();
    result?;
    Ok(left())
}

/// 0, or 128 + the signal that ended watch.
fn left() -> ExitCode {
    match interrupted() {
        Some(sig) => ExitCode::from((128 + sig) as u8),
        None => ExitCode::SUCCESS,
    }
}

/// A demo's two runs in turn, each from when it appears until its roles are gone, for as long
/// as the demo holds its id.
fn watch_demo(plan: &Plan, tx: &Sender<Msg>) -> Result<()> {
    let runs = [format!("{}-st", plan.run_id), format!("{}-pe", plan.run_id)];
    // Attached during the baseline: the self-triggered run is over.
    let first = usize::from(live_run(&runs[1], &plan.root).is_some());
    let demo_gone = || !run_id_held(&plan.root, &plan.run_id);
    for (i, id) in runs.iter().enumerate().skip(first) {
        // The demo starts the baseline once the self-triggered run's roles have exited: its
        // directory appearing ends the first run at once (the roles' claims are looked at
        // only every LOOK_EVERY, and the baseline's first samples must not be missed).
        let next = runs.get(i + 1).map(|n| plan.root.join(kairos_link::root::dir_name(n)));
        let until = Until {
            gone: &demo_gone,
            next: next.filter(|d| !d.exists()),
        };
        if !watch_run(id, &plan.root, &until, tx)? {
            break;
        }
    }
    Ok(())
}

fn never() -> bool {
    false
}

/// When a run is over besides its roles having left.
struct Until<'a> {
    /// Before the run started: it never will (a demo that ended).
    gone: &'a dyn Fn() -> bool,
    /// The directory of the run that follows it (a demo's baseline): once it exists, this
    /// run is over.
    next: Option<PathBuf>,
}

impl Until<'_> {
    /// A run by itself: over when its roles have left.
    const ALONE: Until<'static> = Until {
        gone: &never,
        next: None,
    };

    fn next_started(&self) -> bool {
        self.next.as_ref().is_some_and(|d| d.exists())
    }
}

/// The subscribers watch holds on a run.
struct Ports {
    sample: Option<Observer<Sample>>,
    command: Option<Observer<Command>>,
    schedule: Option<Observer<Schedule>>,
    plant: Option<Observer<PlantState>>,
}

/// Join `name` if not joined yet and joining is harmless now (see the module's doc).
fn join<T: kairos_link::Payload>(
    slot: &mut Option<Observer<T>>,
    node: &kairos_link::IpcNode,
    name: &str,
    qos: Qos,
) -> Result<(), LinkError> {
    if slot.is_none() {
        let needs_consumer = name == names::PLANT;
        match Observer::join(node, name, qos, needs_consumer)? {
            Ok(o) => *slot = Some(o),
            Err(NotYet::NoService | NotYet::NoConsumer | NotYet::Full) => {}
        }
    }
    Ok(())
}

impl Ports {
    fn join(&mut self, node: &kairos_link::IpcNode, st: &mut Stats) -> Result<(), LinkError> {
        join(&mut self.sample, node, names::SAMPLE, Qos::QUEUE)?;
        join(&mut self.command, node, names::COMMAND, Qos::QUEUE)?;
        join(&mut self.schedule, node, names::SCHEDULE, Qos::QUEUE)?;
        join(&mut self.plant, node, names::PLANT, Qos::LATEST)?;
        st.joined(
            self.sample.is_some(),
            self.command.is_some(),
            self.schedule.is_some(),
            self.plant.is_some(),
        );
        Ok(())
    }

    fn all_joined(&self) -> bool {
        self.sample.is_some() && self.command.is_some() && self.schedule.is_some() && self.plant.is_some()
    }

    /// Read everything pending into `st`.
    fn read(&self, st: &mut Stats) -> Result<(), LinkError> {
        if let Some(o) = &self.sample {
            o.take(|s| st.on_sample(s))?;
        }
        if let Some(o) = &self.command {
            o.take(|c| st.on_command(c))?;
        }
        if let Some(o) = &self.schedule {
            o.take(|s| st.on_schedule(s))?;
        }
        if let Some(o) = &self.plant {
            o.take(|p| st.on_plant(p))?;
        }
        Ok(())
    }
}

/// Why watching a run stopped.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Stop {
    /// Its roles left (or, for a demo's run, the demo is gone).
    Ended,
    /// A signal or the viewer's quit.
    Left,
}

/// Watch run `id` until it ends (its roles, once seen, are all gone; or `until` says so).
/// Returns whether to go on (false when watch was asked to leave).
fn watch_run(id: &str, root: &Path, until: &Until, tx: &Sender<Msg>) -> Result<bool> {
    // The run's directory first (a demo's run may not have started yet).
    let scope = loop {
        if let Some(s) = RunScope::existing(id, root).map_err(link_err)? {
            break s;
        }
        if (until.gone)() || until.next_started() {
            return Ok(true);
        }
        if interrupted().is_some() || quit_requested() {
            return Ok(false);
        }
        std::thread::sleep(Duration::from_millis(1));
    };
    let mut st = Stats::new(id);
    let stop = follow(&scope, &mut st, until, tx)?;
    let reason = match stop {
        Stop::Ended => "ended",
        Stop::Left => "interrupted",
    };
    let _ = tx.send(Msg::Show(Box::new(st.roll("end", Some(reason), scope.live_roles()))));
    Ok(stop == Stop::Ended)
}

/// The reading loop over one run.
fn follow(scope: &RunScope, st: &mut Stats, until: &Until, tx: &Sender<Msg>) -> Result<Stop> {
    let node = match scope.observer_node(&format!("watch{}", std::process::id())) {
        Ok(n) => n,
        // The run ended (its directory went) between the look and the node.
        Err(_) if scope.live_roles().is_empty() => return Ok(Stop::Ended),
        Err(e) => return Err(link_err(e)),
    };
    let _ = tx.send(Msg::Config(view::config_of(scope)));
    let mut ports = Ports {
        sample: None,
        command: None,
        schedule: None,
        plant: None,
    };
    let (mut shown, mut looked) = (Instant::now(), Instant::now() - LOOK_EVERY);
    let (mut roles, mut seen) = (Vec::new(), false);
    loop {
        if !ports.all_joined() {
            ports.join(&node, st).map_err(link_err)?;
        }
        if looked.elapsed() >= LOOK_EVERY {
            looked = Instant::now();
            // Looked at before the last read: what the roles sent before leaving is read.
            roles = scope.live_roles();
            seen |= !roles.is_empty();
            if (seen && roles.is_empty()) || (!seen && (until.gone)()) {
                ports.read(st).map_err(link_err)?;
                return Ok(Stop::Ended);
            }
        }
        if until.next_started() {
            ports.read(st).map_err(link_err)?;
            return Ok(Stop::Ended);
        }
        ports.read(st).map_err(link_err)?;
        if interrupted().is_some() || quit_requested() {
            return Ok(Stop::Left);
        }
        if shown.elapsed() >= SHOW_EVERY {
            shown += SHOW_EVERY;
            let _ = tx.send(Msg::Show(Box::new(st.roll("second", None, roles.clone()))));
        }
        let pause = if ports.all_joined() {
            READ_EVERY
        } else {
            Duration::from_millis(1)
        };
        std::thread::sleep(pause);
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn each_flag_is_refused_by_name() {
        let msg = |r: Result<Plan>| r.err().map(|e| e.to_string()).unwrap_or_default();
        assert!(msg(check("a/b", None, 1.0)).starts_with("RUN_ID:"));
        assert!(msg(check("", None, 1.0)).starts_with("RUN_ID:"));
        assert!(msg(check("ok", Some(Path::new("rel")), 1.0)).starts_with("--root:"));
        assert!(msg(check("ok", Some(Path::new("/tmp")), f64::NAN)).starts_with("--wait:"));
        assert!(msg(check("ok", Some(Path::new("/tmp")), -1.0)).starts_with("--wait:"));
        assert!(check("ok", Some(Path::new("/tmp")), 0.0).is_ok());
    }

    #[test]
    fn snapshot_keys_are_the_documented_ones() {
        let v = serde_json::to_value(Stats::new("r").roll("second", None, vec!["sensor"])).unwrap_or_default();
        let keys: Vec<&str> = v
            .as_object()
            .map(|o| o.keys().map(String::as_str).collect())
            .unwrap_or_default();
        let doc = include_str!("../../../docs/watch.md");
        for k in keys {
            assert!(doc.contains(&format!("`{k}`")), "docs/watch.md does not document `{k}`");
        }
    }
}
