//! `kairos`: self-triggered approximate optimal neuro-control on a zero-copy three-process loop.
// The demo report is one `json!` literal with every key of the contract.
#![recursion_limit = "256"]

mod args;
mod cli;
mod cmd;
mod demo;
mod error;
mod options;
mod paper;
mod plot;
#[cfg(test)]
mod props;
mod report;

use std::process::ExitCode;

use anyhow::Result;
use clap::Parser;

use cli::{Cli, Cmd};
use cmd::role::Role;
use error::UserError;

fn main() -> ExitCode {
    // `kairos … | head`: a closed pipe ends the process quietly, as for any Unix tool,
    // instead of a panic in println!.
    // SAFETY: restoring a signal's default disposition.
    unsafe { libc::signal(libc::SIGPIPE, libc::SIG_DFL) };
    let cli = match Cli::try_parse() {
        Ok(c) => c,
        Err(e) => {
            use clap::error::ErrorKind::*;
            if matches!(
                e.kind(),
                DisplayHelp | DisplayVersion | DisplayHelpOnMissingArgumentOrSubcommand
            ) {
                let _ = e.print();
                return ExitCode::SUCCESS;
            }
            let text = e.to_string();
            let line = text
                .lines()
                .find(|l| !l.trim().is_empty())
                .unwrap_or("invalid arguments");
            eprintln!("kairos: {}", line.trim_start_matches("error: "));
            return ExitCode::from(2);
        }
    };
    match run(cli) {
        Ok(code) => code,
        Err(e) => {
            if e.downcast_ref::<UserError>().is_some() {
                eprintln!("kairos: {e}");
                ExitCode::from(2)
            } else {
                eprintln!("kairos: {e:#}");
                ExitCode::from(1)
            }
        }
    }
}

fn run(cli: Cli) -> Result<ExitCode> {
    match cli.cmd {
        Cmd::Sim { run, json, out } => cmd::sim::run(&run, json, out),
        Cmd::Sweep {
            run,
            deltas,
            sigmas,
            json,
            out,
        } => cmd::sweep::run(&run, cmd::sweep::Values { deltas, sigmas }, json, out),
        Cmd::Train { run, json } => cmd::train::run(&run, json),
        Cmd::Robust { run, robust, json, out } => cmd::robust::run(&run, &robust, json, out),
        Cmd::Demo {
            run,
            lp,
            json,
            out,
            fault,
            restart,
            no_baseline,
        } => cmd::demo::with_progress(&run, &lp, json, || {
            demo::cmd_demo_with(&run, &lp, &fault, restart, json, out, !no_baseline)
        }),
        Cmd::Plot {
            dirs,
            to,
            label,
            t_max,
            json,
        } => cmd::plot::run(&dirs, &label, to.as_deref(), t_max, json),
        Cmd::Sensor { run, lp } => cmd::role::cmd_role(Role::Sensor, &run, &lp),
        Cmd::Controller { run, lp } => cmd::role::cmd_role(Role::Controller, &run, &lp),
        Cmd::Actuator { run, lp } => cmd::role::cmd_role(Role::Actuator, &run, &lp),
        Cmd::Bench(args) => cmd::bench::run(args),
    }
}
