//! `kairos-bench`: `kairos bench` as a binary of its own (the crate's tests start it for the
//! three roles). A leading `bench` argument is accepted, so it runs `… bench --role …` as
//! `kairos` does.

use std::ffi::OsString;
use std::process::ExitCode;

use clap::Parser;

/// kairos bench — the loop's transport floors and the same loop over Unix sockets.
#[derive(Debug, Parser)]
#[command(name = "kairos-bench", version)]
struct Cli {
    #[command(flatten)]
    args: kairos_bench::BenchArgs,
}

fn main() -> ExitCode {
    let mut argv: Vec<OsString> = std::env::args_os().collect();
    if argv.get(1).is_some_and(|a| a == "bench") {
        argv.remove(1);
    }
    let cli = Cli::parse_from(argv);
    match kairos_bench::cmd_bench(cli.args) {
        Ok(code) => code,
        Err(e) => {
            eprintln!("kairos-bench: {e:#}");
            ExitCode::from(1)
        }
    }
}
