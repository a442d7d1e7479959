//! One measured loop as three real processes: the current binary re-executed as
//! `… bench --role sensor|controller|actuator --transport …`, each run under its own
//! [`RunScope`] (unique run id, its own root under the temp dir), a hard timeout on the
//! children, every child reaped and the run's files removed on every path out.

use std::ffi::OsString;
use std::io::{Read, Write};
use std::path::PathBuf;
use std::process::{Child, Command as Proc, ExitCode, Stdio};
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::time::{Duration, Instant};

use anyhow::{anyhow, bail, Context, Result};
use kairos_link::clock::{cpu_time_s, now_ns, sleep_until_ns};
use kairos_link::payload::{Command, Sample};
use kairos_link::stats::{DurationHistogram, Percentiles};
use kairos_link::RunScope;
use serde::{Deserialize, Serialize};
use serde_json::{json, Value};

use crate::{BenchArgs, Part, Transport};

/// How often the sensor publishes and how many samples a run counts.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct LoopSpec {
    /// Samples measured.
    pub samples: u64,
    /// Samples sent first and not measured (first page faults, connections).
    pub warmup: u64,
    /// Interval between the sensor's samples (absolute deadlines), ms.
    pub interval_ms: f64,
}

impl LoopSpec {
    /// The sensor's k-th sample of a measured loop: the pendulum's x0, stamped now (the
    /// first `warmup` flagged as not measured). Shared by every transport.
    pub fn probe_sample(&self, k: u64) -> Sample {
        let mut s = Sample::zeroed();
        s.t_wake_ns = now_ns();
        s.seq = k;
        s.step = k;
        s.t_s = k as f64 * self.interval_ms * 1e-3;
        s.x[0] = 1.0;
        s.x[1] = -1.0;
        s.n = 2;
        s.flags = u32::from(k < self.warmup);
        s.t_pub_ns = now_ns();
        s
    }

    /// The sensor's side of every transport: sleep to each absolute deadline (the first one
    /// interval from now), hand probe sample k to `send`, count it in `rep.sent`.
    pub fn pace(&self, rep: &mut RoleReport, mut send: impl FnMut(u64, Sample) -> Result<()>) -> Result<()> {
        let (total, step) = (self.total(), self.interval_ns());
        let t0 = now_ns() + step;
        for k in 0..total {
            if stop_requested() {
                bail!("stopped after {k} of {total} samples");
            }
            sleep_until_ns(t0 + k * step);
            send(k, self.probe_sample(k))?;
            rep.sent += 1;
        }
        Ok(())
    }

    /// Samples sent in all.
    pub fn total(&self) -> u64 {
        self.warmup + self.samples
    }
    /// The interval, ns.
    pub fn interval_ns(&self) -> u64 {
        (self.interval_ms * 1e6).round().max(1.0) as u64
    }
    /// How long the sensor publishes.
    pub fn expected(&self) -> Duration {
        Duration::from_nanos(self.interval_ns().saturating_mul(self.total()))
    }
    /// How long the peers may take to connect.
    pub fn startup_timeout(&self) -> Duration {
        Duration::from_secs(15)
    }
    /// How long a receiver waits for the next message once the run is going.
    pub fn idle_timeout(&self) -> Duration {
        Duration::from_secs(5).max(Duration::from_nanos(self.interval_ns().saturating_mul(50)))
    }
    /// When the parent kills the children: start-up, the run, and a quarter of it to spare.
    pub fn hard_timeout(&self) -> Duration {
        self.startup_timeout() + self.idle_timeout() + self.expected().mul_f64(1.25) + Duration::from_secs(10)
    }
}

/// What one role process reports (one JSON line on its stdout).
#[derive(Debug, Clone, Default, Serialize, Deserialize)]
pub struct RoleReport {
    /// sensor | controller | actuator.
    pub role: String,
    /// Messages sent (the sensor's samples, the controller's commands).
    pub sent: u64,
    /// Messages received.
    pub received: u64,
    /// Messages whose seq was not the one expected next (the actuator; 0 on a sound wire).
    pub out_of_order: u64,
    /// First publish → final receive over the measured samples (the actuator).
    pub latency_us: Option<Percentiles>,
    /// Sensor publish → controller publish (hop 1 and the forward), the actuator.
    pub first_hop_us: Option<Percentiles>,
    /// Controller publish → actuator receive (hop 2), the actuator.
    pub second_hop_us: Option<Percentiles>,
    /// CPU time of the process (user + system), s.
    pub cpu_s: f64,
    /// Why the role gave up.
    pub error: Option<String>,
}

/// The actuator's measurement: every command counted and checked for order, the measured
/// ones (past the warm-up) timed end to end and per hop.
pub(crate) struct Meter {
    warmup: u64,
    next: u64,
    received: u64,
    out_of_order: u64,
    total: DurationHistogram,
    first: DurationHistogram,
    second: DurationHistogram,
}

impl Meter {
    pub(crate) fn new(warmup: u64) -> Meter {
        Meter {
            warmup,
            next: 0,
            received: 0,
            out_of_order: 0,
            total: DurationHistogram::default(),
            first: DurationHistogram::default(),
            second: DurationHistogram::default(),
        }
    }

    /// A command received at `t_ns`.
    #[inline]
    pub(crate) fn record(&mut self, c: &Command, t_ns: u64) {
        self.received += 1;
        if c.seq != self.next {
            self.out_of_order += 1;
        }
        self.next = c.seq + 1;
        if c.seq >= self.warmup {
            self.total.record_diff_ns(t_ns, c.t_sample_pub_ns);
            self.first.record_diff_ns(c.t_pub_ns, c.t_sample_pub_ns);
            self.second.record_diff_ns(t_ns, c.t_pub_ns);
        }
    }

    pub(crate) fn received(&self) -> u64 {
        self.received
    }

    pub(crate) fn report(&self, rep: &mut RoleReport) {
        rep.received = self.received;
        rep.out_of_order = self.out_of_order;
        rep.latency_us = Some(self.total.percentiles());
        rep.first_hop_us = Some(self.first.percentiles());
        rep.second_hop_us = Some(self.second.percentiles());
    }
}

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

    /// The run as JSON: `latency_us` (SPEC section 4 keys) with how it was taken.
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

/// The run's root, its own directory under the temp dir (kept short: iceoryx2's event
/// sockets and ours live there, and a Unix socket path has at most 107 bytes).
fn run_root(run_id: &str) -> PathBuf {
    std::env::temp_dir().join(format!("kairos-bench-{run_id}"))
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
    }
}

/// Run one loop of `spec` over `transport` as three processes started by `spawn`.
pub fn run_loop(transport: Transport, spec: &LoopSpec, spawn: &Spawn) -> Result<LoopResult> {
    if spec.samples == 0 {
        bail!("--samples must be at least 1");
    }
    let run_id = new_run_id(transport);
    let root = run_root(&run_id);
    let scope = RunScope::new(&run_id, &root).map_err(|e| anyhow!("{e}"))?;
    let mut run = Run {
        scope,
        kids: Vec::new(),
    };
    let t0 = Instant::now();
    // Receivers first; each role also waits for its peers, so the order is not load-bearing.
    for part in [Part::Actuator, Part::Controller, Part::Sensor] {
        let child = Proc::new(&spawn.exe)
            .args(&spawn.args)
            .args([
                "--role",
                part.name(),
                "--transport",
                transport.name(),
                "--run-id",
                &run_id,
            ])
            .arg("--root")
            .arg(&root)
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
        run.kids.push((part, child));
    }

    // Wait for all three; a failed role or the hard timeout ends the others at once.
    let hard = spawn.timeout.unwrap_or_else(|| spec.hard_timeout());
    let mut done = [false; 3];
    let mut failed: Option<String> = None;
    while done.iter().any(|d| !d) {
        for (i, (part, c)) in run.kids.iter_mut().enumerate() {
            if !done[i] {
                if let Some(st) = c.try_wait()? {
                    done[i] = true;
                    if !st.success() && failed.is_none() {
                        failed = Some(format!("{} exited with {st}", part.name()));
                    }
                }
            }
        }
        if failed.is_some() || t0.elapsed() > hard {
            break;
        }
        // Seldom: each wake-up of this process takes a core from the roles for a moment.
        std::thread::sleep(Duration::from_millis(100));
    }
    let timed_out = done.iter().any(|d| !d) && failed.is_none();
    // Whatever still runs is stopped: its stdin closes (it ends its loop and removes its
    // files), and after a second it is killed. Then every child is reaped.
    let stopped: Vec<bool> = done.iter().map(|d| !d).collect();
    for (_, c) in &mut run.kids {
        drop(c.stdin.take());
    }
    let grace = Instant::now();
    while grace.elapsed() < Duration::from_secs(1) && run.kids.iter_mut().any(|(_, c)| matches!(c.try_wait(), Ok(None)))
    {
        std::thread::sleep(Duration::from_millis(10));
    }
    for (_, c) in &mut run.kids {
        if matches!(c.try_wait(), Ok(None)) {
            let _ = c.kill();
        }
        let _ = c.wait();
    }
    let duration_s = t0.elapsed().as_secs_f64();

    let mut reports = Vec::new();
    for (part, c) in &mut run.kids {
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
    // The roles' own errors, not those of roles this run stopped (unless it timed out).
    let errors: Vec<String> = reports
        .iter()
        .zip(&stopped)
        .filter(|(_, &s)| !s || timed_out)
        .filter_map(|(r, _)| r.error.as_ref().map(|e| format!("{}: {e}", r.role)))
        .collect();
    let what = format!("{} run {run_id}", transport.name());
    if timed_out {
        bail!(
            "{what}: killed after the hard timeout of {:.0} s; {}",
            hard.as_secs_f64(),
            errors.join("; ")
        );
    }
    if let Some(f) = failed {
        bail!(
            "{what}: {f}{}",
            errors.iter().map(|e| format!("; {e}")).collect::<String>()
        );
    }
    if !errors.is_empty() {
        bail!("{what}: {}", errors.join("; "));
    }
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

static STOP: AtomicBool = AtomicBool::new(false);

/// Set when this role's parent is gone (its stdin closed) or wants the run to end: the
/// role's loops check it and end, so nothing spins on after a killed or interrupted bench.
pub(crate) fn stop_requested() -> bool {
    STOP.load(Ordering::Relaxed)
}

fn watch_parent() {
    std::thread::spawn(|| {
        let mut b = [0u8; 64];
        let mut stdin = std::io::stdin();
        while matches!(stdin.read(&mut b), Ok(n) if n > 0) {}
        STOP.store(true, Ordering::Relaxed);
    });
}

/// The hidden `bench --role …` entry: run one role, print its report as one JSON line.
pub(crate) fn role_main(args: &BenchArgs, part: Part) -> Result<ExitCode> {
    let transport = args.transport.ok_or_else(|| anyhow!("--role needs --transport"))?;
    let run_id = args.run_id.as_deref().ok_or_else(|| anyhow!("--role needs --run-id"))?;
    let root = args.root.as_deref().ok_or_else(|| anyhow!("--role needs --root"))?;
    let spec = LoopSpec {
        samples: args.samples.unwrap_or(1),
        warmup: args.warmup,
        interval_ms: args.interval_ms.unwrap_or(50.0),
    };
    let mut report = RoleReport {
        role: part.name().into(),
        ..RoleReport::default()
    };
    watch_parent();
    let r = RunScope::new(run_id, root)
        .map_err(|e| anyhow!("{e}"))
        .and_then(|scope| {
            let r = match transport {
                Transport::Event => crate::floor::role(part, false, &scope, &spec, &mut report),
                Transport::Spin => crate::floor::role(part, true, &scope, &spec, &mut report),
                Transport::Uds => crate::uds::role(part, &scope, &spec, &mut report),
            };
            // The parent is gone (or ending the run): no one else may remove the run's files.
            if stop_requested() {
                scope.cleanup();
            }
            r
        });
    if let Err(e) = r {
        report.error = Some(format!("{e:#}"));
    }
    report.cpu_s = cpu_time_s();
    // The parent may be gone: a closed stdout is no reason to panic.
    let mut out = std::io::stdout().lock();
    let _ = writeln!(out, "{}", serde_json::to_string(&report)?).and_then(|()| out.flush());
    Ok(if report.error.is_some() {
        ExitCode::from(1)
    } else {
        ExitCode::SUCCESS
    })
}
