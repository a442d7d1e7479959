//! One measured loop as three real processes: the current binary re-executed as
//! `… bench --role sensor|controller|actuator --transport …`, each run under its own
//! [`RunScope`] (unique run id, its own root under the temp dir or /tmp), a hard timeout on the
//! children, every child reaped and the run's files removed on every path out. This is the
//! parent's side; what the roles share with it is [`crate::measure`], and the roles
//! themselves start in `crate::role`.

use std::ffi::OsString;
use std::io::Read;
use std::path::{Path, PathBuf};
use std::process::{Child, Command as Proc, Stdio};
use std::sync::atomic::{AtomicU64, Ordering};
use std::time::{Duration, Instant};

use anyhow::{anyhow, bail, Context, Result};
use kairos_link::clock::now_ns;
use kairos_link::stats::Percentiles;
use kairos_link::RunScope;
use serde_json::{json, Value};

use crate::measure::{LoopSpec, RoleReport};
use crate::{Part, Transport};

/// One measured loop.
#[derive(Debug, Clone)]
pub struct LoopResult {
    /// Which transport.
    pub transport: Transport,
    /// What was asked for.
    pub spec: LoopSpec,
    /// First publish → final receive, µs.
    pub latency: Percentiles,
    /// The sensor's report.
    pub sensor: RoleReport,
    /// The controller's report.
    pub controller: RoleReport,
    /// The actuator's report.
    pub actuator: RoleReport,
    /// Wall time from starting the processes to reaping them, s.
    pub duration_s: f64,
    /// The run id.
    pub run_id: String,
    /// Its iceoryx2 file prefix.
    pub prefix: String,
    /// Files removed after the run.
    pub removed: usize,
    /// Files of the run still there after cleanup (should be none).
    pub leftovers: Vec<PathBuf>,
}

impl LoopResult {
    /// CPU time of the three processes, s.
    pub fn cpu_s(&self) -> f64 {
        self.sensor.cpu_s + self.controller.cpu_s + self.actuator.cpu_s
    }

    /// The run as JSON: `latency_us` (`count`, `p50`, `p90`, `p99`, `p999`, `max`, µs) and the
    /// hops, with how it was taken (interval, samples, duration, CPU, message counts).
    pub fn json(&self) -> Value {
        json!({
            "latency_us": self.latency,
            "first_hop_us": self.actuator.first_hop_us,
            "second_hop_us": self.actuator.second_hop_us,
            "interval_ms": self.spec.interval_ms,
            "samples": self.spec.samples,
            "warmup": self.spec.warmup,
            "duration_s": self.duration_s,
            "cpu_s": {
                "sensor": self.sensor.cpu_s,
                "controller": self.controller.cpu_s,
                "actuator": self.actuator.cpu_s,
            },
            "messages": {
                "sample": {"sent": self.sensor.sent, "received": self.controller.received},
                "command": {"sent": self.controller.sent, "received": self.actuator.received},
            },
        })
    }
}

/// How to start a role: the binary and the arguments that reach `bench` in it.
#[derive(Debug, Clone)]
pub struct Spawn {
    /// The executable.
    pub exe: PathBuf,
    /// Arguments before the role's own (`["bench"]` for `kairos`).
    pub args: Vec<OsString>,
    /// Kill the children after this long instead of [`LoopSpec::hard_timeout`].
    pub timeout: Option<Duration>,
}

impl Spawn {
    /// This process's own binary, as `<exe> bench …` (`kairos bench`; `kairos-bench` accepts
    /// the leading `bench` too).
    pub fn current() -> Result<Spawn> {
        let exe = std::env::current_exe().context("cannot find the current executable")?;
        Ok(Spawn::new(exe))
    }

    /// A given binary that takes `bench …`.
    pub fn new(exe: impl Into<PathBuf>) -> Spawn {
        Spawn {
            exe: exe.into(),
            args: vec!["bench".into()],
            timeout: None,
        }
    }
}

static RUNS: AtomicU64 = AtomicU64::new(0);

/// A run id of at most 24 characters, unique on the machine: pid, transport, a counter and
/// some clock bits (against a recycled pid meeting files of a killed run).
fn new_run_id(t: Transport) -> String {
    let k = RUNS.fetch_add(1, Ordering::Relaxed);
    let c = match t {
        Transport::Event => 'e',
        Transport::Spin => 's',
        Transport::Uds => 'u',
    };
    format!("b{}{c}{k}x{:04x}", std::process::id(), (now_ns() >> 10) & 0xffff)
}

/// Where a run's root may go, in order: the temp dir ($TMPDIR, else /tmp), then /tmp.
fn root_bases() -> [PathBuf; 2] {
    [std::env::temp_dir(), PathBuf::from("/tmp")]
}

/// A run's root: its own directory `kb-<run id>` under the first of `bases` where the run's
/// socket paths fit (iceoryx2's event sockets and ours live there, and a Unix socket path has
/// at most 107 bytes: `kairos_link::scope::check_socket_room_with`, `suffix_len` as there).
/// The bench has no `--root`: when none fits the error names TMPDIR, which chose the first.
pub fn run_root_in(bases: &[PathBuf], run_id: &str, suffix_len: usize) -> Result<PathBuf> {
    let fits = |b: &PathBuf| {
        let root = b.join(format!("kb-{run_id}"));
        kairos_link::scope::check_socket_room_with(&root, run_id, suffix_len)
            .is_ok()
            .then_some(root)
    };
    match bases.iter().find_map(fits) {
        Some(root) => Ok(root),
        None => bail!(
            "TMPDIR: '{}' is too long for the bench's socket paths (at most 107 bytes), and so is {}: set TMPDIR to a shorter directory",
            bases.first().map_or(String::new(), |b| b.display().to_string()),
            bases.get(1..).unwrap_or_default().iter().map(|b| b.display().to_string()).collect::<Vec<_>>().join(", ")
        ),
    }
}

/// [`run_root_in`] under the temp dir, else /tmp.
pub fn run_root(run_id: &str, suffix_len: usize) -> Result<PathBuf> {
    run_root_in(&root_bases(), run_id, suffix_len)
}

/// The longest run id this process gives a floor or UDS run (for checking the room up front).
pub fn longest_run_id() -> String {
    format!("b{}u999x{:04x}", std::process::id(), 0xffff)
}

/// Children and scope of a run: killed, reaped and cleaned up however the run ends.
struct Run {
    scope: RunScope,
    kids: Vec<(Part, Child)>,
}

impl Drop for Run {
    fn drop(&mut self) {
        for (_, c) in &mut self.kids {
            if matches!(c.try_wait(), Ok(None)) {
                let _ = c.kill();
            }
            let _ = c.wait();
        }
        self.scope.cleanup();
        // The bench made this root for the run alone (run_root): it goes too.
        if let Some(root) = self.scope.root().parent() {
            let _ = std::fs::remove_dir(root);
        }
    }
}

/// How the wait for the three roles ended.
struct Waited {
    /// Per child (spawn order): it had exited.
    done: [bool; 3],
    /// The first role that exited unsuccessfully, and how.
    failed: Option<String>,
}

impl Waited {
    /// The hard timeout passed with roles still running and none failed.
    fn timed_out(&self) -> bool {
        self.done.iter().any(|d| !d) && self.failed.is_none()
    }
}

impl Run {
    /// Start `part` as `<exe> <args> --role … --transport … --run-id … --root … --samples …`.
    fn start(
        &mut self,
        part: Part,
        t: Transport,
        spec: &LoopSpec,
        spawn: &Spawn,
        run_id: &str,
        root: &Path,
    ) -> Result<()> {
        let child = Proc::new(&spawn.exe)
            .args(&spawn.args)
            .args(["--role", part.name(), "--transport", t.name(), "--run-id", run_id])
            .arg("--root")
            .arg(root)
            .args([
                "--samples",
                &spec.samples.to_string(),
                "--warmup",
                &spec.warmup.to_string(),
            ])
            .args(["--interval-ms", &spec.interval_ms.to_string()])
            .stdin(Stdio::piped())
            .stdout(Stdio::piped())
            .stderr(Stdio::inherit())
            .spawn()
            .with_context(|| format!("cannot start {} {}", spawn.exe.display(), part.name()))?;
        self.kids.push((part, child));
        Ok(())
    }

    /// Wait for all three; a failed role or the hard timeout (`hard` after `t0`) ends the
    /// wait at once.
    fn wait(&mut self, t0: Instant, hard: Duration) -> Result<Waited> {
        let mut w = Waited {
            done: [false; 3],
            failed: None,
        };
        while w.done.iter().any(|d| !d) {
            for (i, (part, c)) in self.kids.iter_mut().enumerate() {
                if !w.done[i] {
                    if let Some(st) = c.try_wait()? {
                        w.done[i] = true;
                        if !st.success() && w.failed.is_none() {
                            w.failed = Some(format!("{} exited with {st}", part.name()));
                        }
                    }
                }
            }
            if w.failed.is_some() || t0.elapsed() > hard {
                break;
            }
            // Seldom: each wake-up of this process takes a core from the roles for a moment.
            std::thread::sleep(Duration::from_millis(100));
        }
        Ok(w)
    }

    /// Whatever still runs is stopped: its stdin closes (it ends its loop and removes its
    /// files), and after a second it is killed. Then every child is reaped.
    fn stop(&mut self) {
        for (_, c) in &mut self.kids {
            drop(c.stdin.take());
        }
        let grace = Instant::now();
        while grace.elapsed() < Duration::from_secs(1)
            && self.kids.iter_mut().any(|(_, c)| matches!(c.try_wait(), Ok(None)))
        {
            std::thread::sleep(Duration::from_millis(10));
        }
        for (_, c) in &mut self.kids {
            if matches!(c.try_wait(), Ok(None)) {
                let _ = c.kill();
            }
            let _ = c.wait();
        }
    }

    /// Each child's report, the last JSON line of its stdout (spawn order), or one that says
    /// there was none.
    fn reports(&mut self) -> Vec<RoleReport> {
        let mut reports = Vec::new();
        for (part, c) in &mut self.kids {
            let mut out = String::new();
            if let Some(mut o) = c.stdout.take() {
                let _ = o.read_to_string(&mut out);
            }
            let line = out.lines().rev().find(|l| l.trim_start().starts_with('{'));
            let r: RoleReport = match line.map(serde_json::from_str) {
                Some(Ok(r)) => r,
                _ => RoleReport {
                    role: part.name().into(),
                    error: Some("no report".into()),
                    ..RoleReport::default()
                },
            };
            reports.push(r);
        }
        reports
    }
}

/// The run's error, if any: the hard timeout, a failed role, or errors the roles reported —
/// their own, not those of roles this run stopped (unless it timed out).
fn check(what: &str, w: &Waited, reports: &[RoleReport], hard: Duration) -> Result<()> {
    let timed_out = w.timed_out();
    let errors: Vec<String> = reports
        .iter()
        .zip(&w.done)
        .filter(|(_, &done)| done || timed_out)
        .filter_map(|(r, _)| r.error.as_ref().map(|e| format!("{}: {e}", r.role)))
        .collect();
    if timed_out {
        bail!(
            "{what}: killed after the hard timeout of {:.0} s; {}",
            hard.as_secs_f64(),
            errors.join("; ")
        );
    }
    if let Some(f) = &w.failed {
        bail!(
            "{what}: {f}{}",
            errors.iter().map(|e| format!("; {e}")).collect::<String>()
        );
    }
    if !errors.is_empty() {
        bail!("{what}: {}", errors.join("; "));
    }
    Ok(())
}

/// Run one loop of `spec` over `transport` as three processes started by `spawn`.
pub fn run_loop(transport: Transport, spec: &LoopSpec, spawn: &Spawn) -> Result<LoopResult> {
    if spec.samples == 0 {
        bail!("--samples must be at least 1");
    }
    let run_id = new_run_id(transport);
    let root = run_root(&run_id, 0)?;
    let scope = RunScope::new(&run_id, &root).map_err(|e| anyhow!("{e}"))?;
    let mut run = Run {
        scope,
        kids: Vec::new(),
    };
    let t0 = Instant::now();
    // Receivers first; each role also waits for its peers, so the order is not load-bearing.
    for part in [Part::Actuator, Part::Controller, Part::Sensor] {
        run.start(part, transport, spec, spawn, &run_id, &root)?;
    }
    let hard = spawn.timeout.unwrap_or_else(|| spec.hard_timeout());
    let waited = run.wait(t0, hard)?;
    run.stop();
    let duration_s = t0.elapsed().as_secs_f64();
    let reports = run.reports();
    check(&format!("{} run {run_id}", transport.name()), &waited, &reports, hard)?;
    let removed = run.scope.cleanup();
    let leftovers = run.scope.leftovers();
    let [sensor, controller, actuator]: [RoleReport; 3] = {
        // Reports are in spawn order: actuator, controller, sensor.
        let mut it = reports.into_iter();
        let a = it.next().unwrap_or_default();
        let c = it.next().unwrap_or_default();
        let s = it.next().unwrap_or_default();
        [s, c, a]
    };
    Ok(LoopResult {
        transport,
        spec: *spec,
        latency: actuator.latency_us.unwrap_or_default(),
        sensor,
        controller,
        actuator,
        duration_s,
        run_id,
        prefix: run.scope.prefix().to_string(),
        removed,
        leftovers,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    const ID: &str = "b4194303u12xffff";

    #[test]
    fn a_run_root_goes_under_tmpdir_when_it_fits_else_under_tmp_else_the_error_names_tmpdir() {
        let short = PathBuf::from("/tmp/k");
        let long = PathBuf::from(format!("/tmp/{}", "d".repeat(40)));
        let tmp = PathBuf::from("/tmp");
        assert_eq!(
            run_root_in(&[short.clone(), tmp.clone()], ID, 0).unwrap(),
            short.join(format!("kb-{ID}"))
        );
        // A TMPDIR too long for the socket paths: /tmp instead (it was refused, naming
        // a --root the bench does not have).
        assert_eq!(
            run_root_in(&[long.clone(), tmp.clone()], ID, 0).unwrap(),
            tmp.join(format!("kb-{ID}"))
        );
        let e = run_root_in(&[long.clone(), long.clone()], ID, 0)
            .unwrap_err()
            .to_string();
        assert!(e.starts_with("TMPDIR: '/tmp/ddd"), "{e}");
        assert!(!e.contains("--root") && e.lines().count() == 1, "{e}");
        // The chosen root leaves room for the run's sockets, as the scope checks them.
        let r = run_root_in(&[long, tmp], ID, 3).unwrap();
        assert!(kairos_link::scope::check_socket_room_with(&r, ID, 3).is_ok());
        // The longest ids this process makes fit under /tmp (a 7-digit pid included, above).
        assert!(run_root_in(&[PathBuf::from("/tmp")], &longest_run_id(), 0).is_ok());
    }
}
