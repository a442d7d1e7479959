//! `kairos plot DIR`: the figures of [`crate::plot`].

use std::path::Path;
use std::process::ExitCode;

use anyhow::Result;

use super::sim::OutDir;

/// `kairos plot DIR [--to OUT] [--t-max S] [--json]`. An `--to` that cannot be written is
/// refused (exit 2) before anything is drawn; a directory it created is removed again when
/// the plot fails.
pub fn run(dir: &Path, to: Option<&Path>, t_max: Option<f64>, json: bool) -> Result<ExitCode> {
    // A missing DIR is the plot's own error, reported before --to is created.
    let Some(to) = to.filter(|_| dir.is_dir()) else {
        return crate::plot::cmd_plot(dir, to, t_max, json);
    };
    let out = OutDir::prepare("--to", to)?;
    out.keep_if(crate::plot::cmd_plot(dir, Some(to), t_max, json))
}
