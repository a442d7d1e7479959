//! `kairos plot DIR`: the figures of [`crate::plot`].

use std::path::Path;
use std::process::ExitCode;

use anyhow::Result;

/// `kairos plot DIR [--to OUT] [--t-max S] [--json]`.
pub fn run(dir: &Path, to: Option<&Path>, t_max: Option<f64>, json: bool) -> Result<ExitCode> {
    crate::plot::cmd_plot(dir, to, t_max, json)
}
