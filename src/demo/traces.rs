//! `demo --out`: the traces of each run, as `kairos sim --out` writes them. With
//! `LoopOptions::trace` the actuator appends its state rows (`trace.csv`) and the controller
//! its samples (`samples.csv`) to files in the run's directory (`RunScope::trace_path`, with
//! the CSV lines of `kairos_core::trace`); the demo takes them from there before the run's
//! cleanup and writes them, with a `report.json` in `sim`'s form, into DIR: the run as
//! `trace.csv`, `samples.csv`, `report.json`, the periodic baseline as `periodic_*`
//! (docs/traces.md).

use std::path::Path;

use anyhow::Result;
use kairos_core::sim::SimReport;
use kairos_core::{trace, Setup};
use kairos_link::RunScope;

use super::report::RunReport;

/// A run's trace files as its roles wrote them (None: the role wrote none).
#[derive(Debug, Default)]
pub struct RunTraces {
    /// The actuator's `trace.csv`.
    pub states: Option<String>,
    /// The controller's `samples.csv`.
    pub samples: Option<String>,
    /// The actuator's `cycles.csv` (realtime: each cycle's stamps and waits).
    pub cycles: Option<String>,
}

/// Take the run's trace files out of its directory (they are removed, so the run's count of
/// files it left stays what it was without `--out`).
pub fn collect(scope: &RunScope) -> RunTraces {
    let take = |file: &str| {
        let path = scope.trace_path(file);
        let text = std::fs::read_to_string(&path).ok();
        let _ = std::fs::remove_file(&path);
        text
    };
    RunTraces {
        states: take("trace.csv"),
        samples: take("samples.csv"),
        cycles: take("cycles.csv"),
    }
}

/// Write one run's `[TAG_]trace.csv`, `[TAG_]samples.csv`, `[TAG_]report.json` and, in
/// realtime, `[TAG_]cycles.csv` into `dir` (a role that wrote no rows leaves its file with the
/// header only).
pub fn write(dir: &Path, tag: &str, setup: &Setup, r: &RunReport, t: &RunTraces) -> Result<()> {
    let (n, m, l) = (setup.plant.n, setup.plant.m, setup.basis.len());
    let states = t.states.clone().unwrap_or_else(|| trace::trace_header(n, m));
    let samples = t.samples.clone().unwrap_or_else(|| trace::samples_header(n, m, l));
    let report = crate::report::sim_json(setup, &sim_form(r));
    crate::report::write_run(dir, tag, &states, &samples, &report)?;
    // Realtime only (the virtual clock has no cycles in wall time): each cycle's stamps and
    // waits (actuator/src/tail.rs).
    if let Some(c) = t.cycles.as_ref().filter(|_| r.tail.is_some()) {
        let name = if tag.is_empty() {
            "cycles.csv".to_string()
        } else {
            format!("{tag}_cycles.csv")
        };
        std::fs::write(dir.join(name), c)?;
    }
    Ok(())
}

/// The run's report in the form of `kairos sim`'s (what `kairos plot` reads), from what the
/// roles measured; a virtual-clock run's equals `sim`'s on the same flags.
fn sim_form(r: &RunReport) -> SimReport {
    SimReport {
        samples: r.samples.unwrap_or(0),
        interval_min_s: r.interval_min_s,
        interval_max_s: r.interval_max_s,
        interval_mean_s: r.interval_mean_s,
        settling_time_s: r.settling_time_s,
        cost: r.cost.unwrap_or(f64::NAN),
        weights: r.weights.clone(),
        final_state: r.final_state.clone().unwrap_or_default(),
        trajectory_hash: r.trajectory_hash.clone().unwrap_or_default(),
        status: r.status.clone(),
        zeno_at_s: r.zeno_at_s,
        status_reason: r.diverged_reason.clone(),
        diverged_at_s: r.diverged_at_s,
        diverged_reason: r.diverged_reason.clone(),
        settled: r.settled,
        guard_wakeups: r.guard_wakeups,
        pushes: r.pushes.clone(),
        critic_updates: r.critic_updates.unwrap_or(0),
        identification: r.identification.clone(),
        traces: None,
    }
}
