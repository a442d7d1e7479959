//! `kairos bench`: the kairos-bench crate's command (the transport floors, the socket loop and
//! the loop modes), and with the hidden `--role` one process of a measured loop.

use std::process::ExitCode;

use anyhow::Result;

/// `kairos bench …`.
pub fn run(args: kairos_bench::BenchArgs) -> Result<ExitCode> {
    kairos_bench::cmd_bench(args)
}
