//! `kairos demo`'s progress bar. The demo itself (both runs, the supervisor, the table) is
//! [`crate::demo`], which prints its own header and table and has no progress hook.

use std::process::ExitCode;
use std::time::{Duration, Instant};

use anyhow::Result;
use indicatif::ProgressStyle;
use kairos_link::ClockMode;

use super::progress::progress;
use crate::args::{LoopArgs, RunArgs};

/// Run `f` (the demo) under a timed progress bar: it fills over the two runs' plant time at
/// the demo's speed (a lower bound on their wall time with the realtime clock) and clears
/// itself before the table can appear. No bar with the virtual clock, whose lockstep runs take
/// as long as the machine needs.
pub fn with_progress(
    run: &RunArgs,
    lp: &LoopArgs,
    json: bool,
    f: impl FnOnce() -> Result<ExitCode>,
) -> Result<ExitCode> {
    let plant_t_end_s = || {
        kairos_core::Plant::load(&run.model.plant)
            .ok()
            .map(|p| p.defaults.t_end_s)
    };
    let t_end_s = run.t_end.or_else(plant_t_end_s);
    let (Some(t_end_s), ClockMode::Realtime) = (t_end_s, lp.clock) else {
        return f();
    };
    let speed = lp.speed.unwrap_or(crate::options::default_speed(t_end_s));
    let total_s = 2.0 * t_end_s / speed;
    if !(total_s.is_finite() && total_s > 1.0) {
        return f();
    }
    let total_ms = (total_s * 1000.0) as u64;
    let bar = progress(Some(total_ms), "demo: self-triggered, then periodic", json);
    if let Ok(style) = ProgressStyle::with_template("{spinner} {msg} [{bar:30}] {percent:>3}%  {elapsed}") {
        bar.set_style(style.progress_chars("=> "));
    }
    let weak = bar.downgrade();
    let t0 = Instant::now();
    std::thread::spawn(move || loop {
        std::thread::sleep(Duration::from_millis(100));
        let Some(b) = weak.upgrade() else { break };
        if b.is_finished() {
            break;
        }
        let ms = t0.elapsed().as_millis() as u64;
        if ms * 100 >= total_ms * 97 {
            b.finish_and_clear();
            break;
        }
        b.set_position(ms);
    });
    let res = f();
    bar.finish_and_clear();
    res
}
