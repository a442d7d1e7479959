//! `kairos sweep`: `sim` over several δ, printed beside the paper's Table I (or as JSON), with
//! the periodic baseline for reference.

use std::path::PathBuf;
use std::process::ExitCode;

use anyhow::Result;
use kairos_core::trigger::TriggerKind;
use kairos_core::{simulate, Setup, SimReport};
use serde_json::json;

use super::fmt_opt;
use super::progress::progress;
use crate::args::RunArgs;
use crate::error::user;
use crate::paper::TABLE_I;
use crate::report;

/// One row of the table: δ, its run and the interval band eq. 35 can produce.
type Row = (f64, SimReport, (f64, f64));

/// `kairos sweep [--deltas …] [--json] [--out DIR]`.
pub fn run(run: &RunArgs, deltas: &[f64], json: bool, out: Option<PathBuf>) -> Result<ExitCode> {
    let mut rows = Vec::new();
    let mut table = Vec::new();
    let bar = progress(Some(deltas.len() as u64 + 1), "sweep: δ", json);
    for &d in deltas {
        bar.set_message(format!("sweep: δ = {d}"));
        let mut cfg = run.to_config();
        cfg.delta = Some(d);
        let setup = Setup::build(&cfg).map_err(user)?;
        let mut opts = setup.sim;
        if out.is_some() {
            opts.trace_every_steps = Some(10);
        }
        let r = simulate(&mut setup.controller.clone(), opts);
        let mut v = report::sim_json(&setup, &r);
        v["delta"] = json!(d);
        if let Some(dir) = &out {
            report::write_traces(dir, &format!("delta_{d}"), &setup, &r, &v)?;
        }
        let band = setup.controller.trigger().paper_band_s();
        table.push((d, r, band));
        rows.push(v);
        bar.inc(1);
    }
    bar.set_message("sweep: periodic baseline");
    // The periodic baseline with the same critic, for reference.
    let mut cfg = run.to_config();
    cfg.trigger = Some(TriggerKind::Periodic);
    let setup = Setup::build(&cfg).map_err(user)?;
    let base = simulate(&mut setup.controller.clone(), setup.sim);
    bar.finish_and_clear();
    if json {
        let mut b = report::sim_json(&setup, &base);
        b["delta"] = serde_json::Value::Null;
        println!("{}", serde_json::to_string(&json!({"rows": rows, "baseline": b}))?);
    } else {
        print_table(run, &setup, &table, &base);
    }
    Ok(ExitCode::SUCCESS)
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
