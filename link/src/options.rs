//! What every loop process is configured by besides the run itself: its clock, its fault
//! margins, checkpointing and supervision, the wake-up strategy.

use std::time::Duration;

use serde::{Deserialize, Serialize};

use crate::clock::{Clock, Monotonic, Virtual};

/// How plant time relates to wall time.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, clap::ValueEnum)]
#[serde(rename_all = "lowercase")]
pub enum ClockMode {
    /// Plant time runs with CLOCK_MONOTONIC, scaled by `speed`.
    Realtime,
    /// Lockstep: the sensor's ticks advance the plant exactly to each instant.
    Virtual,
}

impl ClockMode {
    /// The name on the CLI and in reports.
    pub fn name(self) -> &'static str {
        match self {
            ClockMode::Realtime => "realtime",
            ClockMode::Virtual => "virtual",
        }
    }
}

/// What the actuator applies when commands stop coming.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, clap::ValueEnum)]
#[serde(rename_all = "lowercase")]
pub enum SafeMode {
    /// u = 0.
    Zero,
    /// Keep the last u.
    Hold,
}

impl SafeMode {
    /// The name on the CLI and in reports.
    pub fn name(self) -> &'static str {
        match self {
            SafeMode::Zero => "zero",
            SafeMode::Hold => "hold",
        }
    }
}

/// Options every loop process shares.
#[derive(Debug, Clone, Copy, Serialize, Deserialize)]
pub struct LoopOptions {
    /// How late (wall time) a due message may be before its absence counts as a fault.
    pub margin: Duration,
    /// What the actuator applies in its safe state.
    pub safe: SafeMode,
    /// Write checkpoints (so a restarted process can resume) and resume from them.
    pub checkpoint: bool,
    /// This process replaces one that died: resume from its checkpoint.
    pub resume: bool,
    /// Dead processes are restarted by a supervisor: a peer leaving is not the end of the run.
    pub supervised: bool,
    /// The supervisor restarts a dead role (`--restart on-failure`): a peer that left early may
    /// come back (a supervised run with `--restart never` only reports the death).
    #[serde(default)]
    pub restarts: bool,
    /// Controller and actuator sleep to just before the next message is due and spin for it;
    /// the sensor wakes ahead of t_k and spins to it (realtime, scheduled triggers).
    pub prewake: bool,
    /// The pre-wake's spin budget: a share of each interval the wake-ahead margin is capped at.
    #[serde(default = "default_budget")]
    pub prewake_budget: f64,
    /// Realtime or virtual.
    pub clock: ClockMode,
    /// Plant seconds per wall second (realtime).
    pub speed: f64,
    /// How long to wait for peers at start-up.
    pub startup_timeout: Duration,
    /// How long a process waits for an expected message before it gives up (wall time).
    pub peer_timeout: Duration,
    /// Record the run's traces (the demo's `--out`): the actuator its state rows, the
    /// controller its samples, into files of the run's directory ([`RunScope::trace_path`])
    /// that the demo collects before the run's cleanup. Default off.
    ///
    /// [`RunScope::trace_path`]: crate::RunScope::trace_path
    #[serde(default)]
    pub trace: bool,
    /// `--rt PRIO`: each role's loop thread at SCHED_FIFO PRIO, its memory locked, timer
    /// slack 1 ns (link/src/os.rs `enter_realtime`); None: normal priority.
    #[serde(default)]
    pub rt: Option<i32>,
}

fn default_budget() -> f64 {
    crate::prewake::DEFAULT_BUDGET
}

impl LoopOptions {
    /// Check the options (as the CLI flags are checked, and a supervisor's serialized options
    /// too): the error names the flag.
    pub fn validate(&self) -> Result<(), String> {
        let s = self.speed;
        if !(s.is_finite() && s > 0.0 && s <= 1e4) {
            return Err(format!(
                "--speed: must be in (0, 1e4], got {}",
                kairos_core::error::shown(s)
            ));
        }
        for (name, v) in [
            ("--startup-timeout", self.startup_timeout),
            ("--peer-timeout", self.peer_timeout),
        ] {
            if v.is_zero() || v > Duration::from_secs(3600) {
                return Err(format!("{name}: must be in (0, 3600] s, got {}", v.as_secs_f64()));
            }
        }
        let m = self.margin.as_secs_f64() * 1e3;
        if !(1.0..=60_000.0).contains(&m) {
            return Err(format!(
                "--margin-ms: must be in [1, 60000] ms, got {}",
                kairos_core::error::shown(m)
            ));
        }
        let b = self.prewake_budget * 100.0;
        if !(b.is_finite() && b > 0.0 && b <= 50.0) {
            return Err(format!(
                "--prewake-budget: must be in (0, 50] % of the interval, got {}",
                kairos_core::error::shown(b)
            ));
        }
        if let Some(p) = self.rt {
            if !(1..=99).contains(&p) {
                return Err(format!("--rt: a SCHED_FIFO priority in 1..=99, got {p}"));
            }
            if self.clock == ClockMode::Virtual {
                return Err("--rt: needs --clock realtime (the virtual clock has no deadlines to meet)".into());
            }
        }
        if self.prewake && self.clock == ClockMode::Virtual {
            return Err(
                "--prewake: needs --clock realtime (the virtual clock has no wall deadlines to wake ahead of)".into(),
            );
        }
        Ok(())
    }

    /// The run's clock, not yet anchored (the roles anchor it at the first sample).
    pub fn make_clock(&self) -> Box<dyn Clock> {
        match self.clock {
            ClockMode::Realtime => Box::new(Monotonic::new(self.speed)),
            ClockMode::Virtual => Box::new(Virtual::default()),
        }
    }

    /// Whether pre-wake applies: asked for, and plant time has wall deadlines to wake to.
    pub fn prewake_on(&self, clock: &dyn Clock) -> bool {
        self.prewake && !clock.lockstep()
    }

    /// The margin in plant seconds (a wall span at the clock's speed).
    pub fn margin_plant_s(&self) -> f64 {
        self.margin.as_secs_f64() * self.speed
    }
}
