//! Who is in a run: exactly one process per role, and all of them on the same configuration.
//!
//! Each role holds an exclusive `flock` on `<run dir>/<prefix><role>.lock` for as long as it
//! lives (the kernel releases it when the process dies, so a restarted role is accepted) and
//! writes its configuration's fingerprint into it. Before its first sample a role reads the
//! lock files its peers hold and refuses to run if any field differs. A `kairos demo` holds a
//! lock on its run id the same way.

use std::fs::File;
use std::io::{Read, Seek, Write};
use std::os::unix::fs::OpenOptionsExt;
use std::os::unix::io::AsRawFd;
use std::path::{Path, PathBuf};
use std::time::{Duration, Instant};

use serde_json::Value;

use crate::error::LinkError;
use crate::scope::RunScope;

/// The roles of a run.
pub const ROLES: [&str; 3] = ["sensor", "controller", "actuator"];

/// A held claim (released when dropped, or by the kernel when the process dies).
#[derive(Debug)]
pub struct Claim {
    _file: File,
    path: PathBuf,
    remove_on_drop: bool,
}

impl Drop for Claim {
    fn drop(&mut self) {
        if self.remove_on_drop {
            let _ = std::fs::remove_file(&self.path);
        }
    }
}

fn open_lock(path: &Path) -> std::io::Result<File> {
    std::fs::OpenOptions::new()
        .read(true)
        .write(true)
        .create(true)
        .truncate(false)
        .mode(0o600)
        .custom_flags(libc::O_NOFOLLOW | libc::O_CLOEXEC)
        .open(path)
}

/// Try a non-blocking flock; false if another process holds it.
fn try_flock(f: &File, op: libc::c_int) -> bool {
    // SAFETY: a valid open descriptor.
    unsafe { libc::flock(f.as_raw_fd(), op | libc::LOCK_NB) == 0 }
}

/// What a lock file says of its holder, waiting briefly for a holder that is writing it.
fn read_holder(path: &Path) -> Option<Value> {
    let t0 = Instant::now();
    loop {
        let mut s = String::new();
        match File::open(path) {
            Ok(mut f) => {
                let _ = f.read_to_string(&mut s);
            }
            Err(_) => return None, // no such claim
        }
        if let Ok(v) = serde_json::from_str::<Value>(&s) {
            return Some(v);
        }
        if t0.elapsed() > Duration::from_secs(1) {
            return None;
        }
        std::thread::sleep(Duration::from_millis(5));
    }
}

fn holder_pid(path: &Path) -> String {
    read_holder(path)
        .and_then(|v| v["pid"].as_u64())
        .map_or("another process".into(), |p| format!("pid {p}"))
}

/// The fleet's id of one of its loops' runs (`<id>-s<i>`, `<id>-p<i>`: src/fleet/run.rs), whose
/// lock a killed fleet leaves as a killed demo does.
fn fleet_base(run_id: &str) -> Option<&str> {
    let (base, tail) = run_id.rsplit_once('-')?;
    let digits = tail.strip_prefix('s').or_else(|| tail.strip_prefix('p'))?;
    (!digits.is_empty() && digits.bytes().all(|b| b.is_ascii_digit())).then_some(base)
}

/// Whether `path` still names the file `f` has open. A claim's file is unlinked by its holder
/// with the lock held (`Claim::drop`, `remove_stale_demo_lock`): a process that was waiting on
/// that file then gets the lock on a file nobody else can open, which excludes nobody.
fn names(path: &Path, f: &File) -> bool {
    use std::os::unix::fs::MetadataExt;
    match (f.metadata(), std::fs::symlink_metadata(path)) {
        (Ok(a), Ok(b)) => a.dev() == b.dev() && a.ino() == b.ino(),
        _ => false,
    }
}

/// Take the exclusive lock `path`, writing `content` (with this pid) into it. `what` names
/// the thing claimed in the error. Lock, then verify that the path still names the locked
/// file (else open it again): every unlinker holds the lock of the file the path names, so a
/// verified lock is the only one on that name.
fn claim_file(path: PathBuf, what: String, content: Value, remove_on_drop: bool) -> Result<Claim, LinkError> {
    // Peers probe claims with a brief shared lock (verify_peers, leave_last): retry for
    // 50 ms before calling the claim taken.
    let t0 = Instant::now();
    let mut f = loop {
        let f = open_lock(&path).map_err(|e| LinkError::BadRoot(format!("cannot create '{}': {e}", path.display())))?;
        while !try_flock(&f, libc::LOCK_EX) && t0.elapsed() < Duration::from_millis(50) {
            std::thread::sleep(Duration::from_millis(1));
        }
        if !try_flock(&f, libc::LOCK_EX) {
            return Err(LinkError::Taken {
                what,
                holder: holder_pid(&path),
            });
        }
        if names(&path, &f) {
            break f;
        }
        // The file its last holder unlinked as we waited: dropping `f` lets go of it.
    };
    let body = serde_json::json!({"pid": std::process::id(), "config": content});
    let _ = f.set_len(0);
    let _ = f.rewind();
    let _ = f.write_all(body.to_string().as_bytes());
    Ok(Claim {
        _file: f,
        path,
        remove_on_drop,
    })
}

/// Hold the run id `run_id` under `root` for a supervisor (`kairos demo`): a second one on the
/// same id is refused, naming the holder. The lock file goes when the claim is dropped.
pub fn claim_run_id(root: &Path, run_id: &str) -> Result<Claim, LinkError> {
    crate::scope::check_run_id(run_id)?;
    let path = root.join(format!("kairos_{run_id}.lock"));
    claim_file(path, format!("run id '{run_id}'"), Value::Null, true)
}

/// Whether a live process holds the claim `path` (a brief shared-lock probe, as
/// [`RunScope::leave_last`] makes; nothing is created or written).
fn held(path: &Path) -> bool {
    let f = std::fs::OpenOptions::new()
        .read(true)
        .custom_flags(libc::O_NOFOLLOW | libc::O_CLOEXEC)
        .open(path);
    match f {
        Ok(f) => {
            let free = try_flock(&f, libc::LOCK_SH);
            if free {
                // SAFETY: a valid open descriptor; dropping the shared lock just taken.
                unsafe { libc::flock(f.as_raw_fd(), libc::LOCK_UN) };
            }
            !free
        }
        Err(_) => false,
    }
}

/// The runs of a `kairos demo` on `run_id` (its self-triggered run and its periodic baseline).
pub const DEMO_RUNS: [&str; 2] = ["st", "pe"];

/// Refuse (as [`LinkError::Taken`], naming the role and its pid) a demo run id any of whose
/// runs (`<id>-st`, `<id>-pe`) has a role claimed by a live process: a role started by hand
/// there would take the demo's place (its own role refused, the other two running with the
/// outsider). Creates nothing.
pub fn check_demo_runs_free(root: &Path, run_id: &str) -> Result<(), LinkError> {
    for suffix in DEMO_RUNS {
        let id = format!("{run_id}-{suffix}");
        let Some(scope) = RunScope::existing(&id, root)? else {
            continue;
        };
        if let Some(role) = scope.live_roles().first() {
            let holder = scope
                .held_claim(role)
                .and_then(|c| c["pid"].as_u64())
                .map_or("another process".to_string(), |p| format!("pid {p}"));
            return Err(LinkError::Taken {
                what: format!("run id '{run_id}': the {role} of its run '{id}'"),
                holder,
            });
        }
    }
    Ok(())
}

/// The pid of the supervisor (`kairos demo`) whose run `run_id` is (`<id>-st`, `<id>-pe`), when
/// a live one holds that demo's id under the run directory's parent `root`.
pub fn demo_holding(root: &Path, run_id: &str) -> Option<u32> {
    let base = DEMO_RUNS.iter().find_map(|s| run_id.strip_suffix(&format!("-{s}")))?;
    let path = root.join(format!("kairos_{base}.lock"));
    if !held(&path) {
        return None;
    }
    Some(
        read_holder(&path)
            .and_then(|v| v["pid"].as_u64())
            .map_or(0, |p| p as u32),
    )
}

/// Whether a supervisor (`kairos demo`) holds the run id `run_id` under `root` now.
pub fn run_id_held(root: &Path, run_id: &str) -> bool {
    held(&root.join(format!("kairos_{run_id}.lock")))
}

/// The top-level fields in which two fingerprints differ.
fn differing(a: &Value, b: &Value) -> Vec<String> {
    match (a.as_object(), b.as_object()) {
        (Some(a), Some(b)) => {
            let mut keys: Vec<&String> = a.keys().chain(b.keys()).collect();
            keys.sort();
            keys.dedup();
            keys.into_iter()
                .filter(|k| a.get(*k) != b.get(*k))
                .map(|k| {
                    let show = |v: Option<&Value>| v.map_or("-".into(), Value::to_string);
                    format!("{k} (here {}, there {})", show(a.get(k)), show(b.get(k)))
                })
                .collect()
        }
        _ if a == b => Vec::new(),
        _ => vec!["the whole configuration".into()],
    }
}

impl RunScope {
    fn lock_path(&self, role: &str) -> PathBuf {
        self.root.join(format!("{}{role}.lock", self.prefix))
    }

    /// Claim `role` in this run with configuration `fingerprint`: refused (naming the holder)
    /// while another live process holds it.
    pub fn claim(&self, role: &str, fingerprint: &Value) -> Result<Claim, LinkError> {
        let what = format!("the {role} of run '{}'", self.run_id());
        claim_file(self.lock_path(role), what, fingerprint.clone(), false)
    }

    /// The roles of this run whose process is alive now (holds its claim).
    pub fn live_roles(&self) -> Vec<&'static str> {
        ROLES.into_iter().filter(|r| held(&self.lock_path(r))).collect()
    }

    /// The claim `role` holds now (`pid`, `config`, `ready`), if a live process holds it.
    pub fn held_claim(&self, role: &str) -> Option<Value> {
        let path = self.lock_path(role);
        match held(&path) {
            true => read_holder(&path),
            false => None,
        }
    }

    /// Hold `role`'s claim here for a role that runs on another host (`kairos link`,
    /// tunnel/src/roster.rs): its configuration as it claimed it there, marked ready, with
    /// the host and pid it runs as. Refused while a process of this host holds the role.
    pub fn claim_proxy(&self, role: &str, claim: &Value, host: &str, pid: u32) -> Result<Claim, LinkError> {
        let what = format!("the {role} of run '{}'", self.run_id());
        let c = claim_file(self.lock_path(role), what, claim["config"].clone(), false)?;
        self.mark_ready_with(role, serde_json::json!({"host": host, "pid": pid}));
        Ok(c)
    }

    /// Say in this role's claim that its ports are open (a link tells the other host only
    /// then that the role is there, so a first message cannot go before its reader exists).
    pub fn mark_ready(&self, role: &str) {
        self.mark_ready_with(role, Value::Null);
    }

    /// A role refused on a mismatch: mark its claim `refused` and keep it while a role of the
    /// run is still to come or has not refused yet — each then finds the mismatch (a peer
    /// differs from the first two in some field, since they differ), refuses and marks its
    /// claim too — at least 150 ms (peers polling every 50 ms see it) and at most `timeout` (the
    /// start-up wait a peer could still come in). Nothing is written outside the claims, so
    /// nothing outlives the processes.
    pub fn hold_refused(&self, role: &str, timeout: Duration) {
        self.mark_with(role, &[("refused", Value::Bool(true))]);
        let t0 = Instant::now();
        loop {
            let all = ROLES
                .iter()
                .all(|r| self.held_claim(r).is_some_and(|c| c["refused"] == Value::Bool(true)));
            let t = t0.elapsed();
            if (all && t >= Duration::from_millis(150)) || t >= timeout || crate::os::termination_requested() {
                return;
            }
            std::thread::sleep(Duration::from_millis(10));
        }
    }

    /// Say in this role's claim that it is past its first message (the sensor got a schedule,
    /// the controller answered a sample, the actuator applied a command): each of those needs
    /// every role of the run past its [`RunScope::join`], so a role that joins afresh and finds
    /// a live peer marked so has come into a run in progress.
    pub fn mark_started(&self, role: &str) {
        self.mark_with(role, &[("started", Value::Bool(true))]);
    }

    fn mark_ready_with(&self, role: &str, remote: Value) {
        match remote.is_null() {
            true => self.mark_with(role, &[("ready", Value::Bool(true))]),
            false => self.mark_with(role, &[("ready", Value::Bool(true)), ("remote", remote)]),
        }
    }

    /// Set `fields` in this process's claim of `role` (one write of the whole body).
    fn mark_with(&self, role: &str, fields: &[(&str, Value)]) {
        let path = self.lock_path(role);
        let Some(mut body) = read_holder(&path) else { return };
        if body["pid"].as_u64() != Some(u64::from(std::process::id())) {
            return; // not this process's claim
        }
        for (k, v) in fields {
            body[*k] = v.clone();
        }
        // One write of the whole body (readers retry a body that does not parse).
        if let Ok(mut f) = std::fs::OpenOptions::new()
            .write(true)
            .custom_flags(libc::O_NOFOLLOW | libc::O_CLOEXEC)
            .open(&path)
        {
            let bytes = body.to_string();
            let _ = f.set_len(0);
            let _ = f.write_all(bytes.as_bytes());
        }
    }

    /// Whether every role of the run is claimed by a live process (here, or on another host
    /// through a link), or this process claimed nothing (the roles' in-process tests).
    pub fn all_claimed(&self, role: &str) -> bool {
        if read_holder(&self.lock_path(role)).is_none() {
            return true;
        }
        ROLES.iter().all(|r| held(&self.lock_path(r)))
    }

    /// The configuration `role` claimed the run with (its fingerprint, src/cmd/role.rs), if
    /// its claim is written (one look, no waiting).
    pub fn claimed_config(&self, role: &str) -> Option<Value> {
        let s = std::fs::read_to_string(self.lock_path(role)).ok()?;
        serde_json::from_str::<Value>(&s).ok().map(|v| v["config"].clone())
    }

    /// Leave the run (after dropping this process's claim): the last process to leave —
    /// no claim of the run is held any more — removes the run's files. Leavers take turns
    /// on a lock, so two leaving at once cannot both see the other still there. Returns
    /// whether this process cleaned up.
    pub fn leave_last(&self) -> bool {
        self.leave_last_but(false)
    }

    /// [`RunScope::leave_last`], leaving the run's trace files when `keep_traces` (a demo with
    /// `--out` collects them, then removes what is left).
    pub fn leave_last_but(&self, keep_traces: bool) -> bool {
        let Ok(f) = open_lock(&self.root.join(format!("{}leave.lock", self.prefix))) else {
            return false;
        };
        // SAFETY: a valid open descriptor; blocks until the other leaver is done.
        unsafe { libc::flock(f.as_raw_fd(), libc::LOCK_EX) };
        let held = ROLES
            .iter()
            .any(|r| File::open(self.lock_path(r)).is_ok_and(|l| !try_flock(&l, libc::LOCK_SH)));
        if !held {
            self.cleanup_but(keep_traces);
            self.remove_stale_demo_lock();
        }
        !held
    }

    /// A `kairos demo`'s runs are `<id>-st` and `<id>-pe`, its lock `<root>/kairos_<id>.lock`.
    /// If the demo was killed (SIGKILL), its lock file outlives it: the last role of its run
    /// removes it once nobody holds it.
    fn remove_stale_demo_lock(&self) {
        let id = self.run_id();
        let Some(base) = id
            .strip_suffix("-st")
            .or_else(|| id.strip_suffix("-pe"))
            .or_else(|| fleet_base(id))
        else {
            return;
        };
        let Some(root) = self.root.parent() else { return };
        let path = root.join(format!("kairos_{base}.lock"));
        if let Ok(f) = File::open(&path) {
            // Unlink only the file this lock is on: between the open and the lock it may have
            // been unlinked, and the name taken by a new demo's file.
            if try_flock(&f, libc::LOCK_EX) && names(&path, &f) {
                // A killed fleet's work directories (its controllers' plans, the roles'
                // output) go with its lock: nobody holds the fleet's id. First, while the
                // name is still locked (a new fleet of that id cannot have made its own yet).
                if fleet_base(id).is_some() {
                    for tag in ['s', 'p'] {
                        let _ = std::fs::remove_dir_all(root.join(format!("kairos_{base}-{tag}.fleet")));
                    }
                }
                let _ = std::fs::remove_file(&path);
            }
        }
    }

    /// Join the run before the first message: mark this role's claim ready (its ports are
    /// open), wait for the peers (`await_peers`, skipped when `resumed`) while comparing their
    /// configuration at every poll, then once more. `await_peers`'s check says whether every
    /// role is claimed (a peer on another host only once its link holds its claim here). A
    /// mismatch is the caller's error (`Err`: refuse, exit 2); anything else that ends the
    /// wait (a timeout, a signal) is the run's (`Ok(Err(..))`: reported).
    pub fn join(
        &self,
        role: &str,
        resumed: bool,
        await_peers: impl FnOnce(&mut dyn FnMut() -> Result<bool, LinkError>) -> Result<(), LinkError>,
    ) -> Result<Result<(), LinkError>, LinkError> {
        // The peers' claims are read at most every 50 ms (and once more at the end): hundreds
        // of processes starting together (a fleet) would otherwise spend both cores reading
        // each other's files at every 2 ms poll.
        let mut last: Option<Instant> = None;
        self.mark_ready(role);
        let mut claimed = false;
        let mut check = || match last.is_some_and(|t| t.elapsed() < Duration::from_millis(50)) {
            true => Ok(claimed),
            false => {
                last = Some(Instant::now());
                self.verify_peers(role)?;
                claimed = self.all_claimed(role);
                Ok(claimed)
            }
        };
        let joined = match resumed {
            true => Ok(()),
            false => await_peers(&mut check),
        }
        .and_then(|_| self.verify_peers(role))
        .and_then(|_| match resumed {
            true => Ok(()),
            false => self.refuse_if_started(role),
        });
        match joined {
            Err(e @ (LinkError::Mismatch { .. } | LinkError::InProgress { .. })) => Err(e),
            other => Ok(other),
        }
    }

    /// A role joining afresh while a live peer is past its first message ([`RunScope::mark_started`])
    /// would restart the run at t = 0 beside it: refused, saying how to continue instead.
    fn refuse_if_started(&self, role: &str) -> Result<(), LinkError> {
        let started = |r: &&&str| self.held_claim(r).is_some_and(|c| c["started"] == Value::Bool(true));
        let Some(peer) = ROLES.iter().filter(|r| **r != role).find(started) else {
            return Ok(());
        };
        let hint = match self.checkpoint_path(role).exists() {
            true => format!("start the {role} with --resume to continue from its checkpoint"),
            false => format!(
                "the {role} left no checkpoint to resume (start the run's roles with --checkpoint to be able to)"
            ),
        };
        Err(LinkError::InProgress {
            peer: peer.to_string(),
            hint,
        })
    }

    /// Compare this role's configuration with every live peer's; an error names the fields
    /// that differ. Peers not (or no longer) running are skipped.
    pub fn verify_peers(&self, role: &str) -> Result<(), LinkError> {
        let Some(mine) = read_holder(&self.lock_path(role)) else {
            return Ok(()); // not claimed (in-process tests): nothing to compare with
        };
        for peer in ROLES.iter().filter(|r| **r != role) {
            let path = self.lock_path(peer);
            let Ok(f) = File::open(&path) else { continue };
            if try_flock(&f, libc::LOCK_SH) {
                continue; // nobody holds it: a stale file
            }
            let Some(theirs) = read_holder(&path) else { continue };
            let mut fields = differing(&mine["config"], &theirs["config"]);
            if !fields.is_empty() {
                // A claimer writes its fingerprint just after taking the lock: the file may
                // still hold an earlier run's. Look again before refusing.
                std::thread::sleep(Duration::from_millis(20));
                fields = read_holder(&path).map_or(Vec::new(), |t| differing(&mine["config"], &t["config"]));
            }
            if !fields.is_empty() {
                return Err(LinkError::Mismatch {
                    peer: peer.to_string(),
                    fields: fields.join(", "),
                });
            }
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A demo ends (its claim unlinks the lock file) while a second one of the same id waits
    /// for the lock: the second gets the id, and a third must then be refused. flock locks
    /// belong to open files, so two opens in one process conflict as two processes do.
    #[test]
    fn a_run_id_taken_over_as_its_holder_leaves_stays_exclusive() {
        let root = std::env::temp_dir().join(format!("kairos-claim-race-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&root);
        std::fs::create_dir_all(&root).unwrap();
        for _ in 0..20 {
            let a = claim_run_id(&root, "x").unwrap();
            let r2 = root.clone();
            let b = std::thread::spawn(move || claim_run_id(&r2, "x"));
            // Inside B's 50 ms of retries.
            std::thread::sleep(Duration::from_millis(15));
            drop(a);
            let b = b.join().unwrap().expect("B takes the id over");
            let c = claim_run_id(&root, "x");
            assert!(
                matches!(c, Err(LinkError::Taken { .. })),
                "a third claim beside B: {c:?}"
            );
            drop(b);
            assert!(!root.join("kairos_x.lock").exists());
        }
        let _ = std::fs::remove_dir_all(&root);
    }

    #[test]
    fn a_fleets_loop_runs_name_the_fleet() {
        assert_eq!(fleet_base("lab-s0"), Some("lab"));
        assert_eq!(fleet_base("lab-x-p12"), Some("lab-x"));
        assert_eq!(fleet_base("lab-st"), None);
        assert_eq!(fleet_base("lab-s"), None);
        assert_eq!(fleet_base("lab"), None);
    }

    #[test]
    fn differing_names_each_field_once() {
        let a = serde_json::json!({"plant": "crane", "dt_s": 0.001, "t_end_s": 5});
        let b = serde_json::json!({"plant": "pendulum", "dt_s": 0.001, "extra": 1});
        let d = differing(&a, &b);
        assert_eq!(d.len(), 3, "{d:?}");
        assert!(d[0].starts_with("extra") && d[1].starts_with("plant") && d[2].starts_with("t_end_s"));
    }
}
