//! `kairos sim`: one run in a single process, printed as a summary or one JSON object, and
//! with `--out` its traces beside those of the periodic baseline.

use std::path::{Path, PathBuf};
use std::process::ExitCode;

use anyhow::Result;
use kairos_core::trigger::TriggerKind;
use kairos_core::{simulate, Setup, SimReport};

use super::{fmt_opt, fmt_vec};
use crate::args::RunArgs;
use crate::error::user;
use crate::report;

/// `kairos sim [--json] [--out DIR]`.
pub fn run(run: &RunArgs, json: bool, out: Option<PathBuf>) -> Result<ExitCode> {
    let mut setup = Setup::build(&run.to_config()).map_err(user)?;
    let mut opts = setup.sim;
    if out.is_some() {
        opts.trace_every_steps = Some(10);
    }
    let mut ctl = setup.controller.clone();
    let r = simulate(&mut ctl, opts);
    setup.controller = ctl;
    let report = report::sim_json(&setup, &r);
    if let Some(dir) = &out {
        report::write_traces(dir, "", &setup, &r, &report)?;
        if !matches!(setup.trigger.kind, TriggerKind::Periodic) {
            write_periodic(run, dir)?;
        }
    }
    if json {
        println!("{}", serde_json::to_string(&report)?);
    } else {
        print_summary(&setup, &r);
    }
    Ok(ExitCode::SUCCESS)
}

/// The periodic baseline with the same critic, for `kairos plot` (periodic_*.csv).
fn write_periodic(run: &RunArgs, dir: &Path) -> Result<()> {
    let mut cfg = run.to_config();
    cfg.trigger = Some(TriggerKind::Periodic);
    let base = Setup::build(&cfg).map_err(user)?;
    let mut base_opts = base.sim;
    base_opts.trace_every_steps = Some(10);
    let br = simulate(&mut base.controller.clone(), base_opts);
    report::write_traces(dir, "periodic", &base, &br, &report::sim_json(&base, &br))
}

/// The run's summary: setup, the trigger's constants, samples and intervals, weights.
fn print_summary(setup: &Setup, r: &SimReport) {
    let c = &setup.controller.trigger().constants;
    println!(
        "kairos sim: plant {}, trigger {}, critic {}, {} s at dt {} s",
        setup.plant.name,
        setup.trigger.kind.name(),
        setup.critic.name(),
        setup.sim.t_end_s,
        setup.sim.dt_s
    );
    println!(
        "  constants over Ω: D_f = {:.4}, D_g = {:.4}, D_u = {:.4}, λmax(M) = {:.4}, N = {}",
        c.d_f,
        c.d_g,
        c.d_u,
        c.lambda_max_m,
        fmt_vec(&c.n_diag)
    );
    println!(
        "  samples {}   interval [{}, {}] s   settling {} s   cost {:.4}",
        r.samples,
        fmt_opt(r.interval_min_s, 3),
        fmt_opt(r.interval_max_s, 3),
        fmt_opt(r.settling_time_s, 3),
        r.cost
    );
    println!(
        "  weights {}   final state {}",
        fmt_vec(&r.weights),
        fmt_vec(&r.final_state)
    );
    println!("  trajectory_hash {}", r.trajectory_hash);
    if r.status != "ok" {
        println!(
            "  DIVERGED at t = {} s: {}",
            fmt_opt(r.diverged_at_s, 3),
            r.diverged_reason.clone().unwrap_or_default()
        );
    }
}
