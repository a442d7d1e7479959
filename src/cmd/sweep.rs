//! `kairos sweep`: `sim` over several δ, printed beside the paper's Table I (or as JSON), with
//! the periodic baseline for reference.

use std::path::{Path, PathBuf};
use std::process::ExitCode;

use anyhow::Result;
use indicatif::ProgressBar;
use kairos_core::sim::simulate_world;
use kairos_core::trigger::TriggerKind;
use kairos_core::{Setup, SimReport};
use serde_json::{json, Value};

use super::fmt_opt;
use super::progress::progress;
use super::sim::{exit_code, OutDir};
use crate::args::RunArgs;
use crate::error::user;
use crate::paper::TABLE_I;
use crate::report;

/// One row of the table: δ, its run and the interval band eq. 35 can produce.
type Row = (f64, SimReport, (f64, f64));

/// `kairos sweep [--deltas …] [--json] [--out DIR]`. Every run is set up (and `--out` made
/// ready) before the first one starts, so a bad δ or directory is refused with nothing run or
/// written. Exits [`super::sim::DIVERGED`] when a row or the baseline diverged.
pub fn run(run: &RunArgs, deltas: &[f64], json: bool, out: Option<PathBuf>) -> Result<ExitCode> {
    let bar = progress(Some(deltas.len() as u64 + 1), "sweep: δ", json);
    let mut setups = Vec::with_capacity(deltas.len());
    for &d in deltas {
        bar.set_message(format!("sweep: set up δ = {d}"));
        let mut cfg = run.to_config();
        cfg.delta = Some(d);
        setups.push((d, Setup::build(&cfg).map_err(user)?));
    }
    // The periodic baseline with the same critic, for reference.
    let mut cfg = run.to_config();
    cfg.trigger = Some(TriggerKind::Periodic);
    let base_setup = Setup::build(&cfg).map_err(user)?;
    let out = out.map(|dir| OutDir::prepare("--out", &dir)).transpose()?;
    let ran = run_rows(&setups, out.as_ref().map(OutDir::path), &bar);
    let (rows, table) = match out {
        Some(dir) => dir.keep_if(ran)?,
        None => ran?,
    };
    bar.set_message("sweep: periodic baseline");
    let base = simulate_world(&mut base_setup.controller.clone(), base_setup.sim, &base_setup.world);
    bar.finish_and_clear();
    let mut diverged: Vec<String> = table
        .iter()
        .filter(|(_, r, _)| r.status != "ok")
        .map(|(d, _, _)| format!("δ = {d}"))
        .collect();
    if base.status != "ok" {
        diverged.push("the periodic baseline".into());
    }
    if json {
        let mut b = report::sim_json(&base_setup, &base);
        b["delta"] = Value::Null;
        println!("{}", serde_json::to_string(&json!({"rows": rows, "baseline": b}))?);
    } else {
        if !diverged.is_empty() {
            println!(
                "DIVERGED: {} of {} runs ({}; see status)",
                diverged.len(),
                table.len() + 1,
                diverged.join(", ")
            );
        }
        print_table(run, &base_setup, &table, &base);
    }
    Ok(exit_code(!diverged.is_empty()))
}

/// Simulate each δ's setup, writing its traces to `out` (delta_<δ>_*): the JSON rows and the
/// table's rows.
fn run_rows(setups: &[(f64, Setup)], out: Option<&Path>, bar: &ProgressBar) -> Result<(Vec<Value>, Vec<Row>)> {
    let mut rows = Vec::new();
    let mut table = Vec::new();
    for (d, setup) in setups {
        bar.set_message(format!("sweep: δ = {d}"));
        let mut opts = setup.sim;
        if out.is_some() {
            opts.trace_every_steps = Some(10);
        }
        let r = simulate_world(&mut setup.controller.clone(), opts, &setup.world);
        let mut v = report::sim_json(setup, &r);
        v["delta"] = json!(d);
        if let Some(dir) = out {
            report::write_traces(dir, &format!("delta_{d}"), setup, &r, &v)?;
        }
        let band = setup.controller.trigger().paper_band_s();
        table.push((*d, r, band));
        rows.push(v);
        bar.inc(1);
    }
    Ok((rows, table))
}

/// Table I: kairos's rows beside the paper's (pendulum), then the periodic baseline `base`
/// (`setup` is its setup).
fn print_table(run: &RunArgs, setup: &Setup, table: &[Row], base: &SimReport) {
    let pendulum = setup.plant.name == "pendulum";
    println!(
        "Table I — {} ({}, critic {}): kairos | paper",
        setup.plant.name,
        run.trigger.map_or("paper", |t| t.name()),
        setup.critic.name()
    );
    println!(
        "{:>5} | {:>8} {:>7} {:>7} {:>11} {:>9} {:>8} {:>8} | {:>8} {:>7} {:>7} {:>9}",
        "δ", "samples", "Δmin", "Δmax", "band", "settle_s", "cost", "status", "samples", "Δmin", "Δmax", "settle_s"
    );
    for (d, r, band) in table {
        let paper = TABLE_I.iter().find(|p| (p.0 - d).abs() < 1e-9 && pendulum);
        let ps = paper.map_or("-".to_string(), |p| {
            format!("{:>8} {:>7.2} {:>7.2} {:>9.1}", p.1, p.2, p.3, p.4)
        });
        println!(
            "{:>5} | {:>8} {:>7} {:>7} {:>11} {:>9} {:>8.4} {:>8} | {}",
            d,
            r.samples,
            fmt_opt(r.interval_min_s, 3),
            fmt_opt(r.interval_max_s, 3),
            format!("[{:.2},{:.2}]", band.0, band.1),
            fmt_opt(r.settling_time_s, 2),
            r.cost,
            r.status,
            ps
        );
    }
    println!(
        "Δmin/Δmax: realised intervals; band: the interval range eq. 35 can produce (rounded)\nperiodic h = {} s: {} samples, cost {:.4}{}",
        setup.trigger.period_s,
        base.samples,
        base.cost,
        if pendulum { " | paper: 1000 samples" } else { "" }
    );
}
