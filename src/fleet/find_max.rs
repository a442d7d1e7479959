//! `kairos fleet --find-max`: the largest fleet that holds — every loop's commands within
//! their deadlines, the pooled p99 within `--max-p99-ms`, nothing lost, every process ending
//! well — for the chosen trigger and for periodic at the same period. Doubling from one loop
//! to the first that fails, then bisection to within 1/16 of the answer; each probe is a
//! fleet run of its own (no baseline).

use std::process::ExitCode;

use anyhow::Result;
use kairos_core::trigger::TriggerKind;
use serde::Serialize;

use super::report::FleetReport;
use super::{run, FleetArgs, Plan};
use crate::args::{LoopArgs, RunArgs};
use crate::error::user_msg;
use crate::options::link_err;

/// One probe of the search.
#[derive(Debug, Clone, Serialize)]
pub struct Probe {
    /// The trigger.
    pub trigger: String,
    /// Loops.
    pub loops: usize,
    /// Whether it held.
    pub held: bool,
    /// Why not.
    pub why: Option<String>,
    /// Deadline misses.
    pub deadline_misses: u64,
    /// Pooled latency p99, µs.
    pub p99_us: Option<f64>,
    /// Pooled latency max, µs.
    pub max_us: Option<f64>,
    /// Messages per second.
    pub messages_per_s: f64,
    /// The busiest controller process's busy share.
    pub controller_busy: Option<f64>,
    /// Loop CPU of sensors, controllers, actuators, s.
    pub cpu_s: [f64; 3],
    /// Wall time of the probe, s.
    pub duration_s: f64,
}

/// The largest fleets.
#[derive(Debug, Clone, Serialize)]
pub struct MaxLoops {
    /// The chosen trigger's.
    pub self_triggered: usize,
    /// Periodic's.
    pub periodic: usize,
    /// The period, plant s.
    pub period_s: f64,
    /// The ratio self_triggered / periodic.
    pub ratio: Option<f64>,
}

/// What `--find-max` prints.
#[derive(Debug, Clone, Serialize)]
pub struct FindMax {
    /// The answer.
    pub max_loops: MaxLoops,
    /// The trigger searched beside periodic.
    pub trigger: String,
    /// Why each search stopped where it did (the first probe that did not hold, or the
    /// ceiling).
    pub stopped: [String; 2],
    /// The search's ceiling and what set it.
    pub ceiling: (usize, String),
    /// The bound on the pooled p99, ms (absolute: `--max-p99-ms`).
    pub max_p99_ms: f64,
    /// The bound each search used: absolute, or relative to one loop alone.
    pub bound: Bound,
    /// Plant seconds per wall second.
    pub speed: f64,
    /// Plant seconds each probe ran.
    pub t_end_s: f64,
    /// Every probe, in order.
    pub probes: Vec<Probe>,
    /// "ok", or "interrupted": a signal stopped the search, and `max_loops` are the largest
    /// fleets that held among the probes that finished (a search not started is 0, its
    /// `stopped` says so; the ratio is null).
    pub status: String,
}

/// The latency bound of a search: `--max-p99-ms`, or `--max-p99-over-alone K` × the p99 of
/// one loop alone (the search's first probe), per trigger [self-triggered, periodic].
#[derive(Debug, Clone, Serialize)]
pub struct Bound {
    /// "absolute" or "relative".
    pub kind: String,
    /// K (relative).
    pub multiple: Option<f64>,
    /// One loop's pooled p99 alone, µs (relative; null where that probe did not hold).
    pub alone_p99_us: [Option<f64>; 2],
    /// The bound the search used, µs.
    pub max_p99_us: [Option<f64>; 2],
}

/// Why a fleet did not hold (None: it held).
fn verdict(r: &FleetReport, max_p99_us: f64) -> Option<String> {
    if r.status != "ok" {
        return Some(format!(
            "{}: {}",
            r.status,
            r.errors.first().map_or("no message", String::as_str)
        ));
    }
    if r.deadline_misses > 0 {
        return Some(format!("{} deadline misses", r.deadline_misses));
    }
    if r.lost {
        return Some("messages lost".into());
    }
    match r.latency_us.map(|l| l.p99) {
        Some(p) if p > max_p99_us => Some(format!("pooled p99 {:.0} µs > {:.0} µs", p, max_p99_us)),
        None => Some("no latency measured".into()),
        _ => None,
    }
}

fn probe(r: &FleetReport, why: Option<String>) -> Probe {
    Probe {
        trigger: r.trigger.clone(),
        loops: r.loops,
        held: why.is_none(),
        why,
        deadline_misses: r.deadline_misses,
        p99_us: r.latency_us.map(|l| l.p99),
        max_us: r.latency_us.map(|l| l.max),
        messages_per_s: r.messages_per_s,
        controller_busy: r.controller_busy,
        cpu_s: [r.cpu_s.sensor, r.cpu_s.controller, r.cpu_s.actuator],
        duration_s: r.duration_s,
    }
}

/// Search one trigger's largest fleet; returns it and why the search stopped there.
fn search(
    plan: &Plan,
    periodic: bool,
    fa: &FleetArgs,
    seed: u64,
    ceiling: usize,
    probes: &mut Vec<Probe>,
) -> Result<(usize, String, Option<f64>, f64)> {
    // Relative: the first probe (one loop) sets the bound, and holds unless it missed a
    // deadline, lost messages or failed.
    let mut max_p99_us = match fa.max_p99_over_alone {
        Some(_) => f64::INFINITY,
        None => fa.max_p99_ms * 1e3,
    };
    let mut alone = None;
    let mut try_n = |n: usize, probes: &mut Vec<Probe>| -> Result<Option<String>> {
        let p = plan.with_loops(n, seed, fa.sync);
        let r = run::run_fleet(&p, periodic)?;
        let why = verdict(&r, max_p99_us);
        if let (Some(k), None, 1) = (fa.max_p99_over_alone, alone, n) {
            alone = r.latency_us.map(|l| l.p99).filter(|_| why.is_none());
            max_p99_us = alone.map_or(0.0, |a| k * a);
        }
        let pr = probe(&r, why.clone());
        eprintln!(
            "  {:<10} {:>5} loops: {}",
            pr.trigger,
            n,
            why.as_deref().unwrap_or("held")
        );
        probes.push(pr);
        // A signal ends the search: the probe counts as not held, and `cmd` exits 128 + it.
        Ok(why.or_else(|| crate::demo::supervisor::interrupted().map(|s| format!("interrupted by signal {s}"))))
    };
    let (mut good, mut bad, mut why_bad) = (0usize, None::<usize>, String::new());
    let mut n = 1;
    while n <= ceiling {
        match try_n(n, probes)? {
            None => good = n,
            Some(why) => {
                bad = Some(n);
                why_bad = format!("{n} loops: {why}");
                break;
            }
        }
        if n == ceiling {
            break;
        }
        n = (n * 2).min(ceiling);
    }
    let Some(mut hi) = bad else {
        return Ok((good, format!("the ceiling ({ceiling} loops) held"), alone, max_p99_us));
    };
    while hi - good > (good / 16).max(1) {
        let mid = good + (hi - good) / 2;
        match try_n(mid, probes)? {
            None => good = mid,
            Some(why) => {
                hi = mid;
                why_bad = format!("{mid} loops: {why}");
            }
        }
    }
    Ok((good, why_bad, alone, max_p99_us))
}

/// `--max-p99-ms` and the search's ceiling (`--max-loops`, else what the system allows),
/// checked before anything starts.
fn check_bounds(fa: &FleetArgs) -> Result<(usize, String)> {
    if let Some(k) = fa.max_p99_over_alone {
        if !(k.is_finite() && (1.0..=1000.0).contains(&k)) {
            return Err(user_msg(format!(
                "--max-p99-over-alone: must be in [1, 1000], got {}",
                kairos_core::error::shown(k)
            )));
        }
    }
    if !(fa.max_p99_ms.is_finite() && fa.max_p99_ms > 0.0 && fa.max_p99_ms <= 60_000.0) {
        return Err(user_msg(format!(
            "--max-p99-ms: must be in (0, 60000] ms, got {}",
            kairos_core::error::shown(fa.max_p99_ms)
        )));
    }
    let limit = super::system_limit(fa.controllers);
    match fa.max_loops {
        Some(0) => Err(user_msg("--max-loops: must be at least 1")),
        Some(m) if m > limit.0 => Err(user_msg(format!(
            "--max-loops: {m} is more than this system allows: {}",
            limit.1
        ))),
        Some(m) => Ok((m, "--max-loops".to_string())),
        None => Ok(limit),
    }
}

/// 128 + the signal if one came (the search stops at it).
fn interrupted() -> Option<ExitCode> {
    crate::demo::supervisor::interrupted().map(|sig| ExitCode::from((128 + sig) as u8))
}

/// `kairos fleet --find-max`.
pub fn cmd(
    run: &RunArgs,
    lp: &LoopArgs,
    fa: &FleetArgs,
    json: bool,
    out: Option<std::path::PathBuf>,
) -> Result<ExitCode> {
    let mut run = run.clone();
    // A probe runs 10 plant seconds at real time unless told otherwise: --period is then the
    // wall period the loops run at.
    run.t_end = run.t_end.or(Some(10.0));
    let mut lp = lp.clone();
    lp.speed = lp.speed.or(Some(1.0));
    let ceiling = check_bounds(fa)?;
    let plan = Plan::check(&run, &lp, fa, fa.controllers)?;
    if plan.setup.trigger.kind == TriggerKind::Periodic {
        return Err(user_msg(
            "--trigger: --find-max compares a self-trigger with periodic; choose paper, event, predictive, guarded, relative, petc or dynamic",
        ));
    }
    let _claim = kairos_link::membership::claim_run_id(&plan.root, &plan.id).map_err(link_err)?;
    let out_dir = out.map(|d| crate::cmd::sim::OutDir::prepare("--out", &d)).transpose()?;
    crate::demo::supervisor::catch_signals();
    let mut probes = Vec::new();
    let (st, why_st, alone_st, bound_st) = search(&plan, false, fa, run.seed, ceiling.0, &mut probes)?;
    // Interrupted, it still says what it measured (the probes that finished).
    let (pe, why_pe, alone_pe, bound_pe) = match interrupted() {
        None => search(&plan, true, fa, run.seed, ceiling.0, &mut probes)?,
        Some(_) => (0, "not searched: interrupted".into(), None, f64::NAN),
    };
    let finite = |v: f64| v.is_finite().then_some(v);
    let bound = Bound {
        kind: if fa.max_p99_over_alone.is_some() {
            "relative"
        } else {
            "absolute"
        }
        .into(),
        multiple: fa.max_p99_over_alone,
        alone_p99_us: [alone_st, alone_pe],
        max_p99_us: [finite(bound_st), finite(bound_pe)],
    };
    let code = interrupted();
    let out = FindMax {
        max_loops: MaxLoops {
            self_triggered: st,
            periodic: pe,
            period_s: plan.setup.trigger.period_s,
            ratio: (pe > 0 && code.is_none()).then(|| st as f64 / pe as f64),
        },
        trigger: plan.setup.trigger.kind.name().into(),
        stopped: [why_st, why_pe],
        ceiling,
        max_p99_ms: fa.max_p99_ms,
        bound,
        speed: plan.opts.speed,
        t_end_s: plan.setup.sim.t_end_s,
        probes,
        status: if code.is_some() { "interrupted" } else { "ok" }.into(),
    };
    if let Some(dir) = &out_dir {
        std::fs::write(dir.path().join("find_max.json"), serde_json::to_string_pretty(&out)?)?;
    }
    match json {
        true => println!(
            "{}",
            serde_json::to_string(&crate::runfile::with_config(serde_json::to_value(&out)?))?
        ),
        false => print_text(&out),
    }
    Ok(code.unwrap_or(ExitCode::SUCCESS))
}

fn print_text(out: &FindMax) {
    let m = &out.max_loops;
    if out.status != "ok" {
        println!("INTERRUPTED: what the probes that finished measured (the largest that held so far)");
    }
    let b = &out.bound;
    let bound = match b.multiple {
        None => format!("pooled p99 ≤ {} ms", out.max_p99_ms),
        Some(k) => {
            let us = |v: Option<f64>| v.map_or("-".into(), |v| format!("{v:.0}"));
            format!(
                "pooled p99 ≤ {k} × one loop's alone: {} µs × {k} for {}, {} µs × {k} for periodic",
                us(b.alone_p99_us[0]),
                out.trigger,
                us(b.alone_p99_us[1])
            )
        }
    };
    println!(
        "largest fleet at period {} s (no deadline miss, {bound}): {} {} loops, periodic {} loops",
        m.period_s, out.trigger, m.self_triggered, m.periodic
    );
    println!("  {} stopped at {}", out.trigger, out.stopped[0]);
    println!("  periodic stopped at {}", out.stopped[1]);
}
