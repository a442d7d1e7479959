//! `kairos plot DIR`: the figures of [`crate::plot`].

use std::path::{Path, PathBuf};
use std::process::ExitCode;

use anyhow::Result;

use super::sim::OutDir;

/// `kairos plot DIR… [--to OUT] [--t-max S] [--label NAME…] [--json]`. An `--to` that cannot
/// be written is refused (exit 2) before anything is drawn; a directory it created is removed
/// again when the plot fails.
pub fn run(dirs: &[PathBuf], labels: &[String], to: Option<&Path>, t_max: Option<f64>, json: bool) -> Result<ExitCode> {
    // A missing DIR is the plot's own error, reported before --to is created.
    let Some(to) = to.filter(|_| dirs.iter().all(|d| d.is_dir())) else {
        return crate::plot::cmd_plot(dirs, labels, to, t_max, json);
    };
    let out = OutDir::prepare("--to", to)?;
    out.keep_if(crate::plot::cmd_plot(dirs, labels, Some(to), t_max, json))
}
