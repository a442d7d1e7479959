//! The loop flags checked and turned into [`LoopOptions`], and the errors of the wire that are
//! the user's.

use std::path::PathBuf;

use anyhow::{anyhow, Result};
use kairos_link::{LinkError, LoopOptions};

use crate::args::LoopArgs;
use crate::error::user_msg;

/// A wire error as the CLI reports it: the user's (exit 2) or the run's.
pub fn link_err(e: LinkError) -> anyhow::Error {
    if is_user_error(&e) {
        user_msg(e.to_string())
    } else {
        anyhow!(e)
    }
}

/// The default root path of iceoryx2's files: this user's own (`/tmp/kairos-<uid>`, so one
/// user cannot squat another's); runs share it, each in a directory of its own.
pub fn default_root() -> PathBuf {
    // SAFETY: geteuid has no failure mode.
    let uid = unsafe { libc::geteuid() };
    std::env::temp_dir().join(format!("kairos-{uid}"))
}

/// The default `--speed` of a loop of `t_end_s` plant seconds: a demo's two runs (the
/// trigger's, the periodic baseline) in about 15 s of wall time, never slower than real time.
/// A role started by hand takes the same, so that hand-started roles run as the demo's do.
pub fn default_speed(t_end_s: f64) -> f64 {
    (2.0 * t_end_s / 14.0).max(1.0)
}

/// The longest wall time a realtime run may take: 30 days. A slower `--speed` (say 1e-300)
/// would make a run nobody can wait for, and its deadlines overflow the clock.
pub const MAX_WALL_S: f64 = 30.0 * 86_400.0;

/// Check the loop flags of a run of `t_end_s` plant seconds; [`default_speed`] applies when
/// `--speed` is not given.
pub fn loop_options(lp: &LoopArgs, t_end_s: f64) -> Result<LoopOptions> {
    let speed = lp.speed.unwrap_or(default_speed(t_end_s));
    if !(speed.is_finite() && speed > 0.0 && speed <= 1e4) {
        return Err(user_msg(format!(
            "--speed: must be in (0, 1e4], got {}",
            kairos_core::error::shown(speed)
        )));
    }
    let wall_s = t_end_s / speed;
    if lp.clock == kairos_link::ClockMode::Realtime && (wall_s.is_nan() || wall_s > MAX_WALL_S) {
        return Err(user_msg(format!(
            "--speed: a realtime run of {t_end_s:.3e} plant seconds at {speed:e}x takes {wall_s:.3e} s of wall time, at most {MAX_WALL_S:e} (30 days)"
        )));
    }
    for (name, v) in [
        ("--startup-timeout", lp.startup_timeout),
        ("--peer-timeout", lp.peer_timeout),
    ] {
        // At least 1 ms: a shorter one is zero once it is a Duration's whole nanoseconds.
        if !(v.is_finite() && (1e-3..=3600.0).contains(&v)) {
            return Err(user_msg(format!("{name}: must be in [0.001, 3600] s, got {v:e}")));
        }
    }
    if !(lp.margin_ms.is_finite() && (1.0..=60_000.0).contains(&lp.margin_ms)) {
        return Err(user_msg(format!(
            "--margin-ms: must be in [1, 60000] ms, got {}",
            kairos_core::error::shown(lp.margin_ms)
        )));
    }
    let o = LoopOptions {
        clock: lp.clock,
        speed,
        startup_timeout: kairos_link::clock::secs(lp.startup_timeout),
        peer_timeout: kairos_link::clock::secs(lp.peer_timeout),
        margin: kairos_link::clock::secs(lp.margin_ms * 1e-3),
        safe: lp.safe,
        checkpoint: lp.checkpoint,
        resume: lp.resume,
        supervised: lp.supervised,
        restarts: false,
        prewake: lp.prewake,
        prewake_budget: lp
            .prewake_budget
            .map_or(kairos_link::prewake::DEFAULT_BUDGET, |pct| pct / 100.0),
        trace: false,
        rt: lp.rt,
    };
    o.validate().map_err(user_msg)?;
    if let Some(p) = o.rt {
        // Before anything starts: may this process's roles run at that priority at all?
        kairos_link::os::may_fifo(p).map_err(|e| user_msg(format!("--rt: {e}")))?;
    }
    Ok(o)
}

/// A role's error that is the user's (bad run id, root, a foreign peer, a taken role, a
/// peer on another configuration).
pub fn is_user_error(e: &LinkError) -> bool {
    matches!(
        e,
        LinkError::BadRunId(_)
            | LinkError::BadRoot(_)
            | LinkError::Incompatible { .. }
            | LinkError::Taken { .. }
            | LinkError::Mismatch { .. }
            | LinkError::InProgress { .. }
    )
}
