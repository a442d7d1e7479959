//! The loop modes of `kairos bench`: the real three-process kairos loop (`kairos demo`, one
//! trigger, no baseline) per mode, end to end (sensor publish → actuator apply), with wake
//! jitter, CPU per process and message counts — measured in the same invocation as the floors.

use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

use anyhow::{bail, Context, Result};
use serde_json::{json, Value};

/// One mode: a name and the `kairos demo` flags that make it.
#[derive(Debug, Clone)]
pub struct Mode {
    /// Key in `modes`.
    pub name: &'static str,
    /// Extra `demo` flags.
    pub flags: &'static [&'static str],
}

/// The modes measured by default.
pub const MODES: &[Mode] = &[
    Mode {
        name: "periodic",
        flags: &["--trigger", "periodic"],
    },
    Mode {
        name: "paper",
        flags: &["--trigger", "paper"],
    },
    Mode {
        name: "predictive",
        flags: &["--trigger", "predictive", "--critic", "pi"],
    },
    // Schedule-aware wake-up on the 50 ms periodic loop (the most samples to measure).
    Mode {
        name: "prewake",
        flags: &["--trigger", "periodic", "--prewake"],
    },
    Mode {
        name: "prewake-paper",
        flags: &["--trigger", "paper", "--prewake"],
    },
    // The same with the processes pinned (`layout` in the JSON says where each ran).
    Mode {
        name: "prewake-pin",
        flags: &["--trigger", "periodic", "--prewake", "--pin"],
    },
    // A 1 kHz loop, where the margin the wake-ups need is a larger share of the period: with
    // the default budget (2 % of each interval) and with 10 % (docs/tails.md).
    Mode {
        name: "prewake-1ms",
        flags: &["--trigger", "periodic", "--period", "0.001", "--prewake"],
    },
    Mode {
        name: "prewake-1ms-b10",
        flags: &[
            "--trigger",
            "periodic",
            "--period",
            "0.001",
            "--prewake",
            "--prewake-budget",
            "10",
        ],
    },
    // The same loops with every role's loop thread at SCHED_FIFO 80 (`--rt`), against the
    // timer floor at that priority (docs/tails.md, "Real-time priority"); skipped where the
    // process may not.
    Mode {
        name: "periodic-rt",
        flags: &["--trigger", "periodic", "--rt"],
    },
    Mode {
        name: "paper-rt",
        flags: &["--trigger", "paper", "--rt"],
    },
    Mode {
        name: "prewake-rt",
        flags: &["--trigger", "periodic", "--prewake", "--rt"],
    },
    Mode {
        name: "prewake-1ms-rt",
        flags: &["--trigger", "periodic", "--period", "0.001", "--prewake", "--rt"],
    },
];

/// Whether a mode runs at a real-time priority.
pub fn is_rt(mode: &str) -> bool {
    MODES
        .iter()
        .find(|m| m.name == mode)
        .is_some_and(|m| m.flags.contains(&"--rt"))
}

/// The interval of a mode's loop, ms (its `--period`; the demo's default is 50 ms).
pub fn interval_ms(mode: &str) -> f64 {
    let flags = MODES.iter().find(|m| m.name == mode).map_or(&[][..], |m| m.flags);
    flags
        .iter()
        .position(|f| *f == "--period")
        .and_then(|i| flags.get(i + 1))
        .and_then(|v| v.parse::<f64>().ok())
        .map_or(50.0, |s| s * 1e3)
}

/// The longest run id [`run_mode`] gives a mode's demo (for checking the room up front).
pub const LONGEST_RUN_ID: &str = "b99999m99";

/// A directory removed (when empty) on drop.
struct RemoveDir(PathBuf);

impl Drop for RemoveDir {
    fn drop(&mut self) {
        let _ = std::fs::remove_dir(&self.0);
    }
}

/// Run one mode for `t_end_s` plant seconds at real time (speed 1).
pub fn run_mode(exe: &Path, mode: &Mode, t_end_s: f64, tag: &str) -> Result<Value> {
    let run_id = format!("b{}{}", std::process::id() % 100_000, tag);
    // A root of the bench's choosing (the demo's default, under $TMPDIR, may not fit); the
    // demo creates it and leaves it, empty, for the bench to remove.
    let root = RemoveDir(crate::procs::run_root(&run_id, 3)?);
    let t0 = Instant::now();
    let mut child = Command::new(exe)
        .args(["demo", "--json", "--no-baseline", "--speed", "1", "--run-id", &run_id])
        .arg("--root")
        .arg(&root.0)
        .args(["--t-end", &t_end_s.to_string()])
        .args(mode.flags)
        .stdin(Stdio::null())
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .with_context(|| format!("cannot start the {} mode", mode.name))?;
    let hard = kairos_link::clock::secs(t_end_s + 60.0);
    loop {
        if child.try_wait()?.is_some() {
            break;
        }
        if t0.elapsed() > hard {
            let _ = child.kill();
            let _ = child.wait();
            bail!("mode {} timed out after {:.0} s", mode.name, hard.as_secs_f64());
        }
        std::thread::sleep(Duration::from_millis(100));
    }
    let out = child.wait_with_output()?;
    let v: Value = serde_json::from_slice(&out.stdout)
        .with_context(|| format!("mode {}: {}", mode.name, String::from_utf8_lossy(&out.stderr)))?;
    Ok(json!({
        "trigger": v["trigger"],
        "flags": mode.flags,
        "samples": v["samples"],
        "latency_us": v["latency_us"],
        "wake_jitter_us": v["wake_jitter_us"],
        "cpu_s": v["cpu_s"],
        "messages": v["messages"],
        "lost": v["lost"],
        "sensor_wakeups": v["sensor_wakeups"],
        "prewake": v["prewake"],
        "tail": v["tail"],
        "critic_prepared": v["critic_prepared"],
        "controller_step_us": v["controller_step_us"],
        "hop1_us": v["hop1_us"],
        "hop2_us": v["hop2_us"],
        "layout": v["layout"],
        "status": v["status"],
        "duration_s": v["duration_s"],
        "t_end_s": t_end_s,
    }))
}
